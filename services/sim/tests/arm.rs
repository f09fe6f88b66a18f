//! The arm follows a servo stream like a UR controller: on the path when the path respects
//! the UR5's limits, held to them when it does not; pressing on the table raises a
//! protective stop. Simulated time only.

use teleop_sim::{ARM_DOF, ObjectConfig, StopReason, Twin, TwinConfig};

fn twin(cycle_hz: f64) -> Twin {
    let mut cfg = TwinConfig { object: ObjectConfig::O1, ..TwinConfig::default() };
    cfg.arm.cycle_hz = cycle_hz;
    Twin::new(cfg).expect("twin builds")
}

fn steps_per_cycle(t: &Twin) -> usize {
    (t.config().physics_hz / t.config().arm.cycle_hz).round() as usize
}

/// A smooth path around home: amplitude, frequency (per joint phase shifted).
fn path(home: &[f64; ARM_DOF], time_s: f64, amplitude: f64, freq_hz: f64) -> [f64; ARM_DOF] {
    let mut q = *home;
    let ramp = (time_s / 0.5).min(1.0);
    let ramp = ramp * ramp * (3.0 - 2.0 * ramp);
    for (i, v) in q.iter_mut().enumerate() {
        *v += ramp * amplitude * (std::f64::consts::TAU * freq_hz * time_s + i as f64).sin()
            - ramp * amplitude * (i as f64).sin();
    }
    q
}

#[test]
fn a_feasible_servo_stream_is_tracked_within_a_milliradian_at_125_and_500_hz() {
    for hz in [125.0, 500.0] {
        let mut t = twin(hz);
        let home = t.config().arm.home_rad;
        let n = steps_per_cycle(&t);
        let cycle_s = 1.0 / hz;
        let mut worst: f64 = 0.0;
        let mut peak_speed: f64 = 0.0;
        for k in 1..(4.0 * hz) as usize {
            // The target of the cycle that ends at k·cycle.
            let target = path(&home, k as f64 * cycle_s, 0.25, 0.8);
            t.set_arm_target(target).expect("finite");
            t.step_n(n);
            let s = t.arm_state();
            #[allow(clippy::needless_range_loop)] // parallel arrays indexed by joint
            for i in 0..ARM_DOF {
                worst = worst.max((s.q_rad[i] - target[i]).abs());
                peak_speed = peak_speed.max(s.qd_rad_s[i].abs());
            }
        }
        assert!(worst < 1e-3, "{hz} Hz: worst tracking error {worst} rad");
        assert!(peak_speed > 1.0, "the path moved ({peak_speed} rad/s)");
        assert!(t.arm_state().protective_stop.is_none());
    }
}

#[test]
fn an_infeasible_stream_is_limited_to_the_ur5_speed_and_acceleration() {
    let mut t = twin(500.0);
    let home = t.config().arm.home_rad;
    let n = steps_per_cycle(&t);
    let mut q_prev = t.arm_state().q_rad;
    let mut v_prev = [0.0; ARM_DOF];
    let dt = 1.0 / 500.0;
    let mut max_speed: f64 = 0.0;
    let mut max_acc: f64 = 0.0;
    // Base joint asked to spin at 6 rad/s.
    let mut setpoint_prev = t.arm_state().target_q_rad[0];
    let mut sv_prev = 0.0;
    for k in 1..500 {
        let mut target = home;
        target[0] += 6.0 * k as f64 * dt;
        t.set_arm_target(target).expect("finite");
        t.step_n(n);
        let q = t.arm_state().q_rad;
        let v = (q[0] - q_prev[0]) / dt;
        max_speed = max_speed.max(v.abs());
        max_acc = max_acc.max(((v - v_prev[0]) / dt).abs());
        v_prev[0] = v;
        q_prev = q;
        // The controller's own setpoint (f64) respects the limits exactly.
        let sp = t.arm_state().target_q_rad[0];
        let sv = (sp - setpoint_prev) / dt;
        assert!(sv.abs() <= 3.15 + 1e-9 && (sv - sv_prev).abs() <= 15.0 * dt + 1e-9);
        setpoint_prev = sp;
        sv_prev = sv;
    }
    // Measured on the physics' single-precision joint coordinates.
    assert!(max_speed <= 3.15 * 1.001, "speed {max_speed}");
    assert!(max_speed > 3.1, "reached the limit: {max_speed}");
    assert!(max_acc <= 15.0 * 1.1, "acceleration {max_acc}");
    let lag = home[0] + 6.0 * 499.0 * dt - t.arm_state().q_rad[0];
    assert!(lag > 1.0, "the joint lags the infeasible path by {lag} rad");
}

#[test]
fn pressing_into_the_table_raises_a_protective_stop_and_freezes_the_arm() {
    let mut t = twin(125.0);
    let n = steps_per_cycle(&t);
    let mut q = t.config().arm.home_rad;
    let start_tcp_z = t.arm_state().tcp_pose.translation.z;
    // Shoulder lift down: the hand swings into the table.
    let mut stopped_at = None;
    for k in 0..1500 {
        q[1] += 0.004;
        t.set_arm_target(q).expect("finite");
        t.step_n(n);
        if t.arm_state().protective_stop.is_some() {
            stopped_at = Some(k);
            break;
        }
    }
    let s = t.arm_state();
    assert_eq!(
        s.protective_stop,
        Some(StopReason::Contact),
        "no stop; tcp z went {} → {}",
        start_tcp_z,
        s.tcp_pose.translation.z
    );
    assert!(s.stop_force_n > t.config().arm.protective_stop_force_n, "stop at {} N", s.stop_force_n);
    let held = s.q_rad;
    q[1] += 0.5;
    for _ in 0..50 {
        t.set_arm_target(q).expect("finite");
        t.step_n(n);
    }
    let after = t.arm_state().q_rad;
    for i in 0..ARM_DOF {
        assert!((after[i] - held[i]).abs() < 1e-3, "joint {i} moved while stopped");
    }
    assert!(stopped_at.is_some());
    t.unlock_protective_stop();
    assert!(t.arm_state().protective_stop.is_none());
}

#[test]
fn non_finite_targets_are_refused_and_counted() {
    let mut t = twin(125.0);
    let mut q = t.config().arm.home_rad;
    q[3] = f64::INFINITY;
    assert!(t.set_arm_target(q).is_err());
    assert!(t.set_hand_torques([f64::NAN; 16]).is_err());
    assert_eq!(t.rejected_commands, 2);
}
