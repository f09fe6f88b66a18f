//! State the two leader services share in one process. The virtual fixture is rendered at
//! 1 kHz and needs the clutch offset of the operator mapping; the hand commands carry the
//! passivity energies of the haptics service. A bus round trip for either would add delay
//! and a failure mode to a safety function, so the two services of a site share this (a
//! service run alone gets its own, and drives its own mapping).

use std::sync::{Arc, Mutex, MutexGuard};

use crate::mapping::OperatorMapping;

#[derive(Debug)]
struct Inner {
    mapping: OperatorMapping,
    finger_energy_in_j: [f64; 3],
    finger_energy_out_j: [f64; 3],
}

#[derive(Debug, Clone)]
pub struct LeaderShared {
    inner: Arc<Mutex<Inner>>,
}

impl LeaderShared {
    #[must_use]
    pub fn new(mapping: OperatorMapping) -> Self {
        Self {
            inner: Arc::new(Mutex::new(Inner { mapping, finger_energy_in_j: [0.0; 3], finger_energy_out_j: [0.0; 3] })),
        }
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Runs `f` on the mapping.
    pub fn with_mapping<R>(&self, f: impl FnOnce(&mut OperatorMapping) -> R) -> R {
        f(&mut self.lock().mapping)
    }

    /// Cumulative energy each glove finger's leader port put into its channel, and let out (J).
    pub fn set_finger_energy(&self, input_j: [f64; 3], output_j: [f64; 3]) {
        let mut g = self.lock();
        g.finger_energy_in_j = input_j;
        g.finger_energy_out_j = output_j;
    }

    #[must_use]
    pub fn finger_energy(&self) -> ([f64; 3], [f64; 3]) {
        let g = self.lock();
        (g.finger_energy_in_j, g.finger_energy_out_j)
    }
}
