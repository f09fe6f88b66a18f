//! Glove calibration per operator: the glove angles with the hand open and with a closed
//! fist, so that every operator's range maps onto the same normalised range. The follower
//! maps the normalised angles onto the Allegro's joints with its own table.
//!
//! The routine averages a number of samples in each posture and refuses a calibration whose
//! range is too small on an actuated joint (the operator did not close the hand). Calibrations
//! are files `<dir>/<operator>.toml`.

use std::path::{Path, PathBuf};

use teleop_virtuose::types::ANGLES_PER_FINGER;

type Angles = [[f64; ANGLES_PER_FINGER]; 3];

#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("operator name {0:?} must be 1–64 characters of letters, digits, '-' or '_'")]
    BadOperator(String),
    #[error("calibration file {path}: {reason}")]
    File { path: PathBuf, reason: String },
    #[error("{0}")]
    Invalid(String),
}

/// One operator's calibration: per finger and angle, the open-hand and the fist values (rad).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GloveCalibration {
    pub operator: String,
    pub open_rad: Angles,
    pub fist_rad: Angles,
}

/// Smallest open→fist range accepted on finger and tip pitch (rad): less means the hand did
/// not close.
pub const MIN_PITCH_RANGE_RAD: f64 = 0.2;

impl GloveCalibration {
    /// The identity: angles pass through unchanged (no calibration on file).
    #[must_use]
    pub fn identity(operator: &str) -> Self {
        Self { operator: operator.into(), open_rad: [[0.0, 0.0, 0.0]; 3], fist_rad: [[1.0, 1.0, 1.0]; 3] }
    }

    pub fn validate(&self) -> Result<(), CalibrationError> {
        for f in 0..3 {
            for j in 0..ANGLES_PER_FINGER {
                let (o, c) = (self.open_rad[f][j], self.fist_rad[f][j]);
                if !(o.is_finite() && c.is_finite()) {
                    return Err(CalibrationError::Invalid(format!("finger {f} angle {j}: non-finite calibration")));
                }
                // Abduction (j = 0) may barely move between the postures; pitches must.
                let min = if j == 0 { 1e-3 } else { MIN_PITCH_RANGE_RAD };
                if (c - o).abs() < min {
                    return Err(CalibrationError::Invalid(format!(
                        "finger {f} angle {j}: open {o:.3} rad and fist {c:.3} rad are closer than {min} rad"
                    )));
                }
            }
        }
        Ok(())
    }

    /// Normalised angles: 0 with the hand open, 1 in a fist (clamped to [−0.2, 1.2]).
    #[must_use]
    pub fn apply(&self, raw: &Angles) -> Angles {
        let mut out = [[0.0; ANGLES_PER_FINGER]; 3];
        for f in 0..3 {
            for j in 0..ANGLES_PER_FINGER {
                let (o, c) = (self.open_rad[f][j], self.fist_rad[f][j]);
                out[f][j] = ((raw[f][j] - o) / (c - o)).clamp(-0.2, 1.2);
            }
        }
        out
    }

    fn path(dir: &Path, operator: &str) -> Result<PathBuf, CalibrationError> {
        let ok = !operator.is_empty()
            && operator.len() <= 64
            && operator.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok {
            return Err(CalibrationError::BadOperator(operator.into()));
        }
        Ok(dir.join(format!("{operator}.toml")))
    }

    pub fn save(&self, dir: &Path) -> Result<PathBuf, CalibrationError> {
        self.validate()?;
        let path = Self::path(dir, &self.operator)?;
        let err = |reason: String| CalibrationError::File { path: path.clone(), reason };
        std::fs::create_dir_all(dir).map_err(|e| err(e.to_string()))?;
        let text = toml::to_string(self).map_err(|e| err(e.to_string()))?;
        // Write then rename, so a crash never leaves half a calibration.
        let tmp = path.with_extension("toml.tmp");
        std::fs::write(&tmp, text).map_err(|e| err(e.to_string()))?;
        std::fs::rename(&tmp, &path).map_err(|e| err(e.to_string()))?;
        Ok(path)
    }

    /// The operator's calibration, or `None` if there is no file for them.
    pub fn load(dir: &Path, operator: &str) -> Result<Option<Self>, CalibrationError> {
        let path = Self::path(dir, operator)?;
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => {
                return Err(CalibrationError::File { path, reason: e.to_string() });
            }
        };
        let cal: Self =
            toml::from_str(&text).map_err(|e| CalibrationError::File { path: path.clone(), reason: e.to_string() })?;
        cal.validate()?;
        Ok(Some(cal))
    }
}

/// Which posture the routine is collecting.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Posture {
    OpenHand,
    Fist,
    Done,
}

/// The calibration routine: feed it glove readings while the operator holds the open hand,
/// then the fist; it averages `samples` readings of each.
#[derive(Debug, Clone)]
pub struct CalibrationRoutine {
    operator: String,
    samples: usize,
    posture: Posture,
    sum: Angles,
    count: usize,
    open: Angles,
    fist: Angles,
}

impl CalibrationRoutine {
    #[must_use]
    pub fn new(operator: &str, samples: usize) -> Self {
        Self {
            operator: operator.into(),
            samples: samples.max(1),
            posture: Posture::OpenHand,
            sum: [[0.0; ANGLES_PER_FINGER]; 3],
            count: 0,
            open: [[0.0; ANGLES_PER_FINGER]; 3],
            fist: [[0.0; ANGLES_PER_FINGER]; 3],
        }
    }

    #[must_use]
    pub fn posture(&self) -> Posture {
        self.posture
    }

    /// Adds one reading (ignored if any angle is non-finite); returns the posture expected next.
    pub fn add(&mut self, angles: &Angles) -> Posture {
        if self.posture == Posture::Done || angles.iter().flatten().any(|a| !a.is_finite()) {
            return self.posture;
        }
        for f in 0..3 {
            for j in 0..ANGLES_PER_FINGER {
                self.sum[f][j] += angles[f][j];
            }
        }
        self.count += 1;
        if self.count == self.samples {
            let n = self.count as f64;
            let mean = self.sum.map(|row| row.map(|s| s / n));
            match self.posture {
                Posture::OpenHand => {
                    self.open = mean;
                    self.posture = Posture::Fist;
                }
                Posture::Fist => {
                    self.fist = mean;
                    self.posture = Posture::Done;
                }
                Posture::Done => {}
            }
            self.sum = [[0.0; ANGLES_PER_FINGER]; 3];
            self.count = 0;
        }
        self.posture
    }

    /// The calibration, once both postures are in.
    pub fn finish(&self) -> Result<GloveCalibration, CalibrationError> {
        if self.posture != Posture::Done {
            return Err(CalibrationError::Invalid(format!("calibration incomplete: waiting for {:?}", self.posture)));
        }
        let cal = GloveCalibration { operator: self.operator.clone(), open_rad: self.open, fist_rad: self.fist };
        cal.validate()?;
        Ok(cal)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn dir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("teleop-calibrations-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn routine_saves_per_operator_and_normalises() {
        let mut r = CalibrationRoutine::new("ada", 10);
        let open = [[0.05, 0.1, 0.05], [0.0, 0.1, 0.1], [-0.05, 0.12, 0.08]];
        let fist = [[0.25, 1.2, 1.0], [0.1, 1.4, 1.3], [0.02, 1.35, 1.25]];
        for _ in 0..10 {
            r.add(&open);
        }
        assert_eq!(r.posture(), Posture::Fist);
        assert!(r.finish().is_err());
        for _ in 0..10 {
            r.add(&fist);
        }
        let cal = r.finish().expect("complete");
        let d = dir("routine");
        let path = cal.save(&d).expect("saved");
        assert!(path.ends_with("ada.toml"));
        let back = GloveCalibration::load(&d, "ada").expect("loads").expect("present");
        assert_eq!(back, cal);
        assert!(GloveCalibration::load(&d, "grace").expect("ok").is_none());
        let n = back.apply(&fist);
        assert!(n.iter().flatten().all(|v| (v - 1.0).abs() < 1e-9));
        let n = back.apply(&open);
        assert!(n.iter().flatten().all(|v| v.abs() < 1e-9));
    }

    #[test]
    fn a_hand_that_did_not_close_is_refused() {
        let mut r = CalibrationRoutine::new("bob", 1);
        r.add(&[[0.0, 0.1, 0.1]; 3]);
        r.add(&[[0.1, 0.15, 0.12]; 3]);
        assert!(r.finish().is_err());
        assert!(GloveCalibration::path(Path::new("."), "../etc/passwd").is_err());
    }
}
