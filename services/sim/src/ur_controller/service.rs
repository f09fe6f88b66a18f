//! The `twin` service: the digital twin stepped in real time, its UR controller emulation
//! on the configured loopback address, and the ground truth on the follower's bus.

use serde::{Deserialize, Serialize};
use teleop_bus::{Bus, Service, Shutdown, service::ServiceError};

use super::{UrController, UrControllerConfig};
use crate::allegro_can::AllegroEmulator;
use crate::ground_truth::GroundTruthPublisher;
use crate::runner::{Runner, RunnerConfig, SharedTwin};
use crate::scene::ObjectConfig;
use crate::world::{Twin, TwinConfig};
use crate::xela::XelaEmulator;

pub const SERVICE: &str = "twin";

/// `[follower.twin]`.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TwinServiceConfig {
    pub object: ObjectConfig,
    pub seed: u64,
    /// Simulated seconds per wall second.
    pub speed: f64,
    pub ground_truth_hz: f64,
    /// The controller's ports, address and generation (its cycle sets the twin's).
    pub controller: UrControllerConfig,
    /// The Allegro hand's CAN bus (socketcand server).
    pub allegro: crate::allegro_can::AllegroEmulatorConfig,
    /// The tactile fingertips as a XELA server.
    pub xela: crate::xela::XelaEmulatorConfig,
}

impl Default for TwinServiceConfig {
    fn default() -> Self {
        Self {
            object: ObjectConfig::O1,
            seed: 0,
            speed: 1.0,
            ground_truth_hz: 50.0,
            controller: UrControllerConfig::default(),
            allegro: crate::allegro_can::AllegroEmulatorConfig::default(),
            xela: crate::xela::XelaEmulatorConfig::default(),
        }
    }
}

/// The twin with its controller emulation.
#[derive(Debug)]
pub struct TwinService {
    config: TwinServiceConfig,
}

impl TwinService {
    #[must_use]
    pub fn new(config: TwinServiceConfig) -> Self {
        Self { config }
    }

    /// Builds the twin and starts stepping it and serving its controller (what the service
    /// runs; tests use it directly).
    pub fn start(config: &TwinServiceConfig) -> Result<(Runner, UrController), ServiceError> {
        let mut cfg = TwinConfig { object: config.object, seed: config.seed, ..TwinConfig::default() };
        cfg.arm.cycle_hz = config.controller.series.cycle_hz();
        let twin = Twin::new(cfg)?;
        let shared = SharedTwin::new(twin);
        let runner = Runner::start(shared.clone(), RunnerConfig { speed: config.speed, ..RunnerConfig::default() })?;
        let controller = UrController::start(shared, config.controller.clone())?;
        Ok((runner, controller))
    }

    /// Starts the hand's device emulations on `twin`: the Allegro CAN bus and the XELA server.
    pub fn start_hand(
        twin: &SharedTwin,
        config: &TwinServiceConfig,
    ) -> Result<(AllegroEmulator, XelaEmulator), ServiceError> {
        let allegro = AllegroEmulator::start(twin.clone(), &config.allegro)?;
        let xela = XelaEmulator::start(twin.clone(), &config.xela)?;
        Ok((allegro, xela))
    }
}

impl Service for TwinService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let (runner, controller) = Self::start(&self.config)?;
        let (allegro, xela) = Self::start_hand(runner.twin(), &self.config)?;
        tracing::info!(
            "twin: Allegro CAN (socketcand) on {}, XELA tactile server on {}",
            allegro.local_addr(),
            xela.url()
        );
        tracing::info!(
            "twin: UR controller emulation on RTDE {}, script {}, dashboard {}",
            controller.rtde_addr(),
            controller.script_addr(),
            controller.dashboard_addr()
        );
        let gt = GroundTruthPublisher::new(runner.twin().clone(), self.config.ground_truth_hz);
        let result = gt.run(bus, shutdown).await;
        tokio::task::spawn_blocking(move || {
            drop(xela);
            drop(allegro);
            controller.stop();
            runner.stop();
        })
        .await
        .ok();
        result
    }
}
