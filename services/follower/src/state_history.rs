//! A short, time-stamped history of joint states, and the state at any instant inside it.
//!
//! A sensor reading is placed with the posture of the robot at the reading's time, not with
//! the newest posture: on a loaded host the reading may be processed tens of milliseconds
//! after it was taken, and a closing finger moves centimetres in that time. The history keeps
//! the states of the last `window` (by their source time stamps) and interpolates linearly
//! between the two samples around the requested instant. It never extrapolates: an instant
//! before the oldest sample, after the newest one, or between two samples too far apart has
//! no answer, and the caller decides whether to wait or drop.

use std::collections::VecDeque;

/// Why a state was not added.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PushError {
    #[error("{got} joints, expected {want}")]
    WrongLength { got: usize, want: usize },
    #[error("a joint value is not finite")]
    NotFinite,
    #[error("no time stamp")]
    Unstamped,
    /// Older than the newest sample kept (the stream went backwards in time).
    #[error("stamp {behind_ns} ns before the newest state")]
    OutOfOrder { behind_ns: i64 },
}

/// Why there is no state at an instant.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum LookupError {
    #[error("no state yet")]
    Empty,
    /// The instant is before the oldest state kept.
    #[error("{behind_ns} ns before the oldest state kept")]
    TooOld { behind_ns: i64 },
    /// The instant is after the newest state (it may still arrive).
    #[error("{ahead_ns} ns after the newest state")]
    NotYet { ahead_ns: i64 },
    /// The two states around the instant are too far apart to interpolate.
    #[error("the states around it are {gap_ns} ns apart")]
    Gap { gap_ns: i64 },
}

#[derive(Debug, Clone)]
struct Sample {
    stamp_ns: i64,
    q: Vec<f64>,
}

/// Joint states of one mechanism (`dofs` values each) over the last `window_ns`.
#[derive(Debug, Clone)]
pub struct StateHistory {
    dofs: usize,
    window_ns: i64,
    max_gap_ns: i64,
    samples: VecDeque<Sample>,
}

impl StateHistory {
    /// Keeps `window_ns` of states; refuses to interpolate across gaps longer than `max_gap_ns`.
    #[must_use]
    pub fn new(dofs: usize, window_ns: i64, max_gap_ns: i64) -> Self {
        Self { dofs, window_ns: window_ns.max(0), max_gap_ns: max_gap_ns.max(0), samples: VecDeque::new() }
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Time stamps of the oldest and newest states kept.
    #[must_use]
    pub fn span_ns(&self) -> Option<(i64, i64)> {
        Some((self.samples.front()?.stamp_ns, self.samples.back()?.stamp_ns))
    }

    pub fn clear(&mut self) {
        self.samples.clear();
    }

    /// Adds the state measured at `stamp_ns`. Returns `Ok(false)` for a repeat of the newest
    /// state's stamp (a state republished unchanged), which is not stored again.
    pub fn push(&mut self, stamp_ns: i64, q: &[f64]) -> Result<bool, PushError> {
        if q.len() != self.dofs {
            return Err(PushError::WrongLength { got: q.len(), want: self.dofs });
        }
        if stamp_ns <= 0 {
            return Err(PushError::Unstamped);
        }
        if !q.iter().all(|v| v.is_finite()) {
            return Err(PushError::NotFinite);
        }
        if let Some(newest) = self.samples.back() {
            if stamp_ns == newest.stamp_ns {
                return Ok(false);
            }
            if stamp_ns < newest.stamp_ns {
                return Err(PushError::OutOfOrder { behind_ns: newest.stamp_ns - stamp_ns });
            }
        }
        // Reuse the buffer of a sample that falls out of the window.
        let horizon = stamp_ns.saturating_sub(self.window_ns);
        let mut recycled = None;
        while self.samples.len() > 1 && self.samples.front().is_some_and(|s| s.stamp_ns < horizon) {
            recycled = self.samples.pop_front();
        }
        let sample = match recycled {
            Some(mut s) => {
                s.stamp_ns = stamp_ns;
                s.q.copy_from_slice(q);
                s
            }
            None => Sample { stamp_ns, q: q.to_vec() },
        };
        self.samples.push_back(sample);
        Ok(true)
    }

    /// The state at `t_ns`, interpolated linearly between the samples around it, into `out`
    /// (`dofs` values).
    pub fn at(&self, t_ns: i64, out: &mut [f64]) -> Result<(), LookupError> {
        let (Some(oldest), Some(newest)) = (self.samples.front(), self.samples.back()) else {
            return Err(LookupError::Empty);
        };
        if t_ns < oldest.stamp_ns {
            return Err(LookupError::TooOld { behind_ns: oldest.stamp_ns - t_ns });
        }
        if t_ns > newest.stamp_ns {
            return Err(LookupError::NotYet { ahead_ns: t_ns - newest.stamp_ns });
        }
        // First sample at or after t: exists, since t ≤ newest.
        let i = self.samples.partition_point(|s| s.stamp_ns < t_ns);
        let after = &self.samples[i];
        if after.stamp_ns == t_ns || i == 0 {
            out.copy_from_slice(&after.q);
            return Ok(());
        }
        let before = &self.samples[i - 1];
        let gap_ns = after.stamp_ns - before.stamp_ns;
        if gap_ns > self.max_gap_ns {
            return Err(LookupError::Gap { gap_ns });
        }
        #[allow(clippy::cast_precision_loss)]
        let u = (t_ns - before.stamp_ns) as f64 / gap_ns as f64;
        for ((o, a), b) in out.iter_mut().zip(&before.q).zip(&after.q) {
            *o = a + u * (b - a);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;

    #[test]
    fn interpolates_between_the_samples_around_the_instant() {
        let mut h = StateHistory::new(2, 1000 * MS, 50 * MS);
        assert_eq!(h.at(5 * MS, &mut [0.0; 2]), Err(LookupError::Empty));
        h.push(10 * MS, &[0.0, 1.0]).expect("push");
        h.push(20 * MS, &[1.0, -1.0]).expect("push");
        h.push(30 * MS, &[3.0, -1.0]).expect("push");
        let mut q = [0.0; 2];
        h.at(12 * MS, &mut q).expect("inside");
        assert!((q[0] - 0.2).abs() < 1e-12 && (q[1] - 0.6).abs() < 1e-12, "{q:?}");
        h.at(25 * MS, &mut q).expect("inside");
        assert!((q[0] - 2.0).abs() < 1e-12 && (q[1] + 1.0).abs() < 1e-12, "{q:?}");
        // On a sample, and at both ends: that sample exactly.
        for (t, want) in [(10, [0.0, 1.0]), (20, [1.0, -1.0]), (30, [3.0, -1.0])] {
            h.at(t * MS, &mut q).expect("on a sample");
            assert_eq!(q, want);
        }
        // Never extrapolated.
        assert_eq!(h.at(9 * MS, &mut q), Err(LookupError::TooOld { behind_ns: MS }));
        assert_eq!(h.at(31 * MS, &mut q), Err(LookupError::NotYet { ahead_ns: MS }));
    }

    #[test]
    fn the_window_forgets_old_states_and_gaps_are_not_bridged() {
        let mut h = StateHistory::new(1, 100 * MS, 40 * MS);
        for k in 1..=30 {
            h.push(k * 10 * MS, &[f64::from(u8::try_from(k).expect("small"))]).expect("push");
        }
        // 100 ms kept behind the newest (300 ms).
        assert_eq!(h.span_ns(), Some((200 * MS, 300 * MS)));
        let mut q = [0.0];
        assert!(matches!(h.at(150 * MS, &mut q), Err(LookupError::TooOld { .. })));
        h.at(255 * MS, &mut q).expect("inside");
        assert!((q[0] - 25.5).abs() < 1e-12);
        // A 100 ms silence: the instants inside it have no state.
        h.push(400 * MS, &[40.0]).expect("push");
        assert_eq!(h.at(350 * MS, &mut q), Err(LookupError::Gap { gap_ns: 100 * MS }));
        h.at(400 * MS, &mut q).expect("on the sample after the gap");
        assert_eq!(q, [40.0]);
    }

    #[test]
    fn bad_states_are_refused_and_repeats_ignored() {
        let mut h = StateHistory::new(2, 1000 * MS, 50 * MS);
        assert_eq!(h.push(MS, &[0.0]), Err(PushError::WrongLength { got: 1, want: 2 }));
        assert_eq!(h.push(0, &[0.0, 0.0]), Err(PushError::Unstamped));
        assert_eq!(h.push(MS, &[f64::NAN, 0.0]), Err(PushError::NotFinite));
        assert_eq!(h.push(10 * MS, &[0.0, 0.0]), Ok(true));
        assert_eq!(h.push(10 * MS, &[5.0, 5.0]), Ok(false), "a republished state is not stored twice");
        assert_eq!(h.push(5 * MS, &[0.0, 0.0]), Err(PushError::OutOfOrder { behind_ns: 5 * MS }));
        assert_eq!(h.len(), 1);
        let mut q = [9.0; 2];
        h.at(10 * MS, &mut q).expect("the first one stays");
        assert_eq!(q, [0.0, 0.0]);
    }
}
