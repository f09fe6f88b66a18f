//! The recorder on the follower's bus records every stream of both sites, verbatim and
//! without a gap: per stream, the recorded header sequence numbers run without a hole up to
//! the publisher's last one (what was published = what was recorded), payloads are the bytes
//! that were sent, `publish_time` is the header stamp, schemas are the contract's
//! descriptor set; keys outside the catalogue are counted and left out. Both sources: the
//! sessions' taps (where a publisher outside the bus is not seen at all) and a plain
//! subscription (where it is, and is counted). The Python `mcap` reader validates the file
//! when it is installed.

mod common;

use std::{collections::BTreeMap, time::Duration};

use common::*;
use prost::Message as _;
use teleop_bus::{Qos, Site, keys};
use teleop_msgs::v1;
use teleop_recorder::{Source, read};

const ROUNDS: usize = 300;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_stream_of_both_sites_is_recorded_without_a_gap_from_the_taps() {
    every_stream_of_both_sites_is_recorded_without_a_gap(Source::Tap).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_stream_of_both_sites_is_recorded_without_a_gap_by_subscription() {
    every_stream_of_both_sites_is_recorded_without_a_gap(Source::Subscription).await;
}

async fn every_stream_of_both_sites_is_recorded_without_a_gap(source: Source) {
    let dir = tempfile::tempdir().expect("tempdir");
    let (leader, follower) = two_sites().await;
    let rec = recorder_from(&follower, dir.path(), source).await;

    let arm_cmd = leader.publisher(&keys::ARM_COMMAND, "operator").await.expect("pub");
    let hand_cmd = leader.publisher(&keys::HAND_COMMAND, "operator").await.expect("pub");
    let force_cmd = leader.publisher(&keys::HAPTIC_FORCE_COMMAND, "haptics").await.expect("pub");
    let device = leader.publisher(&keys::HAPTIC_DEVICE_STATE, "haptics").await.expect("pub");
    let trial_cmd = leader.publisher(&keys::TRIAL_COMMAND, "experiment").await.expect("pub");
    let leader_health = leader.publisher(&keys::health(Site::Leader, "haptics"), "haptics").await.expect("pub");
    let arm_state = follower.publisher(&keys::ARM_STATE, "arm").await.expect("pub");
    let tactile = follower.publisher(&keys::TACTILE_FRAMES, "tactile").await.expect("pub");
    let forces = follower.publisher(&keys::FINGER_FORCES, "tactile").await.expect("pub");
    let contacts = follower.publisher(&keys::CONTACTS, "contacts").await.expect("pub");
    let mesh = follower.publisher(&keys::SHAPE_MESH, "gp").await.expect("pub");
    let truth = follower.publisher(&keys::GROUND_TRUTH, "twin").await.expect("pub");
    let ping = follower.publisher(&keys::monitor_ping(Site::Follower), "monitor").await.expect("pub");
    // Not in the catalogue: must be counted, not recorded.
    let stray = leader.raw_publisher_blocking("teleop/leader/nobody/stray", Qos::Bulk).expect("raw pub");
    // Outside the bus (another zenoh application): only a subscription sees it at all.
    let foreign = leader.session().declare_publisher("teleop/leader/nobody/foreign").await.expect("zenoh pub");

    let big_mesh = || v1::ShapeMesh { vertices_m: vec![0.25; 25_000], revision: 1, ..Default::default() };
    warm_up(&arm_cmd, &rec, v1::ArmCommand::default).await;
    warm_up(&hand_cmd, &rec, v1::HandCommand::default).await;
    warm_up(&force_cmd, &rec, v1::HapticForceCommand::default).await;
    warm_up(&device, &rec, v1::HapticDeviceState::default).await;
    warm_up(&trial_cmd, &rec, v1::TrialCommand::default).await;
    warm_up(&leader_health, &rec, v1::ServiceHealth::default).await;
    warm_up(&arm_state, &rec, v1::ArmState::default).await;
    warm_up(&tactile, &rec, v1::TactileFrame::default).await;
    warm_up(&forces, &rec, v1::FingerForces::default).await;
    warm_up(&contacts, &rec, v1::Contacts::default).await;
    warm_up(&mesh, &rec, big_mesh).await;
    warm_up(&truth, &rec, v1::GroundTruth::default).await;
    warm_up(&ping, &rec, v1::Ping::default).await;

    let mut sent_meshes: BTreeMap<u64, Vec<u8>> = BTreeMap::new();
    for i in 0..ROUNDS {
        arm_cmd.put(&mut v1::ArmCommand { enable: i % 2 == 0, ..Default::default() }).await.expect("put");
        hand_cmd.put(&mut v1::HandCommand::default()).await.expect("put");
        force_cmd.put(&mut v1::HapticForceCommand::default()).await.expect("put");
        device.put(&mut v1::HapticDeviceState::default()).await.expect("put");
        arm_state.put(&mut v1::ArmState::default()).await.expect("put");
        tactile.put(&mut v1::TactileFrame::default()).await.expect("put");
        forces.put(&mut v1::FingerForces::default()).await.expect("put");
        ping.put(&mut v1::Ping::default()).await.expect("put");
        if i % 10 == 0 {
            let mut m = big_mesh();
            m.revision = i as u64;
            mesh.put(&mut m).await.expect("put");
            sent_meshes.insert(m.header.as_ref().map_or(0, |h| h.seq), m.encode_to_vec());
            contacts.put(&mut v1::Contacts::default()).await.expect("put");
            truth.put(&mut v1::GroundTruth::default()).await.expect("put");
            trial_cmd.put(&mut v1::TrialCommand::default()).await.expect("put");
            leader_health.put(&mut v1::ServiceHealth::default()).await.expect("put");
            stray.put_blocking(v1::ArmCommand::default().encode_to_vec()).expect("put");
            foreign.put(v1::ArmCommand::default().encode_to_vec()).await.expect("put");
        }
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    let expected: Vec<(String, u64)> = vec![
        (arm_cmd.key().into(), arm_cmd.last_seq()),
        (hand_cmd.key().into(), hand_cmd.last_seq()),
        (force_cmd.key().into(), force_cmd.last_seq()),
        (device.key().into(), device.last_seq()),
        (trial_cmd.key().into(), trial_cmd.last_seq()),
        (leader_health.key().into(), leader_health.last_seq()),
        (arm_state.key().into(), arm_state.last_seq()),
        (tactile.key().into(), tactile.last_seq()),
        (forces.key().into(), forces.last_seq()),
        (contacts.key().into(), contacts.last_seq()),
        (mesh.key().into(), mesh.last_seq()),
        (truth.key().into(), truth.last_seq()),
        (ping.key().into(), ping.last_seq()),
    ];
    // Everything published has arrived once the last message of every stream is written.
    // Everything published has arrived once the recorder's count stops growing (the file
    // check below is the exact one: no hole up to each publisher's last sequence number).
    let mut last_written = (rec.snapshot().written(), tokio::time::Instant::now());
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        tokio::time::sleep(Duration::from_millis(100)).await;
        let now = rec.snapshot().written();
        if now != last_written.0 {
            last_written = (now, tokio::time::Instant::now());
        } else if last_written.1.elapsed() > Duration::from_secs(1) {
            break;
        }
        assert!(tokio::time::Instant::now() < deadline, "the recorder never settled");
    }
    let report = rec.stop().await.expect("stops cleanly");
    assert_eq!(report.dropped(), 0, "{report:?}");
    assert_eq!(report.files.len(), 1, "no trial, one run file: {report:?}");

    let path = &report.files[0].path;
    let (seen, end) = messages(path);
    assert_eq!(end, read::ReadEnd::Complete);
    let by_topic = seqs_by_topic(&seen);
    for (key, last) in &expected {
        let seqs = by_topic.get(key).unwrap_or_else(|| panic!("{key} not recorded"));
        let first = seqs[0];
        let want: Vec<u64> = (first..=*last).collect();
        assert_eq!(seqs, &want, "{key}: recorded sequence numbers must run from {first} to {last} without a gap");
        assert_eq!(report.streams[key].written, seqs.len() as u64);
    }
    for stray in ["teleop/leader/nobody/stray", "teleop/leader/nobody/foreign"] {
        assert!(!by_topic.contains_key(stray));
        if source == Source::Tap && stray.ends_with("foreign") {
            assert!(!report.streams.contains_key(stray), "{stray} is not in any tap: {report:?}");
            continue;
        }
        assert!(report.streams[stray].received > 0, "{stray}");
        assert_eq!(report.streams[stray].rejected, report.streams[stray].received, "{stray}");
    }
    if source == Source::Tap {
        let tapped = leader.tap_stats();
        assert!(tapped.batches > 0 && tapped.entries > tapped.batches, "the leader's tap batched: {tapped:?}");
        assert_eq!(tapped.dropped, 0);
    } else {
        assert!(!follower.tap_stats().listening, "no recorder on the taps");
    }
    for s in &seen {
        assert_eq!(s.publish_time, s.stamp_ns as u64, "{}: publish_time is the header stamp", s.topic);
        // One host, one clock: a message arrives after it was stamped.
        assert!(s.log_time + 1_000_000 >= s.publish_time, "{}: log time before the stamp", s.topic);
    }
    let recorded_meshes: BTreeMap<u64, &Vec<u8>> =
        seen.iter().filter(|s| s.topic == keys::SHAPE_MESH.key()).map(|s| (s.seq, &s.data)).collect();
    for (seq, bytes) in &sent_meshes {
        assert_eq!(
            recorded_meshes.get(seq).map(|b| b.as_slice()),
            Some(bytes.as_slice()),
            "mesh {seq} recorded verbatim"
        );
    }

    // Schemas and channels as Foxglove expects them.
    let mut checked = 0;
    read::for_each_message(path, |m| {
        let schema = m.channel.schema.as_ref().expect("every channel has a schema");
        assert_eq!(schema.encoding, "protobuf");
        assert_eq!(m.channel.message_encoding, "protobuf");
        assert_eq!(&schema.data[..], teleop_msgs::FILE_DESCRIPTOR_SET);
        let table = teleop_recorder::ChannelTable::from_catalogue();
        assert_eq!(schema.name, table.lookup(&m.channel.topic).expect("catalogued").type_name);
        assert!(m.channel.metadata.contains_key("qos"));
        checked += 1;
        std::ops::ControlFlow::Continue(())
    })
    .expect("reads");
    assert_eq!(checked, seen.len());

    let overview = read::overview(path).expect("overview");
    assert!(overview.complete);
    assert!(overview.attachments.iter().any(|(name, media, data)| name == "teleop.toml"
        && media == "application/toml"
        && data.starts_with(b"[follower]")));
    let recording = &overview.metadata.iter().find(|(n, _)| n == "recording").expect("recording metadata").1;
    assert_eq!(recording.get("recorder_site").map(String::as_str), Some("follower"));
    assert_eq!(recording.get("urdf").map(String::as_str), Some("not configured"));

    if let Some(reports) = validate_with_python(std::slice::from_ref(path), false, &["teleop.toml"]) {
        assert!(reports[0].contains("\"valid\": true"), "{reports:?}");
        assert!(reports[0].contains(&format!("\"messages\": {}", seen.len())), "{reports:?}");
    }
}
