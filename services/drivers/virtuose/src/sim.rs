//! A simulated Virtuose and HGlove that an operator — a person at a keyboard, or the
//! autopilot — can hold through a [`SimHandle`]: set where the hand is, how the fingers are
//! bent, which buttons are pressed; read back what the device renders.
//!
//! It behaves like the device, not like a stub: the handle is a mass pulled toward the hand by
//! the operator's grip (a spring-damper) and pushed by the rendered force; it stops at the
//! mechanical workspace; forces saturate as the controller's `virtSaturateTorque` does;
//! readings carry encoder noise; the controller's own time-out zeroes the force when no
//! setpoint arrives; the emergency stop cuts the motors; and faults (broken readings, a finger
//! that stops answering) can be injected. Time is real time: the model advances in 1 ms
//! substeps to the moment of each reading, as the controller runs beside the application.

use std::{
    sync::{Arc, Mutex, MutexGuard},
    time::{Duration, Instant},
};

use nalgebra::{Isometry3, Vector3};

use crate::{
    device::{HapticArm, HapticGlove},
    error::DeviceError,
    types::{ANGLES_PER_FINGER, ArmReading, clamp_norm, isometry_to_pose},
};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SimConfig {
    pub handle_mass_kg: f64,
    pub grip_stiffness_n_m: f64,
    pub grip_damping_n_s_m: f64,
    /// Mechanical stops: a box of these half extents around the device origin (m).
    pub workspace_half_extent_m: [f64; 3],
    pub force_saturation_n: f64,
    pub torque_saturation_nm: f64,
    /// The controller's own time-out: no setpoint for this long zeroes the force (s).
    pub controller_timeout_s: f64,
    /// Standard deviation of the position reading noise (m) and of the glove angles (rad).
    pub position_noise_m: f64,
    pub angle_noise_rad: f64,
    /// A finger yields to its force with this stiffness (N/rad), and follows the operator's
    /// finger with this time constant (s).
    pub finger_stiffness_n_rad: f64,
    pub finger_time_constant_s: f64,
    pub finger_angle_range_rad: [f64; 2],
    /// Clamp of one finger's force (N).
    pub finger_force_saturation_n: f64,
    /// Seed of the noise.
    pub seed: u64,
}

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            handle_mass_kg: 0.4,
            grip_stiffness_n_m: 300.0,
            grip_damping_n_s_m: 12.0,
            workspace_half_extent_m: [0.45, 0.45, 0.45],
            force_saturation_n: 10.0,
            torque_saturation_nm: 1.0,
            controller_timeout_s: 0.1,
            position_noise_m: 2.0e-5,
            angle_noise_rad: 1.0e-4,
            finger_stiffness_n_rad: 40.0,
            finger_time_constant_s: 0.02,
            finger_angle_range_rad: [-0.6, 1.9],
            finger_force_saturation_n: 10.0,
            seed: 7,
        }
    }
}

/// Faults of the simulated arm's readings.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum ArmFault {
    #[default]
    None,
    /// Position readings are NaN.
    NanReading,
    /// Position readings are far outside the workspace.
    OutOfRange,
    /// Every call fails (the controller does not answer).
    Unresponsive,
}

const SUBSTEP_S: f64 = 0.001;
const MAX_CATCH_UP_S: f64 = 0.1;

#[derive(Debug)]
struct World {
    cfg: SimConfig,
    last_step: Instant,
    hand: Isometry3<f64>,
    position: Vector3<f64>,
    velocity: Vector3<f64>,
    commanded: [f64; 6],
    applied: [f64; 6],
    last_setpoint: Option<Instant>,
    arm_powered: bool,
    dead_man: bool,
    emergency_stop: bool,
    buttons: u32,
    arm_fault: ArmFault,
    finger_target: [[f64; ANGLES_PER_FINGER]; 3],
    finger: [[f64; ANGLES_PER_FINGER]; 3],
    finger_force: [f64; 3],
    finger_written: [Option<Instant>; 3],
    glove_powered: bool,
    finger_unresponsive: [bool; 3],
    rng: u64,
}

impl World {
    fn new(cfg: SimConfig) -> Self {
        let rng = cfg.seed.max(1);
        Self {
            cfg,
            last_step: Instant::now(),
            hand: Isometry3::identity(),
            position: Vector3::zeros(),
            velocity: Vector3::zeros(),
            commanded: [0.0; 6],
            applied: [0.0; 6],
            last_setpoint: None,
            arm_powered: false,
            // Nobody holds the handle until the operator (or autopilot) says so.
            dead_man: false,
            emergency_stop: false,
            buttons: 0,
            arm_fault: ArmFault::None,
            finger_target: [[0.0; ANGLES_PER_FINGER]; 3],
            finger: [[0.0; ANGLES_PER_FINGER]; 3],
            finger_force: [0.0; 3],
            finger_written: [None; 3],
            glove_powered: false,
            finger_unresponsive: [false; 3],
            rng,
        }
    }

    /// A standard normal sample (xorshift + Box–Muller; no allocation, no dependency).
    fn gauss(&mut self) -> f64 {
        let mut next = || {
            self.rng ^= self.rng << 13;
            self.rng ^= self.rng >> 7;
            self.rng ^= self.rng << 17;
            ((self.rng >> 11) as f64 + 0.5) / (1u64 << 53) as f64
        };
        let (u1, u2) = (next(), next());
        (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
    }

    fn step(&mut self) {
        let now = Instant::now();
        let elapsed = now.duration_since(self.last_step).as_secs_f64().min(MAX_CATCH_UP_S);
        let steps = (elapsed / SUBSTEP_S).floor() as u32;
        if steps == 0 {
            return;
        }
        self.last_step = now;
        let timed_out =
            self.last_setpoint.is_none_or(|t| now.duration_since(t).as_secs_f64() > self.cfg.controller_timeout_s);
        if timed_out {
            self.applied = [0.0; 6];
        }
        for f in 0..3 {
            // Each finger's controller has the same time-out (e.g. a finger that stopped
            // answering renders nothing after it).
            if self.finger_written[f]
                .is_none_or(|t| now.duration_since(t).as_secs_f64() > self.cfg.controller_timeout_s)
            {
                self.finger_force[f] = 0.0;
            }
        }
        let arm_active = self.arm_powered && !self.emergency_stop;
        let glove_active = self.glove_powered && !self.emergency_stop;
        let hand = self.hand.translation.vector;
        let half = self.cfg.workspace_half_extent_m;
        for _ in 0..steps {
            let rendered = if arm_active {
                Vector3::new(self.applied[0], self.applied[1], self.applied[2])
            } else {
                Vector3::zeros()
            };
            let grip =
                (hand - self.position) * self.cfg.grip_stiffness_n_m - self.velocity * self.cfg.grip_damping_n_s_m;
            self.velocity += (grip + rendered) / self.cfg.handle_mass_kg * SUBSTEP_S;
            self.position += self.velocity * SUBSTEP_S;
            for i in 0..3 {
                if self.position[i].abs() > half[i] {
                    self.position[i] = self.position[i].clamp(-half[i], half[i]);
                    self.velocity[i] = 0.0;
                }
            }
            let alpha = SUBSTEP_S / (self.cfg.finger_time_constant_s + SUBSTEP_S);
            let [lo, hi] = self.cfg.finger_angle_range_rad;
            for f in 0..3 {
                // The force acts on the finger pitch: it pushes the finger open.
                let force = if glove_active { self.finger_force[f] } else { 0.0 };
                for j in 0..ANGLES_PER_FINGER {
                    let yield_rad = if j == 1 { force / self.cfg.finger_stiffness_n_rad } else { 0.0 };
                    let eq = self.finger_target[f][j] - yield_rad;
                    self.finger[f][j] = (self.finger[f][j] + alpha * (eq - self.finger[f][j])).clamp(lo, hi);
                }
            }
        }
    }

    fn arm_reading(&mut self) -> ArmReading {
        let mut physical = Isometry3::from_parts(self.position.into(), self.hand.rotation);
        let noise = Vector3::new(self.gauss(), self.gauss(), self.gauss()) * self.cfg.position_noise_m;
        physical.translation.vector += noise;
        let mut pose = isometry_to_pose(&physical);
        match self.arm_fault {
            ArmFault::NanReading => pose[..3].fill(f64::NAN),
            ArmFault::OutOfRange => pose[..3].fill(1.0e3),
            ArmFault::None | ArmFault::Unresponsive => {}
        }
        ArmReading {
            pose,
            physical_pose: pose,
            velocity: [self.velocity.x, self.velocity.y, self.velocity.z, 0.0, 0.0, 0.0],
            dead_man: self.dead_man,
            emergency_stop: self.emergency_stop,
            buttons: self.buttons,
            powered: self.arm_powered,
        }
    }
}

/// What the simulated devices render and measure, at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SimSnapshot {
    /// The handle's pose (the operator's hand orientation, the handle's position).
    pub handle: Isometry3<f64>,
    pub handle_velocity_m_s: Vector3<f64>,
    /// The wrench the motors produce (after saturation, zero when unpowered or timed out).
    pub rendered_wrench: [f64; 6],
    /// Finger forces the glove produces (zero when unpowered).
    pub rendered_finger_forces_n: [f64; 3],
    pub glove_angles_rad: [[f64; ANGLES_PER_FINGER]; 3],
    pub arm_powered: bool,
    pub glove_powered: bool,
}

/// The operator's side of the simulated devices. Cheap to clone; every clone is the same
/// operator.
#[derive(Debug, Clone)]
pub struct SimHandle {
    world: Arc<Mutex<World>>,
}

impl SimHandle {
    fn lock(&self) -> MutexGuard<'_, World> {
        self.world.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// Where the operator's hand holds the handle (device base frame).
    pub fn set_hand_pose(&self, pose: &Isometry3<f64>) {
        let mut w = self.lock();
        w.step();
        w.hand = *pose;
    }

    /// Puts the handle (and hand) at `pose` at rest, as if the operator had just grasped it there.
    pub fn place(&self, pose: &Isometry3<f64>) {
        let mut w = self.lock();
        w.step();
        w.hand = *pose;
        w.position = pose.translation.vector;
        w.velocity = Vector3::zeros();
    }

    /// The operator's finger angles (thumb, index, middle × abduction, pitch, tip pitch).
    pub fn set_glove_angles(&self, angles: [[f64; ANGLES_PER_FINGER]; 3]) {
        let mut w = self.lock();
        w.step();
        w.finger_target = angles;
    }

    pub fn set_button(&self, bit: u32, pressed: bool) {
        let mut w = self.lock();
        if bit < 32 {
            if pressed {
                w.buttons |= 1 << bit;
            } else {
                w.buttons &= !(1 << bit);
            }
        }
    }

    pub fn set_dead_man(&self, pressed: bool) {
        self.lock().dead_man = pressed;
    }

    pub fn set_emergency_stop(&self, pressed: bool) {
        self.lock().emergency_stop = pressed;
    }

    pub fn set_arm_fault(&self, fault: ArmFault) {
        self.lock().arm_fault = fault;
    }

    /// A glove finger stops (or resumes) answering.
    pub fn set_finger_unresponsive(&self, finger: usize, unresponsive: bool) {
        if let Some(slot) = self.lock().finger_unresponsive.get_mut(finger) {
            *slot = unresponsive;
        }
    }

    #[must_use]
    pub fn snapshot(&self) -> SimSnapshot {
        let mut w = self.lock();
        w.step();
        let arm_on = w.arm_powered && !w.emergency_stop;
        let glove_on = w.glove_powered && !w.emergency_stop;
        SimSnapshot {
            handle: Isometry3::from_parts(w.position.into(), w.hand.rotation),
            handle_velocity_m_s: w.velocity,
            rendered_wrench: if arm_on { w.applied } else { [0.0; 6] },
            rendered_finger_forces_n: if glove_on { w.finger_force } else { [0.0; 3] },
            glove_angles_rad: w.finger,
            arm_powered: w.arm_powered,
            glove_powered: w.glove_powered,
        }
    }
}

/// The simulated Virtuose (one end of a [`SimHandle`]).
#[derive(Debug)]
pub struct SimArm {
    world: Arc<Mutex<World>>,
}

/// The simulated HGlove.
#[derive(Debug)]
pub struct SimGlove {
    world: Arc<Mutex<World>>,
}

/// A simulated Virtuose and glove, and the operator's handle on both.
#[must_use]
pub fn simulated_devices(config: SimConfig) -> (SimArm, SimGlove, SimHandle) {
    let world = Arc::new(Mutex::new(World::new(config)));
    (SimArm { world: Arc::clone(&world) }, SimGlove { world: Arc::clone(&world) }, SimHandle { world })
}

fn lock(world: &Mutex<World>) -> MutexGuard<'_, World> {
    world.lock().unwrap_or_else(|p| p.into_inner())
}

fn unresponsive(device: &str) -> DeviceError {
    DeviceError::Call {
        call: "read",
        device: device.into(),
        code: 6,
        message: "time out: the device does not answer".into(),
    }
}

impl HapticArm for SimArm {
    fn describe(&self) -> String {
        "simulated Virtuose".into()
    }

    fn read(&mut self) -> Result<ArmReading, DeviceError> {
        let mut w = lock(&self.world);
        if w.arm_fault == ArmFault::Unresponsive {
            return Err(unresponsive("simulated Virtuose"));
        }
        w.step();
        Ok(w.arm_reading())
    }

    fn write_wrench(&mut self, wrench: &[f64; 6]) -> Result<(), DeviceError> {
        let mut w = lock(&self.world);
        if w.arm_fault == ArmFault::Unresponsive {
            return Err(unresponsive("simulated Virtuose"));
        }
        w.step();
        let mut out = *wrench;
        let (f, t) = (w.cfg.force_saturation_n, w.cfg.torque_saturation_nm);
        clamp_norm(&mut out[0..3], f);
        clamp_norm(&mut out[3..6], t);
        w.commanded = *wrench;
        w.applied = out;
        w.last_setpoint = Some(Instant::now());
        Ok(())
    }

    fn set_power(&mut self, on: bool) -> Result<(), DeviceError> {
        let mut w = lock(&self.world);
        w.arm_powered = on;
        if !on {
            w.applied = [0.0; 6];
        }
        Ok(())
    }
}

impl HapticGlove for SimGlove {
    fn describe(&self) -> String {
        "simulated HGlove".into()
    }

    fn read_finger(&mut self, finger: usize) -> Result<[f64; ANGLES_PER_FINGER], DeviceError> {
        let mut w = lock(&self.world);
        if *w.finger_unresponsive.get(finger).unwrap_or(&true) {
            return Err(unresponsive(&format!("simulated HGlove finger {finger}")));
        }
        w.step();
        let mut a = w.finger[finger];
        for v in &mut a {
            *v += w.gauss() * w.cfg.angle_noise_rad;
        }
        Ok(a)
    }

    fn write_finger_force(&mut self, finger: usize, force_n: f64) -> Result<(), DeviceError> {
        let mut w = lock(&self.world);
        if *w.finger_unresponsive.get(finger).unwrap_or(&true) {
            return Err(unresponsive(&format!("simulated HGlove finger {finger}")));
        }
        w.step();
        let lim = w.cfg.finger_force_saturation_n;
        w.finger_force[finger] = if force_n.is_finite() { force_n.clamp(-lim, lim) } else { 0.0 };
        w.finger_written[finger] = Some(Instant::now());
        Ok(())
    }

    fn set_power(&mut self, on: bool) -> Result<(), DeviceError> {
        let mut w = lock(&self.world);
        w.glove_powered = on;
        if !on {
            w.finger_force = [0.0; 3];
        }
        Ok(())
    }
}

/// How long the simulation's controller keeps a setpoint (for tests of the time-out).
#[must_use]
pub fn controller_timeout(config: &SimConfig) -> Duration {
    Duration::from_secs_f64(config.controller_timeout_s.max(0.0))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn handle_follows_hand_and_force_saturates() {
        let (mut arm, _glove, op) = simulated_devices(SimConfig { position_noise_m: 0.0, ..SimConfig::default() });
        arm.set_power(true).expect("power");
        op.set_hand_pose(&Isometry3::translation(0.05, 0.0, 0.0));
        // Read as the device loop does (the model catches up at most 0.1 s per call).
        let mut r = arm.read().expect("reads");
        for _ in 0..200 {
            std::thread::sleep(Duration::from_millis(5));
            r = arm.read().expect("reads");
        }
        assert!((r.pose[0] - 0.05).abs() < 2e-3, "{:?}", r.pose);
        arm.write_wrench(&[50.0, 0.0, 0.0, 0.0, 0.0, 3.0]).expect("writes");
        let s = op.snapshot();
        assert!((s.rendered_wrench[0] - 10.0).abs() < 1e-9 && (s.rendered_wrench[5] - 1.0).abs() < 1e-9);
        op.set_emergency_stop(true);
        assert_eq!(op.snapshot().rendered_wrench, [0.0; 6]);
    }

    #[test]
    fn controller_timeout_zeroes_force() {
        let cfg = SimConfig { controller_timeout_s: 0.02, ..SimConfig::default() };
        let (mut arm, _glove, op) = simulated_devices(cfg);
        arm.set_power(true).expect("power");
        arm.write_wrench(&[2.0, 0.0, 0.0, 0.0, 0.0, 0.0]).expect("writes");
        assert!(op.snapshot().rendered_wrench[0] > 1.9);
        std::thread::sleep(Duration::from_millis(60));
        assert_eq!(op.snapshot().rendered_wrench[0], 0.0);
    }

    #[test]
    fn faults_are_injected() {
        let (mut arm, mut glove, op) = simulated_devices(SimConfig::default());
        op.set_arm_fault(ArmFault::NanReading);
        assert!(arm.read().expect("reads").pose[0].is_nan());
        op.set_arm_fault(ArmFault::Unresponsive);
        assert!(arm.read().is_err());
        op.set_finger_unresponsive(2, true);
        assert!(glove.read_finger(2).is_err());
        assert!(glove.read_finger(1).is_ok());
    }
}
