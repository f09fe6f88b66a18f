//! `teleop bench recorder`: what recording costs the control services, and whether it drops
//! anything, under a synthetic load at the system's rates.
//!
//! Both sites run in this process on loopback and publish what the full system publishes:
//! 500 Hz arm, hand and force commands and haptic device state on the leader; 500 Hz arm
//! state and finger forces, 333 Hz hand state, 125 Hz tactile frames, 100 Hz ground truth,
//! 20 Hz meshes of ~100 kB, 10 Hz contacts and trial state on the follower. Stand-ins for
//! the control services subscribe to the command and feedback streams on the other site, and
//! one for the VR bridge to what its scene shows (hand state, mesh, trial state), as in the
//! demo; what only the recorder reads (tactile frames, ground truth, device state) is its cost.
//! Blocks without and with a recorder alternate (the recorder is `teleop record`, a child
//! process, so that its CPU is measured apart). Per block: CPU of this process (the control
//! services and their publishers) and of the recorder, one-way latency of the control
//! streams, and, for recorded blocks, whether every stream's sequence numbers in the files
//! run without a gap (drops nothing) and the recorder's own drop counter.
//!
//! `--topology peer` (the default) is `teleop demo`'s: the sites' sessions talk straight to
//! each other and to the recorder, so every stream the recorder alone reads is one more copy
//! that the publishing process serialises and writes. `--topology routed` is the deployment's:
//! each session a client of its site's router, which fans messages out; there the recorder's
//! transport costs the routers (measured and printed) rather than the control services.
//!
//! `--load demo` measures `teleop demo` itself instead ([`super::bench_recorder_demo`]): the
//! system's own services under its own trial, where the synthetic stand-ins do none of the
//! services' work and so make the recorder's share look larger.

use std::{
    collections::BTreeMap,
    ops::ControlFlow,
    path::{Path, PathBuf},
    process::{Child, Command, Stdio},
    sync::{
        Arc,
        atomic::{AtomicBool, Ordering},
    },
    time::{Duration, Instant},
};

use anyhow::{Context as _, bail};
use prost::Message as _;
use teleop_bus::{Bus, BusConfig, Publisher, Site, SubscribeOptions, Subscriber, free_loopback_port, keys};
use teleop_msgs::{Stamped, v1};

use crate::{
    cli::{BenchLoad, BenchRecorderArgs, BenchTopology, RecordSource},
    commands::record::cpu_s_of,
    runtime,
};

/// One stream of the synthetic load: its publisher thread sends `make()` every `period`.
fn spawn_stream<M: Stamped>(
    publisher: Publisher<M>,
    rate_hz: f64,
    make: impl Fn(u64) -> M + Send + 'static,
    stop: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let period = Duration::from_secs_f64(1.0 / rate_hz);
        let mut next = Instant::now();
        let mut i = 0_u64;
        while !stop.load(Ordering::Relaxed) {
            let mut msg = make(i);
            if let Err(e) = publisher.put_blocking(&mut msg) {
                tracing::warn!("bench publish on {}: {e}", publisher.key());
            }
            i += 1;
            next += period;
            let now = Instant::now();
            if next > now {
                std::thread::sleep(next - now);
            } else {
                // Behind (a loaded machine): keep the rate, do not burst to catch up.
                next = now;
            }
        }
    })
}

fn mesh(revision: u64) -> v1::ShapeMesh {
    // ~100 kB: 2,000 vertices with normals and variances, 4,000 triangles.
    v1::ShapeMesh {
        vertices_m: (0..6_000).map(|k| (k as f32 * 0.001).sin()).collect(),
        normals: (0..6_000).map(|k| (k as f32 * 0.002).cos()).collect(),
        variance: (0..2_000).map(|k| k as f32 / 2000.0).collect(),
        indices: (0..12_000).map(|k| k % 2_000).collect(),
        revision,
        contact_count: 40,
        ..Default::default()
    }
}

fn tactile() -> v1::TactileFrame {
    let sensor = |f: v1::Finger| v1::TactileSensor {
        finger: f as i32,
        rows: 4,
        cols: 4,
        raw: (0..48).map(|k| 32_000 + k).collect(),
        force_n: (0..48).map(|k| k as f32 * 0.01).collect(),
        ..Default::default()
    };
    v1::TactileFrame { sensors: teleop_msgs::FINGERS.iter().map(|&f| sensor(f)).collect(), ..Default::default() }
}

struct Load {
    stop: Arc<AtomicBool>,
    threads: Vec<std::thread::JoinHandle<()>>,
    arm_cmd: Subscriber<v1::ArmCommand>,
    hand_cmd: Subscriber<v1::HandCommand>,
    forces: Subscriber<v1::FingerForces>,
    arm_state: Subscriber<v1::ArmState>,
    /// The VR bridge's other subscriptions on the leader (its ingest): in the demo these
    /// streams cross to the leader whether a recorder listens or not, so their transport is
    /// part of the load, not of the recorder's cost.
    _vr_bridge: (Subscriber<v1::HandState>, Subscriber<v1::ShapeMesh>, Subscriber<v1::TrialState>),
}

async fn start_load(leader: &Bus, follower: &Bus) -> anyhow::Result<Load> {
    let stop = Arc::new(AtomicBool::new(false));
    let mut threads = Vec::new();
    let s = || Arc::clone(&stop);
    let pose = || v1::Pose {
        position_m: Some(v1::Vector3 { x: 0.4, y: 0.1, z: 0.3 }),
        orientation: Some(v1::Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 }),
    };
    threads.push(spawn_stream(
        leader.publisher(&keys::ARM_COMMAND, "operator").await?,
        500.0,
        move |_| v1::ArmCommand { target_pose: Some(pose()), enable: true, ..Default::default() },
        s(),
    ));
    threads.push(spawn_stream(
        leader.publisher(&keys::HAND_COMMAND, "operator").await?,
        500.0,
        |_| v1::HandCommand::default(),
        s(),
    ));
    threads.push(spawn_stream(
        leader.publisher(&keys::HAPTIC_FORCE_COMMAND, "haptics").await?,
        500.0,
        |_| v1::HapticForceCommand::default(),
        s(),
    ));
    threads.push(spawn_stream(
        leader.publisher(&keys::HAPTIC_DEVICE_STATE, "haptics").await?,
        500.0,
        |_| v1::HapticDeviceState::default(),
        s(),
    ));
    threads.push(spawn_stream(
        follower.publisher(&keys::ARM_STATE, "arm").await?,
        500.0,
        |_| v1::ArmState {
            joint_positions_rad: vec![0.1; 6],
            joint_velocities_rad_s: vec![0.0; 6],
            joint_targets_rad: vec![0.1; 6],
            ..Default::default()
        },
        s(),
    ));
    threads.push(spawn_stream(
        follower.publisher(&keys::HAND_STATE, "hand").await?,
        333.0,
        |_| v1::HandState {
            joint_positions_rad: vec![0.2; 16],
            joint_velocities_rad_s: vec![0.0; 16],
            joint_targets_rad: vec![0.2; 16],
            joint_torques_nm: vec![0.0; 16],
            ..Default::default()
        },
        s(),
    ));
    threads.push(spawn_stream(follower.publisher(&keys::TACTILE_FRAMES, "tactile").await?, 125.0, |_| tactile(), s()));
    threads.push(spawn_stream(
        follower.publisher(&keys::FINGER_FORCES, "tactile").await?,
        500.0,
        |_| v1::FingerForces { normal_force_n: vec![0.5; 4], in_contact: vec![true; 4], ..Default::default() },
        s(),
    ));
    threads.push(spawn_stream(
        follower.publisher(&keys::GROUND_TRUTH, "twin").await?,
        100.0,
        |_| v1::GroundTruth::default(),
        s(),
    ));
    threads.push(spawn_stream(follower.publisher(&keys::SHAPE_MESH, "gp").await?, 20.0, mesh, s()));
    threads.push(spawn_stream(
        follower.publisher(&keys::CONTACTS, "contacts").await?,
        10.0,
        |_| v1::Contacts::default(),
        s(),
    ));
    threads.push(spawn_stream(
        follower.publisher(&keys::TRIAL_STATE, "trial").await?,
        10.0,
        |_| v1::TrialState::default(),
        s(),
    ));
    Ok(Load {
        stop,
        threads,
        arm_cmd: follower.subscriber(&keys::ARM_COMMAND, SubscribeOptions::latest()).await?,
        hand_cmd: follower.subscriber(&keys::HAND_COMMAND, SubscribeOptions::latest()).await?,
        forces: leader.subscriber(&keys::FINGER_FORCES, SubscribeOptions::latest()).await?,
        arm_state: leader.subscriber(&keys::ARM_STATE, SubscribeOptions::latest()).await?,
        _vr_bridge: (
            leader.subscriber(&keys::HAND_STATE, SubscribeOptions::latest()).await?,
            leader.subscriber(&keys::SHAPE_MESH, SubscribeOptions::latest()).await?,
            leader.subscriber(&keys::TRIAL_STATE, SubscribeOptions::latest()).await?,
        ),
    })
}

impl Load {
    fn stop(self) {
        self.stop.store(true, Ordering::Relaxed);
        for t in self.threads {
            let _ = t.join();
        }
    }

    /// (p50, p99) one-way latency, ms, of the last 1024 messages of each control stream.
    fn latencies(&self) -> [(f64, f64); 4] {
        let l = |s: v1::StreamStats| s.latency.map_or((f64::NAN, f64::NAN), |l| (l.p50_ms, l.p99_ms));
        [
            l(self.arm_cmd.stats().snapshot()),
            l(self.hand_cmd.stats().snapshot()),
            l(self.forces.stats().snapshot()),
            l(self.arm_state.stats().snapshot()),
        ]
    }
}

#[derive(Debug, Clone, serde::Serialize)]
struct Block {
    recording: bool,
    wall_s: f64,
    /// CPU of this process (publishers + control-service stand-ins + zenoh), % of one core.
    load_cpu_pct: f64,
    /// CPU of the recorder process over the same window, % of one core.
    recorder_cpu_pct: Option<f64>,
    /// CPU of both site routers (routed topology), % of one core.
    router_cpu_pct: Option<f64>,
    arm_cmd_p50_ms: f64,
    arm_cmd_p99_ms: f64,
    finger_forces_p50_ms: f64,
    finger_forces_p99_ms: f64,
    recorded_messages: Option<u64>,
    recorded_bytes: Option<u64>,
    /// Missing sequence numbers inside the recorded span, per stream (all zero: nothing dropped).
    gaps: Option<BTreeMap<String, u64>>,
    recorder_dropped: Option<u64>,
}

#[derive(Clone, PartialEq, prost::Message)]
struct HeaderOnly {
    #[prost(message, optional, tag = "1")]
    header: Option<v1::Header>,
}

/// Per stream, the sequence numbers missing between the first and last recorded (per source).
pub(super) fn gaps_in(dir: &Path) -> anyhow::Result<(u64, u64, BTreeMap<String, u64>)> {
    let mut seqs: BTreeMap<(String, String), Vec<u64>> = BTreeMap::new();
    let mut messages = 0;
    let mut bytes = 0;
    for file in teleop_recorder::read::recordings_in(dir)? {
        bytes += std::fs::metadata(&file).map(|m| m.len()).unwrap_or(0);
        teleop_recorder::read::for_each_message(&file, |m| {
            if let Some(h) = HeaderOnly::decode(&m.data[..]).ok().and_then(|h| h.header) {
                seqs.entry((m.channel.topic.clone(), h.source_id)).or_default().push(h.seq);
            }
            messages += 1;
            ControlFlow::Continue(())
        })?;
    }
    let mut gaps = BTreeMap::new();
    for ((topic, _), mut s) in seqs {
        s.sort_unstable();
        s.dedup();
        let span = s.last().copied().unwrap_or(0) - s.first().copied().unwrap_or(0) + 1;
        *gaps.entry(topic).or_insert(0) += span - s.len() as u64;
    }
    Ok((messages, bytes, gaps))
}

/// The messages `teleop record` dropped at its intake, summed over its streams, from its
/// `--stats-json` file.
pub(super) fn recorder_dropped(stats: &Path) -> anyhow::Result<Option<u64>> {
    let text = std::fs::read_to_string(stats).with_context(|| format!("reading {}", stats.display()))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", stats.display()))?;
    Ok(json["streams"].as_object().map(|s| s.values().map(|v| v["dropped_at_intake"].as_u64().unwrap_or(0)).sum()))
}

pub(super) fn spawn_recorder(
    port: u16,
    mode: &str,
    source: RecordSource,
    dir: &Path,
    stats: &Path,
    duration_s: f64,
) -> anyhow::Result<Child> {
    let exe = std::env::current_exe().context("locating the teleop binary")?;
    Command::new(exe)
        .args(["record", "--site", "follower", "--mode", mode, "-e", &format!("tcp/127.0.0.1:{port}")])
        .args(["--source", source.as_str(), "--out"])
        .arg(dir)
        .arg("--stats-json")
        .arg(stats)
        .args(["--duration", &format!("{duration_s}")])
        .env("RUST_LOG", "warn")
        .stdout(Stdio::null())
        .spawn()
        .context("starting `teleop record`")
}

/// The routed topology's two site routers (`teleop router` children, so that their CPU is
/// measured apart): the follower's connects to the leader's, as across sites.
struct Routers {
    leader_port: u16,
    follower_port: u16,
    children: Vec<Child>,
}

impl Routers {
    fn start(work: &Path) -> anyhow::Result<Routers> {
        let exe = std::env::current_exe().context("locating the teleop binary")?;
        let config = work.join("router.json5");
        // Plain TCP on loopback, no scouting: the deployment's TLS and access control are not
        // what this benchmark measures; its transmit queues are (deploy/*/zenoh/router.json5).
        let q = teleop_bus::config::DEFAULT_TX_QUEUE_BATCHES;
        let text = format!(
            "{{ mode: \"router\", scouting: {{ multicast: {{ enabled: false }} }}, \
             transport: {{ link: {{ tx: {{ queue: {{ size: {{ real_time: {q}, data_high: {q} }} }} }} }} }} }}\n"
        );
        std::fs::write(&config, text).with_context(|| format!("writing {}", config.display()))?;
        let (leader_port, follower_port) = (free_loopback_port()?, free_loopback_port()?);
        let spawn = |listen: u16, connect: Option<u16>| {
            let mut c = Command::new(&exe);
            c.arg("router").arg("--config").arg(&config).args(["-l", &format!("tcp/127.0.0.1:{listen}")]);
            if let Some(p) = connect {
                c.args(["-e", &format!("tcp/127.0.0.1:{p}")]);
            }
            c.env("RUST_LOG", "warn").stdout(Stdio::null()).spawn().context("starting `teleop router`")
        };
        let mut routers = Routers { leader_port, follower_port, children: Vec::new() };
        routers.children.push(spawn(leader_port, None)?);
        routers.children.push(spawn(follower_port, Some(leader_port))?);
        Ok(routers)
    }

    fn cpu_s(&self) -> Option<f64> {
        self.children.iter().map(|c| cpu_s_of(&c.id().to_string())).sum()
    }
}

impl Drop for Routers {
    fn drop(&mut self) {
        for c in &mut self.children {
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

/// A client session of a router that may still be starting.
async fn open_client(site: Site, port: u16, queue: Option<u8>) -> anyhow::Result<Bus> {
    let config = BusConfig {
        mode: Some("client".into()),
        connect: vec![format!("tcp/127.0.0.1:{port}")],
        tx_queue_batches: queue,
        ..BusConfig::default()
    };
    let deadline = Instant::now() + Duration::from_secs(20);
    loop {
        match Bus::open(site, &config).await {
            Ok(bus) => return Ok(bus),
            Err(e) if Instant::now() < deadline => {
                tracing::debug!("router on {port} not up yet: {e}");
                tokio::time::sleep(Duration::from_millis(200)).await;
            }
            Err(e) => return Err(e).with_context(|| format!("connecting to the router on port {port}")),
        }
    }
}

pub(super) fn median(mut v: Vec<f64>) -> f64 {
    v.retain(|x| x.is_finite());
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

pub fn run(args: BenchRecorderArgs) -> anyhow::Result<()> {
    if args.load == BenchLoad::Demo {
        return super::bench_recorder_demo::run(&args);
    }
    if args.seconds < 2.0 || args.blocks == 0 {
        bail!("--seconds must be at least 2 and --blocks at least 1");
    }
    let keep = args.keep.clone();
    let work: PathBuf = match &keep {
        Some(dir) => dir.clone(),
        None => std::env::temp_dir().join(format!("teleop-bench-recorder-{}", std::process::id())),
    };
    std::fs::create_dir_all(&work).with_context(|| format!("creating {}", work.display()))?;
    let rt = runtime::build_runtime()?;
    let result = rt.block_on(async {
        let queue = args.tx_queue_batches;
        // Where the recorder connects, in which mode, and the routers when routed.
        let (follower, leader, recorder_port, recorder_mode, routers) = match args.topology {
            BenchTopology::Peer => {
                let port = free_loopback_port()?;
                let follower_config = BusConfig { tx_queue_batches: queue, ..BusConfig::loopback_listener(port) };
                let leader_config = BusConfig { tx_queue_batches: queue, ..BusConfig::loopback_connector(port) };
                let follower = Bus::open(Site::Follower, &follower_config).await?;
                let leader = Bus::open(Site::Leader, &leader_config).await?;
                (follower, leader, port, "peer", None)
            }
            BenchTopology::Routed => {
                let routers = Routers::start(&work)?;
                let follower = open_client(Site::Follower, routers.follower_port, queue).await?;
                let leader = open_client(Site::Leader, routers.leader_port, queue).await?;
                (follower, leader, routers.follower_port, "client", Some(routers))
            }
        };
        let load = start_load(&leader, &follower).await?;
        println!(
            "teleop bench recorder: synthetic full-system load on loopback ({:?} topology, recorder on port {recorder_port}); {} block pairs of {} s; transmit queues of {} batches",
            args.topology,
            args.blocks,
            args.seconds,
            queue.unwrap_or(teleop_bus::config::DEFAULT_TX_QUEUE_BATCHES)
        );
        tokio::time::sleep(Duration::from_secs(2)).await;
        let mut blocks = Vec::new();
        for k in 0..args.blocks * 2 {
            let recording = k % 2 == 1;
            // The recorder gets 2 s to connect before the measured window and 1 s after it.
            let dir = work.join(format!("block-{k}"));
            let stats = work.join(format!("block-{k}.json"));
            let mut child = if recording {
                Some(spawn_recorder(recorder_port, recorder_mode, args.source, &dir, &stats, args.seconds + 3.0)?)
            } else {
                None
            };
            tokio::time::sleep(Duration::from_secs(2)).await;
            let router_cpu0 = routers.as_ref().and_then(Routers::cpu_s);
            let cpu0 = cpu_s_of("self").unwrap_or(f64::NAN);
            let child_cpu0 = child.as_ref().and_then(|c| cpu_s_of(&c.id().to_string()));
            let t0 = Instant::now();
            tokio::time::sleep(Duration::from_secs_f64(args.seconds)).await;
            let wall = t0.elapsed().as_secs_f64();
            let load_cpu = (cpu_s_of("self").unwrap_or(f64::NAN) - cpu0) / wall * 100.0;
            let recorder_cpu = match (&child, child_cpu0) {
                (Some(c), Some(c0)) => cpu_s_of(&c.id().to_string()).map(|c1| (c1 - c0) / wall * 100.0),
                _ => None,
            };
            let router_cpu = match (routers.as_ref().and_then(Routers::cpu_s), router_cpu0) {
                (Some(c1), Some(c0)) => Some((c1 - c0) / wall * 100.0),
                _ => None,
            };
            let lat = load.latencies();
            let mut block = Block {
                recording,
                wall_s: wall,
                load_cpu_pct: load_cpu,
                recorder_cpu_pct: recorder_cpu,
                router_cpu_pct: router_cpu,
                arm_cmd_p50_ms: lat[0].0,
                arm_cmd_p99_ms: lat[0].1,
                finger_forces_p50_ms: lat[2].0,
                finger_forces_p99_ms: lat[2].1,
                recorded_messages: None,
                recorded_bytes: None,
                gaps: None,
                recorder_dropped: None,
            };
            if let Some(c) = child.take() {
                let out = tokio::task::spawn_blocking(move || c.wait_with_output()).await??;
                if !out.status.success() {
                    bail!("`teleop record` failed: {}", out.status);
                }
                let (messages, bytes, gaps) = gaps_in(&dir)?;
                block.recorded_messages = Some(messages);
                block.recorded_bytes = Some(bytes);
                block.gaps = Some(gaps);
                block.recorder_dropped = recorder_dropped(&stats)?;
                if keep.is_none() {
                    let _ = std::fs::remove_dir_all(&dir);
                }
            }
            println!(
                "  block {k} {:<13} load CPU {:5.1} %{}  recorder CPU {:>6}  arm_cmd p50 {:.3} p99 {:.3} ms  finger_forces p50 {:.3} p99 {:.3} ms{}",
                if recording { "recording" } else { "not recording" },
                block.load_cpu_pct,
                block.router_cpu_pct.map_or_else(String::new, |c| format!("  routers CPU {c:5.1} %")),
                block.recorder_cpu_pct.map_or_else(|| "-".into(), |c| format!("{c:.1} %")),
                block.arm_cmd_p50_ms,
                block.arm_cmd_p99_ms,
                block.finger_forces_p50_ms,
                block.finger_forces_p99_ms,
                block.gaps.as_ref().map_or_else(String::new, |g| format!(
                    "  {} msgs {:.1} MB, gaps {}, dropped {}",
                    block.recorded_messages.unwrap_or(0),
                    block.recorded_bytes.unwrap_or(0) as f64 / 1e6,
                    g.values().sum::<u64>(),
                    block.recorder_dropped.unwrap_or(0)
                )),
            );
            blocks.push(block);
        }
        load.stop();
        let _ = leader.close().await;
        let _ = follower.close().await;
        drop(routers);
        Ok::<_, anyhow::Error>(blocks)
    });
    if keep.is_none() {
        let _ = std::fs::remove_dir_all(&work);
    }
    let blocks = result?;
    let pick = |rec: bool, f: fn(&Block) -> f64| median(blocks.iter().filter(|b| b.recording == rec).map(f).collect());
    let (off_cpu, on_cpu) = (pick(false, |b| b.load_cpu_pct), pick(true, |b| b.load_cpu_pct));
    let rec_cpu = pick(true, |b| b.recorder_cpu_pct.unwrap_or(f64::NAN));
    let gaps: u64 = blocks.iter().filter_map(|b| b.gaps.as_ref()).flat_map(|g| g.values()).sum();
    let dropped: u64 = blocks.iter().filter_map(|b| b.recorder_dropped).sum();
    println!("medians over {} blocks each:", args.blocks);
    println!(
        "  load CPU without recorder {off_cpu:.1} %, with {on_cpu:.1} % (+{:.1} points, ×{:.3})",
        on_cpu - off_cpu,
        on_cpu / off_cpu
    );
    println!("  recorder process CPU {rec_cpu:.1} % of one core");
    if args.topology == BenchTopology::Routed {
        let (off, on) = (
            pick(false, |b| b.router_cpu_pct.unwrap_or(f64::NAN)),
            pick(true, |b| b.router_cpu_pct.unwrap_or(f64::NAN)),
        );
        println!(
            "  routers CPU without recorder {off:.1} %, with {on:.1} % (+{:.1} points: the recorder's fan-out)",
            on - off
        );
    }
    println!(
        "  arm_cmd p99 without {:.3} ms, with {:.3} ms; finger_forces p99 without {:.3} ms, with {:.3} ms",
        pick(false, |b| b.arm_cmd_p99_ms),
        pick(true, |b| b.arm_cmd_p99_ms),
        pick(false, |b| b.finger_forces_p99_ms),
        pick(true, |b| b.finger_forces_p99_ms)
    );
    println!("  sequence gaps in the recordings: {gaps}; messages the recorder dropped: {dropped}");
    if args.json {
        println!(
            "{}",
            serde_json::json!({ "blocks": blocks, "load_cpu_off_pct": off_cpu, "load_cpu_on_pct": on_cpu, "recorder_cpu_pct": rec_cpu, "gaps": gaps, "dropped": dropped })
        );
    }
    Ok(())
}
