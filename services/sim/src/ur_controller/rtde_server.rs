//! The RTDE server: one thread per client connection decoding its packages, answering
//! setup requests and applying input data to the registers. Output data is written by the
//! sending thread (each controller cycle's state) through the same connection objects.

use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown as NetShutdown, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard, PoisonError};
use std::time::Duration;

use teleop_rtde::recipe::{IN_USE, NOT_FOUND};
use teleop_rtde::{ClientPackage, FrameDecoder, Recipe, ServerPackage, TextLevel, Value, variables};

use super::cycle::OutputVar;
use super::{Shared, bump};

/// An output recipe with its resolved variables and buffers.
pub(crate) struct OutputRecipe {
    pub recipe: Recipe,
    pub vars: Vec<OutputVar>,
    pub every_n_cycles: u64,
    pub values: Vec<Value>,
}

#[derive(Default)]
pub(crate) struct ConnState {
    pub outputs: Vec<OutputRecipe>,
    pub inputs: Vec<Recipe>,
    pub started: bool,
    pub out: Vec<u8>,
}

pub(crate) struct Conn {
    pub id: u64,
    writer: Mutex<TcpStream>,
    pub state: Mutex<ConnState>,
    pub alive: AtomicBool,
}

fn relock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(PoisonError::into_inner)
}

impl Conn {
    pub(crate) fn conn_state(&self) -> MutexGuard<'_, ConnState> {
        relock(&self.state)
    }

    /// Writes whole packages; a client that does not read (its buffer full past the write
    /// timeout) or has gone is dropped.
    pub(crate) fn send(&self, bytes: &[u8]) -> bool {
        if !self.alive.load(Ordering::Relaxed) {
            return false;
        }
        let mut w = relock(&self.writer);
        if w.write_all(bytes).is_err() {
            self.close_with(&w);
            return false;
        }
        true
    }

    fn close_with(&self, w: &TcpStream) {
        self.alive.store(false, Ordering::Relaxed);
        let _ = w.shutdown(NetShutdown::Both);
    }

    pub(crate) fn close(&self) {
        let w = relock(&self.writer);
        self.close_with(&w);
    }
}

#[derive(Default)]
pub(crate) struct Connections {
    list: Mutex<Vec<Arc<Conn>>>,
    next_id: AtomicU64,
}

impl Connections {
    pub(crate) fn snapshot(&self) -> Vec<Arc<Conn>> {
        let mut l = relock(&self.list);
        l.retain(|c| c.alive.load(Ordering::Relaxed));
        l.clone()
    }

    pub(crate) fn close_all(&self) {
        for c in relock(&self.list).drain(..) {
            c.close();
        }
    }

    fn add(&self, stream: &TcpStream) -> Option<Arc<Conn>> {
        let id = self.next_id.fetch_add(1, Ordering::Relaxed) + 1;
        let writer = stream.try_clone().ok()?;
        let _ = writer.set_write_timeout(Some(Duration::from_millis(200)));
        let conn = Arc::new(Conn {
            id,
            writer: Mutex::new(writer),
            state: Mutex::new(ConnState::default()),
            alive: AtomicBool::new(true),
        });
        relock(&self.list).push(conn.clone());
        Some(conn)
    }
}

/// Accepts RTDE clients until the epoch changes (the port is closed) or the emulation stops.
pub(crate) fn accept(shared: &Arc<Shared>, listener: &TcpListener, epoch: u64) {
    for stream in listener.incoming() {
        if shared.stop.load(Ordering::SeqCst) || shared.rtde_epoch.load(Ordering::SeqCst) != epoch {
            break;
        }
        let Ok(stream) = stream else { continue };
        let _ = stream.set_nodelay(true);
        let Some(conn) = shared.rtde.add(&stream) else {
            continue;
        };
        bump(&shared.stats.rtde_connections);
        let s = shared.clone();
        let spawned = std::thread::Builder::new()
            .name(format!("ur-rtde-{}", conn.id))
            .spawn(move || serve(&s, &conn, stream, epoch));
        if let Err(e) = spawned {
            tracing::warn!("RTDE: cannot serve a client: {e}");
        }
    }
}

fn serve(shared: &Arc<Shared>, conn: &Arc<Conn>, mut stream: TcpStream, epoch: u64) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(100)));
    let mut decoder = FrameDecoder::new(shared.config.max_package_bytes);
    let mut buf = vec![0u8; 8192];
    let mut values = Vec::with_capacity(64);
    'outer: loop {
        if shared.stop.load(Ordering::SeqCst)
            || shared.rtde_epoch.load(Ordering::SeqCst) != epoch
            || !conn.alive.load(Ordering::Relaxed)
        {
            break;
        }
        let n = match stream.read(&mut buf) {
            Ok(0) => break,
            Ok(n) => n,
            Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted) => {
                continue;
            }
            Err(_) => break,
        };
        decoder.push(&buf[..n]);
        loop {
            match decoder.next_frame() {
                Ok(Some(frame)) => match ClientPackage::decode(&frame) {
                    Ok(p) => handle(shared, conn, p, &mut values),
                    Err(e) => {
                        bump(&shared.stats.rtde_bad_packages);
                        reply_text(conn, TextLevel::Error, &format!("bad package: {e}"));
                    }
                },
                Ok(None) => break,
                Err(e) => {
                    bump(&shared.stats.rtde_bad_packages);
                    if e.fatal {
                        bump(&shared.stats.rtde_fatal_streams);
                        tracing::warn!("RTDE client {}: {}; closing the connection", conn.id, e.error);
                        break 'outer;
                    }
                    reply_text(conn, TextLevel::Error, &format!("package skipped: {}", e.error));
                }
            }
        }
    }
    conn.close();
    shared.state().registers.release(conn.id);
}

fn reply(conn: &Conn, p: &ServerPackage) {
    let mut out = Vec::with_capacity(64);
    if p.encode(&mut out).is_ok() {
        conn.send(&out);
    }
}

fn reply_text(conn: &Conn, level: TextLevel, text: &str) {
    let mut message = text.to_owned();
    message.truncate(250);
    reply(conn, &ServerPackage::TextMessage { level, message, source: "RTDE".into() });
}

fn handle(shared: &Shared, conn: &Conn, p: ClientPackage, values: &mut Vec<Value>) {
    match p {
        ClientPackage::RequestProtocolVersion(v) => {
            reply(conn, &ServerPackage::ProtocolVersionAccepted(v == teleop_rtde::PROTOCOL_VERSION))
        }
        ClientPackage::GetUrControlVersion => {
            let (major, minor, bugfix, build) = shared.config.series.version();
            reply(conn, &ServerPackage::UrControlVersion { major, minor, bugfix, build });
        }
        ClientPackage::TextMessage { message, source, .. } => {
            tracing::info!(target: "ur_controller", "RTDE client {} ({source}): {message}", conn.id)
        }
        ClientPackage::SetupOutputs { frequency_hz, names } => setup_outputs(shared, conn, frequency_hz, names),
        ClientPackage::SetupInputs { names } => setup_inputs(shared, conn, names),
        ClientPackage::Start => {
            let mut st = conn.conn_state();
            let ok = !st.outputs.is_empty() || !st.inputs.is_empty();
            st.started |= ok;
            drop(st);
            reply(conn, &ServerPackage::StartAccepted(ok));
        }
        ClientPackage::Pause => {
            conn.conn_state().started = false;
            reply(conn, &ServerPackage::PauseAccepted(true));
        }
        ClientPackage::Data { recipe_id, payload } => {
            let mut full = Vec::with_capacity(payload.len() + 1);
            full.push(recipe_id);
            full.extend_from_slice(&payload);
            let names = {
                let st = conn.conn_state();
                let Some(recipe) = st.inputs.iter().find(|r| r.id == recipe_id) else {
                    drop(st);
                    bump(&shared.stats.rtde_bad_packages);
                    reply_text(conn, TextLevel::Error, &format!("data package for unknown input recipe {recipe_id}"));
                    return;
                };
                if let Err(e) = recipe.decode_payload(&full, values) {
                    drop(st);
                    bump(&shared.stats.rtde_bad_packages);
                    reply_text(conn, TextLevel::Error, &format!("input recipe {recipe_id}: {e}"));
                    return;
                }
                recipe.names.clone()
            };
            bump(&shared.stats.rtde_input_packages);
            let mut state = shared.state();
            let now = state.time_s;
            for (name, v) in names.iter().zip(values.iter()) {
                state.registers.write_input(name, *v, now);
            }
        }
    }
}

fn setup_outputs(shared: &Shared, conn: &Conn, frequency_hz: f64, names: Vec<String>) {
    let cycle_hz = shared.config.series.cycle_hz();
    let mut st = conn.conn_state();
    let refuse = |st: MutexGuard<'_, ConnState>, why: &str, types: Vec<String>| {
        drop(st);
        reply_text(conn, TextLevel::Error, why);
        reply(conn, &ServerPackage::SetupOutputsReply { recipe_id: 0, types });
    };
    if st.started {
        return refuse(st, "output setup while started", Vec::new());
    }
    if !(frequency_hz.is_finite() && frequency_hz > 0.0 && frequency_hz <= cycle_hz + 1e-9) {
        return refuse(st, &format!("output frequency {frequency_hz} Hz out of (0, {cycle_hz}]"), Vec::new());
    }
    let resolved: Vec<Option<(OutputVar, teleop_rtde::DataType)>> =
        names.iter().map(|n| OutputVar::resolve(n).and_then(|v| variables::output_type(n).map(|t| (v, t)))).collect();
    let types: Vec<String> =
        resolved.iter().map(|r| r.as_ref().map_or(NOT_FOUND.to_owned(), |(_, t)| t.name().to_owned())).collect();
    if names.is_empty() || resolved.iter().any(Option::is_none) {
        return refuse(st, "output setup: unknown variables", types);
    }
    let Ok(id) = u8::try_from(st.outputs.len() + 1) else {
        return refuse(st, "too many output recipes", types);
    };
    let (vars, dtypes): (Vec<OutputVar>, Vec<teleop_rtde::DataType>) = resolved.into_iter().flatten().unzip();
    let recipe = match Recipe::new(id, names, dtypes) {
        Ok(r) => r,
        Err(e) => return refuse(st, &format!("output setup: {e}"), types),
    };
    #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss)]
    let every_n_cycles = (cycle_hz / frequency_hz).round().max(1.0) as u64;
    let values = Vec::with_capacity(vars.len());
    st.outputs.push(OutputRecipe { recipe, vars, every_n_cycles, values });
    drop(st);
    reply(conn, &ServerPackage::SetupOutputsReply { recipe_id: id, types });
}

fn setup_inputs(shared: &Shared, conn: &Conn, names: Vec<String>) {
    if conn.conn_state().started {
        reply_text(conn, TextLevel::Error, "input setup while started");
        reply(conn, &ServerPackage::SetupInputsReply { recipe_id: 0, types: Vec::new() });
        return;
    }
    let mut types = Vec::with_capacity(names.len());
    let mut ok = !names.is_empty();
    {
        let state = shared.state();
        for n in &names {
            match variables::input_type(n) {
                None => {
                    ok = false;
                    types.push(NOT_FOUND.to_owned());
                }
                Some(_) if state.registers.is_claimed_by_other(n, conn.id) => {
                    ok = false;
                    types.push(IN_USE.to_owned());
                }
                Some(t) => types.push(t.name().to_owned()),
            }
        }
    }
    let mut st = conn.conn_state();
    let id = u8::try_from(st.inputs.len() + 1).ok().filter(|_| ok);
    let recipe = id.and_then(|id| {
        let dtypes = names.iter().filter_map(|n| variables::input_type(n)).collect();
        Recipe::new(id, names.clone(), dtypes).ok()
    });
    let Some(recipe) = recipe else {
        drop(st);
        reply(conn, &ServerPackage::SetupInputsReply { recipe_id: 0, types });
        return;
    };
    let id = recipe.id;
    st.inputs.push(recipe);
    drop(st);
    {
        let mut state = shared.state();
        for n in &names {
            state.registers.claim(n, conn.id);
        }
    }
    reply(conn, &ServerPackage::SetupInputsReply { recipe_id: id, types });
}
