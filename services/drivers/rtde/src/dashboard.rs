//! The dashboard server's line protocol (TCP 29999): one command per line, one reply line
//! per command, a welcome line on connect. Both the server side (parsing commands, wording
//! replies as the controller does) and the client side (reading modes and versions out of
//! replies) live here.

use crate::RtdeError;
use crate::control::{robot_mode, safety_mode};

/// The first line a client reads after connecting.
pub const WELCOME: &str = "Connected: Universal Robots Dashboard Server";

/// A dashboard command.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Command {
    PolyscopeVersion,
    RobotMode,
    SafetyMode,
    SafetyStatus,
    PowerOn,
    PowerOff,
    BrakeRelease,
    Play,
    Stop,
    Pause,
    UnlockProtectiveStop,
    IsInRemoteControl,
    ProgramState,
    Running,
    ClosePopup,
    CloseSafetyPopup,
    Popup(String),
    Load(String),
    GetLoadedProgram,
    GetRobotModel,
    GetSerialNumber,
    RestartSafety,
    AddToLog(String),
    Quit,
    Shutdown,
    /// Anything else (answered with "could not understand").
    Unknown(String),
}

impl Command {
    /// Parses one line (without its newline). Commands are case-sensitive except for the
    /// version query, as on the controller.
    #[must_use]
    pub fn parse(line: &str) -> Self {
        let line = line.trim_end_matches(['\r', '\n']).trim();
        let (head, arg) = match line.split_once(' ') {
            Some((h, a)) => (h, a.trim()),
            None => (line, ""),
        };
        match line {
            "PolyscopeVersion" | "polyscopeVersion" => return Self::PolyscopeVersion,
            "robotmode" => return Self::RobotMode,
            "safetymode" => return Self::SafetyMode,
            "safetystatus" => return Self::SafetyStatus,
            "power on" => return Self::PowerOn,
            "power off" => return Self::PowerOff,
            "brake release" => return Self::BrakeRelease,
            "play" => return Self::Play,
            "stop" => return Self::Stop,
            "pause" => return Self::Pause,
            "unlock protective stop" => return Self::UnlockProtectiveStop,
            "is in remote control" => return Self::IsInRemoteControl,
            "programState" => return Self::ProgramState,
            "running" => return Self::Running,
            "close popup" => return Self::ClosePopup,
            "close safety popup" => return Self::CloseSafetyPopup,
            "get loaded program" => return Self::GetLoadedProgram,
            "get robot model" => return Self::GetRobotModel,
            "get serial number" => return Self::GetSerialNumber,
            "restart safety" => return Self::RestartSafety,
            "quit" => return Self::Quit,
            "shutdown" => return Self::Shutdown,
            _ => {}
        }
        match head {
            "popup" if !arg.is_empty() => Self::Popup(arg.to_owned()),
            "load" if !arg.is_empty() => Self::Load(arg.to_owned()),
            "addToLog" if !arg.is_empty() => Self::AddToLog(arg.to_owned()),
            _ => Self::Unknown(line.to_owned()),
        }
    }
}

/// "Robotmode: RUNNING".
#[must_use]
pub fn robotmode_reply(mode: i32) -> String {
    format!("Robotmode: {}", robot_mode::name(mode))
}

/// "Safetymode: NORMAL".
#[must_use]
pub fn safetymode_reply(mode: i32) -> String {
    format!("Safetymode: {}", safety_mode::name(mode))
}

/// "URSoftware 3.15.7.106331 (…)".
#[must_use]
pub fn polyscope_reply(version: (u32, u32, u32, u32)) -> String {
    format!("URSoftware {}.{}.{}.{} (Jan 01 2023)", version.0, version.1, version.2, version.3)
}

/// The robot mode of a `robotmode` reply.
pub fn parse_robotmode(reply: &str) -> Result<i32, RtdeError> {
    reply
        .trim()
        .strip_prefix("Robotmode: ")
        .and_then(robot_mode::from_name)
        .ok_or_else(|| RtdeError::BadDashboardReply(reply.to_owned()))
}

/// The safety mode of a `safetymode` reply.
pub fn parse_safetymode(reply: &str) -> Result<i32, RtdeError> {
    reply
        .trim()
        .strip_prefix("Safetymode: ")
        .and_then(safety_mode::from_name)
        .ok_or_else(|| RtdeError::BadDashboardReply(reply.to_owned()))
}

/// The four numbers of a `PolyscopeVersion` reply (the first `a.b.c.d` in it).
pub fn parse_polyscope_version(reply: &str) -> Result<(u32, u32, u32, u32), RtdeError> {
    for word in reply.split_whitespace() {
        let parts: Vec<&str> = word.split('.').collect();
        if parts.len() == 4
            && let (Ok(a), Ok(b), Ok(c), Ok(d)) =
                (parts[0].parse(), parts[1].parse(), parts[2].parse(), parts[3].parse())
        {
            return Ok((a, b, c, d));
        }
    }
    Err(RtdeError::BadDashboardReply(reply.to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_parse() {
        assert_eq!(Command::parse("PolyscopeVersion\n"), Command::PolyscopeVersion);
        assert_eq!(Command::parse("unlock protective stop"), Command::UnlockProtectiveStop);
        assert_eq!(Command::parse("load /programs/a.urp"), Command::Load("/programs/a.urp".into()));
        assert_eq!(Command::parse("dance"), Command::Unknown("dance".into()));
        assert_eq!(Command::parse(""), Command::Unknown(String::new()));
    }

    #[test]
    fn replies_round_trip() {
        assert_eq!(parse_robotmode(&robotmode_reply(robot_mode::RUNNING)), Ok(robot_mode::RUNNING));
        assert_eq!(parse_robotmode(&robotmode_reply(robot_mode::NO_CONTROLLER)), Ok(robot_mode::NO_CONTROLLER));
        assert_eq!(parse_safetymode(&safetymode_reply(safety_mode::PROTECTIVE_STOP)), Ok(safety_mode::PROTECTIVE_STOP));
        assert_eq!(parse_polyscope_version(&polyscope_reply((3, 15, 7, 106_331))), Ok((3, 15, 7, 106_331)));
        assert!(parse_robotmode("Robotmode: FLYING").is_err());
        assert!(parse_polyscope_version("URSoftware x.y").is_err());
    }
}
