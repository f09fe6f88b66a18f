//! The devices as a bus service: the device loop on its own thread, its snapshots published as
//! `HapticDeviceState`, force commands (`HapticForceCommand`) taken on zenoh's receive thread
//! straight into the loop's setpoint slot, and events published (never dropped) and logged.

use std::{sync::Arc, time::Duration};

use teleop_bus::{
    Bus, Publisher, Service, Shutdown, SubscribeOptions, health::HealthReporter, keys, service::ServiceError,
};
use teleop_msgs::v1::{self, HealthState};
use tracing::{info, warn};

use crate::{
    api::VirtuoseLibrary,
    config::{DeviceBackend, DevicesConfig},
    device::{HapticArm, HapticGlove},
    device_loop::{DeviceEvent, DeviceHub, DeviceLoop, DeviceSnapshot, EventKind, Status},
    error::DeviceError,
    hglove::HGlove,
    sim::{SimArm, SimGlove, SimHandle, simulated_devices},
    types::ForceSetpoint,
    virtuose::VirtuoseArm,
};

pub const SERVICE: &str = "devices";

type Devices = (Box<dyn HapticArm>, Option<Box<dyn HapticGlove>>);

/// Opens the devices the configuration names.
pub fn open_devices(config: &DevicesConfig) -> Result<(Devices, Option<SimHandle>), DeviceError> {
    match config.device {
        DeviceBackend::Sim => {
            let (arm, glove, handle) = simulated_devices(config.sim.clone());
            let glove: Option<Box<dyn HapticGlove>> = if config.glove { Some(Box::new(glove)) } else { None };
            Ok(((Box::new(arm), glove), Some(handle)))
        }
        DeviceBackend::Virtuose => {
            let path = config.library.as_ref().ok_or_else(|| {
                DeviceError::Config(
                    "device = \"virtuose\" needs `library`, the path of the VirtuoseAPI shared library".into(),
                )
            })?;
            let lib = VirtuoseLibrary::load(path)?;
            let arm = VirtuoseArm::open(&lib, &config.virtuose)?;
            let glove: Option<Box<dyn HapticGlove>> =
                if config.glove { Some(Box::new(HGlove::open(&lib, &config.hglove)?)) } else { None };
            Ok(((Box::new(arm), glove), None))
        }
    }
}

/// The leader's devices on the bus.
pub struct DevicesService {
    config: DevicesConfig,
    prepared: Option<Devices>,
    hub: Option<(Arc<DeviceHub>, tokio::sync::mpsc::UnboundedReceiver<DeviceEvent>)>,
}

impl std::fmt::Debug for DevicesService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "DevicesService({:?})", self.config.device)
    }
}

impl DevicesService {
    /// Devices opened from `config` when the service runs.
    #[must_use]
    pub fn new(config: DevicesConfig) -> Self {
        Self { config, prepared: None, hub: None }
    }

    /// Simulated devices, and the handle that holds them (whatever `config.device` says).
    #[must_use]
    pub fn simulated(config: DevicesConfig) -> (Self, SimHandle) {
        let (arm, glove, handle): (SimArm, SimGlove, SimHandle) = simulated_devices(config.sim.clone());
        let glove: Option<Box<dyn HapticGlove>> = if config.glove { Some(Box::new(glove)) } else { None };
        (Self { config, prepared: Some((Box::new(arm), glove)), hub: None }, handle)
    }

    /// Devices opened by the caller (e.g. the fake library in a test).
    #[must_use]
    pub fn with_devices(config: DevicesConfig, arm: Box<dyn HapticArm>, glove: Option<Box<dyn HapticGlove>>) -> Self {
        Self { config, prepared: Some((arm, glove)), hub: None }
    }

    /// The hub the loop will use, for in-process observers (statistics, benchmarks).
    pub fn hub(&mut self) -> Arc<DeviceHub> {
        let (hub, _) = self.hub.get_or_insert_with(DeviceHub::new);
        Arc::clone(hub)
    }

    async fn run_inner(mut self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let (arm, glove) = match self.prepared.take() {
            Some(d) => d,
            None => open_devices(&self.config)?.0,
        };
        let description =
            format!("{}{}", arm.describe(), glove.as_ref().map(|g| format!(" + {}", g.describe())).unwrap_or_default());
        let (hub, mut events) = self.hub.take().unwrap_or_else(DeviceHub::new);
        let _presence = bus.declare_presence(SERVICE).await?;
        let state_pub = bus.publisher(&keys::HAPTIC_DEVICE_STATE, SERVICE).await?;
        let event_pub = bus.publisher(&keys::HAPTIC_EVENTS, SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;
        let slot = Arc::clone(&hub);
        let _forces = bus
            .subscribe_callback(
                &keys::HAPTIC_FORCE_COMMAND,
                SubscribeOptions::latest(),
                move |cmd: v1::HapticForceCommand| match setpoint_from(&cmd) {
                    Some(sp) => slot.set_setpoint(sp),
                    None => slot.count_rejected_setpoint(),
                },
            )
            .await?;
        let device_loop = DeviceLoop::start(arm, glove, self.config.device_loop.clone(), Arc::clone(&hub))?;
        info!("devices running: {description}");

        let every = u64::from(self.config.state_every.max(1));
        let mut snapshots = hub.snapshots();
        let mut health_tick = tokio::time::interval(Duration::from_secs(1));
        let mut last_issue: Option<String> = None;
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                changed = snapshots.changed() => {
                    if changed.is_err() {
                        break;
                    }
                    let snap = *snapshots.borrow_and_update();
                    if snap.cycle % every == 0 {
                        let mut msg = state_message(&snap);
                        if let Err(e) = state_pub.put(&mut msg).await {
                            warn!("device state not sent: {e}");
                        }
                    }
                }
                Some(event) = events.recv() => {
                    publish_event(&event_pub, &event).await;
                    last_issue = Some(event.detail);
                }
                _ = health_tick.tick() => {
                    let st = hub.stats();
                    let snap = hub.latest();
                    let (state, issues) = match snap.status {
                        Status::Ok => (HealthState::Ok, Vec::new()),
                        Status::Starting | Status::PoweredOff => (HealthState::Warn, vec![format!("devices powered off{}", last_issue.as_ref().map(|i| format!(" ({i})")).unwrap_or_default())]),
                        Status::EmergencyStop => (HealthState::Warn, vec!["emergency stop".into()]),
                        Status::Fault => (HealthState::Error, vec![last_issue.clone().unwrap_or_else(|| "device fault".into())]),
                    };
                    let counters = [
                        ("cycles", st.cycles),
                        ("missed_cycles", st.missed),
                        ("invalid_readings", st.invalid_readings),
                        ("device_errors", st.device_errors),
                        ("rejected_setpoints", st.rejected_setpoints),
                        ("clamped_setpoints", st.clamped_setpoints),
                        ("watchdog_trips", st.watchdog_trips),
                    ];
                    if let Err(e) = health.report(state, issues, &counters).await {
                        warn!("health not sent: {e}");
                    }
                }
            }
        }
        device_loop.stop();
        while let Ok(event) = events.try_recv() {
            publish_event(&event_pub, &event).await;
        }
        Ok(())
    }
}

async fn publish_event(publisher: &Publisher<v1::HapticEvent>, event: &DeviceEvent) {
    warn!("{}", event.detail);
    let mut msg = v1::HapticEvent { header: None, kind: event_kind(event.kind) as i32, detail: event.detail.clone() };
    if let Err(e) = publisher.put(&mut msg).await {
        warn!("haptic event not sent: {e}");
    }
}

impl Service for DevicesService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        self.run_inner(bus, shutdown).await
    }
}

/// A force command as a setpoint, or `None` if any number in it is unusable.
#[must_use]
pub fn setpoint_from(cmd: &v1::HapticForceCommand) -> Option<ForceSetpoint> {
    let mut sp = ForceSetpoint::ZERO;
    if let Some(w) = &cmd.wrench {
        let f = w.force_n.unwrap_or_default();
        let t = w.torque_nm.unwrap_or_default();
        sp.wrench = [f.x, f.y, f.z, t.x, t.y, t.z];
    }
    match cmd.finger_forces_n.len() {
        0 => {}
        3 => sp.finger_forces_n.copy_from_slice(&cmd.finger_forces_n),
        _ => return None,
    }
    let finite = sp.wrench.iter().chain(&sp.finger_forces_n).all(|v| v.is_finite());
    finite.then_some(sp)
}

fn event_kind(kind: EventKind) -> v1::HapticEventKind {
    use v1::HapticEventKind as K;
    match kind {
        EventKind::InvalidReading => K::InvalidReading,
        EventKind::FingerLost(_) => K::FingerLost,
        EventKind::FingerRecovered(_) => K::FingerRecovered,
        EventKind::EmergencyStop => K::EmergencyStop,
        EventKind::EmergencyStopCleared => K::EmergencyStopCleared,
        EventKind::WatchdogPowerOff => K::WatchdogPowerOff,
        EventKind::PowerRestored => K::PowerRestored,
        EventKind::DeviceError => K::DeviceError,
    }
}

fn pose(p: &[f64; 7]) -> v1::Pose {
    v1::Pose {
        position_m: Some(v1::Vector3 { x: p[0], y: p[1], z: p[2] }),
        orientation: Some(v1::Quaternion { x: p[3], y: p[4], z: p[5], w: p[6] }),
    }
}

fn wrench(w: &[f64; 6]) -> v1::Wrench {
    v1::Wrench {
        force_n: Some(v1::Vector3 { x: w[0], y: w[1], z: w[2] }),
        torque_nm: Some(v1::Vector3 { x: w[3], y: w[4], z: w[5] }),
    }
}

/// The wire form of a snapshot.
#[must_use]
pub fn state_message(s: &DeviceSnapshot) -> v1::HapticDeviceState {
    let (status, detail) = match s.status {
        Status::Starting => (v1::DeviceStatus::Unspecified, "starting"),
        Status::Ok => (v1::DeviceStatus::Ok, ""),
        Status::PoweredOff if s.watchdog_tripped => (v1::DeviceStatus::PoweredOff, "watchdog: no fresh force setpoint"),
        Status::PoweredOff => (v1::DeviceStatus::PoweredOff, "powered off"),
        Status::EmergencyStop => (v1::DeviceStatus::EmergencyStop, "emergency stop"),
        Status::Fault => (v1::DeviceStatus::Fault, "invalid reading or device error"),
    };
    let v = &s.arm.velocity;
    v1::HapticDeviceState {
        header: Some(v1::Header { valid_ns: s.stamp_ns, ..Default::default() }),
        pose: Some(pose(&s.arm.pose)),
        physical_pose: Some(pose(&s.arm.physical_pose)),
        velocity: Some(v1::Twist {
            linear_m_s: Some(v1::Vector3 { x: v[0], y: v[1], z: v[2] }),
            angular_rad_s: Some(v1::Vector3 { x: v[3], y: v[4], z: v[5] }),
        }),
        dead_man: s.arm.dead_man,
        emergency_stop: s.arm.emergency_stop,
        buttons: s.arm.buttons,
        powered: s.arm.powered && !s.watchdog_tripped,
        glove_angles_rad: if s.glove_present {
            s.glove.angles_rad.iter().flatten().copied().collect()
        } else {
            Vec::new()
        },
        status: status as i32,
        detail: detail.into(),
        glove_fingers_ok: if s.glove_present { s.glove.finger_ok.to_vec() } else { Vec::new() },
        rendered_finger_forces_n: s.rendered.finger_forces_n.to_vec(),
        rendered_wrench: Some(wrench(&s.rendered.wrench)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_commands_are_validated() {
        let mut cmd = v1::HapticForceCommand {
            header: None,
            wrench: Some(wrench(&[1.0, 2.0, 3.0, 0.1, 0.2, 0.3])),
            finger_forces_n: vec![1.0, 2.0, 3.0],
        };
        let sp = setpoint_from(&cmd).expect("valid");
        assert_eq!(sp.wrench, [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]);
        cmd.finger_forces_n = vec![1.0];
        assert!(setpoint_from(&cmd).is_none());
        cmd.finger_forces_n = vec![1.0, f64::NAN, 0.0];
        assert!(setpoint_from(&cmd).is_none());
        cmd.finger_forces_n.clear();
        cmd.wrench = Some(wrench(&[f64::INFINITY, 0.0, 0.0, 0.0, 0.0, 0.0]));
        assert!(setpoint_from(&cmd).is_none());
    }

    #[test]
    fn virtuose_backend_needs_a_library() {
        let cfg = DevicesConfig { device: DeviceBackend::Virtuose, ..DevicesConfig::default() };
        let err = open_devices(&cfg).err().expect("no library configured").to_string();
        assert!(err.contains("library"), "{err}");
    }
}
