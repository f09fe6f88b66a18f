//! Which file a message belongs to: the trial state stream says which trial runs.
//!
//! A new trial id starts a new file; an empty id (no trial, between trials) is a "run"
//! segment. The trial state message that names the new trial is the first message of its
//! file, so every trial file opens with the state that describes it.

use std::collections::BTreeMap;

use prost::Message as _;
use teleop_msgs::v1;

/// What to do with the message about to be written.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Segment {
    /// Keep writing to the current file.
    Same,
    /// Close the current file and open one for this trial id (`None`: outside trials).
    Start(Option<String>),
}

/// Follows the trial state stream.
#[derive(Debug, Default)]
pub struct TrialTracker {
    current: Option<String>,
    last_state: Option<v1::TrialState>,
}

impl TrialTracker {
    /// Feeds one trial state payload. Undecodable ones change nothing (they are rejected
    /// from recording by the header check anyway).
    pub fn observe(&mut self, payload: &[u8]) -> Segment {
        let Ok(state) = v1::TrialState::decode(payload) else {
            return Segment::Same;
        };
        let id = Some(state.trial_id.clone()).filter(|s| !s.is_empty());
        let segment = if id == self.current { Segment::Same } else { Segment::Start(id.clone()) };
        self.current = id;
        self.last_state = Some(state);
        segment
    }

    #[must_use]
    pub fn current(&self) -> Option<&str> {
        self.current.as_deref()
    }

    /// The newest state of the current trial (its result, once scored).
    #[must_use]
    pub fn last_state(&self) -> Option<&v1::TrialState> {
        self.last_state.as_ref().filter(|s| Some(s.trial_id.as_str()) == self.current.as_deref())
    }
}

fn object_name(object: i32) -> String {
    match v1::ObjectConfig::try_from(object) {
        Ok(v1::ObjectConfig::O1) => "O1".into(),
        Ok(v1::ObjectConfig::O2) => "O2".into(),
        Ok(v1::ObjectConfig::O3) => "O3".into(),
        _ => "unspecified".into(),
    }
}

/// The `trial` metadata record of a trial's file.
#[must_use]
pub fn trial_metadata(state: &v1::TrialState) -> BTreeMap<String, String> {
    let mut m = BTreeMap::new();
    m.insert("trial_id".into(), state.trial_id.clone());
    m.insert("day".into(), state.day.to_string());
    m.insert("session".into(), state.session.to_string());
    m.insert("repetition".into(), state.repetition.to_string());
    m.insert("object".into(), object_name(state.object));
    m.insert("index".into(), state.index.to_string());
    m.insert("total".into(), state.total.to_string());
    m.insert(
        "phase_at_start".into(),
        v1::TrialPhase::try_from(state.phase)
            .map(|p| p.as_str_name().to_owned())
            .unwrap_or_else(|_| state.phase.to_string()),
    );
    m
}

/// The `trial_result` metadata record, written when the file closes, if the trial was scored.
#[must_use]
pub fn result_metadata(state: &v1::TrialState) -> Option<BTreeMap<String, String>> {
    let result = state.result.as_ref()?;
    let mut m = BTreeMap::new();
    m.insert("trial_id".into(), state.trial_id.clone());
    m.insert("success".into(), result.success.to_string());
    m.insert("position_error_cm".into(), result.position_error_cm.to_string());
    m.insert("orientation_error_deg".into(), result.orientation_error_deg.to_string());
    m.insert("completion_time_s".into(), result.completion_time_s.to_string());
    m.insert(
        "failure".into(),
        v1::FailureReason::try_from(result.failure)
            .map(|f| f.as_str_name().to_owned())
            .unwrap_or_else(|_| result.failure.to_string()),
    );
    m.insert(
        "final_phase".into(),
        v1::TrialPhase::try_from(state.phase)
            .map(|p| p.as_str_name().to_owned())
            .unwrap_or_else(|_| state.phase.to_string()),
    );
    Some(m)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(id: &str, phase: v1::TrialPhase) -> Vec<u8> {
        v1::TrialState { trial_id: id.into(), phase: phase as i32, day: 1, ..Default::default() }.encode_to_vec()
    }

    #[test]
    fn new_ids_start_segments() {
        let mut t = TrialTracker::default();
        assert_eq!(t.observe(&state("", v1::TrialPhase::Idle)), Segment::Same, "no trial yet: stay in the run file");
        assert_eq!(t.observe(&state("t1", v1::TrialPhase::Explore)), Segment::Start(Some("t1".into())));
        assert_eq!(t.observe(&state("t1", v1::TrialPhase::Refine)), Segment::Same);
        assert_eq!(t.current(), Some("t1"));
        assert_eq!(t.observe(&state("t2", v1::TrialPhase::Explore)), Segment::Start(Some("t2".into())));
        assert_eq!(t.observe(&state("", v1::TrialPhase::Idle)), Segment::Start(None));
        assert_eq!(t.observe(b"\xff\xff garbage"), Segment::Same);
        assert!(t.last_state().is_none(), "outside trials there is no trial state");
    }

    #[test]
    fn metadata_of_a_scored_trial() {
        let s = v1::TrialState {
            trial_id: "d2-s1-O3-r4".into(),
            object: v1::ObjectConfig::O3 as i32,
            phase: v1::TrialPhase::Done as i32,
            result: Some(v1::TrialResult { success: true, position_error_cm: 2.5, ..Default::default() }),
            ..Default::default()
        };
        assert_eq!(trial_metadata(&s).get("object").map(String::as_str), Some("O3"));
        let r = result_metadata(&s).expect("scored");
        assert_eq!(r.get("position_error_cm").map(String::as_str), Some("2.5"));
        assert_eq!(r.get("final_phase").map(String::as_str), Some("TRIAL_PHASE_DONE"));
    }
}
