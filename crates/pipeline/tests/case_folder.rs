//! A case folder may only make crownsmith read regular files inside itself: no absolute paths,
//! no `..`, no symlinks out, no devices or FIFOs; sizes are capped; messages quote no file content.

use std::path::{Path, PathBuf};

use crownsmith_mesh::ReadLimits;
use crownsmith_pipeline::load_case;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A copy of the sample case in a temp dir: `(tempdir, case folder)`.
fn sample_copy() -> (tempfile::TempDir, PathBuf) {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("case");
    std::fs::create_dir(&dir).expect("mkdir");
    for e in std::fs::read_dir(root().join("tests/data/sample_case")).expect("sample") {
        let e = e.expect("entry");
        std::fs::copy(e.path(), dir.join(e.file_name())).expect("copy");
    }
    (tmp, dir)
}

fn set_entry(dir: &Path, key: &str, value: &str) {
    let p = dir.join("case.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&p).expect("read")).expect("json");
    v[key] = serde_json::Value::String(value.to_string());
    std::fs::write(&p, serde_json::to_string_pretty(&v).expect("ser")).expect("write");
}

/// Runs `load_case` on a thread and fails when it blocks (a FIFO would block forever).
fn load_within(dir: &Path, limits: ReadLimits) -> Result<(), String> {
    let dir = dir.to_path_buf();
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let _ = tx.send(
            load_case(&dir, &limits)
                .map(|_| ())
                .map_err(|e| e.to_string()),
        );
    });
    rx.recv_timeout(std::time::Duration::from_secs(20))
        .expect("load_case blocked")
}

#[test]
fn the_sample_case_still_loads() {
    let (_t, dir) = sample_copy();
    load_within(&dir, ReadLimits::default()).expect("sample loads");
}

#[test]
fn absolute_paths_and_parent_components_are_refused_without_opening() {
    let (tmp, dir) = sample_copy();
    // Another "patient" next to the case: must not be used.
    let other = tmp.path().join("other");
    std::fs::create_dir(&other).expect("mkdir");
    std::fs::copy(dir.join("die.ply"), other.join("die.ply")).expect("copy");
    for value in [
        other.join("die.ply").to_str().expect("utf8").to_string(),
        "../other/die.ply".to_string(),
        "sub/../../other/die.ply".to_string(),
        "".to_string(),
    ] {
        set_entry(&dir, "die", &value);
        let e = load_within(&dir, ReadLimits::default()).expect_err(&value);
        assert!(e.contains("\"die\""), "{value}: {e}");
        assert!(e.contains("inside the case folder"), "{value}: {e}");
    }
}

#[cfg(unix)]
#[test]
fn symlinks_out_devices_and_fifos_are_refused() {
    let (tmp, dir) = sample_copy();
    let other = tmp.path().join("outside.ply");
    std::fs::copy(dir.join("die.ply"), &other).expect("copy");
    std::os::unix::fs::symlink(&other, dir.join("link_out.ply")).expect("symlink");
    set_entry(&dir, "die", "link_out.ply");
    let e = load_within(&dir, ReadLimits::default()).expect_err("symlink out");
    assert!(e.contains("outside the case folder"), "{e}");

    // A symlink to a device: /dev/zero reads as size 0 and never ends.
    std::os::unix::fs::symlink("/dev/zero", dir.join("zero.ply")).expect("symlink");
    set_entry(&dir, "die", "zero.ply");
    let e = load_within(&dir, ReadLimits::default()).expect_err("device");
    assert!(e.contains("zero.ply"), "{e}");

    // A FIFO inside the folder: opening it for reading would block until a writer comes.
    let fifo = dir.join("fifo.ply");
    let ok = std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .expect("mkfifo")
        .success();
    assert!(ok, "mkfifo");
    set_entry(&dir, "die", "fifo.ply");
    let e = load_within(&dir, ReadLimits::default()).expect_err("fifo");
    assert!(e.contains("not a regular file"), "{e}");

    // A symlink that stays inside is fine.
    std::os::unix::fs::symlink("die.ply", dir.join("die_link.ply")).expect("symlink");
    set_entry(&dir, "die", "die_link.ply");
    load_within(&dir, ReadLimits::default()).expect("symlink inside");
}

#[test]
fn sizes_are_capped_while_reading() {
    let (_t, dir) = sample_copy();
    let lim = ReadLimits {
        max_bytes: 300_000,
        ..ReadLimits::default()
    };
    // master_arch.ply is ~655 kB.
    let e = load_within(&dir, lim).expect_err("over the byte cap");
    assert!(e.contains("master_arch.ply") && e.contains("300000"), "{e}");
}

#[test]
fn messages_quote_no_file_content() {
    let (_t, dir) = sample_copy();
    std::fs::write(dir.join("m.xyz"), "SECRET-PATIENT-NAME 0 0\n").expect("write");
    set_entry(&dir, "margin_line", "m.xyz");
    let e = load_within(&dir, ReadLimits::default()).expect_err("not numbers");
    assert!(!e.contains("SECRET"), "{e}");
    assert!(e.contains("m.xyz") && e.contains("line 1"), "{e}");

    std::fs::write(dir.join("m.xyz"), "0 0 0\n1 2\n").expect("write");
    let e = load_within(&dir, ReadLimits::default()).expect_err("two numbers");
    assert!(e.contains("line 2"), "{e}");

    std::fs::write(dir.join("case.json"), "{\"format\": \"SECRET\\u001b[31m\"}").expect("write");
    let e = load_within(&dir, ReadLimits::default()).expect_err("format");
    assert!(!e.contains("SECRET") && !e.contains('\u{1b}'), "{e}");
}
