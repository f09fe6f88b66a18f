//! Table II of the paper: the two-way ANOVA of each dependent variable. Error metrics over
//! the successful trials; failures (1 = failed, 0 = succeeded) over all trials.

use crate::{
    anova::{AnovaTable, AnovaUnavailable, two_way},
    trials::{Trial, Trials},
};

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variable {
    PositionError,
    OrientationError,
    CompletionTime,
    Failures,
}

impl Variable {
    pub const ALL: [Variable; 4] =
        [Variable::PositionError, Variable::OrientationError, Variable::CompletionTime, Variable::Failures];

    /// As the paper's table names it.
    #[must_use]
    pub const fn label(self) -> &'static str {
        match self {
            Variable::PositionError => "Position Error",
            Variable::OrientationError => "Orientation Error",
            Variable::CompletionTime => "Completion Time",
            Variable::Failures => "Failures",
        }
    }

    /// The CSV column it comes from (`failures` is 1 − `success`).
    #[must_use]
    pub const fn column(self) -> &'static str {
        match self {
            Variable::PositionError => "position_error_cm",
            Variable::OrientationError => "orientation_error_deg",
            Variable::CompletionTime => "completion_time_s",
            Variable::Failures => "failures",
        }
    }

    /// The observation of one trial, or `None` if the trial does not enter this ANOVA.
    #[must_use]
    pub fn value(self, t: &Trial) -> Option<f64> {
        match self {
            Variable::PositionError => t.success.then_some(t.position_error_cm).flatten(),
            Variable::OrientationError => t.success.then_some(t.orientation_error_deg).flatten(),
            Variable::CompletionTime => t.success.then_some(t.completion_time_s).flatten(),
            Variable::Failures => Some(if t.success { 0.0 } else { 1.0 }),
        }
    }
}

#[derive(Debug, Clone, PartialEq)]
pub struct VariableAnova {
    pub variable: Variable,
    pub result: Result<AnovaTable, AnovaUnavailable>,
}

/// One ANOVA per variable, in the paper's order.
#[must_use]
pub fn table2(trials: &Trials) -> Vec<VariableAnova> {
    Variable::ALL
        .iter()
        .map(|&variable| {
            let rows: Vec<(&Trial, f64)> =
                trials.trials.iter().filter_map(|t| variable.value(t).map(|v| (t, v))).collect();
            let objects: Vec<_> = rows.iter().map(|(t, _)| t.object).collect();
            let days: Vec<_> = rows.iter().map(|(t, _)| t.day).collect();
            let y: Vec<f64> = rows.iter().map(|(_, v)| *v).collect();
            VariableAnova { variable, result: two_way(&objects, &days, &y) }
        })
        .collect()
}
