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
        let r = run_trial(&mut twin, &mut op, trial, &protocol, |s, t| {
            if s.phase != last_phase {
                last_phase = s.phase;
                println!("  {} phase {} at {t:.2} s", trial.trial_id(), s.phase);
            }
            true
        })?;
        println!(
            "{} success {} d {:.2} cm α {:.2}° t {:.1} s | estimate {} {:.2} cm {:.2}° | contacts {} | {} | ik {:?} .. {:?} | stage {:?} counters {:?} | detector {:?} | wall {:.0} s",
            trial.trial_id(),
            r.success,
            r.position_error_cm,
            r.orientation_error_deg,
            r.completion_time_s,
            r.has_estimate,
            r.estimate_position_error_cm,
            r.estimate_orientation_error_deg,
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
