//! Configuration of the leader's services (sections `[leader.operator]` and
//! `[leader.haptics]` of the teleop configuration file).

use std::path::PathBuf;

use crate::{
    link::LinkConfig,
    mapping::MappingConfig,
    render::{ArmRenderConfig, FingerRenderConfig},
};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct OperatorConfig {
    /// Rate of the arm and hand commands (Hz).
    pub rate_hz: f64,
    pub mapping: MappingConfig,
    /// Who operates: selects the glove calibration `<calibration_dir>/<operator>.toml`.
    pub operator: String,
    pub calibration_dir: PathBuf,
    /// The calibrated range every operator's open hand and fist map onto (rad, per finger
    /// thumb, index, middle × abduction, finger pitch, tip pitch).
    pub canonical_open_rad: [[f64; 3]; 3],
    pub canonical_fist_rad: [[f64; 3]; 3],
    /// A device state older than this is no state: the follower is told to hold (ms).
    pub state_timeout_ms: f64,
    pub link: LinkConfig,
}

impl Default for OperatorConfig {
    fn default() -> Self {
        Self {
            rate_hz: 500.0,
            mapping: MappingConfig::default(),
            operator: "default".into(),
            calibration_dir: PathBuf::from("calibrations"),
            canonical_open_rad: [[0.0, 0.0, 0.0]; 3],
            canonical_fist_rad: [[0.3, 1.4, 1.4], [0.0, 1.5, 1.5], [0.0, 1.5, 1.5]],
            state_timeout_ms: 50.0,
            link: LinkConfig::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HapticsConfig {
    pub finger: FingerRenderConfig,
    pub arm: ArmRenderConfig,
    /// Index in `FingerForces` arrays (index 0, middle 1, ring 2, thumb 3) of each glove finger
    /// (thumb, index, middle).
    pub glove_sources: [usize; 3],
    /// Finger forces older than this are stale: rendered as zero (ms).
    pub finger_forces_timeout_ms: f64,
    /// No device state for this long: stop sending force commands (the device watchdog then
    /// powers the devices off) (ms).
    pub state_timeout_ms: u64,
    pub link: LinkConfig,
}

impl Default for HapticsConfig {
    fn default() -> Self {
        Self {
            finger: FingerRenderConfig::default(),
            arm: ArmRenderConfig::default(),
            glove_sources: [3, 0, 1],
            finger_forces_timeout_ms: 100.0,
            state_timeout_ms: 20,
            link: LinkConfig::default(),
        }
    }
}
