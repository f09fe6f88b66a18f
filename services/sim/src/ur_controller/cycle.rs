//! The controller cycle: once per cycle of the twin's controller (in simulated time, on the
//! twin's stepping thread at the cycle's start) it tracks the safety state, starts programs
//! received on the script port, runs one step of the control program (or of the controlled
//! stop after it) and records the cycle's state; a thread beside it sends every started RTDE
//! client its output data packages.

use std::sync::atomic::Ordering;
use std::sync::{Arc, PoisonError};
use std::time::{Duration, Instant};

use nalgebra::{Isometry3, UnitQuaternion, Vector3};
use teleop_rtde::Value;
use teleop_rtde::control::{robot_mode, robot_status, runtime_state, safety_mode, safety_status};
use teleop_rtde::variables::Register;

use super::program::{ArmTarget, ControlProgram, ProgramEnd, Setpoint};
use super::registers::Registers;
use super::{ControllerState, Shared, bump};
use crate::arm_controller::ARM_DOF;
use crate::world::Twin;

/// What the previous cycle measured (for accelerations and TCP speeds).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Previous {
    qd: [f64; ARM_DOF],
    target_qd: [f64; ARM_DOF],
    tcp: Isometry3<f64>,
}

/// Everything an output recipe can ask for, at one cycle.
pub(crate) struct Snapshot {
    time_s: f64,
    q: [f64; ARM_DOF],
    qd: [f64; ARM_DOF],
    qdd: [f64; ARM_DOF],
    target_q: [f64; ARM_DOF],
    target_qd: [f64; ARM_DOF],
    target_qdd: [f64; ARM_DOF],
    tcp_pose: [f64; 6],
    tcp_speed: [f64; 6],
    robot_mode: i32,
    safety_mode: i32,
    runtime_state: u32,
    robot_status_bits: u32,
    safety_status_bits: u32,
    execution_time_ms: f64,
    registers: Registers,
}

/// A resolved output variable.
#[derive(Debug, Clone, Copy)]
pub(crate) enum OutputVar {
    Timestamp,
    ActualQ,
    ActualQd,
    ActualQdd,
    TargetQ,
    TargetQd,
    TargetQdd,
    TcpPose,
    TcpSpeed,
    RobotMode,
    SafetyMode,
    RuntimeState,
    RobotStatusBits,
    SafetyStatusBits,
    JointMode,
    ExecutionTime,
    Register(Register),
    InputBitsLow,
    InputBitsHigh,
    OutputBitsLow,
    OutputBitsHigh,
    /// Not modelled: a nominal constant.
    Constant(Value),
}

impl OutputVar {
    pub(crate) fn resolve(name: &str) -> Option<Self> {
        let t = teleop_rtde::variables::output_type(name)?;
        if let Some(r) = Register::parse(name) {
            return Some(Self::Register(r));
        }
        Some(match name {
            "timestamp" => Self::Timestamp,
            "actual_q" => Self::ActualQ,
            "actual_qd" => Self::ActualQd,
            "actual_qdd" => Self::ActualQdd,
            "target_q" => Self::TargetQ,
            "target_qd" => Self::TargetQd,
            "target_qdd" => Self::TargetQdd,
            "actual_TCP_pose" | "target_TCP_pose" => Self::TcpPose,
            "actual_TCP_speed" | "target_TCP_speed" => Self::TcpSpeed,
            "robot_mode" => Self::RobotMode,
            "safety_mode" | "safety_status" => Self::SafetyMode,
            "runtime_state" => Self::RuntimeState,
            "robot_status_bits" => Self::RobotStatusBits,
            "safety_status_bits" => Self::SafetyStatusBits,
            "joint_mode" => Self::JointMode,
            "actual_execution_time" => Self::ExecutionTime,
            "input_bit_registers0_to_31" => Self::InputBitsLow,
            "input_bit_registers32_to_63" => Self::InputBitsHigh,
            "output_bit_registers0_to_31" => Self::OutputBitsLow,
            "output_bit_registers32_to_63" => Self::OutputBitsHigh,
            "speed_scaling" | "target_speed_fraction" => Self::Constant(Value::Double(1.0)),
            "actual_main_voltage" | "actual_robot_voltage" => Self::Constant(Value::Double(48.0)),
            "actual_robot_current" => Self::Constant(Value::Double(0.8)),
            "joint_temperatures" => Self::Constant(Value::Vector6d([32.0; 6])),
            "actual_joint_voltage" => Self::Constant(Value::Vector6d([47.5; 6])),
            "tool_temperature" => Self::Constant(Value::Double(30.0)),
            _ => Self::Constant(t.zero()),
        })
    }

    fn value(self, s: &Snapshot) -> Value {
        #[allow(clippy::cast_possible_truncation)]
        let low = |w: u64| Value::Uint32(w as u32);
        #[allow(clippy::cast_possible_truncation)]
        let high = |w: u64| Value::Uint32((w >> 32) as u32);
        match self {
            Self::Timestamp => Value::Double(s.time_s),
            Self::ActualQ => Value::Vector6d(s.q),
            Self::ActualQd => Value::Vector6d(s.qd),
            Self::ActualQdd => Value::Vector6d(s.qdd),
            Self::TargetQ => Value::Vector6d(s.target_q),
            Self::TargetQd => Value::Vector6d(s.target_qd),
            Self::TargetQdd => Value::Vector6d(s.target_qdd),
            Self::TcpPose => Value::Vector6d(s.tcp_pose),
            Self::TcpSpeed => Value::Vector6d(s.tcp_speed),
            Self::RobotMode => Value::Int32(s.robot_mode),
            Self::SafetyMode => Value::Int32(s.safety_mode),
            Self::RuntimeState => Value::Uint32(s.runtime_state),
            Self::RobotStatusBits => Value::Uint32(s.robot_status_bits),
            Self::SafetyStatusBits => Value::Uint32(s.safety_status_bits),
            // 253 is a joint's RUNNING mode, 236 its power-off mode.
            Self::JointMode => Value::Vector6Int32([if s.robot_mode == robot_mode::RUNNING { 253 } else { 236 }; 6]),
            Self::ExecutionTime => Value::Double(s.execution_time_ms),
            Self::Register(r) => s.registers.read(r),
            Self::InputBitsLow => low(s.registers.input_bits_low),
            Self::InputBitsHigh => high(s.registers.input_bits_low),
            Self::OutputBitsLow => low(s.registers.output_bits_low),
            Self::OutputBitsHigh => high(s.registers.output_bits_low),
            Self::Constant(v) => v,
        }
    }
}

/// The pose as a UR pose vector in the controller's `base` frame (the URDF's `base_link`
/// turned by π about z): x, y, z, and the rotation vector.
fn ur_pose(tcp_in_base_link: &Isometry3<f64>) -> [f64; 6] {
    let turn = Isometry3::rotation(Vector3::z() * std::f64::consts::PI);
    let p = turn.inverse() * tcp_in_base_link;
    let r = p.rotation.scaled_axis();
    [p.translation.x, p.translation.y, p.translation.z, r.x, r.y, r.z]
}

fn tcp_speed(prev: &Isometry3<f64>, now: &Isometry3<f64>, dt: f64) -> [f64; 6] {
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI).inverse();
    let v = turn * (now.translation.vector - prev.translation.vector) / dt;
    let w = turn * (now.rotation * prev.rotation.inverse()).scaled_axis() / dt;
    [v.x, v.y, v.z, w.x, w.y, w.z]
}

/// Cycles whose data packages may wait for the sending thread; older ones are dropped (as
/// packages lost on the way).
const OUTBOX_CYCLES: usize = 16;

/// The controller's cycle, on the twin's stepping thread right before the physics step that
/// starts it (a [`crate::runner::SharedTwin::on_cycle_start`] hook): safety state, programs,
/// one program step whose targets the arm's controller follows from this cycle on, and the
/// state the data packages report (at the cycle's start, stamped with its time). `false` once
/// the controller stops.
pub(crate) fn on_cycle_start(shared: &Shared, t: &mut Twin, execution_ms: &mut f64) -> bool {
    if shared.stop.load(Ordering::SeqCst) {
        return false;
    }
    let t0 = Instant::now();
    let dt = 1.0 / shared.config.series.cycle_hz();
    let snap = {
        let mut guard = shared.state();
        control_step(shared, t, &mut guard, dt);
        snapshot(t, &mut guard, dt, *execution_ms)
    };
    {
        let mut out = shared.outbox();
        out.push_back((t.cycle_index() + 1, snap));
        while out.len() > OUTBOX_CYCLES {
            out.pop_front();
        }
    }
    shared.outbox_filled.notify_all();
    bump(&shared.stats.cycles);
    *execution_ms = t0.elapsed().as_secs_f64() * 1e3;
    true
}

/// Sends every started RTDE client the data packages of the cycles run since the last call.
pub(crate) fn run(shared: &Arc<Shared>) {
    while !shared.stop.load(Ordering::SeqCst) {
        let cycles: Vec<_> = {
            let out = shared.outbox();
            let (mut out, _) = shared
                .outbox_filled
                .wait_timeout_while(out, Duration::from_millis(100), |o| o.is_empty())
                .unwrap_or_else(PoisonError::into_inner);
            out.drain(..).collect()
        };
        for (cycle, snap) in &cycles {
            send(shared, *cycle, snap);
        }
    }
}

fn send(shared: &Shared, cycle: u64, snap: &Snapshot) {
    for conn in shared.rtde.snapshot() {
        let mut st = conn.conn_state();
        if !st.started {
            continue;
        }
        let state = &mut *st;
        state.out.clear();
        for o in &mut state.outputs {
            if !cycle.is_multiple_of(o.every_n_cycles) {
                continue;
            }
            o.values.clear();
            o.values.extend(o.vars.iter().map(|v| v.value(snap)));
            if o.recipe.encode_package(&o.values, &mut state.out).is_ok() {
                bump(&shared.stats.rtde_output_packages);
            }
        }
        if !state.out.is_empty() {
            conn.send(&state.out);
        }
    }
}

fn snapshot(t: &Twin, st: &mut ControllerState, dt: f64, execution_time_ms: f64) -> Snapshot {
    let arm = t.arm_state();
    let prev = st.previous.unwrap_or(Previous { qd: arm.qd_rad_s, target_qd: arm.target_qd_rad_s, tcp: arm.tcp_pose });
    let diff = |a: &[f64; ARM_DOF], b: &[f64; ARM_DOF]| std::array::from_fn(|i| (a[i] - b[i]) / dt);
    let playing = st.program.is_some() && !st.paused;
    let runtime = if playing {
        runtime_state::PLAYING
    } else if st.paused {
        runtime_state::PAUSED
    } else {
        runtime_state::STOPPED
    };
    let mut robot_bits = 0;
    if st.robot_mode >= robot_mode::POWER_ON {
        robot_bits |= robot_status::POWER_ON;
    }
    if playing {
        robot_bits |= robot_status::PROGRAM_RUNNING;
    }
    let s = Snapshot {
        time_s: t.time_s(),
        q: arm.q_rad,
        qd: arm.qd_rad_s,
        qdd: diff(&arm.qd_rad_s, &prev.qd),
        target_q: arm.target_q_rad,
        target_qd: arm.target_qd_rad_s,
        target_qdd: diff(&arm.target_qd_rad_s, &prev.target_qd),
        tcp_pose: ur_pose(&arm.tcp_pose),
        tcp_speed: tcp_speed(&prev.tcp, &arm.tcp_pose, dt),
        robot_mode: st.robot_mode,
        safety_mode: st.safety_mode,
        runtime_state: runtime,
        robot_status_bits: robot_bits,
        safety_status_bits: safety_status::for_mode(st.safety_mode),
        execution_time_ms,
        registers: st.registers.clone(),
    };
    st.previous = Some(Previous { qd: arm.qd_rad_s, target_qd: arm.target_qd_rad_s, tcp: arm.tcp_pose });
    s
}

/// Ends the running program; the arm decelerates unless a safety stop already froze it.
fn end_program(shared: &Shared, st: &mut ControllerState, setpoint: &Setpoint, why: &str) {
    if let Some(p) = st.program.take() {
        if !safety_mode::is_stopped(st.safety_mode) {
            st.stopping = Some(p.final_stop(setpoint, shared.config.program_stop_deceleration_rad_s2));
        }
        st.log(format!("program {} stopped: {why}", p.name));
        st.last_program_name = p.name;
    }
    st.paused = false;
}

fn control_step(shared: &Shared, t: &mut Twin, st: &mut ControllerState, dt: f64) {
    let now = t.time_s();
    st.time_s = now;
    let arm = t.arm_state();
    let setpoint = Setpoint { q_rad: arm.target_q_rad, qd_rad_s: arm.target_qd_rad_s };

    match arm.protective_stop {
        Some(reason) if st.safety_mode != safety_mode::PROTECTIVE_STOP => {
            st.safety_mode = safety_mode::PROTECTIVE_STOP;
            st.protective_stop_since_s = Some(now);
            st.stopping = None;
            st.log(format!("protective stop ({reason:?}, {:.0} N)", arm.stop_force_n));
            end_program(shared, st, &setpoint, "protective stop");
        }
        None if st.safety_mode == safety_mode::PROTECTIVE_STOP => {
            st.safety_mode = safety_mode::NORMAL;
            st.protective_stop_since_s = None;
            st.log("protective stop cleared".into());
        }
        _ => {}
    }
    if st.robot_mode != robot_mode::RUNNING && st.program.is_some() {
        end_program(shared, st, &setpoint, "the robot is not running");
    }
    if std::mem::take(&mut st.stop_requested) {
        end_program(shared, st, &setpoint, "stop requested on the dashboard");
    }
    if let Some(text) = st.pending_script.take() {
        start_program(shared, st, &setpoint, &text);
    }

    let state = &mut *st;
    let mut ended = None;
    if let (Some(p), false) = (state.program.as_mut(), state.paused) {
        let step = p.step(&mut state.registers, &setpoint, now, dt);
        if let Some(target) = step.target
            && let Err(e) = apply(t, target)
        {
            ended = Some(format!("target refused: {e}"));
        }
        if let Some(end) = step.end {
            ended = Some(match end {
                ProgramEnd::StopScript => "stop script received".to_owned(),
                ProgramEnd::Watchdog { period_s } => {
                    bump(&shared.stats.watchdog_expiries);
                    format!("RTDE input watchdog: no update of the command register for {:.0} ms", period_s * 1e3)
                }
                ProgramEnd::Error(e) => e,
            });
        }
    } else if let Some(m) = state.stopping.as_mut() {
        if let Some(target) = m.advance(dt) {
            let _ = apply(t, target);
        }
        if m.is_stopped() {
            state.stopping = None;
        }
    }
    if let Some(why) = ended {
        end_program(shared, st, &setpoint, &why);
    }
}

fn apply(t: &mut Twin, target: ArmTarget) -> Result<(), crate::SimError> {
    match target {
        ArmTarget::Direct(q) => t.set_arm_target(q),
        ArmTarget::Servo { q_rad, filter } => t.set_arm_servo_target(q_rad, filter),
    }
}

fn start_program(shared: &Shared, st: &mut ControllerState, setpoint: &Setpoint, text: &str) {
    if st.robot_mode != robot_mode::RUNNING || safety_mode::is_stopped(st.safety_mode) {
        bump(&shared.stats.programs_refused);
        st.log(format!(
            "program not started: robot mode {}, safety mode {}",
            robot_mode::name(st.robot_mode),
            safety_mode::name(st.safety_mode)
        ));
        return;
    }
    match ControlProgram::recognise(text) {
        Ok(mut p) => {
            if st.program.is_some() {
                end_program(shared, st, setpoint, "replaced by a new program");
            }
            st.stopping = None;
            p.begin(&mut st.registers);
            st.log(format!("program {} started (register offsets {} / {})", p.name, p.offset_int, p.offset_float));
            st.program = Some(p);
            bump(&shared.stats.programs_started);
        }
        Err(e) => {
            bump(&shared.stats.programs_refused);
            st.log(format!("program refused: {e}"));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use teleop_rtde::DataType;

    #[test]
    fn tcp_pose_is_reported_in_the_controllers_base_frame() {
        let tcp = Isometry3::translation(0.4, 0.1, 0.3);
        let p = ur_pose(&tcp);
        assert!((p[0] + 0.4).abs() < 1e-12 && (p[1] + 0.1).abs() < 1e-12 && (p[2] - 0.3).abs() < 1e-12);
        // The turn by π about z is the rotation vector (0, 0, ±π).
        assert!((p[5].abs() - std::f64::consts::PI).abs() < 1e-9, "{p:?}");
        assert_eq!(DataType::Vector6d.size(), 48);
    }
}
