//! The recording tap between two sessions on loopback: idle until a tap subscriber appears
//! (a `teleop/**` subscriber does not count, nor receives the batches: `@tap` is a verbatim
//! chunk), then every publication of the session in batches, in order, byte for byte, with
//! put times that keep the publisher's spacing; idle again once the subscriber leaves.

use std::{
    sync::{Arc, Mutex},
    time::Duration,
};

use prost::Message as _;
use teleop_bus::{Bus, BusConfig, Qos, Site, free_loopback_port, keys};
use teleop_msgs::v1;

const WAIT: Duration = Duration::from_secs(30);

async fn until(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = tokio::time::Instant::now() + WAIT;
    while !done() {
        assert!(tokio::time::Instant::now() < deadline, "timed out waiting for {what}");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

/// A raw subscriber on every session's tap: each batch decoded, with the key it came on.
async fn tap_batches(bus: &Bus) -> (zenoh::pubsub::Subscriber<()>, Arc<Mutex<Vec<(String, v1::TapBatch)>>>) {
    let batches: Arc<Mutex<Vec<(String, v1::TapBatch)>>> = Arc::default();
    let sink = Arc::clone(&batches);
    let subscriber = bus
        .session()
        .declare_subscriber(keys::TAP_ALL)
        .callback(move |s| {
            let batch = v1::TapBatch::decode(s.payload().to_bytes().as_ref()).expect("a batch decodes");
            sink.lock().expect("lock").push((s.key_expr().as_str().to_owned(), batch));
        })
        .await
        .expect("tap sub");
    (subscriber, batches)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_session_batches_its_publications_only_for_tap_subscribers() {
    let port = free_loopback_port().expect("port");
    let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.expect("follower");
    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.expect("leader");
    let cmd = leader.publisher(&keys::ARM_COMMAND, "operator").await.expect("pub");
    let raw = leader.raw_publisher_blocking("teleop/leader/tool/raw", Qos::Bulk).expect("raw pub");

    // A subscriber on everything: it must neither wake the tap nor see a batch.
    let everything: Arc<Mutex<Vec<String>>> = Arc::default();
    let seen = Arc::clone(&everything);
    let _all = follower
        .session()
        .declare_subscriber("teleop/**")
        .callback(move |s| seen.lock().expect("lock").push(s.key_expr().as_str().to_owned()))
        .await
        .expect("sub");
    until("the leader's command reaches the follower", || {
        cmd.put_blocking(&mut v1::ArmCommand::default()).expect("put");
        std::thread::sleep(Duration::from_millis(5));
        everything.lock().expect("lock").iter().any(|k| k == cmd.key())
    })
    .await;
    assert!(!leader.tap_stats().listening, "a teleop/** subscriber is not a tap subscriber");

    let (taps, batches) = tap_batches(&follower).await;
    until("the leader's tap sees the subscriber", || leader.tap_stats().listening).await;

    let mut sent = Vec::new();
    for i in 0..200_u32 {
        let mut msg = v1::ArmCommand { enable: i % 2 == 0, ..Default::default() };
        cmd.put_blocking(&mut msg).expect("put");
        sent.push((cmd.key().to_owned(), msg.encode_to_vec()));
        if i % 20 == 0 {
            let bytes = vec![i as u8; 3_000];
            raw.put_blocking(bytes.clone()).expect("raw put");
            sent.push((raw.key().to_owned(), bytes));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    let n = sent.len();
    until("every publication in a batch", || {
        batches.lock().expect("lock").iter().map(|(_, b)| b.entries.len()).sum::<usize>() >= n
    })
    .await;

    let batches = batches.lock().expect("lock").clone();
    let tap_key = keys::tap_key(Site::Leader, &leader.session().zid().to_string());
    assert!(batches.iter().all(|(k, _)| *k == tap_key), "one tap per session, under its site");
    assert!(batches.len() < n / 4, "batched: {} batches for {n} publications", batches.len());
    let entries: Vec<&v1::TapEntry> = batches.iter().flat_map(|(_, b)| &b.entries).collect();
    // What was published before the last batch cut-off may include warm-up commands: find
    // the first of ours and compare from there, in order, byte for byte.
    let start = entries.iter().position(|e| e.key == sent[0].0 && e.payload == sent[0].1).expect("first one found");
    let got: Vec<(String, Vec<u8>)> = entries[start..].iter().map(|e| (e.key.clone(), e.payload.clone())).collect();
    assert_eq!(got, sent);
    for (_, b) in &batches {
        assert!(b.dropped.is_empty());
        assert!(b.entries.windows(2).all(|w| w[0].put_ns <= w[1].put_ns), "put times in order");
        assert!(b.entries.iter().all(|e| e.put_ns <= b.sent_ns), "nothing put after its batch left");
    }
    assert!(!everything.lock().expect("lock").iter().any(|k| k.contains("@tap")), "teleop/** never matches a tap");

    drop(taps);
    until("the tap goes idle", || !leader.tap_stats().listening).await;
    let before = leader.tap_stats();
    for _ in 0..50 {
        cmd.put_blocking(&mut v1::ArmCommand::default()).expect("put");
    }
    tokio::time::sleep(Duration::from_millis(100)).await;
    assert_eq!(leader.tap_stats().entries, before.entries, "nothing batched with nobody listening");
    assert_eq!(leader.tap_stats().dropped, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_clean_close_sends_what_the_tap_holds() {
    let port = free_loopback_port().expect("port");
    let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.expect("follower");
    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.expect("leader");
    let (_taps, batches) = tap_batches(&follower).await;
    let entries = || -> Vec<v1::TapEntry> {
        batches.lock().expect("lock").iter().flat_map(|(_, b)| b.entries.iter().cloned()).collect()
    };
    until("the leader's tap sees the subscriber", || leader.tap_stats().listening).await;
    let state = leader.publisher(&keys::HAPTIC_DEVICE_STATE, "haptics").await.expect("pub");
    // A burst well inside one batch interval, then the session closes at once.
    for _ in 0..100 {
        state.put_blocking(&mut v1::HapticDeviceState::default()).expect("put");
    }
    leader.close().await.expect("closes");
    until("the burst arrives", || entries().len() >= 100).await;
    let seqs: Vec<u64> = entries()
        .iter()
        .map(|e| v1::HapticDeviceState::decode(e.payload.as_slice()).expect("decodes").header.expect("header").seq)
        .collect();
    assert_eq!(seqs, (1..=100).collect::<Vec<u64>>());
    assert!(!leader.tap_stats().listening, "a closed session's tap keeps nothing");
}
