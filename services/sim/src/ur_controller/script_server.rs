//! The real-time script port: clients send URScript text; a complete top-level
//! `def name():` … `end` program replaces the running one at the next cycle.

use std::io::{ErrorKind, Read};
use std::net::{TcpListener, TcpStream};
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use super::Shared;

/// Largest program text accepted (the `ur_rtde` control script is about 60 kB).
const MAX_SCRIPT_BYTES: usize = 1 << 20;

pub(crate) fn accept(shared: &Arc<Shared>, listener: &TcpListener) {
    for stream in listener.incoming() {
        if shared.stop.load(Ordering::SeqCst) {
            break;
        }
        let Ok(stream) = stream else { continue };
        let s = shared.clone();
        if let Err(e) = std::thread::Builder::new().name("ur-script-conn".into()).spawn(move || serve(&s, stream)) {
            tracing::warn!("script port: cannot serve a client: {e}");
        }
    }
}

/// The end (byte index after its line) of the first complete top-level program in `text`.
fn complete_program(text: &str) -> Option<(usize, usize)> {
    let mut start = None;
    let mut at = 0;
    for line in text.split_inclusive('\n') {
        if !line.ends_with('\n') {
            break;
        }
        let trimmed = line.trim_end();
        if start.is_none() && trimmed.starts_with("def ") {
            start = Some(at);
        } else if start.is_some() && trimmed == "end" {
            return start.map(|s| (s, at + line.len()));
        }
        at += line.len();
    }
    None
}

fn serve(shared: &Shared, mut stream: TcpStream) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(200)));
    let mut text = String::new();
    let mut raw = Vec::new();
    let mut buf = vec![0u8; 16 * 1024];
    while !shared.stop.load(Ordering::SeqCst) {
        match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => raw.extend_from_slice(&buf[..n]),
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted) => {
                continue;
            }
            Err(_) => break,
        }
        // Keep undecodable bytes out of the program text, but not the rest of it.
        let valid = match std::str::from_utf8(&raw) {
            Ok(s) => s.len(),
            Err(e) if e.error_len().is_none() => e.valid_up_to(),
            Err(_) => {
                shared.state().log("script port: text is not UTF-8; connection closed".into());
                break;
            }
        };
        text.push_str(std::str::from_utf8(&raw[..valid]).unwrap_or_default());
        raw.drain(..valid);
        while let Some((start, end)) = complete_program(&text) {
            let program = text[start..end].to_owned();
            if text[..start].trim().is_empty() {
                shared.state().pending_script = Some(program);
            } else {
                let outside = text[..start].trim().to_owned();
                let mut st = shared.state();
                st.log(format!(
                    "script port: statement outside a program ignored: {}",
                    outside.lines().next().unwrap_or_default()
                ));
                st.pending_script = Some(program);
            }
            text.drain(..end);
        }
        if text.len() > MAX_SCRIPT_BYTES {
            shared.state().log("script port: program text too long; connection closed".into());
            break;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::complete_program;

    #[test]
    fn finds_a_whole_program_only() {
        let t = "def a():\n  if x:\n    y()\n  end\nend\nrest";
        let (s, e) = complete_program(t).expect("complete");
        assert_eq!(&t[s..e], "def a():\n  if x:\n    y()\n  end\nend\n");
        assert_eq!(complete_program("def a():\n  y()\n"), None);
        assert_eq!(complete_program("def a():\n  y()\nend"), None);
    }
}
