//! Runs a schedule of trials on an in-process twin with an operator, appending each result to
//! the trials file as it comes, and summarises what it measured per configuration (success
//! rate, mean position and orientation error over successful trials, median completion time,
//! the operator's estimate accuracy).

use std::path::Path;

use teleop_msgs::v1;
use teleop_sim::{ObjectConfig, Twin, TwinConfig};

use crate::error::ExperimentError;
use crate::protocol::ProtocolConfig;
use crate::schedule::{Schedule, ScheduledTrial};
use crate::trials_csv::TrialsWriter;
use crate::twin_trial::{TwinOperator, run_trial};

/// What a progress display is told.
#[derive(Debug, Clone)]
pub enum Progress<'a> {
    /// A trial's state changed (phase, countdown), at this time of the twin (s).
    State(&'a ScheduledTrial, &'a v1::TrialState, f64),
    /// A trial finished.
    Finished(&'a ScheduledTrial, &'a v1::TrialResult, &'a Summary),
}

/// Figures of one group of trials.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Group {
    pub trials: usize,
    pub successes: usize,
    pub position_errors_cm: Vec<f64>,
    pub orientation_errors_deg: Vec<f64>,
    pub times_s: Vec<f64>,
    pub estimates: usize,
    /// Estimates within 1 cm and 5° of the truth at the end of phase 2.
    pub estimates_good: usize,
    /// Of those, the ones whose yaw was the mesh's (not the start base's stand-in).
    pub estimates_good_from_mesh: usize,
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

fn median(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let n = s.len();
    Some(if n % 2 == 1 { s[n / 2] } else { 0.5 * (s[n / 2 - 1] + s[n / 2]) })
}

impl Group {
    fn add(&mut self, r: &v1::TrialResult) {
        self.trials += 1;
        if r.success {
            self.successes += 1;
            self.position_errors_cm.push(r.position_error_cm);
            self.orientation_errors_deg.push(r.orientation_error_deg);
            self.times_s.push(r.completion_time_s);
        }
        if r.has_estimate {
            self.estimates += 1;
            if r.estimate_position_error_cm <= 1.0 && r.estimate_orientation_error_deg <= 5.0 {
                self.estimates_good += 1;
                if !r.estimate_yaw_from_base {
                    self.estimates_good_from_mesh += 1;
                }
            }
        }
    }

    #[must_use]
    pub fn success_rate(&self) -> f64 {
        if self.trials == 0 { 0.0 } else { self.successes as f64 / self.trials as f64 }
    }

    #[must_use]
    pub fn mean_position_error_cm(&self) -> Option<f64> {
        mean(&self.position_errors_cm)
    }

    #[must_use]
    pub fn mean_orientation_error_deg(&self) -> Option<f64> {
        mean(&self.orientation_errors_deg)
    }

    #[must_use]
    pub fn median_time_s(&self) -> Option<f64> {
        median(&self.times_s)
    }

    /// One line: `9/10 placed (90%), d 1.20 cm, α 2.3°, median 12.1 s`.
    #[must_use]
    pub fn line(&self) -> String {
        let f = |v: Option<f64>, unit: &str| v.map_or("–".to_owned(), |x| format!("{x:.2}{unit}"));
        let mut s = format!(
            "{}/{} placed ({:.0}%), mean d {}, mean α {}, median time {}",
            self.successes,
            self.trials,
            100.0 * self.success_rate(),
            f(self.mean_position_error_cm(), " cm"),
            f(self.mean_orientation_error_deg(), "°"),
            f(self.median_time_s(), " s"),
        );
        if self.estimates > 0 {
            s += &format!(
                ", estimate within 1 cm/5° in {}/{} ({} with the mesh's own yaw)",
                self.estimates_good, self.estimates, self.estimates_good_from_mesh
            );
        } else {
            s += ", no pose estimates";
        }
        s
    }
}

/// Per configuration and overall.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Summary {
    pub overall: Group,
    pub per_object: Vec<(ObjectConfig, Group)>,
}

impl Summary {
    pub fn add(&mut self, object: ObjectConfig, r: &v1::TrialResult) {
        self.overall.add(r);
        if let Some((_, g)) = self.per_object.iter_mut().find(|(o, _)| *o == object) {
            g.add(r);
        } else {
            let mut g = Group::default();
            g.add(r);
            self.per_object.push((object, g));
            self.per_object.sort_by_key(|(o, _)| *o as u8);
        }
    }
}

/// Runs `schedule` on a fresh twin; rows go to `trials_csv` as they finish.
pub fn run_schedule(
    schedule: &Schedule,
    operator: &mut dyn TwinOperator,
    protocol: &ProtocolConfig,
    twin_config: TwinConfig,
    trials_csv: &Path,
    mut progress: impl FnMut(Progress<'_>) -> bool,
) -> Result<Summary, ExperimentError> {
    let mut twin = Twin::new(twin_config)?;
    let mut writer = TrialsWriter::create(trials_csv)?;
    let mut summary = Summary::default();
    for trial in &schedule.trials {
        let mut go_on = true;
        let result = run_trial(&mut twin, operator, trial, protocol, |s, t| {
            go_on = progress(Progress::State(trial, s, t));
            go_on
        })?;
        writer.append(trial, &result, operator.name())?;
        summary.add(trial.object, &result);
        if !progress(Progress::Finished(trial, &result, &summary)) || !go_on {
            break;
        }
    }
    writer.validate()?;
    Ok(summary)
}
