//! The state and dynamics of one fake device (a Virtuose arm or one HGlove finger: the same
//! model serves both, each caller uses the half it needs). Safe Rust; the C layer only
//! translates pointers.

use std::time::Instant;

/// Error codes of the public header (`VIRT_E_*`).
pub mod codes {
    pub const NO_ERROR: i32 = 0;
    pub const COMMUNICATION_FAILURE: i32 = 2;
    pub const INVALID_CONTEXT: i32 = 3;
    pub const TIME_OUT: i32 = 6;
    pub const INCORRECT_VALUE: i32 = 9;
    pub const SYNTAX_ERROR: i32 = 10;
    pub const WRONG_MODE: i32 = 17;
}

/// `COMMAND_TYPE_IMPEDANCE` and `COMMAND_TYPE_ARTICULAR_IMPEDANCE` of the public header.
pub const COMMAND_TYPE_IMPEDANCE: i32 = 3;
pub const COMMAND_TYPE_ARTICULAR_IMPEDANCE: i32 = 7;

/// Mass of the handle and the operator's grip on it (what pulls the handle toward the hand).
const HANDLE_MASS_KG: f64 = 0.4;
const GRIP_STIFFNESS_N_M: f64 = 300.0;
const GRIP_DAMPING_N_S_M: f64 = 12.0;
/// Mechanical stops of the fake's workspace, a cube around the device origin.
const WORKSPACE_HALF_M: f64 = 0.45;
/// A finger yields to its articular force with this stiffness, and follows the operator's
/// finger with this time constant.
const FINGER_STIFFNESS_N_RAD: f64 = 40.0;
const FINGER_TIME_CONSTANT_S: f64 = 0.02;
const FINGER_ANGLE_RANGE_RAD: (f64, f64) = (-0.6, 1.9);
const SUBSTEP_S: f64 = 0.001;
/// After a long pause (a stopped process), the model does not replay the whole gap.
const MAX_CATCH_UP_S: f64 = 0.1;

/// Faults injected into one device.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Faults {
    /// `virtOpen` fails (communication failure).
    pub fail_open: bool,
    /// Position readings are NaN.
    pub nan_position: bool,
    /// Position readings are far outside any workspace (a broken encoder).
    pub out_of_range: bool,
    /// Every call fails with a time-out (the device stopped answering).
    pub unresponsive: bool,
}

#[derive(Debug)]
pub struct FakeDevice {
    pub address: String,
    pub faults: Faults,
    pub last_error: i32,
    pub power: bool,
    pub command_type: i32,
    pub indexing_mode: i32,
    pub time_step_s: f32,
    pub force_factor: f32,
    pub speed_factor: f32,
    pub force_saturation_n: f32,
    pub torque_saturation_nm: f32,
    pub dead_man: bool,
    pub emergency_stop: bool,
    pub buttons: [bool; 8],
    pub set_force_calls: u64,
    /// Where the operator's hand holds the handle (m) and how it is oriented (x y z w).
    pub hand_m: [f64; 3],
    pub hand_orientation: [f64; 4],
    pub position_m: [f64; 3],
    pub velocity_m_s: [f64; 3],
    /// Wrench last set by the application, and what the motors produce from it.
    pub commanded: [f64; 6],
    pub applied: [f64; 6],
    /// Articular half: the operator's finger angles, the device's, and the articular force.
    pub finger_target_rad: [f64; 3],
    pub finger_rad: [f64; 3],
    pub articular_force: [f64; 3],
    last_step: Instant,
}

impl FakeDevice {
    /// A device for `address`: `host#port`, optionally followed by `?opt&opt…` with options
    /// `fail=open`, `fault=nan`, `fault=range`, `fault=unresponsive`, `deadman=0`.
    #[must_use]
    pub fn new(address: &str) -> Self {
        let mut dev = Self {
            address: address.to_owned(),
            faults: Faults::default(),
            last_error: codes::NO_ERROR,
            power: false,
            command_type: 0,
            indexing_mode: 0,
            time_step_s: 0.001,
            force_factor: 1.0,
            speed_factor: 1.0,
            force_saturation_n: f32::INFINITY,
            torque_saturation_nm: f32::INFINITY,
            dead_man: true,
            emergency_stop: false,
            buttons: [false; 8],
            set_force_calls: 0,
            hand_m: [0.0; 3],
            hand_orientation: [0.0, 0.0, 0.0, 1.0],
            position_m: [0.0; 3],
            velocity_m_s: [0.0; 3],
            commanded: [0.0; 6],
            applied: [0.0; 6],
            finger_target_rad: [0.0; 3],
            finger_rad: [0.0; 3],
            articular_force: [0.0; 3],
            last_step: Instant::now(),
        };
        if let Some((_, options)) = address.split_once('?') {
            for opt in options.split('&') {
                match opt {
                    "fail=open" => dev.faults.fail_open = true,
                    "fault=nan" => dev.faults.nan_position = true,
                    "fault=range" => dev.faults.out_of_range = true,
                    "fault=unresponsive" => dev.faults.unresponsive = true,
                    "deadman=0" => dev.dead_man = false,
                    _ => {}
                }
            }
        }
        dev
    }

    /// Advances the dynamics to now, in fixed substeps.
    pub fn step(&mut self) {
        let now = Instant::now();
        let elapsed = now.duration_since(self.last_step).as_secs_f64().min(MAX_CATCH_UP_S);
        let steps = (elapsed / SUBSTEP_S).floor() as u32;
        if steps == 0 {
            return;
        }
        self.last_step = now;
        for _ in 0..steps {
            self.substep(SUBSTEP_S);
        }
    }

    fn motors_active(&self) -> bool {
        self.power && !self.emergency_stop
    }

    fn substep(&mut self, dt: f64) {
        let active = self.motors_active();
        let impedance = self.command_type == COMMAND_TYPE_IMPEDANCE;
        for i in 0..3 {
            let rendered = if active && impedance { self.applied[i] } else { 0.0 };
            let grip =
                GRIP_STIFFNESS_N_M * (self.hand_m[i] - self.position_m[i]) - GRIP_DAMPING_N_S_M * self.velocity_m_s[i];
            self.velocity_m_s[i] += (grip + rendered) / HANDLE_MASS_KG * dt;
            self.position_m[i] += self.velocity_m_s[i] * dt;
            if self.position_m[i].abs() > WORKSPACE_HALF_M {
                self.position_m[i] = self.position_m[i].clamp(-WORKSPACE_HALF_M, WORKSPACE_HALF_M);
                self.velocity_m_s[i] = 0.0;
            }
        }
        let alpha = dt / (FINGER_TIME_CONSTANT_S + dt);
        for j in 0..3 {
            let force = if active { self.articular_force[j] } else { 0.0 };
            let equilibrium = self.finger_target_rad[j] - force / FINGER_STIFFNESS_N_RAD;
            self.finger_rad[j] += alpha * (equilibrium - self.finger_rad[j]);
            self.finger_rad[j] = self.finger_rad[j].clamp(FINGER_ANGLE_RANGE_RAD.0, FINGER_ANGLE_RANGE_RAD.1);
        }
    }

    /// What the motors make of a commanded wrench: force factor, then saturation of the
    /// force and torque norms.
    pub fn set_force(&mut self, wrench: [f64; 6]) {
        self.set_force_calls += 1;
        self.commanded = wrench;
        let factor = f64::from(self.force_factor);
        let mut out = wrench.map(|w| w * factor);
        saturate(&mut out[0..3], f64::from(self.force_saturation_n));
        saturate(&mut out[3..6], f64::from(self.torque_saturation_nm));
        self.applied = out;
    }

    /// Pose as the API reports it: x y z qx qy qz qw (indexing is not modelled: indexed and
    /// physical poses are the same).
    #[must_use]
    pub fn pose(&self) -> [f32; 7] {
        if self.faults.nan_position {
            return [f32::NAN; 7];
        }
        let p = if self.faults.out_of_range { [1.0e3; 3] } else { self.position_m };
        let q = self.hand_orientation;
        [p[0], p[1], p[2], q[0], q[1], q[2], q[3]].map(|v| v as f32)
    }

    #[must_use]
    pub fn speed(&self) -> [f32; 6] {
        let v = self.velocity_m_s;
        [v[0], v[1], v[2], 0.0, 0.0, 0.0].map(|x| x as f32)
    }

    /// One text command of `virtFakeCommand`. Returns an error code.
    pub fn command(&mut self, text: &str) -> i32 {
        let words: Vec<&str> = text.split_whitespace().collect();
        let Some((&verb, args)) = words.split_first() else {
            return codes::SYNTAX_ERROR;
        };
        if verb == "fault" {
            match args {
                ["nan"] => self.faults.nan_position = true,
                ["range"] => self.faults.out_of_range = true,
                ["unresponsive"] => self.faults.unresponsive = true,
                ["none"] => self.faults = Faults::default(),
                _ => return codes::SYNTAX_ERROR,
            }
            return codes::NO_ERROR;
        }
        let Ok(nums) = args.iter().map(|w| w.parse::<f64>()).collect::<Result<Vec<f64>, _>>() else {
            return codes::SYNTAX_ERROR;
        };
        match (verb, nums.as_slice()) {
            ("hand", &[x, y, z]) => self.hand_m = [x, y, z],
            ("orient", &[x, y, z, w]) => self.hand_orientation = [x, y, z, w],
            ("angles", &[a, b, c]) => self.finger_target_rad = [a, b, c],
            ("deadman", &[v]) => self.dead_man = v != 0.0,
            ("estop", &[v]) => self.emergency_stop = v != 0.0,
            ("button", &[i, v]) => {
                let Some(slot) = self.buttons.get_mut(i as usize).filter(|_| i >= 0.0) else {
                    return codes::INCORRECT_VALUE;
                };
                *slot = v != 0.0;
            }
            _ => return codes::SYNTAX_ERROR,
        }
        codes::NO_ERROR
    }

    /// One query of `virtFakeQuery`: the values, or `None` for an unknown name.
    #[must_use]
    pub fn query(&self, what: &str) -> Option<Vec<f64>> {
        Some(match what {
            "applied_force" => self.applied.to_vec(),
            "commanded_force" => self.commanded.to_vec(),
            "power" => vec![f64::from(u8::from(self.power))],
            "articular_force" => self.articular_force.to_vec(),
            "set_force_calls" => vec![self.set_force_calls as f64],
            "command_type" => vec![f64::from(self.command_type)],
            "indexing_mode" => vec![f64::from(self.indexing_mode)],
            "time_step" => vec![f64::from(self.time_step_s)],
            "saturation" => vec![f64::from(self.force_saturation_n), f64::from(self.torque_saturation_nm)],
            "position" => self.position_m.to_vec(),
            _ => return None,
        })
    }
}

fn saturate(v: &mut [f64], limit: f64) {
    let norm = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    if norm.is_finite() && norm > limit && limit >= 0.0 {
        let k = limit / norm;
        v.iter_mut().for_each(|x| *x *= k);
    } else if !norm.is_finite() {
        v.iter_mut().for_each(|x| *x = 0.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn handle_follows_the_hand_and_yields_to_force() {
        let mut d = FakeDevice::new("localhost#53210");
        d.hand_m = [0.1, 0.0, 0.0];
        for _ in 0..3000 {
            d.substep(0.001);
        }
        assert!((d.position_m[0] - 0.1).abs() < 1e-3, "{:?}", d.position_m);
        d.power = true;
        d.command_type = COMMAND_TYPE_IMPEDANCE;
        d.set_force([-3.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        for _ in 0..3000 {
            d.substep(0.001);
        }
        // Equilibrium: grip spring balances the force, 3 N / 300 N/m = 1 cm back.
        assert!((d.position_m[0] - 0.09).abs() < 1e-3, "{:?}", d.position_m);
    }

    #[test]
    fn saturation_limits_force_and_torque_norms() {
        let mut d = FakeDevice::new("x");
        d.force_saturation_n = 10.0;
        d.torque_saturation_nm = 1.0;
        d.set_force([30.0, 40.0, 0.0, 0.0, 0.0, 5.0]);
        assert!((d.applied[0] - 6.0).abs() < 1e-9 && (d.applied[1] - 8.0).abs() < 1e-9);
        assert!((d.applied[5] - 1.0).abs() < 1e-9);
    }

    #[test]
    fn address_options_and_commands_inject_faults() {
        let mut d = FakeDevice::new("localhost#53211?fault=nan&deadman=0");
        assert!(d.faults.nan_position && !d.dead_man);
        assert!(d.pose()[0].is_nan());
        assert_eq!(d.command("fault none"), codes::NO_ERROR);
        assert!(!d.pose()[0].is_nan());
        assert_eq!(d.command("button 1 1"), codes::NO_ERROR);
        assert!(d.buttons[1]);
        assert_eq!(d.command("button 99 1"), codes::INCORRECT_VALUE);
        assert_eq!(d.command("warp 9"), codes::SYNTAX_ERROR);
    }
}
