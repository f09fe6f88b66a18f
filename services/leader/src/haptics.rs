//! The haptic rendering service: for every device state (1 kHz) it computes what the devices
//! should render and sends it as a `HapticForceCommand` (the devices' watchdog powers them off
//! if these stop).
//!
//! - Glove: the follower's fingertip normal forces (`FingerForces`), through gain, clamp,
//!   low-pass, rate limit, the link fade and a passivity damper per finger.
//! - Virtuose: the virtual fixture (spring-damper walls of the workspace box, from the
//!   operator mapping's penetration) and a constant weight compensation of the glove. Both
//!   are local, so they are not faded.

use std::time::{Duration, Instant};

use nalgebra::{Isometry3, Vector3};
use teleop_bus::{
    Bus, Service, Shutdown, SubscribeOptions, health::HealthReporter, keys, monitor::MonitorHandle,
    service::ServiceError,
};
use teleop_msgs::{
    convert,
    v1::{self, HealthState},
};
use tracing::{info, warn};

use crate::{
    config::HapticsConfig,
    link::{Fade, LinkGuard},
    mapping::{MappingConfig, OperatorMapping},
    render::{FingerChannel, arm_wrench},
    shared::LeaderShared,
};

pub const SERVICE: &str = "haptics";

/// A device state that passed the checks this service needs.
struct DeviceView {
    pose: Isometry3<f64>,
    velocity: Vector3<f64>,
    angles: [f64; 9],
    glove: bool,
    clutch_bits: u32,
    valid_ns: i64,
}

fn view(s: &v1::HapticDeviceState) -> Option<DeviceView> {
    let pose = convert::to_isometry(s.pose.as_ref()?).ok()?;
    let lin = s.velocity.as_ref().and_then(|t| t.linear_m_s.as_ref()).map(|v| convert::to_vector3(v, "velocity"));
    let velocity = match lin {
        Some(Ok(v)) => v,
        Some(Err(_)) => return None,
        None => Vector3::zeros(),
    };
    let mut angles = [0.0; 9];
    let glove = s.glove_angles_rad.len() == 9 && s.glove_angles_rad.iter().all(|a| a.is_finite());
    if glove {
        angles.copy_from_slice(&s.glove_angles_rad);
    }
    let valid_ns = s.header.as_ref().map_or(0, |h| if h.valid_ns != 0 { h.valid_ns } else { h.stamp_ns });
    Some(DeviceView { pose, velocity, angles, glove, clutch_bits: s.buttons, valid_ns })
}

pub struct HapticsService {
    cfg: HapticsConfig,
    shared: LeaderShared,
    drives_mapping: bool,
    monitor: Option<MonitorHandle>,
}

impl std::fmt::Debug for HapticsService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "HapticsService")
    }
}

impl HapticsService {
    /// Rendering beside an operator service that drives the shared mapping.
    #[must_use]
    pub fn new(cfg: HapticsConfig, shared: LeaderShared, monitor: Option<MonitorHandle>) -> Self {
        Self { cfg, shared, drives_mapping: false, monitor }
    }

    /// Rendering alone: it keeps its own mapping (clutch included) up to date.
    pub fn standalone(
        cfg: HapticsConfig,
        mapping: MappingConfig,
        monitor: Option<MonitorHandle>,
    ) -> Result<Self, String> {
        let shared = LeaderShared::new(OperatorMapping::new(mapping)?);
        Ok(Self { cfg, shared, drives_mapping: true, monitor })
    }

    async fn run_inner(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let cfg = self.cfg;
        let _presence = bus.declare_presence(SERVICE).await?;
        let force_pub = bus.publisher(&keys::HAPTIC_FORCE_COMMAND, SERVICE).await?;
        let event_pub = bus.publisher(&keys::HAPTIC_EVENTS, SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;
        let states = bus.subscriber(&keys::HAPTIC_DEVICE_STATE, SubscribeOptions::latest()).await?;
        let forces = bus
            .subscriber(
                &keys::FINGER_FORCES,
                SubscribeOptions::latest().stale_after(Duration::from_secs_f64(cfg.finger_forces_timeout_ms / 1e3)),
            )
            .await?;
        let mut channels = [FingerChannel::new(&cfg.finger); 3];
        let mut fade = Fade::default();
        // Forces that stop arriving fade out from their last value like a degraded link's (a
        // ramp, never a step the operator feels as a contact vanishing), and back in as soon
        // as they flow again (no recovery wait: the link itself is judged by `fade`).
        let mut stale_fade = Fade::default();
        let stale_link = crate::link::LinkConfig { recover_s: 0.0, ..cfg.link.clone() };
        let mut guard = LinkGuard::new(self.monitor.clone(), cfg.link.clone());
        let mut last_forces: Option<(Instant, v1::FingerForces)> = None;
        let mut last_valid_ns: Option<i64> = None;
        let mut link_issue: Option<String> = None;
        let (mut commands, mut bad_states, mut bad_forces, mut stale_cycles) = (0u64, 0u64, 0u64, 0u64);
        let forces_timeout = Duration::from_secs_f64(cfg.finger_forces_timeout_ms.max(0.0) / 1e3);
        let state_timeout = Duration::from_millis(cfg.state_timeout_ms.max(1));
        let mut health_tick = tokio::time::interval(Duration::from_secs(1));
        info!("haptic rendering running (passivity {})", if cfg.finger.passivity { "on" } else { "off" });
        loop {
            let state = tokio::select! {
                () = shutdown.wait() => break,
                s = states.recv_timeout(state_timeout) => s,
                _ = health_tick.tick() => {
                    let (state, issues) = match &link_issue {
                        Some(i) => (HealthState::Warn, vec![format!("feedback faded: {i}")]),
                        None => (HealthState::Ok, Vec::new()),
                    };
                    let counters = [("commands", commands), ("bad_states", bad_states), ("bad_finger_forces", bad_forces), ("stale_force_cycles", stale_cycles)];
                    if let Err(e) = health.report(state, issues, &counters).await {
                        warn!("health not sent: {e}");
                    }
                    continue;
                }
            };
            // No state: send nothing, so the devices' watchdog acts.
            let Ok(state) = state else { continue };
            let Some(dev) = view(&state) else {
                bad_states += 1;
                continue;
            };
            let dt = match last_valid_ns {
                Some(prev) if dev.valid_ns > prev => ((dev.valid_ns - prev) as f64 / 1e9).clamp(1e-4, 0.02),
                _ => 0.001,
            };
            last_valid_ns = Some(dev.valid_ns);

            if let Some(ff) = forces.latest() {
                let ok = ff.normal_force_n.len() >= 4 && ff.normal_force_n.iter().all(|f| f.is_finite());
                if ok {
                    for (g, src) in cfg.glove_sources.iter().enumerate() {
                        if let Some(e) = ff.energy_j.get(*src) {
                            channels[g].port.remote.update(*e);
                        }
                    }
                    last_forces = Some((Instant::now(), ff));
                } else {
                    bad_forces += 1;
                }
            }

            let degraded = guard.degraded().map(str::to_owned);
            // One event per change between healthy and degraded; the reason's text (it carries
            // the RTT and the pings lost) changing while degraded is no new event.
            if degraded.is_some() != link_issue.is_some() {
                let (kind, detail) = match &degraded {
                    Some(reason) => (
                        v1::HapticEventKind::LinkDegraded,
                        format!("feedback fades out, follower told to hold: {reason}"),
                    ),
                    None => (v1::HapticEventKind::LinkRecovered, "link healthy: feedback fades back in".to_owned()),
                };
                warn!("{detail}");
                let mut ev = v1::HapticEvent { header: None, kind: kind as i32, detail };
                if let Err(e) = event_pub.put(&mut ev).await {
                    warn!("haptic event not sent: {e}");
                }
            }
            link_issue = degraded;
            let gain = fade.step(link_issue.is_none(), dt, &cfg.link);

            let fresh =
                last_forces.as_ref().filter(|(at, ff)| at.elapsed() <= forces_timeout && !ff.stale).map(|(_, ff)| ff);
            if fresh.is_none() {
                stale_cycles += 1;
            }
            let gain = gain * stale_fade.step(fresh.is_some(), dt, &stale_link);
            // While they fade, the last forces received are what is faded.
            let fresh = fresh.or(last_forces.as_ref().map(|(_, ff)| ff));
            let fingers_ok = |g: usize| state.glove_fingers_ok.get(g).copied().unwrap_or(false);
            let mut finger_forces = [0.0; 3];
            for (g, ch) in channels.iter_mut().enumerate() {
                if dev.glove {
                    ch.observe_pitch(dev.angles[g * 3 + 1], dt, &cfg.finger);
                }
                let wanted = match fresh {
                    Some(ff) if fingers_ok(g) => ff.normal_force_n.get(cfg.glove_sources[g]).copied().unwrap_or(0.0),
                    _ => 0.0,
                };
                finger_forces[g] = ch.step(wanted, gain, dt, &cfg.finger);
            }
            let energy_in = [0, 1, 2].map(|g| channels[g].port.energy.input_j);
            let energy_out = [0, 1, 2].map(|g| channels[g].port.energy.output_j);
            self.shared.set_finger_energy(energy_in, energy_out);

            let clutch_bit = self.shared.with_mapping(|m| m.config().clutch_button);
            let clutch = clutch_bit < 32 && dev.clutch_bits & (1 << clutch_bit) != 0;
            let penetration = self.shared.with_mapping(|m| {
                if self.drives_mapping {
                    m.update(&dev.pose, clutch);
                }
                if m.clutching() { Vector3::zeros() } else { m.leader_penetration(&dev.pose) }
            });
            let w = arm_wrench(&penetration, &dev.velocity, &cfg.arm);
            let mut cmd = v1::HapticForceCommand {
                header: None,
                wrench: Some(v1::Wrench {
                    force_n: Some(v1::Vector3 { x: w[0], y: w[1], z: w[2] }),
                    torque_nm: Some(v1::Vector3 { x: w[3], y: w[4], z: w[5] }),
                }),
                finger_forces_n: finger_forces.to_vec(),
            };
            if let Err(e) = force_pub.put(&mut cmd).await {
                warn!("force command not sent: {e}");
            }
            commands += 1;
        }
        Ok(())
    }
}

impl Service for HapticsService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        self.run_inner(bus, shutdown).await
    }
}
