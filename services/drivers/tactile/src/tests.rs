//! The client against a small XELA-like server in the test: welcome, frames, garbage, silence.

use std::time::Duration;

use futures_util::SinkExt as _;
use tokio::{net::TcpListener, sync::mpsc};
use tokio_tungstenite::tungstenite::Message as WsMessage;

use crate::{
    client::{TactileDriver, TactileDriverConfig, TactileEvent},
    xela::{SensorInfo, SensorOut, encode_frame, encode_welcome},
};

const WAIT: Duration = Duration::from_secs(30);

fn frame(n: u64, z: u16) -> String {
    let raw = [[32000u16, 32000, z]; 4];
    let sensors: Vec<SensorOut<'_>> =
        (1..=4).map(|key| SensorOut { key, model: "uSPa22", time_s: 1.0, raw: &raw, calibrated: None }).collect();
    let mut out = String::new();
    encode_frame(&mut out, n, 1.0, &sensors);
    out
}

async fn next(rx: &mut mpsc::Receiver<TactileEvent>, what: &str, want: impl Fn(&TactileEvent) -> bool) -> TactileEvent {
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        match tokio::time::timeout_at(deadline, rx.recv()).await {
            Ok(Some(ev)) if want(&ev) => return ev,
            Ok(Some(_)) => {}
            Ok(None) => panic!("driver ended before {what}"),
            Err(_) => panic!("no {what} within {WAIT:?}"),
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn frames_garbage_silence_and_reconnection() {
    let listener = TcpListener::bind("127.0.0.1:0").await.expect("bind");
    let addr = listener.local_addr().expect("addr");
    let (go_silent_tx, mut go_silent) = mpsc::channel::<()>(1);
    let server = tokio::spawn(async move {
        for round in 0..2 {
            let (tcp, _) = listener.accept().await.expect("accept");
            let mut ws = tokio_tungstenite::accept_async(tcp).await.expect("handshake");
            let info = (1..=4).map(|key| SensorInfo { key, model: "uSPa22".into(), taxels: 4 }).collect::<Vec<_>>();
            ws.send(WsMessage::text(encode_welcome(&info, 0.0))).await.expect("welcome");
            for n in 0..40u64 {
                // Garbage of every kind between good frames: never a crash, always counted.
                let junk = [
                    "{not json",
                    "[]",
                    r#"{"message": 5, "1": {"taxels": 4, "data": "zz"}}"#,
                    r#"{"message": "Hello"}"#,
                ];
                ws.send(WsMessage::text(junk[(n % 4) as usize])).await.expect("junk");
                ws.send(WsMessage::binary(vec![0xFF, 0xFE])).await.expect("binary junk");
                let z = if n >= 30 { 32300 } else { 32000 };
                ws.send(WsMessage::text(frame(n, z))).await.expect("frame");
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            if round == 0 {
                // Silence on an open socket, then the server goes away.
                let _ = go_silent.recv().await;
                drop(ws);
            } else {
                tokio::time::sleep(Duration::from_secs(60)).await;
            }
        }
    });

    let cfg = TactileDriverConfig {
        url: format!("ws://{addr}"),
        offset_frames: 10,
        stale_after_ms: 150.0,
        reconnect_delay_ms: 100.0,
        ..TactileDriverConfig::default()
    };
    let driver = TactileDriver::new(cfg).expect("config");
    let counters = driver.counters();
    let (tx, mut rx) = mpsc::channel(64);
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(driver.run(tx, async move {
        let _ = stop_rx.await;
    }));

    next(&mut rx, "the welcome", |e| matches!(e, TactileEvent::Welcome(s) if s.len() == 4)).await;
    let pressed =
        next(&mut rx, "a pressed frame", |e| matches!(e, TactileEvent::Frame(p) if p.fingers[0].in_contact)).await;
    let TactileEvent::Frame(p) = pressed else { unreachable!() };
    assert!((p.fingers[2].normal_force_n - 1.0).abs() < 1e-6, "1 N on every taxel: {}", p.fingers[2].normal_force_n);
    next(&mut rx, "stale on a silent socket", |e| *e == TactileEvent::Stale).await;
    go_silent_tx.send(()).await.expect("signal");
    next(&mut rx, "the disconnection", |e| matches!(e, TactileEvent::Disconnected(_))).await;
    next(&mut rx, "the reconnection", |e| *e == TactileEvent::Connected).await;
    // Offsets were kept across the reconnection: the first frame is already calibrated.
    next(&mut rx, "a frame after reconnecting", |e| matches!(e, TactileEvent::Frame(_))).await;
    let snap = counters.snapshot();
    let get = |name: &str| snap.iter().find(|(n, _)| *n == name).map_or(0, |(_, v)| *v);
    assert!(get("malformed_messages") >= 10, "{snap:?}");
    assert!(get("bad_sensors") >= 4, "{snap:?}");
    assert!(get("stale_episodes") >= 1 && get("connects") == 2, "{snap:?}");
    let _ = stop_tx.send(());
    tokio::time::timeout(WAIT, task).await.expect("driver stops").expect("no panic");
    server.abort();
}

#[tokio::test]
async fn no_server_is_reported_stale_and_retried() {
    let port = {
        let l = std::net::TcpListener::bind("127.0.0.1:0").expect("bind");
        l.local_addr().expect("addr").port()
    };
    let cfg = TactileDriverConfig {
        url: format!("ws://127.0.0.1:{port}"),
        stale_after_ms: 50.0,
        reconnect_delay_ms: 20.0,
        ..TactileDriverConfig::default()
    };
    let driver = TactileDriver::new(cfg).expect("config");
    let counters = driver.counters();
    let (tx, mut rx) = mpsc::channel(8);
    let task = tokio::spawn(driver.run(tx, std::future::pending()));
    next(&mut rx, "stale without a server", |e| *e == TactileEvent::Stale).await;
    let deadline = tokio::time::Instant::now() + WAIT;
    while counters.connect_failures.load(std::sync::atomic::Ordering::Relaxed) < 2 {
        assert!(tokio::time::Instant::now() < deadline, "no retries");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    task.abort();
    assert!(
        TactileDriver::new(TactileDriverConfig { url: "http://x".into(), ..TactileDriverConfig::default() }).is_err()
    );
}
