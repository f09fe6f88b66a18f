//! Whole trials on the twin, stepped in-process: the protocol's phases, the scene reset and the
//! scorer on a real pick and place (the sighted scripted operator: touch, hold, lift, carry
//! 22 cm, lower, release), and a trial where nobody moves, which must fail as out of time.
//! Simulated time only; the green countdown is shortened to keep the test short.

use teleop_experiment::ExperimentError;
use teleop_experiment::Schedule;
use teleop_experiment::protocol::ProtocolConfig;
use teleop_experiment::scripted_operator::ScriptedOperator;
use teleop_experiment::twin_trial::{TwinOperator, run_trial};
use teleop_msgs::v1;
use teleop_sim::{Twin, TwinConfig};

fn short() -> ProtocolConfig {
    ProtocolConfig { refine_s: 2.0, pick_place_s: 30.0, explore_limit_s: 15.0, ..ProtocolConfig::default() }
}

#[test]
fn the_quick_schedule_runs_every_phase_and_scores_real_placements() {
    let mut twin = Twin::new(TwinConfig::default()).expect("twin");
    let mut op = ScriptedOperator::default();
    let mut results = Vec::new();
    for trial in &Schedule::quick(11).trials {
        let mut phases = Vec::new();
        let r = run_trial(&mut twin, &mut op, trial, &short(), |s, _| {
            if phases.last() != Some(&s.phase) {
                phases.push(s.phase);
            }
            true
        })
        .expect("trial runs");
        assert_eq!(
            phases,
            vec![
                v1::TrialPhase::Explore as i32,
                v1::TrialPhase::Refine as i32,
                v1::TrialPhase::PickPlace as i32,
                v1::TrialPhase::Done as i32
            ],
            "{}",
            trial.trial_id()
        );
        println!("{} {:?}", trial.trial_id(), r);
        results.push((trial.object, r));
    }
    // The physics decides how well the box travels in the hand (it may turn in the grasp or
    // stay behind); the protocol and the scorer must agree with what happened.
    let mut placed = 0;
    for (o, r) in &results {
        assert!(r.explore_time_s > 1.0 && r.explore_time_s < 15.0, "{o}: {r:?}");
        if r.success {
            placed += 1;
            assert_eq!(r.failure, v1::FailureReason::None as i32);
            assert!(r.tilt_deg < 20.0, "{o}: {r:?}");
            assert!(r.completion_time_s > 5.0 && r.completion_time_s < 30.0, "{o}: {r:?}");
            // Carried to the marker, not left at the start 22 cm away.
            assert!(r.position_error_cm < 5.0, "{o}: {r:?}");
        } else {
            assert_ne!(r.failure, v1::FailureReason::None as i32, "{o}: {r:?}");
        }
    }
    assert!(placed >= 1, "no configuration was placed: {results:?}");
}

/// An operator who never moves.
struct Idle;

impl TwinOperator for Idle {
    fn name(&self) -> &'static str {
        "idle"
    }
    fn begin(&mut self, _: &Twin, _: &v1::TrialState) -> Result<(), ExperimentError> {
        Ok(())
    }
    fn command(&mut self, _: &mut Twin, _: &v1::TrialState) -> Result<Option<v1::PoseEstimate>, ExperimentError> {
        Ok(None)
    }
}

#[test]
fn nobody_touching_the_box_is_out_of_time() {
    let mut twin = Twin::new(TwinConfig::default()).expect("twin");
    let cfg = ProtocolConfig { explore_limit_s: 1.0, ..short() };
    let trial = &Schedule::quick(2).trials[1];
    let r = run_trial(&mut twin, &mut Idle, trial, &cfg, |_, _| true).expect("trial runs");
    assert!(!r.success);
    assert_eq!(r.failure, v1::FailureReason::Timeout as i32);
    assert!(r.detail.contains("no contact"), "{r:?}");
    // The box never moved: it is still 22 cm from the target.
    assert!((r.position_error_cm - 22.0).abs() < 1.0, "{r:?}");
}
