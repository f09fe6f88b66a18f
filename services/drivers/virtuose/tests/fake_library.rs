//! The real loading path against the fake VirtuoseAPI library of this repository: dlopen,
//! symbol resolution, the C calls of the Virtuose and HGlove drivers, error codes, and the
//! device loop's safety decisions on what the library reports.

use std::{
    path::{Path, PathBuf},
    sync::{
        Arc,
        atomic::{AtomicBool, Ordering},
    },
    time::{Duration, Instant},
};

use teleop_virtuose::{
    DeviceError, DeviceHub, DeviceLoop, ForceSetpoint, LoopConfig, Status,
    api::VirtuoseLibrary,
    device_loop::{DeviceEvent, EventKind},
    fake_lib::{self, FakeControl},
    hglove::{HGlove, HGloveConfig},
    virtuose::{VirtuoseArm, VirtuoseConfig},
};
use tokio::sync::mpsc::UnboundedReceiver;

fn fake() -> PathBuf {
    fake_lib::build().unwrap_or_else(|e| panic!("the fake library could not be built: {e}"))
}

fn wait_for(events: &mut UnboundedReceiver<DeviceEvent>, want: impl Fn(&EventKind) -> bool) -> DeviceEvent {
    let deadline = Instant::now() + Duration::from_secs(15);
    loop {
        match events.try_recv() {
            Ok(e) if want(&e.kind) => return e,
            Ok(_) => {}
            Err(_) => {
                assert!(Instant::now() < deadline, "event not seen within 15 s");
                std::thread::sleep(Duration::from_millis(2));
            }
        }
    }
}

fn wait_until(what: &str, mut f: impl FnMut() -> bool) {
    let deadline = Instant::now() + Duration::from_secs(15);
    while !f() {
        assert!(Instant::now() < deadline, "not within 15 s: {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn feeder(hub: Arc<DeviceHub>, sp: ForceSetpoint, stop: Arc<AtomicBool>) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        while !stop.load(Ordering::Relaxed) {
            hub.set_setpoint(sp);
            std::thread::sleep(Duration::from_millis(1));
        }
    })
}

fn unique(port: u16, extra: &str) -> VirtuoseConfig {
    VirtuoseConfig { address: format!("localhost#{port}{extra}"), ..VirtuoseConfig::default() }
}

fn glove_config(base: u16) -> HGloveConfig {
    HGloveConfig {
        addresses: [
            format!("localhost#{}", base + 1),
            format!("localhost#{}", base + 2),
            format!("localhost#{}", base + 3),
        ],
        ..HGloveConfig::default()
    }
}

#[test]
fn opens_in_impedance_mode_renders_forces_and_the_watchdog_powers_off() {
    let path = fake();
    let lib = VirtuoseLibrary::load(&path).expect("the fake exports every symbol");
    let ctl = FakeControl::load(&path).expect("fake control");
    let arm = VirtuoseArm::open(&lib, &unique(53210, "")).expect("opens");
    let glove = HGlove::open(&lib, &glove_config(53210)).expect("glove opens");
    let arm_ctx = arm.context().raw();
    let finger_ctx: Vec<usize> = glove.contexts().iter().map(|c| c.raw()).collect();

    // Opened as the driver must: impedance mode, 1 ms, saturation 10 N / 1 N·m, no indexing.
    assert_eq!(ctl.query(arm_ctx, "command_type").expect("q"), vec![3.0]);
    assert_eq!(ctl.query(arm_ctx, "indexing_mode").expect("q"), vec![2.0]);
    assert!((ctl.query(arm_ctx, "time_step").expect("q")[0] - 0.001).abs() < 1e-9);
    assert_eq!(ctl.query(arm_ctx, "saturation").expect("q"), vec![10.0, 1.0]);
    assert_eq!(ctl.query(finger_ctx[0], "command_type").expect("q"), vec![7.0]);

    let (hub, mut events) = DeviceHub::new();
    let lp =
        DeviceLoop::start(Box::new(arm), Some(Box::new(glove)), LoopConfig::default(), Arc::clone(&hub)).expect("loop");
    let stop = Arc::new(AtomicBool::new(false));
    let sp = ForceSetpoint { wrench: [1.5, -2.0, 0.5, 0.1, 0.0, -0.2], finger_forces_n: [1.0, 2.0, 3.0] };
    let feed = feeder(Arc::clone(&hub), sp, Arc::clone(&stop));
    wait_for(&mut events, |k| *k == EventKind::PowerRestored);

    // The forces reach the device.
    wait_until("the wrench reaches the device", || {
        let applied = ctl.query(arm_ctx, "applied_force").expect("q");
        applied.iter().zip(sp.wrench).all(|(a, w)| (a - w).abs() < 1e-5)
    });
    for (f, ctx) in finger_ctx.iter().enumerate() {
        wait_until("finger forces reach the glove", || {
            let art = ctl.query(*ctx, "articular_force").expect("q");
            (art[1] - sp.finger_forces_n[f]).abs() < 1e-5 && art[0] == 0.0 && art[2] == 0.0
        });
    }
    assert_eq!(ctl.query(arm_ctx, "power").expect("q"), vec![1.0]);
    assert_eq!(hub.latest().status, Status::Ok);

    // Fresh setpoints stop: within the watchdog the device is unpowered, with zero force.
    stop.store(true, Ordering::Relaxed);
    feed.join().expect("feeder");
    let stopped_at = Instant::now();
    let e = wait_for(&mut events, |k| *k == EventKind::WatchdogPowerOff);
    assert!(e.detail.contains("30 ms"), "{}", e.detail);
    assert!(stopped_at.elapsed() < Duration::from_secs(5));
    assert_eq!(ctl.query(arm_ctx, "power").expect("q"), vec![0.0]);
    assert_eq!(ctl.query(arm_ctx, "applied_force").expect("q"), vec![0.0; 6]);
    for ctx in &finger_ctx {
        assert_eq!(ctl.query(*ctx, "power").expect("q"), vec![0.0]);
    }
    let st = hub.stats();
    assert!(st.watchdog_trips >= 1 && st.cycles > 10);
    lp.stop();
}

#[test]
fn a_missing_library_names_the_path() {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("no-such-dir/libVirtuoseAPI.so");
    let err = VirtuoseLibrary::load(&path).expect_err("missing");
    assert!(matches!(err, DeviceError::LibraryLoad { .. }));
    let msg = err.to_string();
    assert!(msg.contains("no-such-dir/libVirtuoseAPI.so"), "{msg}");
}

#[test]
fn an_incompatible_library_names_the_missing_symbol() {
    // Any shared library that is not VirtuoseAPI: the C library is everywhere.
    let path = Path::new("libc.so.6");
    let err = VirtuoseLibrary::load(path).expect_err("libc is not VirtuoseAPI");
    let msg = err.to_string();
    assert!(matches!(err, DeviceError::MissingSymbol { symbol: "virtOpen", .. }), "{msg}");
    assert!(msg.contains("libc.so.6") && msg.contains("virtOpen") && msg.contains("virtSetForce"), "{msg}");
}

#[test]
fn a_failed_open_reports_the_library_error() {
    let lib = VirtuoseLibrary::load(&fake()).expect("loads");
    let err = VirtuoseArm::open(&lib, &unique(53300, "?fail=open")).expect_err("fails");
    let msg = err.to_string();
    assert!(matches!(err, DeviceError::Open { code: 2, .. }), "{msg}");
    assert!(msg.contains("53300") && msg.contains("communication failure"), "{msg}");
}

#[test]
fn bad_readings_emergency_stop_and_a_silent_finger_zero_the_force() {
    let path = fake();
    let lib = VirtuoseLibrary::load(&path).expect("loads");
    let ctl = FakeControl::load(&path).expect("fake control");
    let arm = VirtuoseArm::open(&lib, &unique(53400, "")).expect("opens");
    let glove = HGlove::open(&lib, &glove_config(53400)).expect("glove");
    let arm_ctx = arm.context().raw();
    let finger_ctx: Vec<usize> = glove.contexts().iter().map(|c| c.raw()).collect();
    let (hub, mut events) = DeviceHub::new();
    let lp =
        DeviceLoop::start(Box::new(arm), Some(Box::new(glove)), LoopConfig::default(), Arc::clone(&hub)).expect("loop");
    let stop = Arc::new(AtomicBool::new(false));
    let sp = ForceSetpoint { wrench: [2.0, 0.0, 0.0, 0.0, 0.0, 0.0], finger_forces_n: [1.0, 1.0, 1.0] };
    let feed = feeder(Arc::clone(&hub), sp, Arc::clone(&stop));
    wait_for(&mut events, |k| *k == EventKind::PowerRestored);
    let ctl_ref = &ctl;
    let force_is = |want: f64| move || (ctl_ref.query(arm_ctx, "applied_force").expect("q")[0] - want).abs() < 1e-6;
    wait_until("force rendered", force_is(2.0));

    // NaN from the library.
    ctl.command(arm_ctx, "fault nan").expect("cmd");
    let e = wait_for(&mut events, |k| *k == EventKind::InvalidReading);
    assert!(e.detail.contains("not finite"), "{}", e.detail);
    wait_until("zero force on NaN", force_is(0.0));
    assert_eq!(hub.latest().status, Status::Fault);
    ctl.command(arm_ctx, "fault none").expect("cmd");
    wait_until("force back", force_is(2.0));

    // Out of range.
    ctl.command(arm_ctx, "fault range").expect("cmd");
    let e = wait_for(&mut events, |k| *k == EventKind::InvalidReading);
    assert!(e.detail.contains("exceeds"), "{}", e.detail);
    wait_until("zero force out of range", force_is(0.0));
    ctl.command(arm_ctx, "fault none").expect("cmd");
    wait_until("force back", force_is(2.0));

    // Emergency stop.
    ctl.command(arm_ctx, "estop 1").expect("cmd");
    wait_for(&mut events, |k| *k == EventKind::EmergencyStop);
    wait_until("zero force on e-stop", force_is(0.0));
    wait_until("status e-stop", || hub.latest().status == Status::EmergencyStop);
    ctl.command(arm_ctx, "estop 0").expect("cmd");
    wait_for(&mut events, |k| *k == EventKind::EmergencyStopCleared);
    wait_until("force back", force_is(2.0));

    // The middle finger stops answering, then answers again.
    ctl.command(finger_ctx[2], "fault unresponsive").expect("cmd");
    let e = wait_for(&mut events, |k| *k == EventKind::FingerLost(2));
    assert!(e.detail.contains("middle") && e.detail.contains("virtGetArticularPosition"), "{}", e.detail);
    wait_until("finger reported lost", || {
        !hub.latest().glove.finger_ok[2] && hub.latest().rendered.finger_forces_n[2] == 0.0
    });
    assert_eq!(hub.latest().rendered.finger_forces_n[0], 1.0);
    ctl.command(finger_ctx[2], "fault none").expect("cmd");
    wait_for(&mut events, |k| *k == EventKind::FingerRecovered(2));

    stop.store(true, Ordering::Relaxed);
    feed.join().expect("feeder");
    lp.stop();
    assert_eq!(ctl.query(arm_ctx, "power").ok(), None, "closed on stop: the context is gone");
}
