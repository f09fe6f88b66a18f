//! A recording killed with SIGKILL mid-trial is recoverable and loses at most one second.
//!
//! The real `teleop record` process records a trial while this test publishes at 500 Hz
//! (arm state), 333 Hz (hand state) and 20 Hz (100 kB meshes); then it is killed without
//! warning. The file has no summary; reading it front to back must yield every message of
//! every complete chunk, per stream without a hole, and the first message missing from each
//! stream must have been published less than one second before the kill. The Python `mcap`
//! reader must recover the same messages when it is installed.

use std::{
    ops::ControlFlow,
    path::Path,
    process::{Command, Stdio},
    sync::{
        Arc, Mutex,
        atomic::{AtomicBool, Ordering},
    },
    time::{Duration, Instant},
};

use prost::Message as _;
use teleop_bus::{Bus, BusConfig, Publisher, Site, free_loopback_port, keys, now_ns};
use teleop_msgs::{Stamped, v1};
use teleop_recorder::read::{self, ReadEnd};

const WAIT: Duration = Duration::from_secs(60);
const MAX_LOSS_NS: i64 = 1_000_000_000;

type Stamps = Arc<Mutex<Vec<(u64, i64)>>>;

fn publish_at<M: Stamped>(
    p: Publisher<M>,
    hz: f64,
    make: fn() -> M,
    stop: Arc<AtomicBool>,
) -> (Stamps, std::thread::JoinHandle<()>) {
    let stamps: Stamps = Arc::default();
    let out = Arc::clone(&stamps);
    let handle = std::thread::spawn(move || {
        let period = Duration::from_secs_f64(1.0 / hz);
        let mut next = Instant::now();
        while !stop.load(Ordering::Relaxed) {
            let mut m = make();
            p.put_blocking(&mut m).expect("put");
            let h = m.header().expect("stamped");
            out.lock().expect("lock").push((h.seq, h.stamp_ns));
            next += period;
            std::thread::sleep(next.saturating_duration_since(Instant::now()));
        }
    });
    (stamps, handle)
}

#[derive(Clone, PartialEq, prost::Message)]
struct HeaderOnly {
    #[prost(message, optional, tag = "1")]
    header: Option<v1::Header>,
}

fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + WAIT;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn sigkill_mid_trial_loses_at_most_one_second() {
    let dir = tempfile::tempdir().expect("tempdir");
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let port = free_loopback_port().expect("port");
    let bus = rt.block_on(Bus::open(Site::Follower, &BusConfig::loopback_listener(port))).expect("bus");
    let stop = Arc::new(AtomicBool::new(false));
    let trial = rt.block_on(bus.publisher(&keys::TRIAL_STATE, "trial")).expect("pub");
    let (trial_stamps, t0) = publish_at(
        trial,
        10.0,
        || v1::TrialState {
            trial_id: "d1-s1-O1-r1".into(),
            phase: v1::TrialPhase::PickPlace as i32,
            ..Default::default()
        },
        Arc::clone(&stop),
    );
    let (arm_stamps, t1) = publish_at(
        rt.block_on(bus.publisher(&keys::ARM_STATE, "arm")).expect("pub"),
        500.0,
        || v1::ArmState { joint_positions_rad: vec![0.1; 6], ..Default::default() },
        Arc::clone(&stop),
    );
    let (hand_stamps, t2) = publish_at(
        rt.block_on(bus.publisher(&keys::HAND_STATE, "hand")).expect("pub"),
        333.0,
        || v1::HandState { joint_positions_rad: vec![0.2; 16], ..Default::default() },
        Arc::clone(&stop),
    );
    let (mesh_stamps, t3) = publish_at(
        rt.block_on(bus.publisher(&keys::SHAPE_MESH, "gp")).expect("pub"),
        20.0,
        || v1::ShapeMesh { vertices_m: (0..25_000).map(|k| k as f32 * 1e-4).collect(), ..Default::default() },
        Arc::clone(&stop),
    );

    let mut child = Command::new(env!("CARGO_BIN_EXE_teleop"))
        .args(["record", "--site", "follower", "-e", &format!("tcp/127.0.0.1:{port}"), "--out"])
        .arg(dir.path())
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .expect("teleop record starts");
    let file = dir.path().join("d1-s1-O1-r1.mcap");
    // Mid-trial: the trial's file has been growing for a while.
    wait_for("the trial file", || std::fs::metadata(&file).is_ok_and(|m| m.len() > 500_000));
    std::thread::sleep(Duration::from_secs(2));
    let killed_ns = now_ns();
    child.kill().expect("SIGKILL");
    let status = child.wait().expect("reaped");
    assert!(!status.success(), "killed, not finished: {status}");
    std::thread::sleep(Duration::from_millis(300));
    stop.store(true, Ordering::Relaxed);
    for t in [t0, t1, t2, t3] {
        t.join().expect("publisher thread");
    }

    // Recover by reading front to back, without the summary.
    let overview = read::overview(&file).expect("overview");
    assert!(!overview.complete, "a killed recording has no footer");
    let mut seqs: std::collections::BTreeMap<String, Vec<u64>> = Default::default();
    let (n, end) = read::for_each_message(&file, |m| {
        let h = HeaderOnly::decode(&m.data[..]).expect("decodes").header.expect("header");
        seqs.entry(m.channel.topic.clone()).or_default().push(h.seq);
        ControlFlow::Continue(())
    })
    .expect("recoverable");
    assert!(matches!(end, ReadEnd::Truncated(_)), "{end:?}");
    assert!(overview.metadata.iter().any(|(name, _)| name == "trial"), "the trial metadata survives");
    for (key, stamps) in [
        (keys::ARM_STATE.key(), &arm_stamps),
        (keys::HAND_STATE.key(), &hand_stamps),
        (keys::SHAPE_MESH.key(), &mesh_stamps),
        (keys::TRIAL_STATE.key(), &trial_stamps),
    ] {
        let got = seqs.get(&key).unwrap_or_else(|| panic!("{key}: nothing recovered"));
        let (first, last) = (got[0], *got.last().expect("non-empty"));
        assert_eq!(got, &(first..=last).collect::<Vec<u64>>(), "{key}: a hole in the recovered messages");
        let stamps = stamps.lock().expect("lock");
        let lost = stamps.iter().find(|(seq, _)| *seq == last + 1).expect("publishing went on after the kill");
        let lost_before_kill_ms = (killed_ns - lost.1) as f64 / 1e6;
        eprintln!(
            "{key}: {} recovered, first lost was published {lost_before_kill_ms:.0} ms before the kill",
            got.len()
        );
        assert!(
            killed_ns - lost.1 <= MAX_LOSS_NS,
            "{key}: lost a message published {lost_before_kill_ms:.0} ms before the kill"
        );
    }

    if let Some(python) = python_with_mcap() {
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../recorder/tests/python/validate_mcap.py");
        let out =
            Command::new(python).arg(script).args(["--recover", "--json"]).arg(&file).output().expect("python runs");
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "Python cannot recover the file: {stdout} {}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(stdout.contains(&format!("\"messages\": {n}")), "Python recovers {stdout}, Rust {n}");
        assert!(stdout.contains("\"complete\": false"), "{stdout}");
    }
    rt.block_on(bus.close()).expect("close");
}

fn python_with_mcap() -> Option<String> {
    let python = std::env::var("TELEOP_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok =
        Command::new(&python).args(["-c", "import mcap, mcap_protobuf"]).output().is_ok_and(|o| o.status.success());
    if ok {
        return Some(python);
    }
    assert!(
        std::env::var_os("TELEOP_REQUIRE_PYTHON_MCAP").is_none(),
        "TELEOP_REQUIRE_PYTHON_MCAP is set but the Python mcap packages are missing"
    );
    eprintln!("note: Python mcap packages not found; the Python recovery check is skipped");
    None
}
