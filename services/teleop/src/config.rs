//! The service configuration file of `teleop up` / `teleop run` (TOML): one section per site,
//! each with its bus session and the settings of its services. Later services add their own
//! sections here; every field has a default, so an empty file is a valid loopback setup.

use std::path::Path;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};
use teleop_bus::{BusConfig, Site, monitor::MonitorConfig};

/// Port the follower listens on in the embedded loopback default.
pub const DEFAULT_LOOPBACK_PORT: u16 = 7447;

#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TeleopConfig {
    pub leader: SiteConfig,
    pub follower: SiteConfig,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
#[derive(Default)]
pub struct SiteConfig {
    pub bus: BusConfig,
    /// Services to start with `teleop up`; empty means the site's default set.
    pub services: Vec<String>,
    pub monitor: MonitorConfig,
    /// Leader: the VR bridge (page address, HTTPS, scene, controller input).
    #[serde(default)]
    pub vr: teleop_vr_bridge::VrBridgeConfig,
    /// Leader: the haptic devices (`device = "sim"` or `"virtuose"` with `library = "…"`).
    #[serde(default)]
    pub devices: teleop_virtuose::DevicesConfig,
    /// Leader: the operator mapping (clutch, scaling, frames, workspace box, calibration).
    #[serde(default)]
    pub operator: teleop_leader::OperatorConfig,
    /// Leader: haptic rendering (finger forces, fixture, weight compensation, passivity, fade).
    #[serde(default)]
    pub haptics: teleop_leader::HapticsConfig,
    /// Follower: the GP shape estimator (prior, bounds, grid, R, σ², merge spacing, cap, rate).
    #[serde(default)]
    pub gp: teleop_follower::gp_estimator::GpEstimatorConfig,
    /// Follower: arm control (workspace box, joint-step gate, limits, watchdog) and its UR5
    /// driver (`robot = "ur5"` with `driver.host`, or `"twin"` for the twin's controller).
    #[serde(default)]
    pub arm: teleop_follower::arm_control::ArmControlConfig,
    /// Follower: the digital twin service (scene, seed, speed, UR controller emulation).
    #[serde(default)]
    pub twin: teleop_sim::ur_controller::service::TwinServiceConfig,
    /// Follower: hand control (calibration table, watchdog) and its Allegro driver.
    #[serde(default)]
    pub hand: teleop_follower::hand_control::HandControlConfig,
    /// Follower: the tactile driver (XELA client, offsets, calibration, contact hysteresis).
    #[serde(default)]
    pub tactile: teleop_follower::tactile::TactileServiceConfig,
    /// Follower: the contact detector (spacing, robot base, skin offset).
    #[serde(default)]
    pub contacts: teleop_follower::contact_detector::ContactDetectorConfig,
    /// Either site: the MCAP recorder (output directory, flush interval, compression, URDF),
    /// used where `services` lists "recorder".
    #[serde(default)]
    pub recorder: teleop_recorder::RecorderConfig,
}

impl TeleopConfig {
    /// The embedded default: both sites on this host, the follower listening on
    /// 127.0.0.1:`port` and the leader connecting to it.
    #[must_use]
    pub fn loopback(port: u16) -> Self {
        let mut cfg = Self::default();
        cfg.follower.bus = BusConfig::loopback_listener(port);
        cfg.leader.bus = BusConfig::loopback_connector(port);
        cfg
    }

    pub fn load(path: Option<&Path>) -> anyhow::Result<Self> {
        let Some(path) = path else {
            return Ok(Self::loopback(DEFAULT_LOOPBACK_PORT));
        };
        let text = std::fs::read_to_string(path).with_context(|| format!("reading config {}", path.display()))?;
        let cfg: Self = toml::from_str(&text).with_context(|| format!("parsing config {}", path.display()))?;
        Ok(cfg)
    }

    #[must_use]
    pub fn site(&self, site: Site) -> &SiteConfig {
        match site {
            Site::Leader => &self.leader,
            Site::Follower => &self.follower,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_file_is_valid() {
        let cfg: TeleopConfig = toml::from_str("").expect("parses");
        assert!(cfg.leader.services.is_empty());
    }

    #[test]
    fn unknown_keys_are_errors() {
        assert!(toml::from_str::<TeleopConfig>("[leader]\nbuss = 1\n").is_err());
    }

    #[test]
    fn deploy_configs_parse() {
        for site in ["leader", "follower"] {
            let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(format!("../../deploy/{site}/teleop.toml"));
            if path.exists() {
                TeleopConfig::load(Some(&path)).expect("deploy config parses");
            }
        }
    }
}
