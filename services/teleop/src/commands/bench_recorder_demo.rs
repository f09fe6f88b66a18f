//! `teleop bench recorder --load demo`: what recording costs the control services of
//! `teleop demo` itself, the whole system under its own load, rather than a synthetic one.
//!
//! Runs alternate: `teleop demo` alone, then `teleop demo` with `teleop record` joined to it
//! (peer, as a user records a demo), each a child process of its own. In every run the
//! window from [`WARMUP_S`] to [`WARMUP_S`] + `--seconds` is measured: the demo's CPU thread
//! by thread (Linux `/proc`), split into the control services of both sites (the tokio
//! workers that run the services, zenoh's threads, the drivers' device loops, the GP
//! estimator) and what stands in for the hardware and the person (the digital twin's
//! physics, UR controller emulation, Allegro and Xela servers; the autopilot's trial
//! thread), and the recorder's CPU. Each recording is then checked for sequence gaps, per
//! stream and source, and the recorder's own drop counter read.
//!
//! The split is by thread name, so the twin's few async tasks (its bus publishers on the
//! shared runtime) count with the services: the services' figure is, if anything, high.

use std::{
    collections::BTreeMap,
    io::{BufRead as _, BufReader},
    path::{Path, PathBuf},
    process::{Child, Command, Stdio},
    sync::mpsc,
    time::{Duration, Instant},
};

use anyhow::{Context as _, bail};

use super::bench_recorder::{gaps_in, median, recorder_dropped, spawn_recorder};
use crate::{
    cli::{BenchRecorderArgs, BenchTopology, RecordSource},
    commands::record::cpu_s_of,
};

/// Seconds of each demo before its measured window: both sites up, the trial under way.
const WARMUP_S: f64 = 8.0;
/// How long a demo may take to print its link before the run is abandoned.
const START_TIMEOUT: Duration = Duration::from_secs(60);

/// Threads of `teleop demo` that stand in for the hardware (the digital twin) or for the
/// operator (the autopilot's trial thread): not control services. Linux keeps 15 bytes of a
/// thread's name; the Allegro driver's own thread is `allegro-can`, the twin's CAN server
/// threads are the other `allegro-…`.
fn is_twin_or_operator(thread: &str) -> bool {
    thread.starts_with("twin-")
        || thread.starts_with("ur-")
        || thread.starts_with("xela-")
        || (thread.starts_with("allegro-") && thread != "allegro-can")
        || thread == "demo-trial"
}

/// CPU time, s, of a process's threads: (control services, twin and operator).
fn thread_cpu_s(pid: u32) -> anyhow::Result<(f64, f64)> {
    let tasks = PathBuf::from(format!("/proc/{pid}/task"));
    let (mut services, mut twin) = (0.0, 0.0);
    for entry in std::fs::read_dir(&tasks).with_context(|| format!("reading {}", tasks.display()))? {
        let Ok(stat) = std::fs::read_to_string(entry?.path().join("stat")) else {
            continue; // a thread that ended since the listing
        };
        // "tid (name) state …": the name may hold spaces and parentheses.
        let (Some(open), Some(close)) = (stat.find('('), stat.rfind(')')) else { continue };
        let name = &stat[open + 1..close];
        let fields: Vec<&str> = stat[close + 2..].split_whitespace().collect();
        let ticks: f64 = [11, 12].iter().filter_map(|&i| fields.get(i)?.parse::<f64>().ok()).sum();
        // USER_HZ is 100 on Linux.
        if is_twin_or_operator(name) {
            twin += ticks / 100.0;
        } else {
            services += ticks / 100.0;
        }
    }
    Ok((services, twin))
}

/// The port of the demo's link line (`  link      follower listens on tcp/127.0.0.1:PORT, …`).
fn link_port(line: &str) -> Option<u16> {
    let rest = line.split("listens on tcp/127.0.0.1:").nth(1)?;
    rest.split(|c: char| !c.is_ascii_digit()).next()?.parse().ok()
}

/// `teleop demo` running for `duration_s`, and the port its follower listens on. Its output
/// is read to the end by a thread of its own, so that it never blocks on a full pipe.
fn start_demo(duration_s: f64) -> anyhow::Result<(Child, u16)> {
    let exe = std::env::current_exe().context("locating the teleop binary")?;
    let mut child = Command::new(exe)
        .args(["demo", "--duration", &format!("{duration_s}")])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .context("starting `teleop demo`")?;
    let stdout = child.stdout.take().context("the demo's output")?;
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        let mut tx = Some(tx);
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if let Some(port) = link_port(&line)
                && let Some(tx) = tx.take()
            {
                let _ = tx.send(port);
            }
        }
    });
    match rx.recv_timeout(START_TIMEOUT) {
        Ok(port) => Ok((child, port)),
        Err(_) => {
            let _ = child.kill();
            let _ = child.wait();
            bail!("`teleop demo` printed no link within {} s", START_TIMEOUT.as_secs())
        }
    }
}

/// Waits for a child that was given a duration, killing it if it overstays by `grace`.
fn wait_or_kill(child: &mut Child, grace: Duration) -> anyhow::Result<std::process::ExitStatus> {
    let deadline = Instant::now() + grace;
    loop {
        if let Some(status) = child.try_wait()? {
            return Ok(status);
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            return Ok(child.wait()?);
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

#[derive(Debug, Clone, serde::Serialize)]
struct Run {
    recording: bool,
    wall_s: f64,
    /// Control services of both sites, % of one core.
    services_cpu_pct: f64,
    /// Digital twin and autopilot operator, % of one core.
    twin_cpu_pct: f64,
    recorder_cpu_pct: Option<f64>,
    recorded_messages: Option<u64>,
    gaps: Option<BTreeMap<String, u64>>,
    recorder_dropped: Option<u64>,
}

fn measure(k: usize, seconds: f64, source: RecordSource, work: &Path, keep: bool) -> anyhow::Result<Run> {
    let recording = k % 2 == 1;
    let total_s = WARMUP_S + seconds + 3.0;
    let started = Instant::now();
    let (mut demo, port) = start_demo(total_s)?;
    let dir = work.join(format!("run-{k}"));
    let stats = work.join(format!("run-{k}.json"));
    let mut recorder =
        if recording { Some(spawn_recorder(port, "peer", source, &dir, &stats, total_s)?) } else { None };
    std::thread::sleep(Duration::from_secs_f64(WARMUP_S).saturating_sub(started.elapsed()));
    let (s0, t0) = thread_cpu_s(demo.id())?;
    let r0 = recorder.as_ref().and_then(|r| cpu_s_of(&r.id().to_string()));
    let window = Instant::now();
    std::thread::sleep(Duration::from_secs_f64(seconds));
    let (s1, t1) = thread_cpu_s(demo.id())?;
    let r1 = recorder.as_ref().and_then(|r| cpu_s_of(&r.id().to_string()));
    let wall = window.elapsed().as_secs_f64();
    let grace = Duration::from_secs_f64(total_s) + Duration::from_secs(20);
    let status = wait_or_kill(&mut demo, grace)?;
    if !status.success() {
        bail!("`teleop demo` ended with {status}");
    }
    let mut run = Run {
        recording,
        wall_s: wall,
        services_cpu_pct: (s1 - s0) / wall * 100.0,
        twin_cpu_pct: (t1 - t0) / wall * 100.0,
        recorder_cpu_pct: r0.zip(r1).map(|(a, b)| (b - a) / wall * 100.0),
        recorded_messages: None,
        gaps: None,
        recorder_dropped: None,
    };
    if let Some(r) = recorder.as_mut() {
        let status = wait_or_kill(r, grace)?;
        if !status.success() {
            bail!("`teleop record` ended with {status}");
        }
        let (messages, _, gaps) = gaps_in(&dir)?;
        run.recorded_messages = Some(messages);
        run.gaps = Some(gaps);
        run.recorder_dropped = recorder_dropped(&stats)?;
        if !keep {
            let _ = std::fs::remove_dir_all(&dir);
        }
    }
    Ok(run)
}

pub fn run(args: &BenchRecorderArgs) -> anyhow::Result<()> {
    if args.topology != BenchTopology::Peer {
        bail!("--load demo runs `teleop demo`, whose sites meet as peers: use --topology peer");
    }
    if args.tx_queue_batches.is_some() {
        bail!("--tx-queue-batches sets the synthetic load's sessions; `teleop demo` uses the bus default");
    }
    if !Path::new("/proc/self/task").is_dir() {
        bail!("--load demo reads the demo's CPU thread by thread from /proc (Linux only)");
    }
    if args.seconds < 2.0 || args.blocks == 0 {
        bail!("--seconds must be at least 2 and --blocks at least 1");
    }
    let work: PathBuf = match &args.keep {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("teleop-bench-recorder-demo-{}", std::process::id())),
    };
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    println!(
        "teleop bench recorder: `teleop demo` as the load, {} pairs of runs (alone, then with `teleop record --source {}` joined as a peer); each run measured from {WARMUP_S} s for {} s",
        args.blocks,
        args.source.as_str(),
        args.seconds
    );
    let mut runs = Vec::new();
    let mut failure = None;
    for k in 0..args.blocks * 2 {
        match measure(k, args.seconds, args.source, &work, args.keep.is_some()) {
            Ok(run) => {
                println!(
                    "  run {k} {:<13} control services CPU {:5.1} %  twin + operator {:5.1} %  recorder CPU {:>6}{}",
                    if run.recording { "recording" } else { "not recording" },
                    run.services_cpu_pct,
                    run.twin_cpu_pct,
                    run.recorder_cpu_pct.map_or_else(|| "-".into(), |c| format!("{c:.1} %")),
                    run.gaps.as_ref().map_or_else(String::new, |g| format!(
                        "  {} msgs, gaps {}, dropped {}",
                        run.recorded_messages.unwrap_or(0),
                        g.values().sum::<u64>(),
                        run.recorder_dropped.unwrap_or(0)
                    )),
                );
                runs.push(run);
            }
            Err(e) => {
                failure = Some(e);
                break;
            }
        }
    }
    if args.keep.is_none() {
        let _ = std::fs::remove_dir_all(&work);
    }
    if let Some(e) = failure {
        return Err(e);
    }
    let pick = |rec: bool, f: fn(&Run) -> f64| median(runs.iter().filter(|r| r.recording == rec).map(f).collect());
    let (off, on) = (pick(false, |r| r.services_cpu_pct), pick(true, |r| r.services_cpu_pct));
    let rec_cpu = pick(true, |r| r.recorder_cpu_pct.unwrap_or(f64::NAN));
    let twin = median(runs.iter().map(|r| r.twin_cpu_pct).collect());
    let gaps: u64 = runs.iter().filter_map(|r| r.gaps.as_ref()).flat_map(|g| g.values()).sum();
    let dropped: u64 = runs.iter().filter_map(|r| r.recorder_dropped).sum();
    println!("medians over {} runs each:", args.blocks);
    println!(
        "  control services CPU without recorder {off:.1} %, with {on:.1} % (+{:.1} points, ×{:.3})",
        on - off,
        on / off
    );
    println!("  twin + operator CPU {twin:.1} %; recorder process CPU {rec_cpu:.1} % of one core");
    println!("  sequence gaps in the recordings: {gaps}; messages the recorder dropped: {dropped}");
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "runs": runs, "services_cpu_off_pct": off, "services_cpu_on_pct": on, "recorder_cpu_pct": rec_cpu, "gaps": gaps, "dropped": dropped })
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_twin_and_the_operator_are_told_from_the_services() {
        for twin in [
            "twin-physics",
            "ur-cycle",
            "ur-rtde-3",
            "xela-sampler",
            "allegro-physics",
            "allegro-client-",
            "demo-trial",
        ] {
            assert!(is_twin_or_operator(twin), "{twin}");
        }
        for service in ["teleop", "tx-0", "rx-1", "allegro-can", "ur5-driver", "gp-estimator", "haptic-device-l"] {
            assert!(!is_twin_or_operator(service), "{service}");
        }
    }

    #[test]
    fn the_demo_link_line_gives_the_port() {
        assert_eq!(link_port("  link      follower listens on tcp/127.0.0.1:40123, leader connects"), Some(40123));
        assert_eq!(link_port("  follower  monitor, echo"), None);
        assert_eq!(link_port("  link      follower listens on tcp/127.0.0.1:, leader connects"), None);
    }

    /// A thread that burns 0.2 s of CPU is seen in its process's figure.
    #[test]
    fn a_busy_thread_is_counted() {
        let pid = std::process::id();
        let (before, _) = thread_cpu_s(pid).expect("own threads");
        let own = || cpu_s_of("thread-self").expect("own thread's CPU");
        let (start, deadline) = (own(), Instant::now() + Duration::from_secs(60));
        let mut x = 1.0_f64;
        while own() - start < 0.2 && Instant::now() < deadline {
            for _ in 0..10_000 {
                x = std::hint::black_box(x.mul_add(1.000_000_1, 1e-9));
            }
        }
        let (after, _) = thread_cpu_s(pid).expect("own threads");
        assert!(after - before >= 0.19, "{before} s then {after} s");
    }
}
