//! Configuration of the leader's devices: which backend, where the vendor library is, and
//! the settings of each device and of the loop.

use std::path::PathBuf;

use crate::{device_loop::LoopConfig, hglove::HGloveConfig, sim::SimConfig, virtuose::VirtuoseConfig};

/// Which devices drive the loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DeviceBackend {
    /// The simulated Virtuose and glove (an operator or the autopilot holds them).
    #[default]
    Sim,
    /// The real devices through the vendor's library at `library`.
    Virtuose,
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DevicesConfig {
    pub device: DeviceBackend,
    /// Path of the VirtuoseAPI shared library (required with `device = "virtuose"`).
    pub library: Option<PathBuf>,
    /// Drive the HGlove as well as the Virtuose.
    pub glove: bool,
    /// Publish the device state every this many loop cycles (1 → 1 kHz).
    pub state_every: u32,
    pub virtuose: VirtuoseConfig,
    pub hglove: HGloveConfig,
    pub sim: SimConfig,
    #[serde(rename = "loop")]
    pub device_loop: LoopConfig,
}

impl Default for DevicesConfig {
    fn default() -> Self {
        Self {
            device: DeviceBackend::Sim,
            library: None,
            glove: true,
            state_every: 1,
            virtuose: VirtuoseConfig::default(),
            hglove: HGloveConfig::default(),
            sim: SimConfig::default(),
            device_loop: LoopConfig::default(),
        }
    }
}
