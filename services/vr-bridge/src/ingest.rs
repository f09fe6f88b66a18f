//! Bus → hub: one task per stream subscribes, encodes each message once, and publishes the
//! frame in the hub. Also the status panel (2 Hz) and the controller's command publisher.

use std::{
    sync::{Arc, Mutex, atomic::Ordering::Relaxed},
    time::{Duration, Instant},
};

use teleop_bus::{Bus, Shutdown, Site, SubscribeOptions, keys, now_ns, ratelimit::RateLimiter};
use teleop_msgs::{convert, v1};
use tokio::task::JoinSet;
use tracing::warn;

use crate::{
    BridgeError, VrBridgeConfig,
    hub::{Hub, MeshOut},
    wire::{self, Kind, Status},
};

/// What the status panel and the controller need from the arm stream.
#[derive(Debug, Default, Clone)]
pub struct ArmSnapshot {
    pub mode: i32,
    pub joints_rad: Vec<f64>,
    pub received_at: Option<Instant>,
}

#[derive(Debug, Default)]
struct EventState {
    protective_stop: bool,
    emergency_stop: bool,
    last: String,
}

/// Everything the ingest tasks share beside the hub.
#[derive(Debug, Default)]
pub struct Shared {
    pub arm: Mutex<ArmSnapshot>,
    events: Mutex<EventState>,
    monitor: Mutex<Option<v1::SiteStats>>,
    /// The robot and the link whose pose the controller commands (for the clutch's anchor).
    model: Option<(crate::robot::RobotModel, usize)>,
}

impl Shared {
    #[must_use]
    pub fn new(model: Option<(crate::robot::RobotModel, usize)>) -> Self {
        Self { model, ..Self::default() }
    }

    /// Pose of the commanded link from the arm's latest joint positions, if they are fresh.
    #[must_use]
    pub fn command_link_pose(&self, max_age: Duration) -> Option<nalgebra::Isometry3<f64>> {
        let (model, link) = self.model.as_ref()?;
        let arm = self.arm.lock().ok()?;
        arm.received_at.filter(|t| t.elapsed() < max_age)?;
        model.link_poses(&arm.joints_rad, &[]).get(*link).copied()
    }
}

/// Waits for the next message or shutdown.
async fn next<M: teleop_msgs::Stamped>(sub: &teleop_bus::Subscriber<M>, shutdown: &Shutdown) -> Option<M> {
    tokio::select! {
        () = shutdown.wait() => None,
        m = sub.recv() => Some(m),
    }
}

/// Starts every ingest task. Subscriptions are declared before this returns.
pub async fn start(
    bus: &Bus,
    hub: &Arc<Hub>,
    shared: &Arc<Shared>,
    config: &VrBridgeConfig,
    shutdown: &Shutdown,
    tasks: &mut JoinSet<()>,
) -> Result<(), BridgeError> {
    let stale = Duration::from_millis(config.stale_after_ms);
    let period = Duration::from_secs_f64(1.0 / config.state_rate_hz);

    let arm = bus.subscriber(&keys::ARM_STATE, SubscribeOptions::latest().stale_after(stale)).await?;
    let hand = bus.subscriber(&keys::HAND_STATE, SubscribeOptions::latest().stale_after(stale)).await?;
    let mesh = bus.subscriber(&keys::SHAPE_MESH, SubscribeOptions::latest()).await?;
    let trial =
        bus.subscriber(&keys::TRIAL_STATE, SubscribeOptions::latest().stale_after(Duration::from_secs(2))).await?;
    let forces = bus.subscriber(&keys::FINGER_FORCES, SubscribeOptions::latest().stale_after(stale)).await?;
    let events = bus.subscriber(&keys::ARM_EVENTS, SubscribeOptions::default()).await?;
    let monitor = bus.subscriber(&keys::monitor_stats(bus.site()), SubscribeOptions::latest()).await?;
    let ages = [Arc::clone(arm.stats()), Arc::clone(hand.stats()), Arc::clone(mesh.stats()), Arc::clone(trial.stats())];
    let stale_limit_s = stale.as_secs_f64();

    {
        let (hub, shared, sd) = (Arc::clone(hub), Arc::clone(shared), shutdown.clone());
        tasks.spawn(async move {
            while let Some(m) = next(&arm, &sd).await {
                if let Ok(mut a) = shared.arm.lock() {
                    a.mode = m.mode;
                    a.joints_rad.clone_from(&m.joint_positions_rad);
                    a.received_at = Some(Instant::now());
                }
                let stamp = m.header.as_ref().map_or(0, |h| h.stamp_ns);
                if let Ok(f) = wire::encode_joints(Kind::Arm, stamp, m.mode, &m.joint_positions_rad) {
                    hub.arm.send_replace(Some(f));
                }
                // The latest-wins queue keeps the newest state while we sleep.
                tokio::time::sleep(period).await;
            }
        });
    }
    {
        let (hub, sd) = (Arc::clone(hub), shutdown.clone());
        tasks.spawn(async move {
            while let Some(m) = next(&hand, &sd).await {
                let stamp = m.header.as_ref().map_or(0, |h| h.stamp_ns);
                if let Ok(f) = wire::encode_joints(Kind::Hand, stamp, m.mode, &m.joint_positions_rad) {
                    hub.hand.send_replace(Some(f));
                }
                tokio::time::sleep(period).await;
            }
        });
    }
    {
        let (hub, sd, max_tris) = (Arc::clone(hub), shutdown.clone(), config.max_mesh_triangles);
        tasks.spawn(async move {
            let log = RateLimiter::new(Duration::from_secs(1));
            while let Some(m) = next(&mesh, &sd).await {
                match wire::encode_mesh(&m, max_tris) {
                    Ok(frame) => {
                        hub.counters.meshes_forwarded.fetch_add(1, Relaxed);
                        let stamp_ns = m.header.as_ref().map_or(0, |h| h.stamp_ns);
                        hub.mesh.send_replace(Some(MeshOut { frame, revision: m.revision, stamp_ns }));
                    }
                    Err(e) => {
                        hub.counters.meshes_refused.fetch_add(1, Relaxed);
                        if let Some(suppressed) = log.allow() {
                            warn!(suppressed, revision = m.revision, "mesh not shown: {e}");
                        }
                    }
                }
            }
        });
    }
    {
        let (hub, sd) = (Arc::clone(hub), shutdown.clone());
        tasks.spawn(async move {
            while let Some(m) = next(&trial, &sd).await {
                if let Ok(f) = wire::encode_trial(&m) {
                    hub.trial.send_replace(Some(f));
                }
            }
        });
    }
    {
        let (hub, sd) = (Arc::clone(hub), shutdown.clone());
        // Vibration needs no more than the headset's frame rate.
        tasks.spawn(async move {
            while let Some(m) = next(&forces, &sd).await {
                if let Ok(f) = wire::encode_forces(&m) {
                    hub.forces.send_replace(Some(f));
                }
                tokio::time::sleep(period).await;
            }
        });
    }
    {
        let (hub, shared, sd) = (Arc::clone(hub), Arc::clone(shared), shutdown.clone());
        tasks.spawn(async move {
            while let Some(e) = next(&events, &sd).await {
                if let Ok(mut s) = shared.events.lock() {
                    use v1::ArmEventKind as K;
                    match K::try_from(e.kind).unwrap_or(K::Unspecified) {
                        K::ProtectiveStop => s.protective_stop = true,
                        K::ProtectiveStopCleared | K::Resumed => {
                            s.protective_stop = false;
                            s.emergency_stop = false;
                        }
                        K::EmergencyStop => s.emergency_stop = true,
                        _ => {}
                    }
                    let name = K::try_from(e.kind).map_or("unknown event", |k| k.as_str_name());
                    s.last = if e.detail.is_empty() { name.to_owned() } else { format!("{name}: {}", e.detail) };
                }
                if let Ok(f) = wire::encode_arm_event(&e) {
                    // No page connected is not an error.
                    let _ = hub.events.send(f);
                }
            }
        });
    }
    {
        let (shared, sd) = (Arc::clone(shared), shutdown.clone());
        tasks.spawn(async move {
            while let Some(m) = next(&monitor, &sd).await {
                if let Ok(mut s) = shared.monitor.lock() {
                    *s = Some(m);
                }
            }
        });
    }
    {
        let (hub, shared, sd, controller_input) =
            (Arc::clone(hub), Arc::clone(shared), shutdown.clone(), config.controller.enabled);
        let peer = bus.site().peer();
        tasks.spawn(async move {
            let mut tick = tokio::time::interval(Duration::from_millis(500));
            loop {
                tokio::select! {
                    () = sd.wait() => break,
                    _ = tick.tick() => {}
                }
                let ages_s = ages.each_ref().map(|s| s.age_s().map_or(-1.0, |a| a as f32));
                let status = compose_status(&shared, &hub, peer, ages_s, stale_limit_s, controller_input);
                if let Ok(f) = wire::encode_status(&status) {
                    hub.status.send_replace(Some(f));
                }
            }
        });
    }
    Ok(())
}

fn compose_status(
    shared: &Shared,
    hub: &Hub,
    peer: Site,
    ages_s: [f32; 4],
    stale_limit_s: f64,
    controller_input: bool,
) -> Status {
    let mut s = Status {
        ages_s,
        controller_input,
        clients: hub.counters.clients_now.load(Relaxed) as u32,
        ..Status::default()
    };
    if let Ok(m) = shared.monitor.lock()
        && let Some(stats) = m.as_ref()
    {
        if let Some(link) = stats.links.iter().find(|l| l.remote_site == peer.as_str()) {
            if let Some(rtt) = link.rtt.as_ref().filter(|r| r.samples > 0) {
                s.rtt_ms = Some((rtt.p50_ms as f32, rtt.p99_ms as f32));
            }
            s.link_degraded = link.degraded;
        }
        s.stale.extend(stats.streams.iter().filter(|st| st.stale).map(|st| st.key.clone()));
    }
    // The bridge's own view: arm and hand must be fresh; mesh and trial change only on events.
    for (age, key) in ages_s[..2].iter().zip([keys::ARM_STATE.key(), keys::HAND_STATE.key()]) {
        if f64::from(*age) > stale_limit_s && !s.stale.contains(&key) {
            s.stale.push(key);
        }
    }
    if let Ok(a) = shared.arm.lock() {
        s.arm_mode = a.mode;
        if a.mode == v1::ArmMode::ProtectiveStop as i32 {
            s.protective_stop = true;
        }
        if a.mode == v1::ArmMode::EmergencyStop as i32 {
            s.emergency_stop = true;
        }
    }
    if let Ok(e) = shared.events.lock() {
        s.protective_stop |= e.protective_stop;
        s.emergency_stop |= e.emergency_stop;
        s.last_event.clone_from(&e.last);
    }
    s
}

/// Publishes the controller's arm and hand commands at the configured rate.
pub async fn start_controller_publisher(
    bus: &Bus,
    hub: &Arc<Hub>,
    shutdown: &Shutdown,
    tasks: &mut JoinSet<()>,
) -> Result<(), BridgeError> {
    let Some(controller) = hub.controller.as_ref() else {
        return Ok(());
    };
    let arm = bus.publisher(&keys::ARM_COMMAND, crate::SERVICE).await?;
    let hand = bus.publisher(&keys::HAND_COMMAND, crate::SERVICE).await?;
    let period = Duration::from_secs_f64(1.0 / controller.config().command_rate_hz);
    let frame = controller.config().command_frame.clone();
    let (hub, sd) = (Arc::clone(hub), shutdown.clone());
    tasks.spawn(async move {
        let Some(controller) = hub.controller.as_ref() else {
            return;
        };
        let mut tick = tokio::time::interval(period);
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let log = RateLimiter::new(Duration::from_secs(5));
        let mut arm_msg = v1::ArmCommand { frame, ..Default::default() };
        let mut hand_msg = v1::HandCommand::default();
        loop {
            tokio::select! {
                () = sd.wait() => break,
                _ = tick.tick() => {}
            }
            let c = controller.commands(Instant::now());
            arm_msg.target_pose = c.target.as_ref().map(convert::pose);
            arm_msg.enable = c.arm_enable && c.target.is_some();
            arm_msg.hold = c.arm_hold;
            hand_msg.joint_targets_rad.clear();
            if let Some(t) = c.hand_targets_rad {
                hand_msg.joint_targets_rad.extend_from_slice(&t);
            }
            hand_msg.enable = c.hand_enable;
            hand_msg.hold = !c.hand_enable;
            let (a, h) = (arm.put(&mut arm_msg).await, hand.put(&mut hand_msg).await);
            if let Err(e) = a.and(h)
                && let Some(suppressed) = log.allow()
            {
                warn!(suppressed, "publishing controller commands: {e}");
            }
        }
    });
    Ok(())
}

/// Stamp to now, for the timing figures (ns).
#[must_use]
pub fn since_stamp_ns(stamp_ns: i64) -> i64 {
    now_ns() - stamp_ns
}
