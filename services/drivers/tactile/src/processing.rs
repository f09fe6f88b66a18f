//! From raw taxel counts to what the system uses: offsets captured at start (the mean of the
//! first frames), raw → force per axis, the per-finger normal force reduced over the taxels
//! (mean, as the paper says, or max, as the group's code did), and contact detection with
//! hysteresis.
//!
//! Contact is local: it is decided on the largest taxel normal force of the finger whatever
//! the reduction, because a mean over a 4×4 patch would hide a light touch on one taxel; the
//! touching taxel is that largest one.

use serde::{Deserialize, Serialize};

use crate::xela::SensorReading;

/// Fingers in the hand's order.
pub const FINGERS: usize = 4;
pub const FINGER_NAMES: [&str; FINGERS] = ["index", "middle", "ring", "thumb"];

/// How a finger's normal force is reduced over its taxels.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Reduction {
    Mean,
    Max,
}

/// The processing part of the driver's configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ProcessingConfig {
    /// XELA sensor key of each finger (index, middle, ring, thumb); 0 = no sensor.
    pub sensor_keys: [u32; FINGERS],
    /// Frames averaged for the offsets at start.
    pub offset_frames: usize,
    /// Raw counts per newton on each taxel axis (x, y shear; z normal).
    pub counts_per_n: [f64; 3],
    pub reduction: Reduction,
    /// Contact starts above `contact_on_n` and ends below `contact_off_n` (N, taxel normal).
    pub contact_on_n: f64,
    pub contact_off_n: f64,
}

impl Default for ProcessingConfig {
    fn default() -> Self {
        // The twin's default fingertips: 300 counts/N on the normal axis; the group's
        // threshold of 80 raw counts is ≈ 0.27 N.
        Self {
            sensor_keys: [1, 2, 3, 4],
            offset_frames: 20,
            counts_per_n: [150.0, 150.0, 300.0],
            reduction: Reduction::Mean,
            contact_on_n: 0.27,
            contact_off_n: 0.15,
        }
    }
}

impl ProcessingConfig {
    pub fn validate(&self) -> Result<(), String> {
        if self.offset_frames == 0 {
            return Err("offset_frames must be at least 1".into());
        }
        if let Some(c) = self.counts_per_n.iter().find(|c| !(c.is_finite() && **c != 0.0)) {
            return Err(format!("counts_per_n {c} must be finite and non-zero"));
        }
        if !(self.contact_on_n.is_finite()
            && self.contact_off_n.is_finite()
            && self.contact_off_n >= 0.0
            && self.contact_off_n < self.contact_on_n)
        {
            return Err(format!(
                "contact thresholds: need 0 ≤ off ({}) < on ({})",
                self.contact_off_n, self.contact_on_n
            ));
        }
        Ok(())
    }
}

/// One finger of a processed frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct FingerReading {
    /// The finger's sensor was in the frame.
    pub present: bool,
    pub rows: u32,
    pub cols: u32,
    pub raw: Vec<[u16; 3]>,
    /// Force per taxel (offset removed, calibrated), N.
    pub force_n: Vec<[f64; 3]>,
    /// The reduced normal force (never negative), N.
    pub normal_force_n: f64,
    pub in_contact: bool,
    /// The taxel with the largest normal force.
    pub contact_taxel: usize,
    pub max_taxel_force_n: f64,
}

/// A processed frame.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Processed {
    pub fingers: [FingerReading; FINGERS],
    /// The newest sensor time of the frame, UNIX seconds (0 if the server gave none).
    pub time_s: f64,
}

#[derive(Debug, Clone, Default)]
struct FingerState {
    taxels: usize,
    sum: Vec<[f64; 3]>,
    frames: usize,
    offsets: Option<Vec<[f64; 3]>>,
    in_contact: bool,
}

/// Rows × columns of a patch of `n` taxels (square when it is one).
#[must_use]
pub fn grid_of(n: usize) -> (u32, u32) {
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, clippy::cast_precision_loss)]
    let side = (n as f64).sqrt().round() as usize;
    let n32 = u32::try_from(n).unwrap_or(u32::MAX);
    if side * side == n { (u32::try_from(side).unwrap_or(1), u32::try_from(side).unwrap_or(1)) } else { (n32, 1) }
}

/// The stateful processor: offsets per finger, contact state per finger.
#[derive(Debug, Clone)]
pub struct Processor {
    cfg: ProcessingConfig,
    fingers: [FingerState; FINGERS],
}

impl Processor {
    #[must_use]
    pub fn new(cfg: ProcessingConfig) -> Self {
        Self { cfg, fingers: Default::default() }
    }

    /// Forgets the offsets (captured again from the next frames) and the contact states.
    pub fn recapture(&mut self) {
        self.fingers = Default::default();
    }

    /// Whether every configured finger has its offsets.
    #[must_use]
    pub fn calibrated(&self) -> bool {
        self.fingers.iter().zip(self.cfg.sensor_keys).all(|(f, key)| key == 0 || f.offsets.is_some())
    }

    /// Processes one frame. `None` while no finger has its offsets yet; a finger whose
    /// offsets are still being captured (or whose sensor is missing) is not `present`.
    pub fn process(&mut self, sensors: &[SensorReading]) -> Option<Processed> {
        let mut out = Processed::default();
        for (f, key) in self.cfg.sensor_keys.into_iter().enumerate() {
            if key == 0 {
                continue;
            }
            let Some(s) = sensors.iter().find(|s| s.key == key) else {
                continue;
            };
            out.time_s = out.time_s.max(s.time_s);
            let st = &mut self.fingers[f];
            if st.taxels != s.raw.len() {
                // A different patch (or the first frame): start the capture over.
                *st = FingerState { taxels: s.raw.len(), sum: vec![[0.0; 3]; s.raw.len()], ..FingerState::default() };
            }
            let Some(offsets) = &st.offsets else {
                for (acc, r) in st.sum.iter_mut().zip(&s.raw) {
                    for axis in 0..3 {
                        acc[axis] += f64::from(r[axis]);
                    }
                }
                st.frames += 1;
                if st.frames >= self.cfg.offset_frames {
                    #[allow(clippy::cast_precision_loss)]
                    let n = st.frames as f64;
                    st.offsets = Some(st.sum.iter().map(|a| a.map(|v| v / n)).collect());
                }
                continue;
            };
            let force: Vec<[f64; 3]> = s
                .raw
                .iter()
                .zip(offsets)
                .map(|(r, o)| [0, 1, 2].map(|axis| (f64::from(r[axis]) - o[axis]) / self.cfg.counts_per_n[axis]))
                .collect();
            let (mut best, mut best_f, mut sum) = (0usize, f64::NEG_INFINITY, 0.0);
            for (i, t) in force.iter().enumerate() {
                let z = t[2].max(0.0);
                sum += z;
                if t[2] > best_f {
                    best_f = t[2];
                    best = i;
                }
            }
            let max_f = best_f.max(0.0);
            #[allow(clippy::cast_precision_loss)]
            let reduced = match self.cfg.reduction {
                Reduction::Mean => sum / force.len().max(1) as f64,
                Reduction::Max => max_f,
            };
            st.in_contact = if st.in_contact { max_f > self.cfg.contact_off_n } else { max_f > self.cfg.contact_on_n };
            let (rows, cols) = grid_of(s.raw.len());
            out.fingers[f] = FingerReading {
                present: true,
                rows,
                cols,
                raw: s.raw.clone(),
                force_n: force,
                normal_force_n: reduced,
                in_contact: st.in_contact,
                contact_taxel: best,
                max_taxel_force_n: max_f,
            };
        }
        if out.fingers.iter().any(|f| f.present) { Some(out) } else { None }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn reading(key: u32, z: &[u16]) -> SensorReading {
        SensorReading {
            key,
            model: "test".into(),
            time_s: 1.0,
            raw: z.iter().map(|z| [32000, 32000, *z]).collect(),
            calibrated: None,
        }
    }

    fn frame(z: [u16; 4]) -> Vec<SensorReading> {
        (1..=4).map(|k| reading(k, &z)).collect()
    }

    #[test]
    fn offsets_then_forces_reduced_by_mean_or_max_with_hysteresis() {
        let cfg = ProcessingConfig { offset_frames: 3, ..ProcessingConfig::default() };
        let mut mean = Processor::new(cfg.clone());
        let mut max = Processor::new(ProcessingConfig { reduction: Reduction::Max, ..cfg });
        for rest in [[31990, 32000, 32010, 32000], [32000, 32000, 32000, 32000], [32010, 32000, 31990, 32000]] {
            assert!(mean.process(&frame(rest)).is_none(), "still capturing");
            assert!(max.process(&frame(rest)).is_none());
        }
        // 300 counts/N: 1 N on taxel 2 only.
        let p = mean.process(&frame([32000, 32000, 32300, 32000])).expect("calibrated");
        let m = max.process(&frame([32000, 32000, 32300, 32000])).expect("calibrated");
        assert!((p.fingers[0].normal_force_n - 0.25).abs() < 1e-9, "{}", p.fingers[0].normal_force_n);
        assert!((m.fingers[0].normal_force_n - 1.0).abs() < 1e-9);
        assert!(p.fingers[0].in_contact && m.fingers[3].in_contact);
        assert_eq!(p.fingers[0].contact_taxel, 2);
        assert_eq!((p.fingers[0].rows, p.fingers[0].cols), (2, 2));
        // 0.2 N: between the thresholds, the contact holds; below off it ends.
        assert!(mean.process(&frame([32000, 32000, 32060, 32000])).expect("frame").fingers[0].in_contact);
        assert!(!mean.process(&frame([32000, 32000, 32030, 32000])).expect("frame").fingers[0].in_contact);
        // 0.2 N from no contact does not start one.
        assert!(!mean.process(&frame([32000, 32000, 32060, 32000])).expect("frame").fingers[0].in_contact);
        // Pulling (negative normal) is no force.
        assert_eq!(mean.process(&frame([31000; 4])).expect("frame").fingers[1].normal_force_n, 0.0);
    }

    #[test]
    fn a_missing_or_resized_sensor_is_handled() {
        let mut p = Processor::new(ProcessingConfig { offset_frames: 1, ..ProcessingConfig::default() });
        assert!(p.process(&frame([32000; 4])).is_none(), "the first frame is the offset");
        assert!(p.process(&frame([32000; 4])).is_some());
        let partial: Vec<SensorReading> = frame([32000; 4]).into_iter().take(3).collect();
        let out = p.process(&partial).expect("still calibrated");
        assert!(!out.fingers[3].present && out.fingers[0].present);
        let mut resized = frame([32000; 4]);
        resized[0] = reading(1, &[32000; 16]);
        let out = p.process(&resized).expect("the other fingers");
        assert!(!out.fingers[0].present && out.fingers[1].present, "a new patch needs new offsets");
        let out = p.process(&resized).expect("captured again");
        assert_eq!((out.fingers[0].rows, out.fingers[0].cols), (4, 4));
        assert_eq!(grid_of(6), (6, 1));
    }

    #[test]
    fn configuration_is_checked() {
        assert!(ProcessingConfig::default().validate().is_ok());
        assert!(ProcessingConfig { contact_off_n: 0.5, ..ProcessingConfig::default() }.validate().is_err());
        assert!(ProcessingConfig { counts_per_n: [1.0, 0.0, 1.0], ..ProcessingConfig::default() }.validate().is_err());
        assert!(ProcessingConfig { offset_frames: 0, ..ProcessingConfig::default() }.validate().is_err());
    }
}
