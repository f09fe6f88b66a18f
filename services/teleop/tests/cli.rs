//! The binary as a user runs it: `teleop demo` prints what it runs and exits cleanly, on a
//! duration and on Ctrl-C (SIGINT); `teleop latency --once` reads a running system.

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
        .args(["demo", "--duration", "3", "--status-period", "1"])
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
    let mut child = teleop().arg("demo").stdout(Stdio::piped()).spawn().expect("spawn");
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
    let mut demo = teleop().arg("demo").stdout(Stdio::piped()).spawn().expect("spawn");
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
