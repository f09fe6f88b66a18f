//! `teleop gp reconstruct` as a user runs it: the built binary, real files, exit codes.

use std::{
    path::{Path, PathBuf},
    process::{Command, Output},
};

use teleop_shape::scene::BoxObject;

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("teleop-gp-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("scratch dir");
    dir
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("write");
    p
}

const BOUNDS: &str = "-0.15,-0.15,0,0.15,0.15,0.2";

fn reconstruct(contacts: &Path, out: &Path, extra: &[&str]) -> Output {
    let mut options: Vec<(String, Option<String>)> =
        [("--prior-center", "0,0,0"), ("--prior-radius", "0.12"), ("--bounds", BOUNDS), ("--grid", "32")]
            .iter()
            .map(|(k, v)| ((*k).to_owned(), Some((*v).to_owned())))
            .collect();
    // `extra` overrides the defaults: flags with a value, or bare flags such as --json.
    let mut i = 0;
    while i < extra.len() {
        let key = extra[i].to_owned();
        let value = extra.get(i + 1).filter(|v| !v.starts_with("--")).map(|v| (*v).to_owned());
        i += if value.is_some() { 2 } else { 1 };
        options.retain(|(k, _)| *k != key);
        options.push((key, value));
    }
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_teleop"));
    cmd.args(["gp", "reconstruct", "--contacts"]).arg(contacts).arg("--out").arg(out);
    for (k, v) in options {
        match v {
            Some(v) => cmd.arg(format!("{k}={v}")),
            None => cmd.arg(k),
        };
    }
    cmd.output().expect("runs the binary")
}

fn box_csv(n: usize) -> String {
    let mut s = String::from("x,y,z\n");
    for p in BoxObject::paper_o1([0.0, 0.0], 0.0).sample_touchable(n, 9) {
        s.push_str(&format!("{},{},{}\n", p[0], p[1], p[2]));
    }
    s
}

#[test]
fn reconstructs_a_box_into_a_ply_with_variance() {
    let dir = scratch("ok");
    let csv = write(&dir, "box.csv", &box_csv(80));
    let out = dir.join("mesh.ply");
    let run = reconstruct(&csv, &out, &["--json"]);
    assert!(run.status.success(), "stderr: {}", String::from_utf8_lossy(&run.stderr));
    let stdout = String::from_utf8_lossy(&run.stdout);
    let line: serde_json::Value = serde_json::from_str(stdout.trim()).expect("one JSON line");
    let vertices = line["vertices"].as_u64().expect("vertices");
    let faces = line["faces"].as_u64().expect("faces");
    assert!(vertices > 100 && faces > 100, "{line}");
    for stage in ["solve", "grid", "mesh", "variance"] {
        assert!(line["stage_ms"][stage].as_f64().is_some_and(|t| t >= 0.0), "{line}");
    }
    let ply = std::fs::read_to_string(&out).expect("ply written");
    assert!(ply.starts_with("ply\nformat ascii 1.0\n"));
    assert!(ply.contains(&format!("element vertex {vertices}\n")));
    assert!(ply.contains(&format!("element face {faces}\n")));
    assert!(ply.contains("property float variance\n"));
    let body = ply.split("end_header\n").nth(1).expect("body");
    let lines: Vec<&str> = body.lines().collect();
    assert_eq!(lines.len() as u64, vertices + faces);
    let var: f64 = lines[0].split_whitespace().nth(6).expect("variance column").parse().expect("number");
    assert!((0.0..=1.0).contains(&var));
    assert!(lines[vertices as usize].starts_with("3 "));
    // Without --json: a human summary; explicit R and σ² are accepted.
    let run = reconstruct(&csv, &out, &["--kernel-radius", "0.5", "--noise-var", "1e-3"]);
    assert!(run.status.success());
    assert!(String::from_utf8_lossy(&run.stdout).contains("vertices"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_input_fails_with_a_message() {
    let dir = scratch("bad");
    let good = write(&dir, "good.csv", &box_csv(20));
    let out = dir.join("mesh.ply");
    let files = [
        ("nan.csv", "0.01,0.02,0.05\nnan,0.0,0.05\n", "not finite"),
        ("inf.csv", "0.01,0.02,0.05\n0.0,inf,0.05\n", "not finite"),
        ("empty.csv", "", "no contacts"),
        ("comments.csv", "# nothing here\n\n", "no contacts"),
        ("same.csv", "0.01,0.02,0.05\n0.01,0.02,0.05\n0.01,0.02,0.05\n", "same point"),
        ("short.csv", "0.01,0.02\n", "expected 3 values"),
        ("text.csv", "0.01,0.02,0.05\n0.01,abc,0.05\n", "not a number"),
    ];
    for (name, text, needle) in files {
        let csv = write(&dir, name, text);
        let run = reconstruct(&csv, &out, &[]);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{name} was accepted");
        assert!(stderr.contains(needle), "{name}: {stderr}");
    }
    let options: [(&[&str], &str); 10] = [
        (&["--bounds", "0,0,0,0.1,0,0.1"], "zero or negative volume"),
        (&["--bounds", "0,0,0,0.1,0.1"], "expected 6"),
        (&["--bounds", "0,0,0,nan,0.1,0.1"], "not finite"),
        (&["--grid", "1"], "at least 2"),
        (&["--grid", "0"], "at least 2"),
        (&["--grid", "-4"], "at least 2"),
        (&["--kernel-radius", "0"], "kernel radius"),
        (&["--kernel-radius", "-0.3"], "kernel radius"),
        (&["--prior-radius", "0"], "prior radius"),
        (&["--noise-var", "-1e-4"], "noise variance"),
    ];
    for (args, needle) in options {
        let run = reconstruct(&good, &out, args);
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert!(!run.status.success(), "{args:?} was accepted");
        assert!(stderr.contains(needle), "{args:?}: {stderr}");
    }
    let run = reconstruct(&dir.join("missing.csv"), &out, &[]);
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("missing.csv"));
    let _ = std::fs::remove_dir_all(&dir);
}
