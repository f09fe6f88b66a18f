//! `teleop bench latency`: the round trip of a 64-byte command, typed stack vs raw zenoh,
//! measured side by side in one run.
//!
//! Both paths have the same shape: two zenoh sessions in this process (follower listening on
//! loopback TCP, leader connected), control QoS (real-time priority, express, drop), an echo on
//! the follower that answers on its receive thread, and a leader thread that sends one message
//! and blocks until its echo is back. The typed path adds what every service pays: header
//! stamping, protobuf encode/decode, header checks, statistics and the subscriber queue. The
//! blocks alternate (typed, raw, typed, …) so that machine noise hits both alike.

use std::{
    sync::{Arc, mpsc},
    time::{Duration, Instant},
};

use anyhow::{Context as _, bail};
use teleop_bus::{
    Bus, BusConfig, Service as _, Shutdown, Site, SubscribeOptions, echo::EchoService, free_loopback_port, keys,
};
use teleop_msgs::v1;
use zenoh::{Wait, qos::CongestionControl, qos::Priority};

use crate::{cli::BenchLatencyArgs, runtime};

const PAYLOAD_BYTES: usize = 64;
const RAW_PING: &str = "bench/raw/ping";
const RAW_PONG: &str = "bench/raw/pong";
const REPLY_TIMEOUT: Duration = Duration::from_secs(2);

/// A bench command padded so that its encoded size, header included, is exactly 64 bytes.
fn sized_command(publisher_seq_digits: u64) -> v1::ArmCommand {
    let mut msg = v1::ArmCommand {
        header: Some(v1::Header {
            seq: publisher_seq_digits,
            stamp_ns: teleop_bus::now_ns(),
            source_id: keys::source_id(Site::Leader, "bench"),
            valid_ns: 0,
        }),
        enable: true,
        energy_j: 1.0,
        ..Default::default()
    };
    use prost::Message as _;
    while msg.encoded_len() < PAYLOAD_BYTES {
        msg.frame.push('x');
    }
    msg.header = None;
    msg
}

fn summarize(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    let pick = |q: f64| v[((q * v.len() as f64).ceil() as usize).clamp(1, v.len()) - 1];
    (pick(0.5), pick(0.99), v[v.len() - 1])
}

pub fn run(args: BenchLatencyArgs) -> anyhow::Result<()> {
    if args.samples == 0 || args.blocks == 0 {
        bail!("--samples and --blocks must be positive");
    }
    let rt = runtime::build_runtime()?;
    let shutdown = Shutdown::new();
    let port = free_loopback_port()?;
    let (leader, follower) = rt.block_on(async {
        let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await?;
        let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await?;
        anyhow::Ok((leader, follower))
    })?;

    // Typed path: publisher → follower echo service → typed subscriber.
    rt.spawn(EchoService.run(follower.clone(), shutdown.clone()));
    let typed_pub = rt.block_on(leader.publisher(&keys::BENCH_PING, "bench"))?;
    let typed_sub = rt.block_on(leader.subscriber(&keys::BENCH_ECHO, SubscribeOptions::default().queue(16)))?;

    // Raw path: the same QoS, bytes in, bytes out.
    let session_f = follower.session().clone();
    let raw_echo = Arc::new(
        session_f
            .declare_publisher(RAW_PONG)
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::RealTime)
            .express(true)
            .wait()
            .map_err(|e| anyhow::anyhow!("{e}"))?,
    );
    let echo = Arc::clone(&raw_echo);
    let _raw_echo_sub = session_f
        .declare_subscriber(RAW_PING)
        .callback(move |sample| {
            let _ = echo.put(sample.payload().clone()).wait();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let session_l = leader.session().clone();
    let raw_pub = session_l
        .declare_publisher(RAW_PING)
        .congestion_control(CongestionControl::Drop)
        .priority(Priority::RealTime)
        .express(true)
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;
    let (raw_tx, raw_rx) = mpsc::channel::<Vec<u8>>();
    let _raw_sub = session_l
        .declare_subscriber(RAW_PONG)
        .callback(move |sample| {
            let _ = raw_tx.send(sample.payload().to_bytes().into_owned());
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("{e}"))?;

    let template = sized_command(1);
    let raw_payload = vec![0x5au8; PAYLOAD_BYTES];

    let typed_once = |i: u64| -> anyhow::Result<f64> {
        let mut msg = template.clone();
        msg.energy_j = i as f64;
        let t0 = Instant::now();
        typed_pub.put_blocking(&mut msg)?;
        loop {
            let echo = typed_sub.recv_blocking(REPLY_TIMEOUT).context("typed echo timed out")?;
            if echo.energy_j == i as f64 {
                return Ok(t0.elapsed().as_secs_f64() * 1e6);
            }
        }
    };
    let raw_once = || -> anyhow::Result<f64> {
        let t0 = Instant::now();
        raw_pub.put(raw_payload.clone()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
        raw_rx.recv_timeout(REPLY_TIMEOUT).context("raw echo timed out")?;
        Ok(t0.elapsed().as_secs_f64() * 1e6)
    };

    // Wait until both paths answer (the peers connect in the background).
    let deadline = Instant::now() + Duration::from_secs(20);
    let mut probe = 0u64;
    loop {
        probe += 1;
        let mut msg = template.clone();
        msg.energy_j = -(probe as f64);
        typed_pub.put_blocking(&mut msg)?;
        let typed_ok = typed_sub.recv_blocking(Duration::from_millis(200)).is_some();
        raw_pub.put(raw_payload.clone()).wait().map_err(|e| anyhow::anyhow!("{e}"))?;
        let raw_ok = raw_rx.recv_timeout(Duration::from_millis(200)).is_ok();
        if typed_ok && raw_ok {
            break;
        }
        if Instant::now() > deadline {
            bail!("the follower echo did not answer within 20 s");
        }
    }
    while typed_sub.try_recv().is_some() {}
    while raw_rx.try_recv().is_ok() {}

    eprintln!("warming up ({} round trips per stack) …", args.warmup);
    let mut counter = 0u64;
    for _ in 0..args.warmup {
        counter += 1;
        typed_once(counter)?;
        raw_once()?;
    }
    let per_block = args.samples.div_ceil(args.blocks);
    let (mut typed, mut raw) = (Vec::with_capacity(args.samples), Vec::with_capacity(args.samples));
    for _ in 0..args.blocks {
        for _ in 0..per_block {
            counter += 1;
            typed.push(typed_once(counter)?);
        }
        for _ in 0..per_block {
            raw.push(raw_once()?);
        }
    }
    let (t50, t99, tmax) = summarize(typed);
    let (r50, r99, rmax) = summarize(raw);
    let n = per_block * args.blocks;
    println!(
        "teleop bench latency: {PAYLOAD_BYTES}-byte command round trip over loopback TCP, {n} samples per stack in {} alternating blocks",
        args.blocks
    );
    println!("{:<28} {:>10} {:>10} {:>10}", "stack", "p50 µs", "p99 µs", "max µs");
    println!("{:<28} {:>10.1} {:>10.1} {:>10.1}", "raw zenoh put/subscribe", r50, r99, rmax);
    println!("{:<28} {:>10.1} {:>10.1} {:>10.1}", "typed teleop-bus + echo", t50, t99, tmax);
    let (ratio50, ratio99) = (t50 / r50, t99 / r99);
    let pass = ratio50 <= 1.5 && t99 <= 1000.0;
    println!(
        "ratio typed/raw: p50 {ratio50:.2}×  p99 {ratio99:.2}×   target p50 ≤ 1.5× and typed p99 ≤ 1000 µs: {}",
        if pass { "met" } else { "NOT met" }
    );
    if args.json {
        println!(
            "{{\"samples\":{n},\"raw_us\":{{\"p50\":{r50:.1},\"p99\":{r99:.1},\"max\":{rmax:.1}}},\"typed_us\":{{\"p50\":{t50:.1},\"p99\":{t99:.1},\"max\":{tmax:.1}}},\"ratio_p50\":{ratio50:.3},\"ratio_p99\":{ratio99:.3}}}"
        );
    }
    shutdown.trigger();
    rt.block_on(async {
        let _ = leader.close().await;
        let _ = follower.close().await;
    });
    Ok(())
}
