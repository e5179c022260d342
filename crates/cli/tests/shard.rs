//! `crownsmith batch --shard INDEX/COUNT`: the shards of one case folder together produce every
//! case exactly once, each shard writes its own report, and re-running a shard redoes nothing.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn copy_case(to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(root().join("tests/data/sample_case")).expect("sample case") {
        let e = e.expect("entry");
        std::fs::copy(e.path(), to.join(e.file_name())).expect("copy");
    }
}

fn batch(cases: &Path, out: &Path, shard: &str) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_crownsmith"))
        .current_dir(root())
        .args(["batch", "--quiet", "--jobs", "1", "--res", "64", "--model"])
        .arg(root().join("crates/model/tests/data"))
        .arg("--cases")
        .arg(cases)
        .arg("--out")
        .arg(out)
        .args(["--shard", shard])
        .output()
        .expect("run batch")
}

fn rows(out: &Path) -> Vec<String> {
    std::fs::read_to_string(out.join("report.csv"))
        .expect("report.csv")
        .lines()
        .skip(1)
        .map(|l| l.split(',').take(2).collect::<Vec<_>>().join(","))
        .collect()
}

#[test]
fn shards_cover_every_case_once_and_rerun_is_idempotent() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cases = dir.path().join("cases");
    let names = ["a", "b", "c", "d", "e"];
    for n in names {
        copy_case(&cases.join(n));
    }
    let mut seen = Vec::new();
    for i in 0..2 {
        let out = dir.path().join(format!("shard-{i}"));
        let o = batch(&cases, &out, &format!("{i}/2"));
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        for r in rows(&out) {
            let (name, status) = r.split_once(',').expect("row");
            assert_eq!(status, "ok", "{r}");
            seen.push(name.to_string());
        }
    }
    seen.sort();
    assert_eq!(
        seen,
        names.map(String::from).to_vec(),
        "every case exactly once"
    );
    assert_eq!(rows(&dir.path().join("shard-0")), ["a,ok", "c,ok", "e,ok"]);

    // Re-running shard 1 keeps its finished cases untouched.
    let out1 = dir.path().join("shard-1");
    let crown = out1.join("cases/b/crown.stl");
    let before = std::fs::metadata(&crown)
        .expect("crown")
        .modified()
        .expect("mtime");
    let o = batch(&cases, &out1, "1/2");
    assert!(o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("2 already done, 0 to run"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let after = std::fs::metadata(&crown)
        .expect("crown")
        .modified()
        .expect("mtime");
    assert_eq!(before, after, "a finished case was redone");
    let dirs: BTreeSet<String> = std::fs::read_dir(out1.join("cases"))
        .expect("ls")
        .map(|e| e.expect("e").file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(dirs, ["b", "d"].map(String::from).into_iter().collect());
}

#[test]
fn a_bad_shard_is_refused_naming_the_flag() {
    let dir = tempfile::tempdir().expect("tempdir");
    copy_case(&dir.path().join("cases/a"));
    let o = batch(&dir.path().join("cases"), &dir.path().join("out"), "2/2");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("--shard") && err.contains("INDEX < COUNT"),
        "{err}"
    );
}
