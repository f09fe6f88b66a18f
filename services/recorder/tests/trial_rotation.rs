//! One MCAP file per trial: synthetic trial states drive the rotation (no trial → t1 → t2 →
//! no trial). Each trial's file opens with the trial state naming it, carries the `trial`
//! metadata and, once scored, the `trial_result`; the messages of the other streams land in
//! the file of the trial that was running when they arrived.

mod common;

use std::time::Duration;

use common::*;
use teleop_bus::keys;
use teleop_msgs::v1;
use teleop_recorder::{Recorder, read};

fn state(id: &str, phase: v1::TrialPhase, result: Option<v1::TrialResult>) -> v1::TrialState {
    v1::TrialState {
        trial_id: id.into(),
        day: 2,
        session: 4,
        repetition: 3,
        object: v1::ObjectConfig::O2 as i32,
        phase: phase as i32,
        result,
        ..Default::default()
    }
}

/// Waits until the recorder has written `n` messages in all.
async fn written(rec: &Recorder, n: u64) {
    until(&format!("{n} messages written"), || rec.snapshot().written() >= n).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_file_per_trial() {
    let dir = tempfile::tempdir().expect("tempdir");
    let (leader, follower) = two_sites().await;
    let rec = recorder(&follower, dir.path()).await;
    let trial = follower.publisher(&keys::TRIAL_STATE, "trial").await.expect("pub");
    let arm = follower.publisher(&keys::ARM_STATE, "arm").await.expect("pub");
    let cmd = leader.publisher(&keys::ARM_COMMAND, "operator").await.expect("pub");

    warm_up(&trial, &rec, || state("", v1::TrialPhase::Idle, None)).await;
    warm_up(&arm, &rec, v1::ArmState::default).await;
    warm_up(&cmd, &rec, v1::ArmCommand::default).await;
    let mut n = rec.snapshot().written();

    // Each step is written before the next is sent: the file boundaries are then exact,
    // whatever the interleaving of the two sessions' links.
    let mut step = async |msgs: u64| {
        n += msgs;
        written(&rec, n).await;
    };
    for (id, phase, result) in [
        ("t1", v1::TrialPhase::Explore, None),
        ("t1", v1::TrialPhase::PickPlace, None),
        (
            "t1",
            v1::TrialPhase::Done,
            Some(v1::TrialResult {
                success: true,
                position_error_cm: 2.25,
                completion_time_s: 17.5,
                ..Default::default()
            }),
        ),
        ("t2", v1::TrialPhase::Explore, None),
        ("", v1::TrialPhase::Idle, None),
    ] {
        trial.put(&mut state(id, phase, result)).await.expect("put");
        step(1).await;
        arm.put(&mut v1::ArmState::default()).await.expect("put");
        cmd.put(&mut v1::ArmCommand::default()).await.expect("put");
        step(2).await;
    }
    let report = rec.stop().await.expect("stops");
    let names: Vec<String> =
        report.files.iter().map(|f| f.path.file_name().expect("name").to_string_lossy().into_owned()).collect();
    assert_eq!(names.len(), 4, "{names:?}");
    assert!(names[0].starts_with("run-"), "{names:?}");
    assert_eq!(names[1], "t1.mcap");
    assert_eq!(names[2], "t2.mcap");
    assert!(names[3].starts_with("run-"), "{names:?}");
    assert_eq!(report.files[1].trial_id.as_deref(), Some("t1"));
    assert_eq!(files(dir.path()).len(), 4, "and nothing else in the directory");

    let (t1, end) = messages(&report.files[1].path);
    assert_eq!(end, read::ReadEnd::Complete);
    assert_eq!(t1.len(), 9, "three trial states and two other messages after each");
    assert_eq!(t1[0].topic, keys::TRIAL_STATE.key(), "the trial state that names the trial comes first");
    assert_eq!(t1.iter().filter(|s| s.topic == keys::TRIAL_STATE.key()).count(), 3);
    let (t2, _) = messages(&report.files[2].path);
    assert_eq!(t2.len(), 3);
    let (after, _) = messages(&report.files[3].path);
    assert_eq!(after[0].topic, keys::TRIAL_STATE.key());

    let o1 = read::overview(&report.files[1].path).expect("overview");
    let meta = |name: &str| o1.metadata.iter().find(|(n, _)| n == name).map(|(_, m)| m.clone());
    let trial_meta = meta("trial").expect("trial metadata");
    assert_eq!(trial_meta.get("trial_id").map(String::as_str), Some("t1"));
    assert_eq!(trial_meta.get("object").map(String::as_str), Some("O2"));
    assert_eq!(trial_meta.get("day").map(String::as_str), Some("2"));
    let result = meta("trial_result").expect("scored trial has a result");
    assert_eq!(result.get("success").map(String::as_str), Some("true"));
    assert_eq!(result.get("position_error_cm").map(String::as_str), Some("2.25"));
    let o2 = read::overview(&report.files[2].path).expect("overview");
    assert!(o2.metadata.iter().all(|(n, _)| n != "trial_result"), "t2 was never scored");
    assert!(read::overview(&report.files[0].path).expect("o").metadata.iter().all(|(n, _)| n != "trial"));

    if let Some(reports) =
        validate_with_python(&report.files.iter().map(|f| f.path.clone()).collect::<Vec<_>>(), false, &[])
    {
        assert_eq!(reports.len(), 4);
    }
    tokio::time::sleep(Duration::from_millis(10)).await;
}
