//! The dashboard server: a welcome line, then one reply line per command line.

use std::io::{BufRead, BufReader, ErrorKind, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use teleop_rtde::control::{robot_mode, safety_mode};
use teleop_rtde::dashboard::{self, Command};

use super::{Shared, bump};

/// Longest command line accepted; a longer one closes the connection.
const MAX_LINE: usize = 4096;

pub(crate) fn accept(shared: &Arc<Shared>, listener: &TcpListener) {
    for stream in listener.incoming() {
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        let Ok(stream) = stream else { continue };
        let s = shared.clone();
        if let Err(e) = std::thread::Builder::new().name("ur-dashboard-conn".into()).spawn(move || serve(&s, stream)) {
            tracing::warn!("dashboard: cannot serve a client: {e}");
        }
    }
}

fn serve(shared: &Shared, stream: TcpStream) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(200)));
    let _ = stream.set_nodelay(true);
    let Ok(mut writer) = stream.try_clone() else {
        return;
    };
    if writeln!(writer, "{}", dashboard::WELCOME).is_err() {
        return;
    }
    let mut reader = BufReader::new(stream);
    let mut line = Vec::new();
    while !shared.stop.load(Ordering::SeqCst) {
        match reader.read_until(b'\n', &mut line) {
            Ok(0) => break,
            Ok(_) if line.ends_with(b"\n") => {
                let text = String::from_utf8_lossy(&line).into_owned();
                line.clear();
                let cmd = Command::parse(&text);
                bump(&shared.stats.dashboard_commands);
                let quit = cmd == Command::Quit;
                let answer = respond(shared, &cmd);
                if writeln!(writer, "{answer}").is_err() || quit {
                    break;
                }
            }
            Ok(_) => {}
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted) => {}
            Err(_) => break,
        }
        if line.len() > MAX_LINE {
            let _ = writeln!(writer, "could not understand: line too long");
            break;
        }
    }
}

fn respond(shared: &Shared, cmd: &Command) -> String {
    let cfg = &shared.config;
    match cmd {
        Command::PolyscopeVersion => dashboard::polyscope_reply(cfg.series.version()),
        Command::RobotMode => dashboard::robotmode_reply(shared.state().robot_mode),
        Command::SafetyMode => dashboard::safetymode_reply(shared.state().safety_mode),
        Command::SafetyStatus => format!("Safetystatus: {}", safety_mode::name(shared.state().safety_mode)),
        Command::PowerOn => {
            let mut st = shared.state();
            if st.robot_mode <= robot_mode::POWER_OFF {
                st.robot_mode = robot_mode::IDLE;
            }
            "Powering on".into()
        }
        Command::PowerOff => {
            shared.state().robot_mode = robot_mode::POWER_OFF;
            "Powering off".into()
        }
        Command::BrakeRelease => {
            let mut st = shared.state();
            if st.robot_mode == robot_mode::IDLE || st.robot_mode == robot_mode::POWER_ON {
                st.robot_mode = robot_mode::RUNNING;
            }
            "Brake releasing".into()
        }
        Command::Play => {
            let mut st = shared.state();
            if st.paused && st.program.is_some() {
                st.paused = false;
                "Starting program".into()
            } else {
                "Failed to execute: play".into()
            }
        }
        Command::Stop => {
            let mut st = shared.state();
            if st.program.is_some() {
                st.stop_requested = true;
                "Stopped".into()
            } else {
                "Failed to execute: stop".into()
            }
        }
        Command::Pause => pause(shared),
        Command::UnlockProtectiveStop => unlock(shared),
        Command::IsInRemoteControl => cfg.remote_control.to_string(),
        Command::ProgramState => {
            let st = shared.state();
            match (&st.program, st.paused) {
                (Some(p), false) => format!("PLAYING {}", p.name),
                (Some(p), true) => format!("PAUSED {}", p.name),
                (None, _) => format!(
                    "STOPPED {}",
                    if st.last_program_name.is_empty() { "<unnamed>" } else { &st.last_program_name }
                ),
            }
        }
        Command::Running => format!("Program running: {}", shared.state().program.is_some()),
        Command::ClosePopup => "closing popup".into(),
        Command::CloseSafetyPopup => "closing safety popup".into(),
        Command::Popup(_) => "showing popup".into(),
        Command::Load(name) => format!("File not found: {name}"),
        Command::GetLoadedProgram => "No program loaded".into(),
        Command::GetRobotModel => "UR5".into(),
        Command::GetSerialNumber => "20185500001".into(),
        Command::RestartSafety => "Restarting safety".into(),
        Command::AddToLog(text) => {
            shared.state().log(format!("dashboard log: {text}"));
            "Added log message".into()
        }
        Command::Quit => "Disconnected".into(),
        Command::Shutdown => "Shutting down".into(),
        Command::Unknown(line) => format!("could not understand: '{line}'"),
    }
}

fn pause(shared: &Shared) -> String {
    shared.twin.with(|t| {
        let arm = t.arm_state();
        let mut st = shared.state();
        let decel = shared.config.program_stop_deceleration_rad_s2;
        let setpoint = super::program::Setpoint { q_rad: arm.target_q_rad, qd_rad_s: arm.target_qd_rad_s };
        let stop = match (&st.program, st.paused) {
            (Some(p), false) => Some(p.final_stop(&setpoint, decel)),
            _ => None,
        };
        match stop {
            Some(m) => {
                st.paused = true;
                st.stopping = Some(m);
                "Pausing program".into()
            }
            None => "Failed to execute: pause".into(),
        }
    })
}

fn unlock(shared: &Shared) -> String {
    shared.twin.with(|t| {
        let now = t.time_s();
        let mut st = shared.state();
        match st.protective_stop_since_s {
            Some(since) if now - since < shared.config.unlock_delay_s => {
                format!(
                    "Cannot unlock protective stop until {:.0}s after occurrence. Always inspect cause of protective stop before unlocking",
                    shared.config.unlock_delay_s
                )
            }
            Some(_) => {
                t.unlock_protective_stop();
                st.safety_mode = safety_mode::NORMAL;
                st.protective_stop_since_s = None;
                st.log("protective stop unlocked on the dashboard".into());
                "Protective stop releasing".into()
            }
            None => "Protective stop releasing".into(),
        }
    })
}
