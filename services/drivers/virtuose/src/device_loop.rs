//! The device loop: one thread, 1 kHz, that reads the Virtuose (and every other cycle the
//! glove), checks every reading, renders the latest force setpoint, and owns the safety
//! decisions that must act within a cycle:
//!
//! - a reading that is NaN, infinite or out of range → zero force this cycle, event;
//! - a glove finger that stops answering → its force zero, event (and recovery, event);
//! - the emergency stop → zero force while it is pressed, event;
//! - no fresh setpoint for `watchdog_ms` → zero force and power off, event; power comes back
//!   (event) when setpoints are fresh again, if `rearm` is set;
//! - setpoints are clamped (force and torque norms, finger forces) and non-finite ones zeroed.
//!
//! Services talk to it through a [`DeviceHub`]: setpoints in, snapshots and events out. The
//! loop allocates nothing per cycle (events, rare, carry a string).

use std::{
    sync::{
        Arc, Mutex, MutexGuard,
        atomic::{AtomicBool, Ordering},
    },
    thread::JoinHandle,
    time::{Duration, Instant},
};

use tokio::sync::{mpsc, watch};

use crate::{
    device::{HapticArm, HapticGlove},
    types::{ArmReading, ForceSetpoint, GLOVE_FINGERS, GloveReading, ReadingLimits, clamp_norm},
};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LoopConfig {
    /// Device loop period (s): 1 kHz.
    pub period_s: f64,
    /// The glove is served every this many cycles (2 → 500 Hz).
    pub glove_every: u32,
    /// No fresh setpoint for this long → zero force and power off (ms).
    pub watchdog_ms: f64,
    /// Power the devices again when setpoints are fresh after a watchdog trip.
    pub rearm: bool,
    pub force_limit_n: f64,
    pub torque_limit_nm: f64,
    pub finger_force_limit_n: f64,
    /// A finger that failed this many reads in a row is lost.
    pub finger_lost_after: u32,
    pub limits: ReadingLimits,
}

impl Default for LoopConfig {
    fn default() -> Self {
        Self {
            period_s: 0.001,
            glove_every: 2,
            watchdog_ms: 30.0,
            rearm: true,
            force_limit_n: 10.0,
            torque_limit_nm: 1.0,
            finger_force_limit_n: 10.0,
            finger_lost_after: 3,
            limits: ReadingLimits::default(),
        }
    }
}

/// The devices' overall state, as the loop judged it in its last cycle.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Status {
    #[default]
    Starting,
    Ok,
    /// Powered off (by the watchdog, or by the controller).
    PoweredOff,
    EmergencyStop,
    /// The arm's reading was unusable or its calls failed.
    Fault,
}

/// What the loop knows after one cycle.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct DeviceSnapshot {
    pub cycle: u64,
    /// Wall-clock time of the reading (ns since the UNIX epoch).
    pub stamp_ns: i64,
    pub arm: ArmReading,
    /// The arm reading passed the checks (when false, `arm` is the last good one).
    pub arm_valid: bool,
    pub glove: GloveReading,
    pub glove_present: bool,
    pub status: Status,
    /// What was written to the devices in this cycle.
    pub rendered: ForceSetpoint,
    pub watchdog_tripped: bool,
}

/// Something the operator or a supervisor must hear about.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    InvalidReading,
    FingerLost(usize),
    FingerRecovered(usize),
    EmergencyStop,
    EmergencyStopCleared,
    WatchdogPowerOff,
    PowerRestored,
    DeviceError,
}

#[derive(Debug, Clone, PartialEq)]
pub struct DeviceEvent {
    pub kind: EventKind,
    pub detail: String,
}

/// Counters and cycle-time histograms of the loop.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoopStats {
    pub cycles: u64,
    /// Periods whose whole slot passed without a cycle (the loop was late by more than one period).
    pub missed: u64,
    pub invalid_readings: u64,
    pub device_errors: u64,
    pub rejected_setpoints: u64,
    pub clamped_setpoints: u64,
    pub watchdog_trips: u64,
    /// Work time of a cycle (read, decide, write), µs buckets.
    pub cycle_us: Histogram,
    /// Start-to-start interval, µs buckets.
    pub period_us: Histogram,
}

/// 1 µs buckets up to 50 ms, and the exact maximum.
#[derive(Debug, Clone, PartialEq)]
pub struct Histogram {
    buckets: Vec<u64>,
    count: u64,
    max_us: f64,
}

const HIST_BUCKETS: usize = 50_000;

impl Histogram {
    #[must_use]
    pub fn new() -> Self {
        Self { buckets: vec![0; HIST_BUCKETS + 1], count: 0, max_us: 0.0 }
    }

    pub fn record(&mut self, d: Duration) {
        let us = d.as_secs_f64() * 1e6;
        let i = (us as usize).min(HIST_BUCKETS);
        self.buckets[i] += 1;
        self.count += 1;
        self.max_us = self.max_us.max(us);
    }

    #[must_use]
    pub fn count(&self) -> u64 {
        self.count
    }

    #[must_use]
    pub fn max_us(&self) -> f64 {
        self.max_us
    }

    /// The `q` quantile (upper edge of its bucket), µs.
    #[must_use]
    pub fn quantile_us(&self, q: f64) -> f64 {
        if self.count == 0 {
            return 0.0;
        }
        let target = ((q * self.count as f64).ceil() as u64).clamp(1, self.count);
        let mut seen = 0;
        for (i, n) in self.buckets.iter().enumerate() {
            seen += n;
            if seen >= target {
                return (i + 1) as f64;
            }
        }
        self.max_us
    }
}

impl Default for Histogram {
    fn default() -> Self {
        Self::new()
    }
}

/// The meeting point of the loop and the services.
#[derive(Debug)]
pub struct DeviceHub {
    setpoint: Mutex<Option<(Instant, ForceSetpoint)>>,
    snapshot: watch::Sender<DeviceSnapshot>,
    events: mpsc::UnboundedSender<DeviceEvent>,
    stats: Mutex<LoopStats>,
    stop: AtomicBool,
}

fn relock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl DeviceHub {
    /// A hub and the receiving end of its events.
    #[must_use]
    pub fn new() -> (Arc<Self>, mpsc::UnboundedReceiver<DeviceEvent>) {
        let (events, rx) = mpsc::unbounded_channel();
        let (snapshot, _) = watch::channel(DeviceSnapshot::default());
        let hub = Arc::new(Self {
            setpoint: Mutex::new(None),
            snapshot,
            events,
            stats: Mutex::new(LoopStats::default()),
            stop: AtomicBool::new(false),
        });
        (hub, rx)
    }

    /// A fresh setpoint (the loop clamps it).
    pub fn set_setpoint(&self, setpoint: ForceSetpoint) {
        *relock(&self.setpoint) = Some((Instant::now(), setpoint));
    }

    #[must_use]
    pub fn snapshots(&self) -> watch::Receiver<DeviceSnapshot> {
        self.snapshot.subscribe()
    }

    #[must_use]
    pub fn latest(&self) -> DeviceSnapshot {
        *self.snapshot.borrow()
    }

    #[must_use]
    pub fn stats(&self) -> LoopStats {
        relock(&self.stats).clone()
    }

    /// Counts a setpoint refused before it reached the loop (e.g. undecodable numbers).
    pub fn count_rejected_setpoint(&self) {
        relock(&self.stats).rejected_setpoints += 1;
    }

    pub fn request_stop(&self) {
        self.stop.store(true, Ordering::Release);
    }

    fn stopping(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }

    fn emit(&self, kind: EventKind, detail: String) {
        let _ = self.events.send(DeviceEvent { kind, detail });
    }
}

/// A running device loop.
#[derive(Debug)]
pub struct DeviceLoop {
    hub: Arc<DeviceHub>,
    thread: Option<JoinHandle<()>>,
}

impl DeviceLoop {
    /// Starts the loop thread on `arm` (and `glove`). The devices are powered off and left
    /// with zero force when the loop stops.
    pub fn start(
        arm: Box<dyn HapticArm>,
        glove: Option<Box<dyn HapticGlove>>,
        config: LoopConfig,
        hub: Arc<DeviceHub>,
    ) -> std::io::Result<Self> {
        let h = Arc::clone(&hub);
        let thread = std::thread::Builder::new()
            .name("haptic-device-loop".into())
            .spawn(move || Runner::new(arm, glove, config, h).run())?;
        Ok(Self { hub, thread: Some(thread) })
    }

    #[must_use]
    pub fn hub(&self) -> &Arc<DeviceHub> {
        &self.hub
    }

    /// Stops the loop and waits for it (it leaves the devices unpowered).
    pub fn stop(mut self) {
        self.stop_inner();
    }

    fn stop_inner(&mut self) {
        self.hub.request_stop();
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for DeviceLoop {
    fn drop(&mut self) {
        self.stop_inner();
    }
}

struct Runner {
    arm: Box<dyn HapticArm>,
    glove: Option<Box<dyn HapticGlove>>,
    cfg: LoopConfig,
    hub: Arc<DeviceHub>,
    arm_name: String,
    last_good_arm: ArmReading,
    glove_reading: GloveReading,
    finger_failures: [u32; 3],
    finger_lost: [bool; 3],
    finger_invalid: [bool; 3],
    arm_bad: bool,
    estop: bool,
    tripped: bool,
    write_failing: bool,
    cycle: u64,
}

impl Runner {
    fn new(arm: Box<dyn HapticArm>, glove: Option<Box<dyn HapticGlove>>, cfg: LoopConfig, hub: Arc<DeviceHub>) -> Self {
        let arm_name = arm.describe();
        Self {
            arm,
            glove,
            cfg,
            hub,
            arm_name,
            last_good_arm: ArmReading::default(),
            glove_reading: GloveReading { finger_ok: [true; 3], ..GloveReading::default() },
            finger_failures: [0; 3],
            finger_lost: [false; 3],
            finger_invalid: [false; 3],
            arm_bad: false,
            estop: false,
            // Off until the first fresh setpoint: powering on is the re-arm path, whether
            // setpoints were already flowing at the first cycle or not.
            tripped: true,
            write_failing: false,
            cycle: 0,
        }
    }

    fn run(mut self) {
        let period = Duration::from_secs_f64(self.cfg.period_s.clamp(1e-4, 1.0));
        let mut next = Instant::now();
        let mut last_start: Option<Instant> = None;
        while !self.hub.stopping() {
            let start = Instant::now();
            let snapshot = self.cycle();
            let work = start.elapsed();
            self.hub.snapshot.send_replace(snapshot);
            {
                let mut st = relock(&self.hub.stats);
                st.cycles += 1;
                st.cycle_us.record(work);
                if let Some(prev) = last_start {
                    st.period_us.record(start.duration_since(prev));
                }
            }
            last_start = Some(start);
            next += period;
            let now = Instant::now();
            if now > next + period {
                // Whole slots passed: count them as missed and realign rather than burst.
                let behind = now.duration_since(next).as_secs_f64() / period.as_secs_f64();
                relock(&self.hub.stats).missed += behind.floor() as u64;
                next = now;
            } else if next > now {
                std::thread::sleep(next - now);
            }
        }
        self.shutdown();
    }

    fn shutdown(&mut self) {
        let _ = self.arm.write_wrench(&[0.0; 6]);
        let _ = self.arm.set_power(false);
        if let Some(g) = self.glove.as_mut() {
            for f in 0..3 {
                let _ = g.write_finger_force(f, 0.0);
            }
            let _ = g.set_power(false);
        }
    }

    fn count(&self, f: impl FnOnce(&mut LoopStats)) {
        f(&mut relock(&self.hub.stats));
    }

    fn read_arm(&mut self) -> bool {
        match self.arm.read() {
            Ok(r) => match self.cfg.limits.check_arm(&r) {
                None => {
                    self.last_good_arm = r;
                    self.arm_bad = false;
                    true
                }
                Some(reason) => {
                    self.count(|s| s.invalid_readings += 1);
                    if !self.arm_bad {
                        self.hub.emit(EventKind::InvalidReading, format!("{}: {reason}", self.arm_name));
                    }
                    self.arm_bad = true;
                    false
                }
            },
            Err(e) => {
                self.count(|s| s.device_errors += 1);
                if !self.arm_bad {
                    self.hub.emit(EventKind::DeviceError, e.to_string());
                }
                self.arm_bad = true;
                false
            }
        }
    }

    fn read_glove(&mut self) {
        let Some(glove) = self.glove.as_mut() else {
            return;
        };
        for f in 0..3 {
            match glove.read_finger(f) {
                Ok(a) => {
                    self.finger_failures[f] = 0;
                    if self.finger_lost[f] {
                        self.finger_lost[f] = false;
                        self.hub.emit(
                            EventKind::FingerRecovered(f),
                            format!("glove finger {} answers again", GLOVE_FINGERS[f]),
                        );
                    }
                    match self.cfg.limits.check_finger(&a) {
                        None => {
                            self.glove_reading.angles_rad[f] = a;
                            self.finger_invalid[f] = false;
                        }
                        Some(reason) => {
                            relock(&self.hub.stats).invalid_readings += 1;
                            if !self.finger_invalid[f] {
                                self.hub.emit(
                                    EventKind::InvalidReading,
                                    format!("glove finger {}: {reason}", GLOVE_FINGERS[f]),
                                );
                            }
                            self.finger_invalid[f] = true;
                        }
                    }
                }
                Err(e) => {
                    relock(&self.hub.stats).device_errors += 1;
                    self.finger_failures[f] = self.finger_failures[f].saturating_add(1);
                    if self.finger_failures[f] >= self.cfg.finger_lost_after && !self.finger_lost[f] {
                        self.finger_lost[f] = true;
                        self.hub.emit(
                            EventKind::FingerLost(f),
                            format!("glove finger {} stopped answering: {e}", GLOVE_FINGERS[f]),
                        );
                    }
                }
            }
            // A finger is usable when it answered recently with a sane reading.
            self.glove_reading.finger_ok[f] = self.finger_failures[f] == 0 && !self.finger_invalid[f];
        }
    }

    /// The setpoint to render, clamped, and whether the watchdog holds.
    fn setpoint(&mut self) -> Option<ForceSetpoint> {
        let latest = *relock(&self.hub.setpoint);
        let watchdog = Duration::from_secs_f64(self.cfg.watchdog_ms.max(0.0) / 1e3);
        let fresh = latest.filter(|(at, _)| at.elapsed() <= watchdog);
        let (_, mut sp) = fresh?;
        let mut clamped = clamp_norm(&mut sp.wrench[0..3], self.cfg.force_limit_n);
        clamped |= clamp_norm(&mut sp.wrench[3..6], self.cfg.torque_limit_nm);
        let lim = self.cfg.finger_force_limit_n;
        for f in &mut sp.finger_forces_n {
            if !f.is_finite() {
                *f = 0.0;
                clamped = true;
            } else if f.abs() > lim {
                *f = f.clamp(-lim, lim);
                clamped = true;
            }
        }
        if clamped {
            self.count(|s| s.clamped_setpoints += 1);
        }
        Some(sp)
    }

    fn cycle(&mut self) -> DeviceSnapshot {
        self.cycle += 1;
        let arm_ok = self.read_arm();
        let glove_cycle =
            self.glove.is_some() && (self.cycle - 1).is_multiple_of(u64::from(self.cfg.glove_every.max(1)));
        if glove_cycle {
            self.read_glove();
        }

        let estop = arm_ok && self.last_good_arm.emergency_stop;
        if estop != self.estop {
            let (kind, what) = if estop {
                (EventKind::EmergencyStop, "emergency stop pressed: zero force")
            } else {
                (EventKind::EmergencyStopCleared, "emergency stop released")
            };
            self.hub.emit(kind, format!("{}: {what}", self.arm_name));
            self.estop = estop;
        }

        let setpoint = self.setpoint();
        match (setpoint.is_some(), self.tripped) {
            (false, false) => {
                self.tripped = true;
                self.count(|s| s.watchdog_trips += 1);
                let _ = self.arm.write_wrench(&[0.0; 6]);
                let _ = self.arm.set_power(false);
                if let Some(g) = self.glove.as_mut() {
                    for f in 0..3 {
                        let _ = g.write_finger_force(f, 0.0);
                    }
                    let _ = g.set_power(false);
                }
                let ms = self.cfg.watchdog_ms;
                if self.cycle > 1 {
                    self.hub.emit(
                        EventKind::WatchdogPowerOff,
                        format!("no fresh force setpoint for {ms} ms: zero force, power off"),
                    );
                }
            }
            (true, true) if self.cfg.rearm => {
                self.tripped = false;
                let mut ok = self.arm.set_power(true).is_ok();
                if let Some(g) = self.glove.as_mut() {
                    ok &= g.set_power(true).is_ok();
                }
                self.hub.emit(
                    EventKind::PowerRestored,
                    format!("fresh setpoints: power {}", if ok { "restored" } else { "restore FAILED" }),
                );
            }
            _ => {}
        }

        let mut out = ForceSetpoint::ZERO;
        if let Some(sp) = setpoint.filter(|_| !self.tripped && arm_ok && !estop) {
            out.wrench = sp.wrench;
        }
        if let Some(sp) = setpoint.filter(|_| !self.tripped && !estop) {
            for f in 0..3 {
                if self.glove_reading.finger_ok[f] {
                    out.finger_forces_n[f] = sp.finger_forces_n[f];
                }
            }
        }
        if !self.tripped {
            let mut failed = self.arm.write_wrench(&out.wrench).err();
            if glove_cycle && let Some(g) = self.glove.as_mut() {
                for f in 0..3 {
                    if !self.finger_lost[f]
                        && let Err(e) = g.write_finger_force(f, out.finger_forces_n[f])
                    {
                        failed.get_or_insert(e);
                    }
                }
            }
            match failed {
                Some(e) => {
                    self.count(|s| s.device_errors += 1);
                    if !self.write_failing {
                        self.hub.emit(EventKind::DeviceError, e.to_string());
                    }
                    self.write_failing = true;
                }
                None => self.write_failing = false,
            }
        }

        let status = if estop {
            Status::EmergencyStop
        } else if !arm_ok {
            Status::Fault
        } else if self.tripped || !self.last_good_arm.powered {
            Status::PoweredOff
        } else {
            Status::Ok
        };
        DeviceSnapshot {
            cycle: self.cycle,
            stamp_ns: teleop_bus::now_ns(),
            arm: self.last_good_arm,
            arm_valid: arm_ok,
            glove: self.glove_reading,
            glove_present: self.glove.is_some(),
            status,
            rendered: out,
            watchdog_tripped: self.tripped,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sim::{ArmFault, SimConfig, simulated_devices};

    fn started() -> (DeviceLoop, mpsc::UnboundedReceiver<DeviceEvent>, crate::sim::SimHandle) {
        let (arm, glove, op) = simulated_devices(SimConfig::default());
        op.set_dead_man(true);
        let (hub, events) = DeviceHub::new();
        let lp = DeviceLoop::start(Box::new(arm), Some(Box::new(glove)), LoopConfig::default(), hub).expect("thread");
        (lp, events, op)
    }

    /// Waits until the device renders the fed setpoints. Whether the loop's first cycle saw
    /// no setpoint (a trip, then `PowerRestored`) or already a fresh one (no event at all)
    /// depends on thread start-up order, so the tests wait for the rendering itself.
    fn wait_rendering(op: &crate::sim::SimHandle) {
        let deadline = Instant::now() + Duration::from_secs(10);
        while !(op.snapshot().arm_powered && op.snapshot().rendered_wrench.iter().any(|w| *w != 0.0)) {
            assert!(Instant::now() < deadline, "setpoints not rendered within 10 s");
            std::thread::sleep(Duration::from_millis(2));
        }
    }

    fn wait_for(events: &mut mpsc::UnboundedReceiver<DeviceEvent>, want: impl Fn(&EventKind) -> bool) -> DeviceEvent {
        let deadline = Instant::now() + Duration::from_secs(10);
        loop {
            match events.try_recv() {
                Ok(e) if want(&e.kind) => return e,
                Ok(_) => {}
                Err(_) => {
                    assert!(Instant::now() < deadline, "event not seen within 10 s");
                    std::thread::sleep(Duration::from_millis(2));
                }
            }
        }
    }

    /// Feeds setpoints from a thread until `stop`, as the rendering service does.
    fn feeder(hub: Arc<DeviceHub>, sp: ForceSetpoint, stop: Arc<AtomicBool>) -> JoinHandle<()> {
        std::thread::spawn(move || {
            while !stop.load(Ordering::Relaxed) {
                hub.set_setpoint(sp);
                std::thread::sleep(Duration::from_millis(1));
            }
        })
    }

    #[test]
    fn renders_clamped_setpoints_and_trips_the_watchdog() {
        let (lp, mut events, op) = started();
        let stop = Arc::new(AtomicBool::new(false));
        let sp = ForceSetpoint { wrench: [30.0, 40.0, 0.0, 0.0, 0.0, 0.5], finger_forces_n: [2.0, 50.0, f64::NAN] };
        let feed = feeder(Arc::clone(lp.hub()), sp, Arc::clone(&stop));
        wait_rendering(&op);
        std::thread::sleep(Duration::from_millis(100));
        let s = op.snapshot();
        assert!(s.arm_powered);
        assert!(
            (s.rendered_wrench[0] - 6.0).abs() < 1e-6 && (s.rendered_wrench[1] - 8.0).abs() < 1e-6,
            "{:?}",
            s.rendered_wrench
        );
        assert_eq!(s.rendered_finger_forces_n, [2.0, 10.0, 0.0]);
        assert!(lp.hub().stats().clamped_setpoints > 0);
        stop.store(true, Ordering::Relaxed);
        feed.join().expect("feeder");
        let e = wait_for(&mut events, |k| *k == EventKind::WatchdogPowerOff);
        assert!(e.detail.contains("30 ms"), "{}", e.detail);
        let s = op.snapshot();
        assert!(!s.arm_powered && !s.glove_powered);
        assert_eq!(s.rendered_wrench, [0.0; 6]);
        assert!(lp.hub().latest().watchdog_tripped);
        lp.stop();
    }

    #[test]
    fn bad_readings_estop_and_lost_fingers_zero_the_force() {
        let (lp, mut events, op) = started();
        let stop = Arc::new(AtomicBool::new(false));
        let sp = ForceSetpoint { wrench: [3.0, 0.0, 0.0, 0.0, 0.0, 0.0], finger_forces_n: [1.0, 1.0, 1.0] };
        let feed = feeder(Arc::clone(lp.hub()), sp, Arc::clone(&stop));
        wait_rendering(&op);
        std::thread::sleep(Duration::from_millis(50));
        assert!(op.snapshot().rendered_wrench[0] > 2.9);

        op.set_arm_fault(ArmFault::NanReading);
        let e = wait_for(&mut events, |k| *k == EventKind::InvalidReading);
        assert!(e.detail.contains("not finite"), "{}", e.detail);
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(op.snapshot().rendered_wrench, [0.0; 6]);
        assert_eq!(lp.hub().latest().status, Status::Fault);
        op.set_arm_fault(ArmFault::OutOfRange);
        std::thread::sleep(Duration::from_millis(20));
        assert_eq!(op.snapshot().rendered_wrench, [0.0; 6]);
        op.set_arm_fault(ArmFault::None);
        std::thread::sleep(Duration::from_millis(50));
        assert!(op.snapshot().rendered_wrench[0] > 2.9);

        op.set_emergency_stop(true);
        wait_for(&mut events, |k| *k == EventKind::EmergencyStop);
        std::thread::sleep(Duration::from_millis(20));
        let latest = lp.hub().latest();
        assert_eq!(latest.status, Status::EmergencyStop);
        assert_eq!(latest.rendered, ForceSetpoint::ZERO);
        op.set_emergency_stop(false);
        wait_for(&mut events, |k| *k == EventKind::EmergencyStopCleared);

        op.set_finger_unresponsive(1, true);
        let e = wait_for(&mut events, |k| *k == EventKind::FingerLost(1));
        assert!(e.detail.contains("index"), "{}", e.detail);
        std::thread::sleep(Duration::from_millis(20));
        let latest = lp.hub().latest();
        assert!(!latest.glove.finger_ok[1] && latest.glove.finger_ok[0]);
        assert_eq!(latest.rendered.finger_forces_n[1], 0.0);
        assert_eq!(latest.rendered.finger_forces_n[0], 1.0);
        op.set_finger_unresponsive(1, false);
        wait_for(&mut events, |k| *k == EventKind::FingerRecovered(1));
        stop.store(true, Ordering::Relaxed);
        feed.join().expect("feeder");
        let stats = lp.hub().stats();
        assert!(stats.invalid_readings > 0 && stats.device_errors > 0);
        lp.stop();
    }

    #[test]
    fn histogram_quantiles() {
        let mut h = Histogram::new();
        for us in 1..=100 {
            h.record(Duration::from_micros(us));
        }
        assert_eq!(h.count(), 100);
        assert!((h.quantile_us(0.5) - 51.0).abs() <= 1.0);
        assert!((h.max_us() - 100.0).abs() < 1e-6);
    }
}
