//! Driver tests against a small hand model behind an in-memory bus: it streams positions at
//! the set period once started and integrates the torques it receives.

use std::{
    sync::{
        Arc, Mutex,
        atomic::{AtomicBool, Ordering},
    },
    time::{Duration, Instant},
};

use crate::{
    codec::{self, CanFrame, HAND_DOF, Message},
    config::DriverConfig,
    driver::{AllegroDriver, DriverStatus, JointCommand},
    transport::{CanBus, memory},
};

const WAIT: Duration = Duration::from_secs(30);

#[derive(Debug, Default)]
struct ModelLog {
    received: Vec<Message>,
    pwm: [i16; HAND_DOF],
}

/// A hand: first-order joints (velocity ∝ torque), streaming when started.
struct Model {
    stop: Arc<AtomicBool>,
    pause: Arc<AtomicBool>,
    log: Arc<Mutex<ModelLog>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Model {
    fn start(mut bus: memory::MemoryBus, garbage_every: Option<u64>) -> Self {
        let stop = Arc::new(AtomicBool::new(false));
        let pause = Arc::new(AtomicBool::new(false));
        let log = Arc::new(Mutex::new(ModelLog::default()));
        let (s, p, l) = (stop.clone(), pause.clone(), log.clone());
        let thread = std::thread::spawn(move || {
            let mut q = [0.3f64; HAND_DOF];
            let mut period_ms = 0u16;
            let mut on = false;
            let mut next = Instant::now();
            let mut n = 0u64;
            while !s.load(Ordering::Relaxed) {
                while let Ok(Some(f)) = bus.recv(Duration::from_micros(200)) {
                    let Ok((_, m)) = Message::decode(&f) else {
                        continue;
                    };
                    let mut log = l.lock().expect("log");
                    log.received.push(m);
                    match m {
                        Message::SetPeriod { position_ms, .. } => period_ms = position_ms,
                        Message::SystemOn => on = true,
                        Message::SystemOff => on = false,
                        Message::SetTorque { finger, pwm } => {
                            let f = usize::from(finger);
                            log.pwm[4 * f..4 * f + 4].copy_from_slice(&pwm);
                        }
                        _ => {}
                    }
                }
                if period_ms == 0 || p.load(Ordering::Relaxed) || Instant::now() < next {
                    continue;
                }
                next += Duration::from_millis(u64::from(period_ms));
                let pwm = l.lock().expect("log").pwm;
                for j in 0..HAND_DOF {
                    if on {
                        q[j] += 0.003 * 2.0 * f64::from(pwm[j]) / 1200.0;
                    }
                }
                for finger in 0..4u8 {
                    let fi = usize::from(finger);
                    let raw = [0, 1, 2, 3].map(|k| codec::rad_to_counts(q[4 * fi + k]));
                    let frame = Message::FingerPosition { finger, raw }.encode(0).expect("encode");
                    // The driver may be gone; keep reading what it sent last.
                    let _ = bus.send(&frame);
                }
                n += 1;
                if let Some(every) = garbage_every
                    && n.is_multiple_of(every)
                {
                    let junk = [
                        CanFrame::data(0x7FF, &[1, 2, 3]).expect("frame"),
                        CanFrame::data(codec::can_id(codec::id::FINGER_POSITION, 0), &[1, 2]).expect("frame"),
                    ];
                    for j in junk {
                        let _ = bus.send(&j);
                    }
                }
            }
        });
        Self { stop, pause, log, thread: Some(thread) }
    }
}

impl Drop for Model {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn driver_on(bus: memory::MemoryBus) -> AllegroDriver {
    driver_with(bus, DriverConfig { stream_timeout_ms: 100.0, restart_after_ms: 300.0, ..DriverConfig::default() })
}

/// A driver whose first connection gets `bus` (later ones fail: the bus is gone).
fn driver_with(bus: impl CanBus + 'static, cfg: DriverConfig) -> AllegroDriver {
    let slot = Arc::new(Mutex::new(Some(bus)));
    AllegroDriver::start_with(
        cfg,
        Box::new(move || match slot.lock().expect("slot").take() {
            Some(b) => Ok(Box::new(b) as Box<dyn CanBus>),
            None => Err(crate::error::CanError::Closed),
        }),
    )
    .expect("driver starts")
}

fn wait_for(what: &str, mut done: impl FnMut() -> bool) {
    let deadline = Instant::now() + WAIT;
    while !done() {
        assert!(Instant::now() < deadline, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn startup_sequence_then_pd_moves_the_joints_to_clamped_targets() {
    let (drv_bus, hand_bus) = memory::pair();
    let model = Model::start(hand_bus, Some(7));
    let driver = driver_on(drv_bus);
    let h = driver.handle();
    wait_for("running", || h.reading().status == DriverStatus::Running);
    {
        let log = model.log.lock().expect("log");
        assert_eq!(
            &log.received[..4],
            &[
                Message::SystemOff,
                Message::HandInfoRequest,
                Message::SetPeriod { position_ms: 3, imu_ms: 0, temperature_ms: 0 },
                Message::SystemOn
            ]
        );
    }
    let mut targets = [0.5; HAND_DOF];
    targets[0] = 2.0; // beyond the abduction limit of 0.47
    h.set_command(JointCommand { targets_rad: targets, torque_limit_nm: 0.6, enabled: true });
    wait_for("joints at their targets", || {
        let r = h.reading();
        (0..HAND_DOF).all(|j| (r.q_rad[j] - r.targets_rad[j]).abs() < 0.02)
    });
    let r = h.reading();
    assert!((r.targets_rad[0] - 0.47).abs() < 1e-12, "target clamped to the limit");
    assert!(r.counters.clamped_targets > 0);
    assert!(r.counters.malformed_frames > 0, "garbage was counted");
    assert!(
        r.pwm
            .iter()
            .enumerate()
            .all(|(j, p)| f64::from(p.unsigned_abs()) <= DriverConfig::default().pwm.joint_limit_pwm[j])
    );
    drop(driver);
    wait_for("the shutdown frames", || model.log.lock().expect("log").received.last() == Some(&Message::SystemOff));
    let log = model.log.lock().expect("log");
    let tail = &log.received[log.received.len() - 2..];
    assert_eq!(
        tail,
        &[Message::SetPeriod { position_ms: 0, imu_ms: 0, temperature_ms: 0 }, Message::SystemOff],
        "shutdown sequence"
    );
    assert_eq!(log.pwm, [0; HAND_DOF], "zero torques before stopping");
}

#[test]
fn torques_stop_with_the_stream_and_resume_after_a_restart() {
    let (drv_bus, hand_bus) = memory::pair();
    let model = Model::start(hand_bus, None);
    let driver = driver_on(drv_bus);
    let h = driver.handle();
    h.set_command(JointCommand { targets_rad: [1.0; HAND_DOF], torque_limit_nm: 0.6, enabled: true });
    wait_for("running", || h.reading().status == DriverStatus::Running);
    model.pause.store(true, Ordering::Relaxed);
    wait_for("stream lost", || h.reading().status == DriverStatus::StreamLost);
    let torque_frames = |log: &ModelLog| log.received.iter().filter(|m| matches!(m, Message::SetTorque { .. })).count();
    let before = torque_frames(&model.log.lock().expect("log"));
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(torque_frames(&model.log.lock().expect("log")), before, "no torque without positions");
    wait_for("a restart", || h.reading().counters.restarts > 0);
    model.pause.store(false, Ordering::Relaxed);
    wait_for("running again", || h.reading().status == DriverStatus::Running);
    assert!(h.reading().counters.stream_losses >= 1);
}

#[test]
fn a_disabled_command_sends_zero_torque_and_bad_targets_never_move_a_joint() {
    let (drv_bus, hand_bus) = memory::pair();
    let _model = Model::start(hand_bus, None);
    let driver = driver_on(drv_bus);
    let h = driver.handle();
    let r = h.wait_cycle(5, WAIT).expect("cycles");
    assert!(r.pwm.iter().all(|p| *p == 0), "disabled: zero torque");
    let mut targets = [f64::NAN; HAND_DOF];
    targets[1] = 1.0;
    h.set_command(JointCommand { targets_rad: targets, torque_limit_nm: 0.6, enabled: true });
    let c = h.reading().counters.cycles;
    let r = h.wait_cycle(c + 5, WAIT).expect("cycles");
    assert!(r.counters.invalid_targets > 0);
    assert!(r.pwm[1] > 0);
    for j in (0..HAND_DOF).filter(|j| *j != 1) {
        assert!(f64::from(r.pwm[j].abs()) <= 0.04 * 1200.0 * 2.0, "joint {j} pushed by a NaN target: {}", r.pwm[j]);
    }
}

/// A bus whose frames carry a receive stamp `behind_ns` before they are read (a server that
/// stamps frames, read by a driver thread held up by that much).
struct StampedBus {
    inner: memory::MemoryBus,
    behind_ns: i64,
}

impl CanBus for StampedBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), crate::error::CanError> {
        self.inner.send(frame)
    }
    fn recv(&mut self, timeout: Duration) -> Result<Option<CanFrame>, crate::error::CanError> {
        self.inner.recv(timeout)
    }
    fn last_stamp_ns(&self) -> Option<i64> {
        Some(crate::driver::now_ns() - self.behind_ns)
    }
    fn stats(&self) -> crate::transport::TransportStats {
        self.inner.stats()
    }
    fn describe(&self) -> String {
        "stamped memory bus".into()
    }
}

/// The reading of a running driver on a [`StampedBus`] `behind_ns`, and how long before now
/// it is stamped.
fn stamped_reading(behind_ns: i64) -> (crate::driver::HandReading, i64) {
    let (drv_bus, hand_bus) = memory::pair();
    let _model = Model::start(hand_bus, None);
    let driver = driver_with(StampedBus { inner: drv_bus, behind_ns }, DriverConfig::default());
    let h = driver.handle();
    wait_for("running", || h.reading().status == DriverStatus::Running);
    let r = h.reading();
    (r, crate::driver::now_ns() - r.stamp_ns)
}

#[test]
fn positions_carry_the_transport_stamp_unless_it_is_on_another_clock() {
    // 300 ms behind: a backlog; the reading is dated when the frames were received.
    let (r, behind) = stamped_reading(300_000_000);
    assert!((300_000_000..2_000_000_000).contains(&behind), "stamped {behind} ns before now");
    assert_eq!(r.counters.unsynced_stamps, 0);

    // An hour off: not this host's clock; stamped on processing, and counted.
    let (r, behind) = stamped_reading(3_600_000_000_000);
    assert!((0..2_000_000_000).contains(&behind), "stamped {behind} ns before now");
    assert!(r.counters.unsynced_stamps > 0);
}
