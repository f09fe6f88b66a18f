//! A small dashboard client: the modes and the version before the program is uploaded, and
//! `unlock protective stop` on request.

use std::io::{BufRead, BufReader, Write};
use std::net::TcpStream;
use std::time::Duration;

use teleop_rtde::dashboard;

use crate::Ur5DriverConfig;
use crate::connection::resolve;
use crate::error::DriverError;
use crate::state::ControllerVersion;

pub(crate) struct Dashboard {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
}

impl Dashboard {
    pub(crate) fn connect(cfg: &Ur5DriverConfig) -> Result<Self, DriverError> {
        let addr = resolve(&cfg.host, cfg.dashboard_port)?;
        let s = TcpStream::connect_timeout(&addr, Duration::from_millis(cfg.connect_timeout_ms.max(1)))
            .map_err(DriverError::io("connecting to the dashboard"))?;
        s.set_read_timeout(Some(Duration::from_secs(2))).map_err(DriverError::io("dashboard socket"))?;
        let writer = s.try_clone().map_err(DriverError::io("dashboard socket"))?;
        let mut d = Self { reader: BufReader::new(s), writer };
        let welcome = d.line()?;
        if !welcome.starts_with("Connected") {
            return Err(DriverError::Protocol(teleop_rtde::RtdeError::BadDashboardReply(welcome)));
        }
        Ok(d)
    }

    fn line(&mut self) -> Result<String, DriverError> {
        let mut line = String::new();
        let n = self.reader.read_line(&mut line).map_err(DriverError::io("dashboard read"))?;
        if n == 0 {
            return Err(DriverError::Closed);
        }
        Ok(line.trim_end().to_owned())
    }

    pub(crate) fn ask(&mut self, command: &str) -> Result<String, DriverError> {
        writeln!(self.writer, "{command}").map_err(DriverError::io("dashboard write"))?;
        self.line()
    }

    /// (version, robot mode, safety mode).
    pub(crate) fn status(&mut self) -> Result<(ControllerVersion, i32, i32), DriverError> {
        let version = dashboard::parse_polyscope_version(&self.ask("PolyscopeVersion")?)?;
        let robot = dashboard::parse_robotmode(&self.ask("robotmode")?)?;
        let safety = dashboard::parse_safetymode(&self.ask("safetymode")?)?;
        Ok((version, robot, safety))
    }
}
