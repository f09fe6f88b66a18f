use std::time::Instant;

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// The controller's software version: major, minor, bugfix, build.
pub type ControllerVersion = (u32, u32, u32, u32);

/// What the controller reported in its latest data package.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotState {
    /// Controller time (s since its start).
    pub timestamp_s: f64,
    pub q_rad: [f64; 6],
    pub qd_rad_s: [f64; 6],
    pub target_q_rad: [f64; 6],
    /// TCP pose as the controller reports it: x, y, z, rotation vector, in its `base` frame.
    pub tcp_pose_ur: [f64; 6],
    pub tcp_force: [f64; 6],
    pub robot_mode: i32,
    pub safety_mode: i32,
    pub runtime_state: u32,
    pub robot_status_bits: u32,
    pub safety_status_bits: u32,
    /// The handshake register of the control program.
    pub program_register: i32,
    /// When the package arrived (local clock).
    pub received: Instant,
    /// Packages since connecting.
    pub packages: u64,
}

impl RobotState {
    /// The TCP pose in the URDF's `base_link` frame (REP 103), which is the controller's
    /// `base` frame turned by π about z.
    #[must_use]
    pub fn tcp_pose(&self) -> Isometry3<f64> {
        let p = &self.tcp_pose_ur;
        let in_base = Isometry3::from_parts(
            Translation3::new(p[0], p[1], p[2]),
            UnitQuaternion::from_scaled_axis(Vector3::new(p[3], p[4], p[5])),
        );
        Isometry3::rotation(Vector3::z() * std::f64::consts::PI) * in_base
    }

    #[must_use]
    pub fn program_running(&self) -> bool {
        self.robot_status_bits & teleop_rtde::control::robot_status::PROGRAM_RUNNING != 0
    }

    #[must_use]
    pub fn safety_stopped(&self) -> bool {
        teleop_rtde::control::safety_mode::is_stopped(self.safety_mode)
    }
}

/// Something the caller must know about, in the order it happened.
#[derive(Debug, Clone, PartialEq)]
pub enum DriverEvent {
    /// First connection: the controller's software version.
    Connected {
        version: ControllerVersion,
        frequency_hz: f64,
    },
    /// The connection was lost (or could not be made).
    Disconnected {
        reason: String,
    },
    /// Connected again after a loss; nothing is streamed until a new command.
    Reconnected,
    /// The control program runs and answers.
    ProgramReady,
    /// The control program stopped running (watchdog, stop, protective stop).
    ProgramStopped,
    ProtectiveStop,
    ProtectiveStopCleared,
    EmergencyStop {
        safety_mode: i32,
    },
    /// The robot is not powered with brakes released.
    RobotNotRunning {
        robot_mode: i32,
    },
}
