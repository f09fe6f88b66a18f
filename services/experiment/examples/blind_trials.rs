//! Runs a schedule (default `quick`) with the blind autopilot on the twin and prints each
//! trial's result with the operator's perception figures: `cargo run --example blind_trials
//! -p teleop-experiment -- [schedule] [seed]`; `RUST_LOG=blind_operator=debug` also traces
//! what the operator sees and does, about twice a second.

use teleop_autopilot::AutopilotConfig;
use teleop_experiment::Schedule;
use teleop_experiment::blind_operator::BlindOperator;
use teleop_experiment::protocol::ProtocolConfig;
use teleop_experiment::twin_trial::run_trial;
use teleop_sim::{Twin, TwinConfig};

/// With `DUMP_MESH=DIR`: at the end of phase 2, the operator's mesh (x, y, z, variance per
/// line) and the object's true footprint pose, for tracing an estimate error offline.
struct Dumping<'a> {
    op: &'a mut BlindOperator,
    dir: Option<std::path::PathBuf>,
    dumped: bool,
}

impl teleop_experiment::twin_trial::TwinOperator for Dumping<'_> {
    fn name(&self) -> &'static str {
        self.op.name()
    }
    fn begin(
        &mut self,
        twin: &Twin,
        state: &teleop_msgs::v1::TrialState,
    ) -> Result<(), teleop_experiment::ExperimentError> {
        self.dumped = false;
        self.op.begin(twin, state)
    }
    fn command(
        &mut self,
        twin: &mut Twin,
        state: &teleop_msgs::v1::TrialState,
    ) -> Result<Option<teleop_msgs::v1::PoseEstimate>, teleop_experiment::ExperimentError> {
        if let (Some(dir), false, Some(mesh)) = (&self.dir, self.dumped, self.op.mesh())
            && state.phase == teleop_msgs::v1::TrialPhase::PickPlace as i32
        {
            self.dumped = true;
            let mut out = String::new();
            let gt = twin.ground_truth();
            let (t, r) = (gt.object_pose.translation.vector, gt.object_pose.rotation.to_rotation_matrix());
            out.push_str(&format!(
                "# truth {} {} {} {}\n",
                t.x,
                t.y,
                t.z,
                r.matrix().iter().map(|v| v.to_string()).collect::<Vec<_>>().join(" ")
            ));
            for (i, v) in mesh.vertices_m.chunks(3).enumerate() {
                out.push_str(&format!("{},{},{},{}\n", v[0], v[1], v[2], mesh.variance.get(i).copied().unwrap_or(1.0)));
            }
            let _ = std::fs::write(dir.join(format!("{}.csv", state.trial_id)), out);
        }
        self.op.command(twin, state)
    }
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    tracing_subscriber::fmt()
        .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
        .with_writer(std::io::stderr)
        .init();
    let mut args = std::env::args().skip(1);
    let schedule = args.next().unwrap_or_else(|| "quick".into());
    let seed: u64 = args.next().map_or(Ok(1), |s| s.parse())?;
    let schedule = Schedule::parse(&schedule, seed)?;
    let mut twin = Twin::new(TwinConfig::default())?;
    let mut op = BlindOperator::new(AutopilotConfig::default())?;
    let protocol = ProtocolConfig { explore_limit_s: 30.0, ..ProtocolConfig::default() };
    for trial in &schedule.trials {
        let wall = std::time::Instant::now();
        let mut last_phase = -1;
        let mut dumping = Dumping { op: &mut op, dir: std::env::var_os("DUMP_MESH").map(Into::into), dumped: false };
        let r = run_trial(&mut twin, &mut dumping, trial, &protocol, |s, t| {
            if s.phase != last_phase {
                last_phase = s.phase;
                println!("  {} phase {} at {t:.2} s", trial.trial_id(), s.phase);
            }
            true
        })?;
        println!(
            "{} success {} d {:.2} cm α {:.2}° t {:.1} s | estimate {} {:.2} cm {:.2}°{} (object moved {:.2} cm {:.2}° in phase 2) | contacts {} | {} | ik {:?} .. {:?} | stage {:?} counters {:?} | detector {:?} | wall {:.0} s",
            trial.trial_id(),
            r.success,
            r.position_error_cm,
            r.orientation_error_deg,
            r.completion_time_s,
            r.has_estimate,
            r.estimate_position_error_cm,
            r.estimate_orientation_error_deg,
            if r.estimate_yaw_from_base { " yaw from the base" } else { "" },
            r.refine_object_shift_cm,
            r.refine_object_turn_deg,
            r.contacts_at_refine_end,
            r.detail,
            op.first_ik_error,
            op.last_ik_error,
            op.pilot().stage(),
            op.counters,
            op.detector_counters(),
            wall.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
