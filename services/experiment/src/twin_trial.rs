//! One trial on a twin stepped by the caller (no stepping thread, no bus): the scene reset,
//! the observations the protocol needs, and the loop that alternates the operator's commands,
//! a physics step and the protocol. Deterministic for a seed and an operator, and as fast as
//! the physics, which makes the protocol and the scorer testable without the follower's
//! services.

use teleop_msgs::v1;
use teleop_sim::Twin;

use crate::error::ExperimentError;
use crate::protocol::{Observation, Phase, ProtocolConfig, TrialMachine, TrialScene};
use crate::schedule::ScheduledTrial;

/// Settling time after a reset, before phase 1 starts (the box drops onto its base).
pub const SETTLE_S: f64 = 0.3;

/// Someone who plays the operator's part directly on a twin.
pub trait TwinOperator {
    /// What the trials file calls it.
    fn name(&self) -> &'static str;
    /// A new trial begins on a freshly reset scene.
    fn begin(&mut self, twin: &Twin, state: &v1::TrialState) -> Result<(), ExperimentError>;
    /// Commands for the coming physics step; may return the operator's pose estimate.
    fn command(&mut self, twin: &mut Twin, state: &v1::TrialState)
    -> Result<Option<v1::PoseEstimate>, ExperimentError>;
}

/// Resets the twin to the trial's scene and lets the box settle.
pub fn reset_scene(twin: &mut Twin, trial: &ScheduledTrial) -> Result<TrialScene, ExperimentError> {
    twin.reset(trial.object, trial.seed)?;
    let dt = twin.dt_s();
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    twin.step_n((SETTLE_S / dt).round() as usize);
    Ok(scene_of(twin))
}

/// The trial scene as the twin holds it now.
#[must_use]
pub fn scene_of(twin: &Twin) -> TrialScene {
    let gt = twin.ground_truth();
    let scene = twin.scene();
    TrialScene {
        object: scene.object,
        start_pose: gt.object_pose,
        target_pose: scene.target_pose,
        target_footprint_m: scene.target_footprint_m,
        target_height_m: 2.0 * scene.object.world_half_extent_m().z,
    }
}

/// What the protocol observes in the twin now.
#[must_use]
pub fn observation(twin: &Twin) -> Observation {
    let gt = twin.ground_truth();
    let fingertips = twin
        .fingertip_poses()
        .iter()
        .enumerate()
        .map(|(k, p)| (p.translation.vector.into(), twin.fingertip_force_n(k)))
        .collect();
    Observation {
        time_s: twin.time_s(),
        object_pose: gt.object_pose,
        object_velocity_m_s: gt.linear_velocity_m_s,
        object_angular_rad_s: gt.angular_velocity_rad_s,
        fingertips,
    }
}

/// Runs one trial to its result. `on_state` sees the trial state at 10 Hz of simulated time
/// and on every phase change, with the twin's time (s); returning false aborts the trial
/// (scored as aborted).
pub fn run_trial(
    twin: &mut Twin,
    operator: &mut dyn TwinOperator,
    trial: &ScheduledTrial,
    config: &ProtocolConfig,
    mut on_state: impl FnMut(&v1::TrialState, f64) -> bool,
) -> Result<v1::TrialResult, ExperimentError> {
    let scene = reset_scene(twin, trial)?;
    let mut machine = TrialMachine::start(config.clone(), trial.clone(), scene, twin.time_s());
    let mut state = machine.state();
    let _ = on_state(&state, twin.time_s());
    operator.begin(twin, &state)?;
    // Protocol and state at 100 Hz of simulated time: enough for 1 s rest windows and the
    // contact of a fingertip moving at a few cm/s.
    let every = ((0.01 / twin.dt_s()).round().max(1.0)) as u64;
    while machine.phase() != Phase::Done {
        if let Some(est) = operator.command(twin, &state)? {
            machine.offer_estimate(twin.time_s(), &est);
        }
        twin.step();
        if twin.step_index().is_multiple_of(every) {
            let obs = observation(twin);
            // No shape estimator here: the contact count comes from the operator's estimate.
            let changed = machine.observe(&obs, 0);
            state = machine.state();
            if (changed || twin.step_index().is_multiple_of(10 * every)) && !on_state(&state, twin.time_s()) {
                machine.abort(&obs);
                state = machine.state();
            }
        }
    }
    let _ = on_state(&state, twin.time_s());
    machine.result().cloned().ok_or(ExperimentError::Timeout("the trial's result"))
}
