//! The binary as a user runs it: `teleop demo` prints what it runs and exits cleanly, on a
//! duration and on Ctrl-C (SIGINT), and runs and scores a trial; `teleop experiment` writes a
//! trials file; `teleop latency --once` reads a running system.

use std::{
    io::{BufRead as _, BufReader},
    process::{Child, Command, Stdio},
    sync::mpsc,
    time::Duration,
};

const WAIT: Duration = Duration::from_secs(120);

fn teleop() -> Command {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_teleop"));
    cmd.env("RUST_LOG", "warn");
    cmd
}

/// Collects stdout lines of a child on a thread, so the test can wait with a timeout.
fn lines_of(child: &mut Child) -> mpsc::Receiver<String> {
    let (tx, rx) = mpsc::channel();
    let out = child.stdout.take().expect("piped stdout");
    std::thread::spawn(move || {
        for line in BufReader::new(out).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    rx
}

fn wait_for_line(rx: &mpsc::Receiver<String>, needle: &str, seen: &mut Vec<String>) {
    loop {
        match rx.recv_timeout(WAIT) {
            Ok(line) => {
                let hit = line.contains(needle);
                seen.push(line);
                if hit {
                    return;
                }
            }
            Err(_) => panic!("no line containing {needle:?}; got:\n{}", seen.join("\n")),
        }
    }
}

fn wait_exit(child: &mut Child) -> std::process::ExitStatus {
    let deadline = std::time::Instant::now() + WAIT;
    loop {
        if let Some(status) = child.try_wait().expect("try_wait") {
            return status;
        }
        if std::time::Instant::now() > deadline {
            let _ = child.kill();
            panic!("the process did not exit");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn demo_runs_for_a_duration_and_exits_cleanly() {
    let mut child = teleop()
        .args(["demo", "--vr-listen", "127.0.0.1:0", "--no-trial", "--duration", "3", "--status-period", "1"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn");
    let rx = lines_of(&mut child);
    let mut seen = Vec::new();
    wait_for_line(&rx, "teleop demo: the whole system on loopback", &mut seen);
    wait_for_line(&rx, "follower", &mut seen);
    wait_for_line(&rx, "stopped cleanly", &mut seen);
    assert!(wait_exit(&mut child).success(), "{}", seen.join("\n"));
    assert!(seen.iter().any(|l| l.contains("RTT p50")), "the demo prints link figures:\n{}", seen.join("\n"));
}

#[cfg(unix)]
#[test]
fn demo_stops_cleanly_on_ctrl_c() {
    let mut child = teleop()
        .args(["demo", "--vr-listen", "127.0.0.1:0", "--no-trial"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn");
    let rx = lines_of(&mut child);
    let mut seen = Vec::new();
    wait_for_line(&rx, "watch it", &mut seen);
    let status = Command::new("kill").args(["-INT", &child.id().to_string()]).status().expect("kill");
    assert!(status.success());
    wait_for_line(&rx, "stopped cleanly", &mut seen);
    assert!(wait_exit(&mut child).success(), "{}", seen.join("\n"));
}

#[test]
fn latency_prints_a_table_of_a_running_system() {
    let mut demo = teleop()
        .args(["demo", "--vr-listen", "127.0.0.1:0", "--no-trial"])
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn");
    let rx = lines_of(&mut demo);
    let mut seen = Vec::new();
    wait_for_line(&rx, "watch it", &mut seen);
    let endpoint = seen
        .iter()
        .find_map(|l| l.split_whitespace().find(|w| w.starts_with("tcp/127.0.0.1:")).map(|w| w.trim_end_matches(',')))
        .expect("the demo prints its endpoint")
        .to_owned();
    let out = teleop().args(["latency", "-e", &endpoint, "--once", "--duration", "60"]).output().expect("run latency");
    let _ = demo.kill();
    let _ = demo.wait();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{text}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(text.contains("== follower") || text.contains("== leader"), "{text}");
    assert!(text.contains("RTT p50"), "{text}");
    assert!(text.contains("teleop/*/monitor/ping"), "streams are listed: {text}");
}

/// The rows of a trials file: the header and one line per trial.
fn trial_rows(csv: &std::path::Path) -> Vec<String> {
    std::fs::read_to_string(csv)
        .unwrap_or_else(|e| panic!("{}: {e}", csv.display()))
        .lines()
        .map(str::to_owned)
        .collect()
}

#[test]
fn demo_runs_a_trial_prints_its_scores_and_writes_the_trials_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut child = teleop()
        .current_dir(dir.path())
        .args([
            "demo",
            "--vr-listen",
            "127.0.0.1:0",
            "--object",
            "O3",
            "--trial-speed",
            "0",
            "--exit-after-trial",
            "--status-period",
            "30",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .expect("spawn");
    let rx = lines_of(&mut child);
    let mut seen = Vec::new();
    wait_for_line(&rx, "trial     O3", &mut seen);
    wait_for_line(&rx, "trial O3 scored", &mut seen);
    wait_for_line(&rx, "overall", &mut seen);
    wait_for_line(&rx, "trials    ", &mut seen);
    wait_for_line(&rx, "stopped cleanly", &mut seen);
    assert!(wait_exit(&mut child).success(), "{}", seen.join("\n"));
    let path = seen
        .iter()
        .find_map(|l| l.trim().strip_prefix("trials").map(|p| dir.path().join(p.trim())))
        .expect("the demo names its trials file");
    let rows = trial_rows(&path);
    assert_eq!(rows.len(), 2, "a header and one trial: {rows:?}");
    assert!(rows[0].starts_with("day,session,object,repetition,success"), "{}", rows[0]);
    assert!(rows[1].starts_with("1,1,O3,1,"), "{}", rows[1]);
}

#[test]
fn experiment_runs_a_schedule_into_a_trials_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("run");
    let result = teleop()
        .args(["experiment", "--schedule", "O3", "--no-progress", "--seed", "7", "--out"])
        .arg(&out)
        .output()
        .expect("run");
    let text = String::from_utf8_lossy(&result.stdout);
    assert!(result.status.success(), "{text}\n{}", String::from_utf8_lossy(&result.stderr));
    assert!(text.contains("1 trials written"), "{text}");
    assert!(text.contains("overall"), "{text}");
    // Without the bar, one line per trial still.
    assert!(text.lines().any(|l| l.contains("d1s1-O3-r1 placed:") || l.contains("d1s1-O3-r1 failed:")), "{text}");
    let rows = trial_rows(&out.join("trials.csv"));
    assert_eq!(rows.len(), 2, "{rows:?}");
    let seed_column = rows[0].split(',').position(|c| c == "seed").expect("a seed column");
    // Each trial's scene seed is the schedule's seed plus the trial's index (from 1).
    assert_eq!(rows[1].split(',').nth(seed_column), Some("8"), "{}", rows[1]);

    let bad = teleop().args(["experiment", "--schedule", "O4*2", "--out"]).arg(dir.path().join("bad")).output();
    let bad = bad.expect("run");
    assert!(!bad.status.success());
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("O4"), "the bad schedule is named: {err}");
    assert!(!dir.path().join("bad").join("trials.csv").exists(), "no file for a schedule that does not parse");
    let bad = teleop().args(["experiment", "--operator", "psychic", "--out"]).arg(dir.path().join("bad")).output();
    let err = String::from_utf8_lossy(&bad.as_ref().expect("run").stderr).into_owned();
    assert!(!bad.expect("run").status.success());
    assert!(
        err.contains("psychic") && err.contains("blind") && err.contains("scripted"),
        "the operators are named: {err}"
    );
}

#[test]
fn bad_arguments_are_clear_errors() {
    let out = teleop().args(["run", "nonsense", "--site", "leader", "--duration", "1"]).output().expect("run");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("unknown service 'nonsense'"), "{err}");
    let port = teleop_bus::free_loopback_port().expect("port");
    let out = teleop().args(["latency", "-e", &format!("tcp/127.0.0.1:{port}"), "--once"]).output().expect("run");
    assert!(!out.status.success(), "nothing listens there");
    assert!(String::from_utf8_lossy(&out.stderr).contains("joining the system at"));
    let out = teleop().args(["up", "--site", "leader", "--config", "/nonexistent/teleop.toml"]).output().expect("run");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/nonexistent/teleop.toml"));
}
