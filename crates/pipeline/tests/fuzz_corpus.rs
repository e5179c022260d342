//! Replays the checked-in fuzz corpora of the targets beyond the readers
//! (`fuzz/corpus/{margin_line,case_json,request_validation}`: seeds plus every input that once
//! crashed or hung a target) through the very target bodies the fuzzer runs
//! (`fuzz/targets.rs`), on stable, as CI does: each input within a bounded time, no panic.

use std::path::{Path, PathBuf};
use std::time::Duration;

#[path = "../../../fuzz/targets.rs"]
mod targets;

fn corpus(target: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../fuzz/corpus")
        .join(target);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .map(|e| e.expect("entry").path())
        .filter(|p| p.is_file())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{} is empty", dir.display());
    files
}

/// Every input of `target`'s corpus through `run`, one at a time, each within 20 s.
fn replay(target: &str, run: fn(&[u8])) {
    for path in corpus(target) {
        let bytes = std::fs::read(&path).expect("read");
        let (tx, rx) = std::sync::mpsc::channel();
        let worker = std::thread::spawn(move || {
            run(&bytes);
            let _ = tx.send(());
        });
        match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(()) => worker.join().expect("joined"),
            Err(std::sync::mpsc::RecvTimeoutError::Disconnected) => {
                let e = worker.join().expect_err("the target panicked");
                panic!("{}: the target panicked: {e:?}", path.display());
            }
            Err(std::sync::mpsc::RecvTimeoutError::Timeout) => {
                panic!("{}: no result within 20 s (a hang)", path.display())
            }
        }
    }
}

#[test]
fn margin_line_corpus() {
    replay("margin_line", targets::margin_line);
}

#[test]
fn case_json_corpus() {
    replay("case_json", targets::case_json);
}

#[test]
fn request_validation_corpus() {
    replay("request_validation", targets::request_validation);
}
