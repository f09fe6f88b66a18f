use serde::{Deserialize, Serialize};

/// servoJ's parameters (the controller's meaning; time 0 means one controller cycle).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ServoParams {
    pub velocity_rad_s: f64,
    pub acceleration_rad_s2: f64,
    pub time_s: f64,
    pub lookahead_s: f64,
    pub gain: f64,
}

impl Default for ServoParams {
    fn default() -> Self {
        Self { velocity_rad_s: 0.5, acceleration_rad_s2: 0.5, time_s: 0.0, lookahead_s: 0.1, gain: 300.0 }
    }
}

/// How to reach the controller and how to run it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Ur5DriverConfig {
    /// Controller address (IP or host name).
    pub host: String,
    pub rtde_port: u16,
    pub script_port: u16,
    pub dashboard_port: u16,
    /// Check the robot and safety modes on the dashboard before uploading the program.
    pub use_dashboard: bool,
    /// RTDE output rate; 0 means the controller's own rate (125 Hz CB3, 500 Hz e-series).
    pub frequency_hz: f64,
    pub servo: ServoParams,
    /// Controller-side watchdog: the program stops when the command register is not
    /// refreshed at least this often (Hz); 0 leaves it unarmed.
    pub watchdog_min_hz: f64,
    pub connect_timeout_ms: u64,
    /// No data package for this long means the connection is lost.
    pub state_timeout_ms: u64,
    /// How long to wait for the uploaded program to run.
    pub program_start_timeout_ms: u64,
    /// Reconnection back-off: first delay, doubling up to the maximum.
    pub reconnect_initial_ms: u64,
    pub reconnect_max_ms: u64,
}

impl Default for Ur5DriverConfig {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".into(),
            rtde_port: teleop_rtde::RTDE_PORT,
            script_port: teleop_rtde::REALTIME_PORT,
            dashboard_port: teleop_rtde::DASHBOARD_PORT,
            use_dashboard: true,
            frequency_hz: 0.0,
            servo: ServoParams::default(),
            watchdog_min_hz: 10.0,
            connect_timeout_ms: 2000,
            state_timeout_ms: 500,
            program_start_timeout_ms: 5000,
            reconnect_initial_ms: 100,
            reconnect_max_ms: 2000,
        }
    }
}
