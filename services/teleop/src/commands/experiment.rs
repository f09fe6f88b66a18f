//! `teleop experiment`: a schedule of the paper's trials (`paper`: 90, `quick`: one per
//! configuration, or a list such as `O1*5,O3`) on the digital twin, with a progress bar
//! (trial, phase, countdown, running success rate), one row per trial appended to
//! `runs/<time>/trials.csv` (the schema `teleop report` reads), and a per-configuration
//! summary at the end.
//!
//! The operator (`--operator`) is the sighted scripted reference by default (`scripted`: it
//! plans from the twin's true start pose, so its figures say what the twin's arm and hand
//! achieve with perfect perception), or the blind autopilot (`blind`: it perceives through the
//! fingertips, the contact detector and the GP mesh only, as the paper's operators did).

use std::path::PathBuf;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use anyhow::Context as _;
use indicatif::{ProgressBar, ProgressStyle};
use teleop_experiment::Schedule;
use teleop_experiment::blind_operator::BlindOperator;
use teleop_experiment::protocol::ProtocolConfig;
use teleop_experiment::runner::{Progress, Summary, run_schedule};
use teleop_experiment::scripted_operator::ScriptedOperator;
use teleop_experiment::twin_trial::TwinOperator;
use teleop_msgs::v1;
use teleop_sim::TwinConfig;

use crate::cli::{ExperimentArgs, OperatorArg};

/// The operator `kind` names, with the phrase the output uses for it.
pub fn operator(kind: OperatorArg) -> anyhow::Result<(Box<dyn TwinOperator + Send>, &'static str)> {
    let op: Box<dyn TwinOperator + Send> = match kind {
        OperatorArg::Scripted => Box::new(ScriptedOperator::default()),
        OperatorArg::Blind => Box::new(
            BlindOperator::new(teleop_autopilot::AutopilotConfig::default()).context("building the blind autopilot")?,
        ),
    };
    Ok((op, kind.describe()))
}

/// `runs/<UTC time>` under `root`.
pub fn run_dir(root: &std::path::Path) -> PathBuf {
    let secs = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_secs());
    let (days, rem) = (secs / 86_400, secs % 86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days as i64 + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    root.join(format!("{y:04}{m:02}{d:02}-{:02}{:02}{:02}", rem / 3600, (rem / 60) % 60, rem % 60))
}

fn phase_name(p: i32) -> &'static str {
    match v1::TrialPhase::try_from(p) {
        Ok(v1::TrialPhase::Explore) => "explore",
        Ok(v1::TrialPhase::Refine) => "refine",
        Ok(v1::TrialPhase::PickPlace) => "pick&place",
        Ok(v1::TrialPhase::Done) => "scored",
        _ => "idle",
    }
}

/// Prints the per-configuration summary.
pub fn print_summary(summary: &Summary) {
    for (o, g) in &summary.per_object {
        println!("  {o}       {}", g.line());
    }
    println!("  overall  {}", summary.overall.line());
}

pub fn run(args: ExperimentArgs) -> anyhow::Result<()> {
    let schedule = Schedule::parse(&args.schedule, args.seed)?;
    let dir = match &args.out {
        Some(d) => d.clone(),
        None => run_dir(&PathBuf::from("runs")),
    };
    let csv = dir.join("trials.csv");
    let protocol = ProtocolConfig::default();
    let (mut operator, who) = operator(args.operator)?;
    println!(
        "teleop experiment: schedule '{}' ({} trials) on the twin, operator: {who}",
        schedule.name,
        schedule.len()
    );
    println!("  trials    {}", csv.display());
    let bar = ProgressBar::new(schedule.len() as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:30} {pos}/{len} {msg} [{elapsed_precise}]")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    if args.no_progress {
        bar.set_draw_target(indicatif::ProgressDrawTarget::hidden());
    }
    bar.enable_steady_tick(Duration::from_millis(250));
    let mut ok = 0usize;
    let mut done = 0usize;
    let summary = run_schedule(&schedule, operator.as_mut(), &protocol, TwinConfig::default(), &csv, |p| {
        match p {
            Progress::State(t, s, _) => bar.set_message(format!(
                "{} {} {:.0} s left | success {ok}/{done}",
                t.trial_id(),
                phase_name(s.phase),
                s.phase_remaining_s
            )),
            Progress::Finished(t, r, _) => {
                done += 1;
                ok += usize::from(r.success);
                bar.inc(1);
                // A hidden bar (--no-progress, or no terminal) prints nothing of its own.
                let say = |line: String| if bar.is_hidden() { println!("{line}") } else { bar.println(line) };
                say(format!(
                    "  {} {}",
                    t.trial_id(),
                    if r.success {
                        format!(
                            "placed: d {:.2} cm, α {:.2}°, {:.1} s",
                            r.position_error_cm, r.orientation_error_deg, r.completion_time_s
                        )
                    } else {
                        format!("failed: {}", r.detail)
                    }
                ));
            }
        }
        true
    })
    .with_context(|| format!("running the schedule into {}", csv.display()))?;
    bar.finish_and_clear();
    println!("teleop experiment: {done} trials written to {}", csv.display());
    print_summary(&summary);
    println!("  report    teleop report --trials {} --out {}", csv.display(), dir.join("report").display());
    Ok(())
}

/// The one trial `teleop demo` runs beside the two sites: the twin stepped on its own thread,
/// paced at `speed` × real time (0: as fast as it goes), the trial state published on the
/// follower bus (the VR page shows the countdowns and the target), the scores printed and
/// written to `runs/<time>/trials.csv` when it ends. Stops early when `shutdown` triggers;
/// triggers it when the trial is over if `exit_after`.
pub async fn spawn_demo_trial(
    object: teleop_sim::ObjectConfig,
    operator_kind: OperatorArg,
    speed: f64,
    follower: &teleop_bus::Bus,
    shutdown: teleop_bus::Shutdown,
    exit_after: bool,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    let publisher = follower
        .publisher(&teleop_bus::keys::TRIAL_STATE, teleop_experiment::service::SERVICE)
        .await
        .context("declaring the trial state publisher")?;
    let mut schedule = Schedule::custom(&object.to_string(), 1)?;
    for t in &mut schedule.trials {
        t.seed = SystemTime::now().duration_since(UNIX_EPOCH).map_or(1, |d| d.as_secs());
    }
    let csv = run_dir(&PathBuf::from("runs")).join("trials.csv");
    let (mut operator, who) = operator(operator_kind)?;
    let thread = std::thread::Builder::new().name("demo-trial".into()).spawn(move || {
        let start = std::time::Instant::now();
        let mut sim_start: Option<f64> = None;
        let result =
            run_schedule(&schedule, operator.as_mut(), &ProtocolConfig::default(), TwinConfig::default(), &csv, |p| {
                if let Progress::State(_, s, twin_s) = p {
                    let mut s = s.clone();
                    if let Err(e) = publisher.put_blocking(&mut s) {
                        tracing::debug!(error = %e, "trial state not published");
                    }
                    if speed > 0.0 {
                        let t0 = *sim_start.get_or_insert(twin_s);
                        let due = Duration::from_secs_f64(((twin_s - t0) / speed).max(0.0));
                        let now = start.elapsed();
                        if due > now {
                            std::thread::sleep(due - now);
                        }
                    }
                }
                !shutdown.is_triggered()
            });
        match result {
            Ok(summary) if summary.overall.trials > 0 && !shutdown.is_triggered() => {
                println!("teleop demo: trial {object} scored (operator: {who})");
                print_summary(&summary);
                println!("  trials    {}", csv.display());
            }
            Ok(_) => println!("teleop demo: the trial was stopped before it ended"),
            Err(e) => println!("teleop demo: the trial failed to run: {e:#}"),
        }
        if exit_after {
            shutdown.trigger();
        }
    })?;
    Ok(thread)
}
