//! Shared by the recorder's tests: two sites on loopback, a recorder, waits with timeouts.
#![allow(dead_code)]

use std::{
    collections::BTreeMap,
    ops::ControlFlow,
    path::{Path, PathBuf},
    time::Duration,
};

use prost::Message as _;
use teleop_bus::{Bus, BusConfig, Publisher, Site, free_loopback_port};
use teleop_msgs::{Stamped, v1};
use teleop_recorder::{Recorder, RecorderConfig, RecordingContext, Source, read};

pub const WAIT: Duration = Duration::from_secs(60);

/// (leader, follower), separate zenoh peers joined over tcp/127.0.0.1.
pub async fn two_sites() -> (Bus, Bus) {
    let port = free_loopback_port().expect("free port");
    let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.expect("follower session");
    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.expect("leader session");
    (leader, follower)
}

pub fn config(dir: &Path) -> RecorderConfig {
    RecorderConfig { out_dir: dir.to_owned(), flush_interval_ms: 100, urdf: None, ..RecorderConfig::default() }
}

pub async fn recorder(bus: &Bus, dir: &Path) -> Recorder {
    recorder_from(bus, dir, Source::Tap).await
}

pub async fn recorder_from(bus: &Bus, dir: &Path, source: Source) -> Recorder {
    let context =
        RecordingContext::new(bus.site()).with_config("teleop.toml", "[follower]\nservices = [\"recorder\"]\n");
    Recorder::start(bus, RecorderConfig { source, ..config(dir) }, context).await.expect("recorder starts")
}

/// Polls `done` every 20 ms until it holds, or panics after [`WAIT`].
pub async fn until(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = tokio::time::Instant::now() + WAIT;
    while !done() {
        assert!(tokio::time::Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Publishes `make()` until the recorder has written one on this key (the sessions connect
/// and routes propagate in the background).
pub async fn warm_up<M: Stamped>(publisher: &Publisher<M>, recorder: &Recorder, make: impl Fn() -> M) {
    let key = publisher.key().to_owned();
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        publisher.put(&mut make()).await.expect("put");
        tokio::time::sleep(Duration::from_millis(50)).await;
        if recorder.snapshot().streams.get(&key).is_some_and(|c| c.written > 0) {
            return;
        }
        assert!(tokio::time::Instant::now() < deadline, "{key} never reached the recorder");
    }
}

/// One recorded message, with its header decoded.
#[derive(Debug, Clone)]
pub struct Seen {
    pub topic: String,
    pub seq: u64,
    pub stamp_ns: i64,
    pub log_time: u64,
    pub publish_time: u64,
    pub data: Vec<u8>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct HeaderOnly {
    #[prost(message, optional, tag = "1")]
    header: Option<v1::Header>,
}

pub fn header_of(data: &[u8]) -> v1::Header {
    HeaderOnly::decode(data).expect("decodes").header.expect("has a header")
}

pub fn messages(path: &Path) -> (Vec<Seen>, read::ReadEnd) {
    let mut out = Vec::new();
    let (_, end) = read::for_each_message(path, |m| {
        let h = header_of(&m.data);
        out.push(Seen {
            topic: m.channel.topic.clone(),
            seq: h.seq,
            stamp_ns: h.stamp_ns,
            log_time: m.log_time,
            publish_time: m.publish_time,
            data: m.data.into_owned(),
        });
        ControlFlow::Continue(())
    })
    .expect("readable");
    (out, end)
}

/// Header sequence numbers per topic, in file order.
pub fn seqs_by_topic(seen: &[Seen]) -> BTreeMap<String, Vec<u64>> {
    let mut out: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for s in seen {
        out.entry(s.topic.clone()).or_default().push(s.seq);
    }
    out
}

pub fn files(dir: &Path) -> Vec<PathBuf> {
    read::recordings_in(dir).expect("directory")
}

/// Python with the `mcap` packages, if this machine has them: (interpreter, script).
pub fn python_validator() -> Option<(String, PathBuf)> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/validate_mcap.py");
    let python = std::env::var("TELEOP_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = std::process::Command::new(&python)
        .args(["-c", "import mcap, mcap_protobuf"])
        .output()
        .is_ok_and(|o| o.status.success());
    if ok {
        return Some((python, script));
    }
    assert!(
        std::env::var_os("TELEOP_REQUIRE_PYTHON_MCAP").is_none(),
        "TELEOP_REQUIRE_PYTHON_MCAP is set but `{python} -c 'import mcap, mcap_protobuf'` fails"
    );
    eprintln!(
        "note: Python mcap packages not found; the Python validation is skipped (set TELEOP_REQUIRE_PYTHON_MCAP=1 to require it)"
    );
    None
}

/// Runs the Python validator; returns its JSON reports (one per file), panicking if invalid.
pub fn validate_with_python(files: &[PathBuf], recover: bool, expect_attachments: &[&str]) -> Option<Vec<String>> {
    let (python, script) = python_validator()?;
    let mut cmd = std::process::Command::new(python);
    cmd.arg(script).arg("--json");
    if recover {
        cmd.arg("--recover");
    }
    for a in expect_attachments {
        cmd.args(["--expect-attachment", a]);
    }
    cmd.args(files);
    let out = cmd.output().expect("python runs");
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    assert!(
        out.status.success(),
        "the Python mcap reader rejects the recording:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(stdout.lines().map(str::to_owned).collect())
}
