//! Table I of the paper: per object and day, and per object overall, the mean and standard
//! deviation of the three error metrics over the *successful* trials, and the failures as
//! k/n over all trials. Standard deviations are sample ones (n − 1), as pandas and the
//! paper's tables give them.

use crate::trials::{Object, Trial, Trials};

/// Mean and sample standard deviation; NaN where undefined (no value; one value for std).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Stat {
    pub n: usize,
    pub mean: f64,
    pub std: f64,
}

#[must_use]
pub fn mean_std(values: &[f64]) -> Stat {
    let n = values.len();
    if n == 0 {
        return Stat { n, mean: f64::NAN, std: f64::NAN };
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let std =
        if n < 2 { f64::NAN } else { (values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1) as f64).sqrt() };
    Stat { n, mean, std }
}

/// The figures of one group of trials.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    /// `None`: every object.
    pub object: Option<Object>,
    /// `None`: every day (the "Overall" column).
    pub day: Option<u32>,
    /// `Some` for per-session groups (Fig. 5).
    pub session: Option<u32>,
    pub trials: usize,
    pub failures: usize,
    pub position_cm: Stat,
    pub orientation_deg: Stat,
    pub time_s: Stat,
}

impl Group {
    fn of<'a>(
        object: Option<Object>,
        day: Option<u32>,
        session: Option<u32>,
        trials: impl Iterator<Item = &'a Trial>,
    ) -> Self {
        let trials: Vec<&Trial> = trials.collect();
        let ok: Vec<&&Trial> = trials.iter().filter(|t| t.success).collect();
        let values = |f: fn(&Trial) -> Option<f64>| ok.iter().filter_map(|t| f(t)).collect::<Vec<f64>>();
        Self {
            object,
            day,
            session,
            trials: trials.len(),
            failures: trials.iter().filter(|t| !t.success).count(),
            position_cm: mean_std(&values(|t| t.position_error_cm)),
            orientation_deg: mean_std(&values(|t| t.orientation_error_deg)),
            time_s: mean_std(&values(|t| t.completion_time_s)),
        }
    }

    /// "3/15".
    #[must_use]
    pub fn failures_k_of_n(&self) -> String {
        format!("{}/{}", self.failures, self.trials)
    }
}

/// Table I: for every object present (and for all objects together), one group per day and
/// one overall.
#[derive(Debug, Clone, PartialEq)]
pub struct Table1 {
    pub days: Vec<u32>,
    pub groups: Vec<Group>,
}

impl Table1 {
    #[must_use]
    pub fn group(&self, object: Option<Object>, day: Option<u32>) -> Option<&Group> {
        self.groups.iter().find(|g| g.object == object && g.day == day)
    }
}

#[must_use]
pub fn table1(trials: &Trials) -> Table1 {
    let days = trials.days();
    let mut groups = Vec::new();
    let objects: Vec<Option<Object>> = trials.objects().into_iter().map(Some).chain([None]).collect();
    for object in objects {
        let of_object = |t: &&Trial| object.is_none_or(|o| t.object == o);
        for &day in &days {
            groups.push(Group::of(
                object,
                Some(day),
                None,
                trials.trials.iter().filter(of_object).filter(|t| t.day == day),
            ));
        }
        groups.push(Group::of(object, None, None, trials.trials.iter().filter(of_object)));
    }
    Table1 { days, groups }
}

/// Per object, one group per session (day, session), in order: the bars of Fig. 5.
#[must_use]
pub fn per_session(trials: &Trials, object: Object) -> Vec<Group> {
    trials
        .sessions()
        .into_iter()
        .map(|(day, session)| {
            Group::of(
                Some(object),
                Some(day),
                Some(session),
                trials.trials.iter().filter(|t| t.object == object && t.day == day && t.session == session),
            )
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sample_std_and_undefined_cases() {
        let s = mean_std(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]);
        assert!((s.mean - 5.0).abs() < 1e-15);
        assert!((s.std - (32.0_f64 / 7.0).sqrt()).abs() < 1e-15);
        assert!(mean_std(&[1.0]).std.is_nan());
        assert!(mean_std(&[]).mean.is_nan());
    }

    #[test]
    fn failures_are_counted_over_all_trials_errors_over_successes() {
        let text = "day,session,object,repetition,success,position_error_cm,orientation_error_deg,completion_time_s\n\
                    1,1,O1,1,1,2,4,10\n1,1,O1,2,1,4,6,12\n1,1,O1,3,0,99,99,99\n2,2,O1,1,1,1,1,1\n2,2,O2,1,0,,,\n1,1,O2,1,1,3,3,3\n";
        let trials = crate::trials::parse(text).expect("valid");
        let t = table1(&trials);
        let g = t.group(Some(Object::O1), Some(1)).expect("O1 day 1");
        assert_eq!(g.failures_k_of_n(), "1/3");
        assert!((g.position_cm.mean - 3.0).abs() < 1e-15, "the failure's 99 is excluded");
        let all = t.group(Some(Object::O1), None).expect("O1 overall");
        assert_eq!(all.failures_k_of_n(), "1/4");
        assert_eq!(all.position_cm.n, 3);
        assert_eq!(t.group(None, None).expect("everything").failures_k_of_n(), "2/6");
        let s = per_session(&trials, Object::O2);
        assert_eq!(s.len(), 2);
        assert_eq!(s[1].failures, 1);
    }
}
