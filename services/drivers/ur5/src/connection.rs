//! One RTDE session: connect, negotiate, set up recipes, start; read state packages; write
//! command packages.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use teleop_rtde::control::cmd;
use teleop_rtde::variables::{input_double, input_int, output_int};
use teleop_rtde::{ClientPackage, FrameDecoder, Recipe, ServerPackage, Value};

use crate::error::DriverError;
use crate::script::REGISTER_OFFSET;
use crate::state::{ControllerVersion, RobotState};
use crate::{ServoParams, Ur5DriverConfig};

const OUTPUTS: [&str; 11] = [
    "timestamp",
    "actual_q",
    "actual_qd",
    "target_q",
    "actual_TCP_pose",
    "actual_TCP_force",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "robot_status_bits",
    "safety_status_bits",
];

/// A command as the control program reads it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum Command {
    None,
    Servo([f64; 6]),
    Speed {
        qd: [f64; 6],
        acceleration: f64,
    },
    /// speed stop / servo stop / stopJ with a deceleration.
    Stop {
        code: i32,
        deceleration: f64,
    },
    Watchdog {
        min_hz: f64,
    },
    StopScript,
}

impl Command {
    pub(crate) fn is_streaming(self) -> bool {
        matches!(self, Self::Servo(_) | Self::Speed { .. } | Self::None)
    }
}

pub(crate) fn resolve(host: &str, port: u16) -> Result<SocketAddr, DriverError> {
    (host, port)
        .to_socket_addrs()
        .map_err(|e| DriverError::Address(format!("{host}:{port}: {e}")))?
        .next()
        .ok_or_else(|| DriverError::Address(format!("{host}:{port}: no address")))
}

/// The writing half of a session: command packages, from any thread.
pub(crate) struct CommandWriter {
    stream: TcpStream,
    servo: Recipe,
    speed: Recipe,
    simple: Recipe,
    none: Recipe,
    values: Vec<Value>,
    out: Vec<u8>,
    frequency_hz: f64,
}

pub(crate) struct Session {
    stream: TcpStream,
    decoder: FrameDecoder,
    buf: Vec<u8>,
    output: Recipe,
    servo: Recipe,
    speed: Recipe,
    simple: Recipe,
    none: Recipe,
    values: Vec<Value>,
    out: Vec<u8>,
    pub version: ControllerVersion,
    pub frequency_hz: f64,
    pub packages: u64,
    /// Protocol errors seen on this session (skipped packages, text messages of level error).
    pub bad_packages: u64,
}

impl Session {
    pub(crate) fn open(cfg: &Ur5DriverConfig) -> Result<Self, DriverError> {
        let addr = resolve(&cfg.host, cfg.rtde_port)?;
        let timeout = Duration::from_millis(cfg.connect_timeout_ms.max(1));
        let stream = TcpStream::connect_timeout(&addr, timeout).map_err(DriverError::io("connecting to RTDE"))?;
        stream.set_nodelay(true).map_err(DriverError::io("RTDE socket"))?;
        stream.set_read_timeout(Some(Duration::from_millis(20))).map_err(DriverError::io("RTDE socket"))?;
        stream.set_write_timeout(Some(Duration::from_millis(200))).map_err(DriverError::io("RTDE socket"))?;
        let placeholder = Recipe::new(0, vec!["x".into()], vec![teleop_rtde::DataType::Int32])?;
        let mut s = Self {
            stream,
            decoder: FrameDecoder::new(teleop_rtde::package::MAX_PACKAGE_LEN),
            buf: vec![0u8; 16 * 1024],
            output: placeholder.clone(),
            servo: placeholder.clone(),
            speed: placeholder.clone(),
            simple: placeholder.clone(),
            none: placeholder,
            values: Vec::with_capacity(16),
            out: Vec::with_capacity(256),
            version: (0, 0, 0, 0),
            frequency_hz: 0.0,
            packages: 0,
            bad_packages: 0,
        };
        s.setup(cfg, timeout)?;
        Ok(s)
    }

    fn request(
        &mut self,
        p: &ClientPackage,
        what: &'static str,
        timeout: Duration,
    ) -> Result<ServerPackage, DriverError> {
        self.out.clear();
        p.encode(&mut self.out)?;
        self.stream.write_all(&self.out).map_err(DriverError::io("RTDE write"))?;
        let deadline = Instant::now() + timeout;
        let want = match p {
            ClientPackage::RequestProtocolVersion(_) => b'V',
            ClientPackage::GetUrControlVersion => b'v',
            ClientPackage::SetupOutputs { .. } => b'O',
            ClientPackage::SetupInputs { .. } => b'I',
            ClientPackage::Start => b'S',
            ClientPackage::Pause => b'P',
            _ => 0,
        };
        loop {
            if let Some(frame) = self.next_frame(deadline)? {
                if frame.kind == want {
                    return Ok(ServerPackage::decode(&frame)?);
                }
                if let Ok(ServerPackage::TextMessage { message, .. }) = ServerPackage::decode(&frame) {
                    tracing::info!(target: "ur5", "controller: {message}");
                }
            } else {
                return Err(DriverError::Timeout(what));
            }
        }
    }

    fn next_frame(&mut self, deadline: Instant) -> Result<Option<teleop_rtde::Frame>, DriverError> {
        loop {
            match self.decoder.next_frame() {
                Ok(Some(f)) => return Ok(Some(f)),
                Ok(None) => {}
                Err(e) if e.fatal => return Err(e.error.into()),
                Err(e) => {
                    self.bad_packages += 1;
                    tracing::warn!(target: "ur5", "RTDE package skipped: {}", e.error);
                    continue;
                }
            }
            if Instant::now() >= deadline {
                return Ok(None);
            }
            match self.stream.read(&mut self.buf) {
                Ok(0) => return Err(DriverError::Closed),
                Ok(n) => self.decoder.push(&self.buf[..n]),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted) => {}
                Err(e) => {
                    return Err(DriverError::Io { what: "RTDE read", source: e });
                }
            }
        }
    }

    fn setup_inputs(&mut self, names: Vec<String>, timeout: Duration) -> Result<Recipe, DriverError> {
        match self.request(&ClientPackage::SetupInputs { names: names.clone() }, "input setup", timeout)? {
            ServerPackage::SetupInputsReply { recipe_id, types } => Ok(Recipe::from_reply(&names, recipe_id, &types)?),
            _ => Err(DriverError::Timeout("input setup")),
        }
    }

    fn setup(&mut self, cfg: &Ur5DriverConfig, timeout: Duration) -> Result<(), DriverError> {
        match self.request(
            &ClientPackage::RequestProtocolVersion(teleop_rtde::PROTOCOL_VERSION),
            "protocol version",
            timeout,
        )? {
            ServerPackage::ProtocolVersionAccepted(true) => {}
            _ => return Err(DriverError::VersionRefused(teleop_rtde::PROTOCOL_VERSION)),
        }
        if let ServerPackage::UrControlVersion { major, minor, bugfix, build } =
            self.request(&ClientPackage::GetUrControlVersion, "controller version", timeout)?
        {
            self.version = (major, minor, bugfix, build);
        }
        let controller_hz = if self.version.0 > 3 { 500.0 } else { 125.0 };
        self.frequency_hz = if cfg.frequency_hz > 0.0 { cfg.frequency_hz.min(controller_hz) } else { controller_hz };
        let mut names: Vec<String> = OUTPUTS.iter().map(|s| (*s).to_owned()).collect();
        names.push(output_int(REGISTER_OFFSET));
        self.output = match self.request(
            &ClientPackage::SetupOutputs { frequency_hz: self.frequency_hz, names: names.clone() },
            "output setup",
            timeout,
        )? {
            ServerPackage::SetupOutputsReply { recipe_id, types } => Recipe::from_reply(&names, recipe_id, &types)?,
            _ => return Err(DriverError::Timeout("output setup")),
        };
        let o = REGISTER_OFFSET;
        let doubles = |n: usize| (0..n).map(move |i| input_double(o + i));
        self.servo = self.setup_inputs(std::iter::once(input_int(o)).chain(doubles(11)).collect(), timeout)?;
        self.speed = self.setup_inputs(std::iter::once(input_int(o)).chain(doubles(8)).collect(), timeout)?;
        self.simple = self.setup_inputs(vec![input_int(o), input_double(o), input_int(o + 1)], timeout)?;
        self.none = self.setup_inputs(vec![input_int(o)], timeout)?;
        match self.request(&ClientPackage::Start, "start", timeout)? {
            ServerPackage::StartAccepted(true) => Ok(()),
            _ => Err(DriverError::NotReady("the controller refused to start the data exchange".into())),
        }
    }

    /// The writing half (a second handle on the same socket).
    pub(crate) fn writer(&self) -> Result<CommandWriter, DriverError> {
        Ok(CommandWriter {
            stream: self.stream.try_clone().map_err(DriverError::io("RTDE socket"))?,
            servo: self.servo.clone(),
            speed: self.speed.clone(),
            simple: self.simple.clone(),
            none: self.none.clone(),
            values: Vec::with_capacity(16),
            out: Vec::with_capacity(256),
            frequency_hz: self.frequency_hz,
        })
    }

    /// Closes both halves.
    pub(crate) fn close(&self) {
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
    }
}

impl CommandWriter {
    /// Writes one command package.
    pub(crate) fn send(&mut self, c: Command, servo: &ServoParams) -> Result<(), DriverError> {
        self.values.clear();
        let dt = 1.0 / self.frequency_hz.max(1.0);
        let recipe = match c {
            Command::None => {
                self.values.push(Value::Int32(cmd::NONE));
                &self.none
            }
            Command::Servo(q) => {
                if q.iter().any(|v| !v.is_finite()) {
                    return Err(DriverError::NonFinite);
                }
                self.values.push(Value::Int32(cmd::SERVOJ));
                self.values.extend(q.iter().map(|v| Value::Double(*v)));
                let t = if servo.time_s > 0.0 { servo.time_s } else { dt };
                for v in [servo.velocity_rad_s, servo.acceleration_rad_s2, t, servo.lookahead_s, servo.gain] {
                    self.values.push(Value::Double(v));
                }
                &self.servo
            }
            Command::Speed { qd, acceleration } => {
                if qd.iter().any(|v| !v.is_finite()) || !acceleration.is_finite() {
                    return Err(DriverError::NonFinite);
                }
                self.values.push(Value::Int32(cmd::SPEEDJ));
                self.values.extend(qd.iter().map(|v| Value::Double(*v)));
                self.values.push(Value::Double(acceleration));
                self.values.push(Value::Double(dt));
                &self.speed
            }
            Command::Stop { code, deceleration } => {
                self.values.extend([Value::Int32(code), Value::Double(deceleration), Value::Int32(0)]);
                &self.simple
            }
            Command::Watchdog { min_hz } => {
                self.values.extend([Value::Int32(cmd::SET_WATCHDOG), Value::Double(min_hz), Value::Int32(0)]);
                &self.simple
            }
            Command::StopScript => {
                self.values.push(Value::Int32(cmd::STOP_SCRIPT));
                &self.none
            }
        };
        self.out.clear();
        recipe.encode_package(&self.values, &mut self.out)?;
        self.stream.write_all(&self.out).map_err(DriverError::io("RTDE write"))
    }
}

impl Session {
    /// The next state package, `Ok(None)` when none arrived before `deadline`.
    pub(crate) fn read_state(&mut self, deadline: Instant) -> Result<Option<RobotState>, DriverError> {
        loop {
            let Some(frame) = self.next_frame(deadline)? else {
                return Ok(None);
            };
            match ServerPackage::decode(&frame) {
                Ok(ServerPackage::Data { recipe_id, payload }) => {
                    let mut full = Vec::with_capacity(payload.len() + 1);
                    full.push(recipe_id);
                    full.extend_from_slice(&payload);
                    if let Err(e) = self.output.decode_payload(&full, &mut self.values) {
                        self.bad_packages += 1;
                        tracing::warn!(target: "ur5", "state package refused: {e}");
                        continue;
                    }
                    self.packages += 1;
                    return Ok(Some(self.state_from_values()));
                }
                Ok(ServerPackage::TextMessage { message, .. }) => {
                    tracing::info!(target: "ur5", "controller: {message}")
                }
                Ok(_) => {}
                Err(e) => {
                    self.bad_packages += 1;
                    tracing::warn!(target: "ur5", "RTDE package refused: {e}");
                }
            }
        }
    }

    fn state_from_values(&self) -> RobotState {
        let v = &self.values;
        let f = |i: usize| v.get(i).and_then(Value::as_f64).unwrap_or(f64::NAN);
        let vec6 = |i: usize| v.get(i).and_then(Value::as_vector6).unwrap_or([f64::NAN; 6]);
        #[allow(clippy::cast_possible_truncation)]
        let int = |i: usize| v.get(i).and_then(Value::as_i64).unwrap_or(-1) as i32;
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
        let uint = |i: usize| v.get(i).and_then(Value::as_i64).unwrap_or(0) as u32;
        RobotState {
            timestamp_s: f(0),
            q_rad: vec6(1),
            qd_rad_s: vec6(2),
            target_q_rad: vec6(3),
            tcp_pose_ur: vec6(4),
            tcp_force: vec6(5),
            robot_mode: int(6),
            safety_mode: int(7),
            runtime_state: uint(8),
            robot_status_bits: uint(9),
            safety_status_bits: uint(10),
            program_register: int(11),
            received: Instant::now(),
            packages: self.packages,
        }
    }
}

/// Sends the control program to the script port.
pub(crate) fn upload_program(cfg: &Ur5DriverConfig, text: &str) -> Result<(), DriverError> {
    let addr = resolve(&cfg.host, cfg.script_port)?;
    let mut s = TcpStream::connect_timeout(&addr, Duration::from_millis(cfg.connect_timeout_ms.max(1)))
        .map_err(DriverError::io("connecting to the script port"))?;
    s.set_write_timeout(Some(Duration::from_secs(2))).map_err(DriverError::io("script port"))?;
    s.write_all(text.as_bytes()).map_err(DriverError::io("uploading the control program"))?;
    s.flush().map_err(DriverError::io("uploading the control program"))?;
    // Closing right away is fine for the controller; give it the bytes before the FIN.
    std::thread::sleep(Duration::from_millis(20));
    Ok(())
}
