//! `teleop report`: a good trials file gives every table and figure; each kind of bad input
//! gives a message naming the row and column, a non-zero exit, and no report.

use std::{path::Path, process::Command};

const HEADER: &str = "day,session,object,repetition,success,position_error_cm,orientation_error_deg,completion_time_s";

fn report(trials: &Path, out: &Path) -> (bool, String) {
    let o = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["report", "--trials"])
        .arg(trials)
        .arg("--out")
        .arg(out)
        .output()
        .expect("teleop runs");
    (o.status.success(), format!("{}{}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr)))
}

#[test]
fn a_good_file_gives_the_whole_report() {
    let dir = tempfile::tempdir().expect("tempdir");
    let trials = Path::new(env!("CARGO_MANIFEST_DIR")).join("../analysis/tests/fixtures/unbalanced.csv");
    let out = dir.path().join("report");
    let (ok, text) = report(&trials, &out);
    assert!(ok, "{text}");
    for f in teleop_analysis::report::FILES {
        let len = std::fs::metadata(out.join(f)).unwrap_or_else(|_| panic!("{f} written")).len();
        assert!(len > 100, "{f} is {len} bytes");
    }
    let t1 = std::fs::read_to_string(out.join("table1.md")).expect("table1");
    assert!(t1.contains("O1 Day 1") && t1.contains("3/15") && t1.contains("18/90"), "{t1}");
    let t2 = std::fs::read_to_string(out.join("table2_anova.csv")).expect("table2");
    assert!(t2.contains("failures,C(Day),") && t2.contains("Residual"), "{t2}");
    let svg = std::fs::read_to_string(out.join("fig4_placements.svg")).expect("fig4");
    assert!(svg.matches("<polygon").count() > 72, "targets and placed outlines");
}

#[test]
fn each_bad_input_names_row_and_column_and_fails() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cases: [(&str, String, &[&str]); 5] = [
        ("empty", String::new(), &["row 1", "empty"]),
        (
            "missing column",
            "day,session,object,repetition,success,position_error_cm,completion_time_s\n1,1,O1,1,1,2,10\n2,1,O2,1,1,2,10\n".into(),
            &["row 1", "missing column 'orientation_error_deg'"],
        ),
        ("non-numeric", format!("{HEADER}\n1,1,O1,1,1,2.5,4,16\n2,1,O2,1,1,2.5,four,16\n"), &["row 3", "column 'orientation_error_deg'", "'four' is not a number"]),
        ("unknown object", format!("{HEADER}\n1,1,O1,1,1,2.5,4,16\n2,1,O7,1,1,2.5,4,16\n"), &["row 3", "column 'object'", "O7"]),
        ("one level", format!("{HEADER}\n1,1,O1,1,1,2.5,4,16\n1,1,O2,1,1,2.5,4,16\n1,2,O3,1,0,,,\n"), &["rows 2–4", "column 'day'", "at least two levels"]),
    ];
    for (name, text, needles) in cases {
        let path = dir.path().join(format!("{}.csv", name.replace(' ', "_")));
        std::fs::write(&path, text).expect("write");
        let out = dir.path().join(format!("out-{}", name.replace(' ', "_")));
        let (ok, msg) = report(&path, &out);
        assert!(!ok, "{name}: accepted");
        for n in needles {
            assert!(msg.contains(n), "{name}: message lacks '{n}': {msg}");
        }
        assert!(!out.join("report.md").exists(), "{name}: nothing written");
    }
    let (ok, msg) = report(&dir.path().join("nowhere.csv"), &dir.path().join("x"));
    assert!(!ok && msg.contains("nowhere.csv"), "{msg}");
}
