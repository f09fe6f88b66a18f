//! The calibration table from glove angles to the 16 Allegro joint targets, one per operator,
//! saved as TOML (`<dir>/<operator>.toml`) and loaded at start.
//!
//! Glove channels (9): thumb, index, middle × (abduction, finger pitch, tip pitch), canonical
//! angles as the leader's operator mapping sends them. Each Allegro joint follows one channel
//! linearly: `target = joint_offset + gain · (glove − glove_offset)` (or stays at its offset
//! when it follows none). The ring finger, which the glove does not measure, follows the
//! middle finger in the default table.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::hand_control::HAND_DOF;

/// Glove channels per command.
pub const GLOVE_CHANNELS: usize = 9;

#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    #[error("calibration file {path}: {reason}")]
    File { path: PathBuf, reason: String },
    #[error("operator name `{0}` must be 1–64 letters, digits, '-' or '_'")]
    OperatorName(String),
    #[error("calibration of {operator}: {reason}")]
    Invalid { operator: String, reason: String },
}

/// How one Allegro joint follows the glove.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointMap {
    /// Glove channel (0–8), or none.
    pub source: Option<usize>,
    pub gain: f64,
    pub glove_offset_rad: f64,
    pub joint_offset_rad: f64,
}

impl JointMap {
    const fn follow(source: usize, gain: f64, joint_offset_rad: f64) -> Self {
        Self { source: Some(source), gain, glove_offset_rad: 0.0, joint_offset_rad }
    }
}

/// One operator's table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationTable {
    pub operator: String,
    pub joints: Vec<JointMap>,
}

fn check_name(operator: &str) -> Result<(), CalibrationError> {
    let ok = !operator.is_empty()
        && operator.len() <= 64
        && operator.chars().all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
    if ok { Ok(()) } else { Err(CalibrationError::OperatorName(operator.chars().take(64).collect())) }
}

impl CalibrationTable {
    /// The built-in table: the leader's canonical open hand (all zero) maps to an open
    /// Allegro hand with the thumb opposed, its canonical fist (index and middle pitches 1.5,
    /// thumb 0.3 / 1.4 / 1.4) to a power grasp (finger joints 1–3 at 1.3 rad; thumb 1.3,
    /// 0.9, 1.0, 1.0).
    #[must_use]
    pub fn default_for(operator: &str) -> Self {
        let finger = |abd: usize, pitch: usize, tip: usize| {
            let g = 1.3 / 1.5;
            [
                JointMap::follow(abd, 1.0, 0.0),
                JointMap::follow(pitch, g, 0.0),
                JointMap::follow(tip, g, 0.0),
                JointMap::follow(tip, g, 0.0),
            ]
        };
        let mut joints = Vec::with_capacity(HAND_DOF);
        joints.extend(finger(3, 4, 5)); // index ← glove index
        joints.extend(finger(6, 7, 8)); // middle ← glove middle
        joints.extend(finger(6, 7, 8)); // ring ← glove middle
        joints.extend([
            JointMap::follow(0, 1.0, 1.0),
            JointMap::follow(1, 0.5, 0.2),
            JointMap::follow(2, 1.0 / 1.4, 0.0),
            JointMap::follow(2, 1.0 / 1.4, 0.0),
        ]);
        Self { operator: operator.to_owned(), joints }
    }

    pub fn validate(&self) -> Result<(), CalibrationError> {
        let invalid = |reason: String| CalibrationError::Invalid { operator: self.operator.clone(), reason };
        check_name(&self.operator)?;
        if self.joints.len() != HAND_DOF {
            return Err(invalid(format!("{} joints, expected {HAND_DOF}", self.joints.len())));
        }
        for (j, m) in self.joints.iter().enumerate() {
            if m.source.is_some_and(|s| s >= GLOVE_CHANNELS) {
                return Err(invalid(format!("joint {j}: glove channel {:?} out of 0..9", m.source)));
            }
            if ![m.gain, m.glove_offset_rad, m.joint_offset_rad].iter().all(|v| v.is_finite()) || m.gain.abs() > 10.0 {
                return Err(invalid(format!("joint {j}: gain {} and offsets must be finite, |gain| ≤ 10", m.gain)));
            }
        }
        Ok(())
    }

    /// Joint targets for canonical glove angles (not clamped: the driver clamps to the limits).
    #[must_use]
    pub fn map(&self, glove_rad: &[f64; GLOVE_CHANNELS]) -> [f64; HAND_DOF] {
        let mut out = [0.0; HAND_DOF];
        for (o, m) in out.iter_mut().zip(&self.joints) {
            *o = m.joint_offset_rad + m.source.map_or(0.0, |s| m.gain * (glove_rad[s] - m.glove_offset_rad));
        }
        out
    }

    #[must_use]
    pub fn path(dir: &Path, operator: &str) -> PathBuf {
        dir.join(format!("{operator}.toml"))
    }

    /// The operator's table from `dir`, or `None` when there is no file for them.
    pub fn load(dir: &Path, operator: &str) -> Result<Option<Self>, CalibrationError> {
        check_name(operator)?;
        let path = Self::path(dir, operator);
        let text = match std::fs::read_to_string(&path) {
            Ok(t) => t,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(CalibrationError::File { path, reason: e.to_string() }),
        };
        let table: Self =
            toml::from_str(&text).map_err(|e| CalibrationError::File { path: path.clone(), reason: e.to_string() })?;
        if table.operator != operator {
            return Err(CalibrationError::File { path, reason: format!("the file is {}'s table", table.operator) });
        }
        table.validate()?;
        Ok(Some(table))
    }

    /// Saves the table to `dir` (write then rename: a crash never leaves half a table).
    pub fn save(&self, dir: &Path) -> Result<PathBuf, CalibrationError> {
        self.validate()?;
        let path = Self::path(dir, &self.operator);
        let file_err = |reason: String| CalibrationError::File { path: path.clone(), reason };
        std::fs::create_dir_all(dir).map_err(|e| file_err(e.to_string()))?;
        let text = toml::to_string_pretty(self).map_err(|e| file_err(e.to_string()))?;
        let tmp = dir.join(format!(".{}.toml.tmp", self.operator));
        std::fs::write(&tmp, text).map_err(|e| file_err(e.to_string()))?;
        std::fs::rename(&tmp, &path).map_err(|e| file_err(e.to_string()))?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_default_table_maps_open_and_fist_to_open_and_grasp() {
        let t = CalibrationTable::default_for("anna");
        t.validate().expect("valid");
        let open = t.map(&[0.0; GLOVE_CHANNELS]);
        assert_eq!(&open[0..4], &[0.0; 4]);
        assert_eq!(&open[12..16], &[1.0, 0.2, 0.0, 0.0]);
        let fist = t.map(&[0.3, 1.4, 1.4, 0.0, 1.5, 1.5, 0.0, 1.5, 1.5]);
        for f in 0..3 {
            for j in 1..4 {
                assert!((fist[4 * f + j] - 1.3).abs() < 1e-9);
            }
        }
        for (got, want) in fist[12..16].iter().zip([1.3, 0.9, 1.0, 1.0]) {
            assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        }
    }

    #[test]
    fn tables_are_saved_and_loaded_per_operator() {
        let dir = std::env::temp_dir().join(format!("hand-calibration-test-{}", std::process::id()));
        let mut t = CalibrationTable::default_for("bob_2");
        t.joints[5].gain = 0.7;
        let path = t.save(&dir).expect("saved");
        assert!(path.ends_with("bob_2.toml"));
        assert_eq!(CalibrationTable::load(&dir, "bob_2").expect("loads"), Some(t));
        assert_eq!(CalibrationTable::load(&dir, "carol").expect("no file is no table"), None);
        std::fs::write(CalibrationTable::path(&dir, "dave"), "operator = \"dave\"\njoints = []\n").expect("write");
        assert!(CalibrationTable::load(&dir, "dave").is_err(), "16 joints needed");
        std::fs::write(CalibrationTable::path(&dir, "eve"), "not toml [").expect("write");
        assert!(CalibrationTable::load(&dir, "eve").is_err());
        assert!(CalibrationTable::load(&dir, "../etc/passwd").is_err(), "no paths as names");
        let mut bad = CalibrationTable::default_for("frank");
        bad.joints[0].source = Some(9);
        assert!(bad.save(&dir).is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }
}
