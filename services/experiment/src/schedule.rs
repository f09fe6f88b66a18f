//! Which trials an experiment runs, in which order. The paper's protocol: three
//! configurations × five consecutive repetitions per session, three sessions a day, two days
//! (90 trials), and "in each session, the user encountered the three object configurations in
//! different successions": the six sessions use the six orders of (O1, O2, O3), each once, in
//! a seeded sequence.

use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use teleop_sim::ObjectConfig;

use crate::error::ExperimentError;

/// One trial of a schedule.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScheduledTrial {
    /// 1-based position in the schedule, and the schedule's length.
    pub index: u32,
    pub total: u32,
    pub day: u32,
    pub session: u32,
    pub repetition: u32,
    pub object: ObjectConfig,
    /// Seed of the scene reset (the twin's start jitter).
    pub seed: u64,
}

impl ScheduledTrial {
    /// The trial's id, as in the trials file and the recordings' names.
    #[must_use]
    pub fn trial_id(&self) -> String {
        format!("d{}s{}-{}-r{}", self.day, self.session, self.object, self.repetition)
    }
}

/// A list of trials.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schedule {
    pub name: String,
    pub trials: Vec<ScheduledTrial>,
}

/// The six orders of the three configurations.
const ORDERS: [[ObjectConfig; 3]; 6] = {
    use ObjectConfig::{O1, O2, O3};
    [[O1, O2, O3], [O1, O3, O2], [O2, O1, O3], [O2, O3, O1], [O3, O1, O2], [O3, O2, O1]]
};

fn finish(name: &str, blocks: Vec<(u32, u32, ObjectConfig, u32)>, seed: u64) -> Schedule {
    // blocks: (day, session, object, repetitions)
    let total: u32 = blocks.iter().map(|b| b.3).sum();
    let mut trials = Vec::new();
    let mut index = 0;
    for (day, session, object, reps) in blocks {
        for repetition in 1..=reps {
            index += 1;
            trials.push(ScheduledTrial {
                index,
                total,
                day,
                session,
                repetition,
                object,
                seed: seed.wrapping_add(u64::from(index)),
            });
        }
    }
    Schedule { name: name.to_owned(), trials }
}

impl Schedule {
    /// The paper's 90 trials: 2 days × 3 sessions × 3 configurations × 5 repetitions.
    #[must_use]
    pub fn paper(seed: u64) -> Schedule {
        Self::sessions("paper", 2, 3, 5, seed)
    }

    /// `days` × `sessions_per_day` sessions of `repetitions` consecutive trials per
    /// configuration, the configurations' order different in every session (the six orders
    /// each once before any repeats).
    #[must_use]
    pub fn sessions(name: &str, days: u32, sessions_per_day: u32, repetitions: u32, seed: u64) -> Schedule {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut orders: Vec<[ObjectConfig; 3]> = Vec::new();
        let mut blocks = Vec::new();
        for day in 1..=days {
            for session in 1..=sessions_per_day {
                if orders.is_empty() {
                    orders = ORDERS.to_vec();
                    orders.shuffle(&mut rng);
                }
                let order = orders.pop().unwrap_or(ORDERS[0]);
                for object in order {
                    blocks.push((day, session, object, repetitions));
                }
            }
        }
        finish(name, blocks, seed)
    }

    /// One trial per configuration.
    #[must_use]
    pub fn quick(seed: u64) -> Schedule {
        let blocks = ObjectConfig::ALL.iter().map(|&o| (1, 1, o, 1)).collect();
        finish("quick", blocks, seed)
    }

    /// A custom list, e.g. `O1,O3,O2` or `O2*5,O1*2`: one session of consecutive blocks.
    pub fn custom(list: &str, seed: u64) -> Result<Schedule, ExperimentError> {
        let mut blocks: Vec<(u32, u32, ObjectConfig, u32)> = Vec::new();
        for item in list.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (obj, reps) = match item.split_once(['*', 'x']) {
                Some((o, n)) => {
                    let n: u32 = n.trim().parse().map_err(|_| ExperimentError::Invalid {
                        what: "schedule",
                        reason: format!("'{item}': repetitions must be a whole number"),
                    })?;
                    (o, n)
                }
                None => (item, 1),
            };
            if reps == 0 || reps > 1000 {
                return Err(ExperimentError::Invalid {
                    what: "schedule",
                    reason: format!("'{item}': repetitions must be 1–1000"),
                });
            }
            let object: ObjectConfig =
                obj.trim().parse().map_err(|_| ExperimentError::UnknownSchedule(list.to_owned()))?;
            // Repetitions count per configuration, across blocks of the same one.
            blocks.push((1, 1, object, reps));
        }
        if blocks.is_empty() {
            return Err(ExperimentError::UnknownSchedule(list.to_owned()));
        }
        let mut s = finish("custom", blocks, seed);
        let mut seen = std::collections::HashMap::new();
        for t in &mut s.trials {
            let n = seen.entry(t.object).or_insert(0);
            *n += 1;
            t.repetition = *n;
        }
        Ok(s)
    }

    /// `paper`, `quick`, or a custom list.
    pub fn parse(spec: &str, seed: u64) -> Result<Schedule, ExperimentError> {
        match spec.trim().to_ascii_lowercase().as_str() {
            "paper" => Ok(Self::paper(seed)),
            "quick" => Ok(Self::quick(seed)),
            _ => Self::custom(spec, seed),
        }
    }

    #[must_use]
    pub fn len(&self) -> usize {
        self.trials.len()
    }

    #[must_use]
    pub fn is_empty(&self) -> bool {
        self.trials.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashSet;

    #[test]
    fn the_paper_schedule_is_90_trials_with_a_different_order_every_session() {
        let s = Schedule::paper(7);
        assert_eq!(s.len(), 90);
        let mut orders = HashSet::new();
        for day in 1..=2 {
            for session in 1..=3 {
                let t: Vec<&ScheduledTrial> =
                    s.trials.iter().filter(|t| t.day == day && t.session == session).collect();
                assert_eq!(t.len(), 15);
                // Five consecutive repetitions of each configuration.
                let order: Vec<ObjectConfig> = t.chunks(5).map(|c| c[0].object).collect();
                for (c, o) in t.chunks(5).zip(&order) {
                    assert!(c.iter().all(|x| x.object == *o));
                    let reps: Vec<u32> = c.iter().map(|x| x.repetition).collect();
                    assert_eq!(reps, vec![1, 2, 3, 4, 5]);
                }
                let set: HashSet<_> = order.iter().collect();
                assert_eq!(set.len(), 3);
                orders.insert(order);
            }
        }
        assert_eq!(orders.len(), 6, "every session has its own order");
        for o in ObjectConfig::ALL {
            assert_eq!(s.trials.iter().filter(|t| t.object == o).count(), 30);
        }
        let idx: Vec<u32> = s.trials.iter().map(|t| t.index).collect();
        assert_eq!(idx, (1..=90).collect::<Vec<_>>());
        assert!(s.trials.iter().all(|t| t.total == 90));
        let ids: HashSet<String> = s.trials.iter().map(ScheduledTrial::trial_id).collect();
        assert_eq!(ids.len(), 90);
        // The seed decides the orders; the same seed gives the same schedule.
        assert_eq!(Schedule::paper(7), s);
        assert_ne!(Schedule::paper(8).trials, s.trials);
    }

    #[test]
    fn quick_and_custom() {
        let q = Schedule::parse("quick", 1).expect("quick");
        let objs: Vec<ObjectConfig> = q.trials.iter().map(|t| t.object).collect();
        assert_eq!(objs, ObjectConfig::ALL.to_vec());
        let c = Schedule::parse("O2*2, o1,O2", 1).expect("custom");
        let got: Vec<(ObjectConfig, u32)> = c.trials.iter().map(|t| (t.object, t.repetition)).collect();
        use ObjectConfig::{O1, O2};
        assert_eq!(got, vec![(O2, 1), (O2, 2), (O1, 1), (O2, 3)]);
        assert!(Schedule::parse("O4", 1).is_err());
        assert!(Schedule::parse("O1*0", 1).is_err());
        assert!(Schedule::parse("O1*x", 1).is_err());
        assert!(Schedule::parse("", 1).is_err());
    }
}
