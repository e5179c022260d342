//! Issue 22 through the `crownsmith` binary: `margin` detects the line on a die and writes an
//! `.xyz` that the case reader reads back (and a PNG); bad input exits non-zero naming the file;
//! `batch` on a case folder without a margin line generates the crown and reports the margin as
//! detected.

use std::path::{Path, PathBuf};
use std::process::Command;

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

/// Mean distance from each point of `a` to the nearest point of `b`, mm.
fn mean_nearest(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    a.iter()
        .map(|p| {
            b.iter()
                .map(|q| {
                    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
                })
                .fold(f64::INFINITY, f64::min)
        })
        .sum::<f64>()
        / a.len() as f64
}

/// Runs `crownsmith margin` on `case_dir`'s die; returns (stdout, the line read back, truth).
fn detect_on(
    case_dir: &Path,
    extra: &[&str],
    tmp: &Path,
) -> (String, Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let out = tmp.join("margin.xyz");
    let png = tmp.join("margin.png");
    let o = bin()
        .args(["margin", "--die"])
        .arg(case_dir.join("die.ply"))
        .args(extra)
        .arg("-o")
        .arg(&out)
        .arg("--png")
        .arg(&png)
        .output()
        .expect("run");
    let stdout = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // What a case folder's margin_line.xyz and `generate --margin` read.
    let line = crownsmith_pipeline::case::read_margin(&out).expect("the xyz reads back");
    crownsmith_pipeline::validate::check_margin(&line).expect("a usable margin line");
    let truth = crownsmith_pipeline::case::read_margin(&case_dir.join("margin_line.xyz"))
        .expect("the case's margin");
    let decoder = png::Decoder::new(std::io::BufReader::new(
        std::fs::File::open(&png).expect("png written"),
    ));
    let info = decoder.read_info().expect("a PNG").info().clone();
    assert_eq!((info.width, info.height), (1280, 960));
    (stdout, line, truth)
}

#[test]
fn issue_22_margin_on_the_sample_die_writes_an_xyz_that_reads_back() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let case = root().join("tests/data/sample_case");
    let (stdout, line, truth) = detect_on(&case, &["--tooth", "36"], tmp.path());
    assert!(line.len() >= 16);
    let d = mean_nearest(&line, &truth);
    assert!(
        d < 0.2,
        "detected line {d:.3} mm from the sample's margin_line.xyz"
    );
    assert!(stdout.contains("confidence: "), "{stdout}");
    assert!(stdout.contains("axis: "), "{stdout}");
    // The sample die's detection is unsure (confidence 0.00): the reason is printed.
    assert!(stdout.contains("low confidence"), "{stdout}");
}

#[test]
fn issue_22_margin_on_a_held_out_die_is_confident() {
    let case = root().join("generated/heldout-real-v2/real-ref1-11");
    if !case.join("die.ply").is_file() {
        eprintln!(
            "skipping: {} is absent (scripts/test.sh writes generated/heldout-real-v2)",
            case.display()
        );
        return;
    }
    let tmp = tempfile::tempdir().expect("tempdir");
    let (stdout, line, truth) = detect_on(&case, &["--tooth", "11"], tmp.path());
    let d = mean_nearest(&line, &truth);
    assert!(
        d < 0.1,
        "detected line {d:.3} mm from the case's margin_line.xyz"
    );
    assert!(!stdout.contains("low confidence"), "{stdout}");
}

#[test]
fn issue_22_margin_refuses_bad_input_naming_the_file() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let run = |die: &Path, extra: &[&str]| {
        let o = bin()
            .args(["margin", "--die"])
            .arg(die)
            .args(extra)
            .arg("-o")
            .arg(tmp.path().join("m.xyz"))
            .output()
            .expect("run");
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert!(!o.status.success(), "{err}");
        assert!(!err.contains("panicked"), "{err}");
        err
    };
    let missing = tmp.path().join("nope.ply");
    let err = run(&missing, &[]);
    assert!(err.contains("nope.ply"), "{err}");

    // A point cloud (PLY without faces).
    let cloud = tmp.path().join("cloud.ply");
    let mut text = String::from(
        "ply\nformat ascii 1.0\nelement vertex 300\nproperty float x\nproperty float y\nproperty float z\nend_header\n",
    );
    for i in 0..300 {
        let a = i as f32 * 0.1;
        text.push_str(&format!(
            "{} {} {}\n",
            4.0 * a.cos(),
            4.0 * a.sin(),
            a * 0.02
        ));
    }
    std::fs::write(&cloud, text).expect("write cloud");
    let err = run(&cloud, &[]);
    assert!(
        err.contains("cloud.ply") && err.contains("triangle mesh"),
        "{err}"
    );

    // A whole arch is not a die.
    let arch = root().join("tests/data/sample_case/master_arch.ply");
    let err = run(&arch, &[]);
    assert!(
        err.contains("master_arch.ply") && err.contains("crop the die"),
        "{err}"
    );

    // A missing --master (accepted, ignored) is still named.
    let die = root().join("tests/data/sample_case/die.ply");
    let err = run(&die, &["--master", "/nonexistent/master.ply"]);
    assert!(err.contains("/nonexistent/master.ply"), "{err}");
    assert!(
        !tmp.path().join("m.xyz").exists(),
        "nothing written on error"
    );
}

#[test]
fn issue_22_batch_on_a_case_without_margin_line_reports_it_detected() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cases = tmp.path().join("cases");
    let dir = cases.join("no-margin");
    std::fs::create_dir_all(&dir).expect("mkdir");
    for e in std::fs::read_dir(root().join("tests/data/sample_case")).expect("sample case") {
        let e = e.expect("entry");
        if e.file_name() != "margin_line.xyz" {
            std::fs::copy(e.path(), dir.join(e.file_name())).expect("copy");
        }
    }
    let meta = dir.join("case.json");
    let mut v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&meta).expect("read")).expect("json");
    v.as_object_mut().expect("object").remove("margin_line");
    std::fs::write(&meta, serde_json::to_string_pretty(&v).expect("ser")).expect("write");
    let out = tmp.path().join("out");
    let o = bin()
        .args(["batch", "--quiet", "--jobs", "1", "--res", "64", "--model"])
        .arg(fixture_model())
        .arg("--cases")
        .arg(&cases)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out.join("cases/no-margin/report.json")).expect("report"),
    )
    .expect("json");
    assert_eq!(report["status"], "ok");
    let m = &report["margin"];
    assert_eq!(m["source"], "detected", "{m}");
    let c = m["confidence"].as_f64().expect("confidence");
    assert!(
        m["summary"]
            .as_str()
            .is_some_and(|s| s == format!("margin detected (confidence {c:.2})")),
        "{m}"
    );
    let low = c < 0.7;
    assert_eq!(m["low_confidence"], low, "{m}");
    let warned = report["warnings"]
        .as_array()
        .expect("warnings")
        .iter()
        .any(|w| w.as_str().is_some_and(|w| w.contains("low confidence")));
    assert_eq!(warned, low, "{report}");
    assert!(out.join("cases/no-margin/crown.stl").is_file());
}
