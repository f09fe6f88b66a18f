//! The trials file of an experiment run, in the schema `teleop-analysis` reads (its
//! `TRIALS_CSV.md`): the required and optional columns of that schema, then this crate's
//! extras (seed, tilt, the operator's estimate errors, contacts, exploration time, detail,
//! operator, how far the object was moved in phase 2, and whether the estimate's yaw was the
//! start base's instead of the mesh's),
//! which the analysis keeps as extras. Rows are appended and flushed one trial at a time, so
//! an interrupted run keeps what it measured.

use std::io::Write;
use std::path::{Path, PathBuf};

use teleop_analysis::trials::{OPTIONAL, REQUIRED};
use teleop_msgs::v1;

use crate::error::ExperimentError;
use crate::schedule::ScheduledTrial;

/// Columns after the analysis schema's own.
pub const EXTRAS: [&str; 12] = [
    "seed",
    "tilt_deg",
    "explore_time_s",
    "contacts_at_refine_end",
    "has_estimate",
    "estimate_position_error_cm",
    "estimate_orientation_error_deg",
    "failure_detail",
    "operator",
    "refine_object_shift_cm",
    "refine_object_turn_deg",
    "estimate_yaw_from_base",
];

/// The header line's fields.
#[must_use]
pub fn header() -> Vec<&'static str> {
    REQUIRED.iter().chain(OPTIONAL.iter()).chain(EXTRAS.iter()).copied().collect()
}

fn failure_name(f: i32) -> &'static str {
    match v1::FailureReason::try_from(f) {
        Ok(v1::FailureReason::None) => "",
        Ok(v1::FailureReason::Toppled) => "toppled",
        Ok(v1::FailureReason::Dropped) => "dropped",
        Ok(v1::FailureReason::NotReleased) => "not_released",
        Ok(v1::FailureReason::Timeout) => "timeout",
        Ok(v1::FailureReason::Aborted) => "aborted",
        Err(_) => "unknown",
    }
}

fn num(v: f64) -> String {
    if v.is_finite() { format!("{v:.4}") } else { "NA".to_owned() }
}

/// One row, in [`header`]'s order.
#[must_use]
pub fn row(trial: &ScheduledTrial, result: &v1::TrialResult, operator: &str) -> Vec<String> {
    let metric = |v: f64| {
        // A failed trial's metrics are given when measured; the analysis ignores them.
        if result.success || v.is_finite() { num(v) } else { "NA".to_owned() }
    };
    let time = if result.success { num(result.completion_time_s) } else { "NA".to_owned() };
    let est = |v: f64| {
        if result.has_estimate { num(v) } else { "NA".to_owned() }
    };
    vec![
        trial.day.to_string(),
        trial.session.to_string(),
        trial.object.to_string(),
        trial.repetition.to_string(),
        if result.success { "1" } else { "0" }.to_owned(),
        metric(result.position_error_cm),
        metric(result.orientation_error_deg),
        time,
        trial.trial_id(),
        failure_name(result.failure).to_owned(),
        num(result.placed_dx_cm),
        num(result.placed_dy_cm),
        num(result.placed_yaw_deg),
        trial.seed.to_string(),
        num(result.tilt_deg),
        num(result.explore_time_s),
        result.contacts_at_refine_end.to_string(),
        if result.has_estimate { "1" } else { "0" }.to_owned(),
        est(result.estimate_position_error_cm),
        est(result.estimate_orientation_error_deg),
        result.detail.clone(),
        operator.to_owned(),
        num(result.refine_object_shift_cm),
        num(result.refine_object_turn_deg),
        if result.has_estimate { if result.estimate_yaw_from_base { "1" } else { "0" } } else { "NA" }.to_owned(),
    ]
}

fn line(fields: &[String]) -> String {
    let q: Vec<String> = fields.iter().map(|f| teleop_analysis::csv::quote(f)).collect();
    q.join(",") + "\n"
}

/// Appends trials to a file, one flushed row at a time.
#[derive(Debug)]
pub struct TrialsWriter {
    path: PathBuf,
    file: std::fs::File,
    rows: usize,
}

impl TrialsWriter {
    /// Creates the file (and its directory) and writes the header.
    pub fn create(path: &Path) -> Result<TrialsWriter, ExperimentError> {
        let io = |source| ExperimentError::Io { path: path.to_owned(), source };
        if let Some(dir) = path.parent() {
            std::fs::create_dir_all(dir).map_err(io)?;
        }
        let mut file = std::fs::File::create(path).map_err(io)?;
        let head: Vec<String> = header().iter().map(|s| (*s).to_owned()).collect();
        file.write_all(line(&head).as_bytes()).map_err(io)?;
        file.flush().map_err(io)?;
        Ok(TrialsWriter { path: path.to_owned(), file, rows: 0 })
    }

    pub fn append(
        &mut self,
        trial: &ScheduledTrial,
        result: &v1::TrialResult,
        operator: &str,
    ) -> Result<(), ExperimentError> {
        let io = |source| ExperimentError::Io { path: self.path.clone(), source };
        self.file.write_all(line(&row(trial, result, operator)).as_bytes()).map_err(io)?;
        self.file.flush().map_err(io)?;
        self.rows += 1;
        Ok(())
    }

    #[must_use]
    pub fn rows(&self) -> usize {
        self.rows
    }

    #[must_use]
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Reads the file back through the analysis' validation (what `teleop report` will do).
    /// A file whose trials share one day or one object is fine as a record; only the report's
    /// two-way ANOVA needs two levels of each, and it says so itself.
    pub fn validate(&self) -> Result<Option<teleop_analysis::Trials>, ExperimentError> {
        match teleop_analysis::trials::load(&self.path) {
            Ok(t) => Ok(Some(t)),
            Err(teleop_analysis::AnalysisError::OneLevel { .. }) => Ok(None),
            Err(e) => Err(e.into()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::schedule::Schedule;

    #[test]
    fn the_file_validates_with_the_analysis_schema() {
        let dir = tempfile::tempdir().expect("tempdir");
        let path = dir.path().join("run/trials.csv");
        let mut w = TrialsWriter::create(&path).expect("create");
        let s = Schedule::quick(3);
        let ok = v1::TrialResult {
            success: true,
            position_error_cm: 1.5,
            orientation_error_deg: 2.0,
            completion_time_s: 15.0,
            has_estimate: true,
            estimate_position_error_cm: 0.4,
            estimate_orientation_error_deg: 1.0,
            detail: "placed, well".into(),
            ..Default::default()
        };
        let failed = v1::TrialResult {
            success: false,
            failure: v1::FailureReason::Toppled as i32,
            position_error_cm: f64::NAN,
            detail: "up axis 90° \"off\"".into(),
            ..Default::default()
        };
        w.append(&s.trials[0], &ok, "scripted").expect("row");
        // One day only: a valid record, not yet a two-way design.
        assert!(w.validate().expect("validates").is_none());
        let mut day2 = s.trials[1].clone();
        day2.day = 2;
        w.append(&day2, &failed, "scripted").expect("row");
        assert_eq!(w.rows(), 2);
        let t = w.validate().expect("validates").expect("two days, two objects");
        assert_eq!(t.trials.len(), 2);
        assert!(t.trials[0].success && !t.trials[1].success);
        assert_eq!(t.trials[1].failure_reason.as_deref(), Some("toppled"));
        assert_eq!(t.trials[0].position_error_cm, Some(1.5));
        assert!(t.extra_columns.contains(&"estimate_position_error_cm".to_owned()));
        assert_eq!(t.trials[0].extras.get("failure_detail").map(String::as_str), Some("placed, well"));
    }
}
