//! The quick schedule end to end with the blind autopilot on the twin: perception through the
//! tactile processing, the contact detector and the GP; action through the arm's IK and the
//! hand's PD law. Each trial must go through every phase, the operator must have touched the
//! object enough for a mesh and offered a pose estimate at the end of phase 2, and the
//! protocol must have scored it. Simulated time only (no wall-clock bound). Placing every
//! object is not asserted (the `paper` schedule's figures are the report's): at seed 3 all
//! three are placed (0.6, 1.1 and 2.4 cm from the marker; O3 turned 14.4° off it), their pose
//! estimates 1-1.4 mm and 2.0°, 0.3°, 1.2° off.

use teleop_autopilot::AutopilotConfig;
use teleop_experiment::Schedule;
use teleop_experiment::blind_operator::BlindOperator;
use teleop_experiment::protocol::ProtocolConfig;
use teleop_experiment::twin_trial::run_trial;
use teleop_msgs::v1;
use teleop_sim::{Twin, TwinConfig};

#[test]
fn the_quick_schedule_runs_with_the_blind_operator() {
    let mut twin = Twin::new(TwinConfig::default()).expect("twin");
    let mut op = BlindOperator::new(AutopilotConfig::default()).expect("autopilot");
    // The paper's countdowns; phase 1 bounded for an unattended run.
    let protocol = ProtocolConfig { explore_limit_s: 30.0, ..ProtocolConfig::default() };
    let mut results = Vec::new();
    for trial in &Schedule::quick(3).trials {
        let mut phases = Vec::new();
        let r = run_trial(&mut twin, &mut op, trial, &protocol, |s, _| {
            if phases.last() != Some(&s.phase) {
                phases.push(s.phase);
            }
            true
        })
        .expect("trial runs");
        println!("{} {r:?} {:?}", trial.trial_id(), op.counters);
        assert_eq!(
            phases,
            [v1::TrialPhase::Explore, v1::TrialPhase::Refine, v1::TrialPhase::PickPlace, v1::TrialPhase::Done]
                .map(|p| p as i32),
            "{}",
            trial.trial_id()
        );
        // Found by touch in phase 1, probed in phase 2: the mesh is built from real contacts.
        assert!(r.explore_time_s > 0.5 && r.explore_time_s < 30.0, "{r:?}");
        assert!(op.counters.contacts >= 10 && op.counters.meshes >= 2, "{:?}", op.counters);
        assert!(r.has_estimate, "no pose estimate at the end of phase 2: {r:?}");
        // The estimate is the reconstruction's: near the object, if not always within the
        // paper's bound (the report gives the figures).
        assert!(r.estimate_position_error_cm < 3.0 && r.estimate_orientation_error_deg < 15.0, "{r:?}");
        if !r.success {
            assert_ne!(r.failure, v1::FailureReason::None as i32, "{r:?}");
        }
        results.push(r);
    }
    let _ = results;
}
