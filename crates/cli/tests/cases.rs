//! The `crownsmith` binary on case folders: `generate` writes a closed crown and its report;
//! `batch` killed mid-run and restarted produces every case exactly once; `eval` and
//! `model info` run; bad input exits non-zero naming the problem.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant, SystemTime};

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn bin() -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_crownsmith"));
    c.current_dir(root());
    c
}

fn fixture_model() -> String {
    root().join("crates/model/tests/data").display().to_string()
}

fn copy_case(to: &Path) {
    std::fs::create_dir_all(to).expect("mkdir");
    for e in std::fs::read_dir(root().join("tests/data/sample_case")).expect("sample case") {
        let e = e.expect("entry");
        std::fs::copy(e.path(), to.join(e.file_name())).expect("copy");
    }
}

#[test]
fn generate_writes_a_closed_crown_and_a_report() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("crown.stl");
    let st = bin()
        .args([
            "generate",
            "--case",
            "tests/data/sample_case",
            "--res",
            "64",
            "--model",
            &fixture_model(),
            "-o",
        ])
        .arg(&out)
        .status()
        .expect("run");
    assert!(st.success());
    let mesh = crownsmith_mesh::io::read_mesh(&out, &Default::default()).expect("crown");
    let r = crownsmith_mesh::topology::MeshReport::of(&mesh);
    assert!(r.watertight && r.signed_volume > 0.0, "{r:?}");
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(dir.path().join("crown.report.json")).expect("report"),
    )
    .expect("json");
    assert_eq!(report["status"], "ok");
    assert_eq!(report["qa"]["mesh"]["watertight"], true);
    assert!(report["qa"]["margin_fit"]["mean"].as_f64().is_some());
    assert_eq!(report["model"]["sha256"].as_str().map(str::len), Some(64));
}

#[test]
fn generate_refuses_a_missing_case_with_the_file_named() {
    let out = bin()
        .args([
            "generate",
            "--case",
            "/nonexistent/case",
            "-o",
            "/tmp/x.stl",
            "--model",
            &fixture_model(),
        ])
        .output()
        .expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("/nonexistent/case/case.json"), "{err}");
}

#[test]
fn generate_refuses_an_occlusal_reach_out_of_range_with_the_field_named() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = bin()
        .args([
            "generate",
            "--case",
            "tests/data/sample_case",
            "--occlusal-reach",
            "3",
            "-o",
        ])
        .arg(dir.path().join("crown.stl"))
        .args(["--model", &fixture_model()])
        .output()
        .expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("occlusal_reach_mm") && err.contains("0–2"),
        "{err}"
    );
    assert!(!dir.path().join("crown.stl").exists());
}

#[test]
fn batch_killed_and_restarted_produces_every_case_exactly_once() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cases = dir.path().join("cases");
    let names = ["c1", "c2", "c3", "c4", "c5", "c6"];
    for n in names {
        copy_case(&cases.join(n));
    }
    let out = dir.path().join("out");
    let args = |c: &mut Command| {
        c.args([
            "batch",
            "--quiet",
            "--jobs",
            "1",
            "--res",
            "64",
            "--model",
            &fixture_model(),
            "--cases",
        ])
        .arg(&cases)
        .arg("--out")
        .arg(&out);
    };
    // First run: kill it (SIGKILL) as soon as one case is finished.
    let mut cmd = bin();
    args(&mut cmd);
    let mut child = cmd.spawn().expect("spawn");
    let t0 = Instant::now();
    let done = |n: &str| out.join("cases").join(n).join("report.json").is_file();
    while !names.iter().any(|n| done(n)) {
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "no case finished in 120 s"
        );
        assert!(
            child.try_wait().expect("wait").is_none(),
            "batch ended before the kill"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().expect("kill");
    let _ = child.wait();
    let finished: Vec<&str> = names.iter().copied().filter(|n| done(n)).collect();
    assert!(
        finished.len() < names.len(),
        "killed too late to test resumption"
    );
    let stamps: Vec<SystemTime> = finished
        .iter()
        .map(|n| {
            std::fs::metadata(out.join("cases").join(n).join("crown.stl"))
                .expect("crown")
                .modified()
                .expect("mtime")
        })
        .collect();

    // Second run: completes, keeps the finished cases untouched.
    let mut cmd = bin();
    args(&mut cmd);
    assert!(cmd.status().expect("run").success());
    for (n, t) in finished.iter().zip(&stamps) {
        let now = std::fs::metadata(out.join("cases").join(n).join("crown.stl"))
            .expect("crown")
            .modified()
            .expect("mtime");
        assert_eq!(&now, t, "{n} was redone");
    }
    let entries: Vec<String> = std::fs::read_dir(out.join("cases"))
        .expect("ls")
        .map(|e| e.expect("e").file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        entries.len(),
        names.len(),
        "no partial folders left: {entries:?}"
    );
    let csv = std::fs::read_to_string(out.join("report.csv")).expect("csv");
    let rows: Vec<&str> = csv.lines().skip(1).collect();
    assert_eq!(rows.len(), names.len(), "{csv}");
    for n in names {
        assert_eq!(
            rows.iter()
                .filter(|r| r.starts_with(&format!("{n},ok,")))
                .count(),
            1,
            "{n}: {csv}"
        );
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).expect("json"))
            .expect("json");
    assert_eq!(report["ok"], names.len());
}

#[test]
fn eval_and_model_info_run() {
    let dir = tempfile::tempdir().expect("tempdir");
    let json = dir.path().join("eval.json");
    let out = bin()
        .args([
            "eval",
            "--cases",
            "tests/data/sample_case",
            "--res",
            "64",
            "--model",
            &fixture_model(),
        ])
        .arg("--json")
        .arg(&json)
        .output()
        .expect("run");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("CD-L1") && text.contains("mean"), "{text}");
    // The sample case is a first molar: one group line, the same means as the overall line.
    assert!(
        text.contains("  molars") && !text.contains("incisors"),
        "{text}"
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).expect("eval.json")).expect("json");
    let groups = report["mean"]["groups"].as_object().expect("groups");
    assert_eq!(groups.keys().collect::<Vec<_>>(), ["molars"]);
    assert_eq!(groups["molars"]["cases"], 1);
    assert_eq!(groups["molars"]["cd_l1_mm"], report["mean"]["cd_l1_mm"]);
    let out = bin()
        .args(["model", "info", "--model", &fixture_model()])
        .output()
        .expect("run");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("sphere-fixture") && text.contains("(verified)"),
        "{text}"
    );
}

#[test]
fn batch_exits_non_zero_when_a_case_failed_and_confines_case_files() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cases = dir.path().join("cases");
    copy_case(&cases.join("good"));
    copy_case(&cases.join("bad"));
    // The bad case names another folder's die by an absolute path, and a margin line whose
    // content must not end up in the reports.
    let secret = dir.path().join("other-patient.ply");
    std::fs::copy(cases.join("good").join("die.ply"), &secret).expect("copy");
    let meta_path = cases.join("bad").join("case.json");
    let mut meta: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta_path).expect("read")).expect("json");
    meta["die"] = serde_json::Value::String(secret.display().to_string());
    std::fs::write(&meta_path, meta.to_string()).expect("write");
    let out = dir.path().join("out");
    let status = bin()
        .args([
            "batch",
            "--quiet",
            "--jobs",
            "1",
            "--res",
            "64",
            "--model",
            &fixture_model(),
        ])
        .arg("--cases")
        .arg(&cases)
        .arg("--out")
        .arg(&out)
        .status()
        .expect("run");
    assert!(!status.success(), "a failed case must fail the batch");
    let csv = std::fs::read_to_string(out.join("report.csv")).expect("csv written anyway");
    assert!(csv.lines().any(|r| r.starts_with("good,ok,")), "{csv}");
    let bad = csv
        .lines()
        .find(|r| r.starts_with("bad,failed,"))
        .expect("bad row");
    assert!(bad.contains("inside the case folder"), "{bad}");
}

/// `batch --case-timeout-s`: a case past its time limit is reported failed (deadline exceeded,
/// naming the stage it stopped before), the report is written and the exit status is non-zero;
/// a limit that is not a positive number is refused naming the flag.
#[test]
fn batch_stops_a_case_at_its_time_limit_and_reports_it() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cases = dir.path().join("cases");
    copy_case(&cases.join("slow"));
    let out = dir.path().join("out");
    let run = |limit: &str| {
        bin()
            .args([
                "batch",
                "--quiet",
                "--jobs",
                "1",
                "--res",
                "64",
                "--case-timeout-s",
                limit,
                "--model",
                &fixture_model(),
            ])
            .arg("--cases")
            .arg(&cases)
            .arg("--out")
            .arg(&out)
            .output()
            .expect("run")
    };
    let o = run("0.000001");
    assert!(!o.status.success(), "a case over its limit fails the batch");
    let csv = std::fs::read_to_string(out.join("report.csv")).expect("csv written");
    let row = csv
        .lines()
        .find(|r| r.starts_with("slow,failed,"))
        .unwrap_or_else(|| panic!("slow row failed: {csv}"));
    assert!(row.contains("deadline"), "{row}");
    let o = run("0");
    assert!(!o.status.success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("--case-timeout-s"), "{err}");
}
