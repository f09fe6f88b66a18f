//! Starting the services of a site on a bus. The one place that knows which services exist;
//! `up`, `run` and `demo` all go through it.

use anyhow::bail;
use teleop_bus::{
    Bus, Service, Shutdown, Site,
    echo::EchoService,
    monitor::{LatencyMonitor, MonitorHandle},
};
use tokio::task::JoinSet;

use crate::config::SiteConfig;

/// Services of a site in the order they start.
pub fn default_services(site: Site) -> Vec<&'static str> {
    match site {
        Site::Leader => vec!["monitor", "vr", "devices", "operator", "haptics"],
        Site::Follower => vec!["monitor", "echo", "gp"],
    }
}

/// Every service name `teleop run` accepts, per site.
pub fn known_services(site: Site) -> Vec<&'static str> {
    let mut known = default_services(site);
    if site == Site::Follower {
        // Test scene for the VR page while no follower publishes one (`teleop demo --synthetic-scene`).
        known.push(teleop_vr_bridge::synth::SERVICE);
        // Arm control (IK + safety + UR5 driver) and the digital twin with its UR controller
        // emulation: chosen per deployment (`services = [..., "twin", "arm"]`).
        known.push(teleop_follower::arm_control::SERVICE);
        known.push(teleop_sim::ur_controller::service::SERVICE);
        // The hand (Allegro driver behind hand control), the tactile driver and the contact
        // detector.
        known.push(teleop_follower::hand_control::SERVICE);
        known.push(teleop_follower::tactile::SERVICE);
        known.push(teleop_follower::contact_detector::SERVICE);
    }
    // Not started by default: recording is a choice, made per site in `services`.
    known.push(teleop_recorder::SERVICE);
    known
}

/// What `teleop up` starts on a site whose configuration lists no services: the defaults and,
/// on the follower, the robot's services (arm, hand, tactile, contacts), with the twin first
/// when `[follower.arm] robot = "twin"`.
pub fn configured_services(site: Site, config: &SiteConfig) -> Vec<String> {
    let mut names: Vec<String> = default_services(site).into_iter().map(str::to_owned).collect();
    if site == Site::Follower {
        if config.arm.robot == teleop_follower::arm_control::Robot::Twin {
            names.push(teleop_sim::ur_controller::service::SERVICE.to_owned());
        }
        for s in [
            teleop_follower::arm_control::SERVICE,
            teleop_follower::hand_control::SERVICE,
            teleop_follower::tactile::SERVICE,
            teleop_follower::contact_detector::SERVICE,
        ] {
            names.push(s.to_owned());
        }
    }
    names
}

/// Checks that every name is a service of `site`.
pub fn validate(site: Site, names: &[String]) -> anyhow::Result<()> {
    let known = known_services(site);
    for name in names {
        if !known.contains(&name.as_str()) {
            bail!("unknown service '{name}' on the {site} site (known: {})", known.join(", "));
        }
    }
    Ok(())
}

/// The services of one site running on a bus.
pub struct RunningSite {
    pub site: Site,
    pub bus: Bus,
    pub services: Vec<String>,
    pub monitor: Option<MonitorHandle>,
    pub vr: Option<teleop_vr_bridge::VrBridgeHandle>,
    pub tasks: JoinSet<(String, Result<(), teleop_bus::service::ServiceError>)>,
}

fn spawn<S: Service>(
    tasks: &mut JoinSet<(String, Result<(), teleop_bus::service::ServiceError>)>,
    service: S,
    bus: &Bus,
    shutdown: &Shutdown,
) {
    let name = service.name().to_owned();
    let (bus, shutdown) = (bus.clone(), shutdown.clone());
    tasks.spawn(async move { (name, service.run(bus, shutdown).await) });
}

/// Starts `names` (or the site's defaults when empty) on `bus`.
pub fn start(
    site: Site,
    config: &SiteConfig,
    bus: Bus,
    names: &[String],
    shutdown: &Shutdown,
) -> anyhow::Result<RunningSite> {
    let names: Vec<String> =
        if names.is_empty() { default_services(site).into_iter().map(str::to_owned).collect() } else { names.to_vec() };
    let mut tasks = JoinSet::new();
    let mut monitor = None;
    let mut vr = None;
    let mut leader = LeaderWiring::new(&names);
    for name in &names {
        match name.as_str() {
            "monitor" => {
                let service = LatencyMonitor::new(site, config.monitor.clone());
                monitor = Some(service.handle());
                spawn(&mut tasks, service, &bus, shutdown);
            }
            "echo" if site == Site::Follower => spawn(&mut tasks, EchoService, &bus, shutdown),
            "vr" if site == Site::Leader => {
                let service = teleop_vr_bridge::VrBridge::new(config.vr.clone());
                vr = Some(service.handle());
                spawn(&mut tasks, service, &bus, shutdown);
            }
            teleop_vr_bridge::synth::SERVICE if site == Site::Follower => {
                let scene = teleop_vr_bridge::synth::SynthConfig { urdf: config.vr.urdf.clone(), ..Default::default() };
                spawn(&mut tasks, teleop_vr_bridge::synth::SyntheticScene::new(scene), &bus, shutdown);
            }
            teleop_follower::arm_control::SERVICE if site == Site::Follower => {
                let service = teleop_follower::arm_control::ArmControlService::new(arm_config(config))
                    .map_err(|e| anyhow::anyhow!("[follower.arm] configuration: {e}"))?;
                spawn(&mut tasks, service, &bus, shutdown);
            }
            teleop_sim::ur_controller::service::SERVICE if site == Site::Follower => {
                spawn(
                    &mut tasks,
                    teleop_sim::ur_controller::service::TwinService::new(config.twin.clone()),
                    &bus,
                    shutdown,
                );
            }
            teleop_follower::hand_control::SERVICE if site == Site::Follower => {
                let service = teleop_follower::hand_control::HandService::new(hand_config(config))
                    .map_err(|e| anyhow::anyhow!("[follower.hand] configuration: {e}"))?;
                spawn(&mut tasks, service, &bus, shutdown);
            }
            teleop_follower::tactile::SERVICE if site == Site::Follower => {
                let service = teleop_follower::tactile::TactileService::new(tactile_config(config))
                    .map_err(|e| anyhow::anyhow!("[follower.tactile] configuration: {e}"))?;
                spawn(&mut tasks, service, &bus, shutdown);
            }
            teleop_follower::contact_detector::SERVICE if site == Site::Follower => {
                let service = teleop_follower::contact_detector::ContactDetectorService::new(config.contacts.clone())
                    .map_err(|e| anyhow::anyhow!("[follower.contacts] configuration: {e}"))?;
                spawn(&mut tasks, service, &bus, shutdown);
            }
            "gp" if site == Site::Follower => {
                let service = teleop_follower::gp_estimator::GpEstimatorService::new(config.gp.clone())
                    .map_err(|e| anyhow::anyhow!("[follower.gp] configuration: {e}"))?;
                spawn(&mut tasks, service, &bus, shutdown);
            }
            "devices" | "operator" | "haptics" if site == Site::Leader => {
                leader.start(name, config, monitor.clone(), &mut tasks, &bus, shutdown)?;
            }
            teleop_recorder::SERVICE => {
                // The recording carries the configuration it was made with: this site's section.
                let text =
                    toml::to_string(config).unwrap_or_else(|e| format!("# configuration not serialisable: {e}\n"));
                let context = teleop_recorder::RecordingContext::new(site)
                    .with_config(format!("{site}.toml"), text)
                    .with_urdf(config.recorder.urdf.as_deref());
                spawn(
                    &mut tasks,
                    teleop_recorder::RecorderService::new(config.recorder.clone(), context),
                    &bus,
                    shutdown,
                );
            }
            other => bail!("unknown service '{other}' on the {site} site (known: {})", known_services(site).join(", ")),
        }
    }
    Ok(RunningSite { site, bus, services: names, monitor, vr, tasks })
}

/// Arm control's configuration; with `robot = "twin"` its driver connects to the twin's
/// controller emulation (address and ports of `[follower.twin.controller]`).
pub fn arm_config(config: &SiteConfig) -> teleop_follower::arm_control::ArmControlConfig {
    let mut arm = config.arm.clone();
    if arm.robot == teleop_follower::arm_control::Robot::Twin {
        let c = &config.twin.controller;
        arm.driver.host = c.address.to_string();
        arm.driver.rtde_port = c.rtde_port;
        arm.driver.script_port = c.script_port;
        arm.driver.dashboard_port = c.dashboard_port;
    }
    arm
}

/// Hand control's configuration; with `robot = "twin"` its Allegro driver reaches the twin's
/// emulated hand (the socketcand server of `[follower.twin.allegro]`).
pub fn hand_config(config: &SiteConfig) -> teleop_follower::hand_control::HandControlConfig {
    let mut hand = config.hand.clone();
    if config.arm.robot == teleop_follower::arm_control::Robot::Twin {
        let a = &config.twin.allegro;
        let connect_timeout_ms = match &hand.driver.can {
            teleop_allegro::TransportConfig::Socketcand { connect_timeout_ms, .. } => *connect_timeout_ms,
            teleop_allegro::TransportConfig::Socketcan { .. } => 2000,
        };
        hand.driver.can = teleop_allegro::TransportConfig::Socketcand {
            address: a.listen.clone(),
            channel: a.channel.clone(),
            connect_timeout_ms,
        };
        hand.driver.hand_id = a.hand_id;
    }
    hand
}

/// The tactile driver's configuration; with `robot = "twin"` it reads the twin's XELA server.
pub fn tactile_config(config: &SiteConfig) -> teleop_follower::tactile::TactileServiceConfig {
    let mut tactile = config.tactile.clone();
    if config.arm.robot == teleop_follower::arm_control::Robot::Twin {
        tactile.driver.url = format!("ws://{}", config.twin.xela.listen);
    }
    tactile
}

/// The leader's services: the operator mapping and the haptic rendering share their
/// mapping when both run in this process; the devices are simulated unless the
/// configuration says `device = "virtuose"`.
struct LeaderWiring {
    both: bool,
    shared: Option<teleop_leader::LeaderShared>,
}

impl LeaderWiring {
    fn new(names: &[String]) -> Self {
        let has = |n: &str| names.iter().any(|x| x == n);
        Self { both: has("operator") && has("haptics"), shared: None }
    }

    fn start(
        &mut self,
        name: &str,
        config: &SiteConfig,
        monitor: Option<MonitorHandle>,
        tasks: &mut JoinSet<(String, Result<(), teleop_bus::service::ServiceError>)>,
        bus: &Bus,
        shutdown: &Shutdown,
    ) -> anyhow::Result<()> {
        let mapping = &config.operator.mapping;
        if self.both && self.shared.is_none() {
            let m = teleop_leader::mapping::OperatorMapping::new(mapping.clone())
                .map_err(|e| anyhow::anyhow!("[leader.operator.mapping]: {e}"))?;
            self.shared = Some(teleop_leader::LeaderShared::new(m));
        }
        match name {
            "devices" => spawn(tasks, teleop_virtuose::DevicesService::new(config.devices.clone()), bus, shutdown),
            "operator" => {
                let shared = match &self.shared {
                    Some(s) => s.clone(),
                    None => teleop_leader::LeaderShared::new(
                        teleop_leader::mapping::OperatorMapping::new(mapping.clone())
                            .map_err(|e| anyhow::anyhow!("[leader.operator.mapping]: {e}"))?,
                    ),
                };
                spawn(
                    tasks,
                    teleop_leader::OperatorService::new(config.operator.clone(), shared, monitor),
                    bus,
                    shutdown,
                );
            }
            _ => {
                let service = match &self.shared {
                    Some(s) => teleop_leader::HapticsService::new(config.haptics.clone(), s.clone(), monitor),
                    None => teleop_leader::HapticsService::standalone(config.haptics.clone(), mapping.clone(), monitor)
                        .map_err(|e| anyhow::anyhow!("[leader.operator.mapping]: {e}"))?,
                };
                spawn(tasks, service, bus, shutdown);
            }
        }
        Ok(())
    }
}

impl RunningSite {
    /// Waits for every service to end (after shutdown), reporting failures.
    pub async fn join(mut self) -> anyhow::Result<()> {
        let mut failed = Vec::new();
        while let Some(res) = self.tasks.join_next().await {
            match res {
                Ok((_, Ok(()))) => {}
                Ok((name, Err(e))) => {
                    tracing::error!(site = %self.site, service = %name, "service failed: {e}");
                    failed.push(name);
                }
                Err(e) => {
                    tracing::error!(site = %self.site, "service task panicked: {e}");
                    failed.push("<panicked>".into());
                }
            }
        }
        if let Err(e) = self.bus.close().await {
            tracing::warn!(site = %self.site, "closing the bus: {e}");
        }
        if failed.is_empty() {
            Ok(())
        } else {
            bail!("{} service(s) of the {} site failed: {}", failed.len(), self.site, failed.join(", "))
        }
    }
}
