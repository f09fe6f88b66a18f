//! One page's WebSocket: a writer that sends what changed in the hub, and a reader that
//! validates everything the page sends. A page that misbehaves (invalid frames, oversized
//! messages) loses its own connection; nothing it sends reaches the bus unvalidated, and
//! other pages never wait for it.

use std::{
    sync::{
        Arc,
        atomic::{AtomicU64, Ordering::Relaxed},
    },
    time::{Duration, Instant},
};

use axum::extract::ws::{Message, WebSocket};
use bytes::Bytes;
use futures_util::{SinkExt, StreamExt, stream::SplitSink};
use teleop_bus::{Shutdown, now_ns, ratelimit::RateLimiter};
use tokio::sync::{broadcast::error::RecvError, mpsc};
use tracing::{debug, warn};

use crate::{
    controller::InputVerdict,
    error::FrameError,
    hub::{Hub, MeshSent},
    ingest::Shared,
    wire::{self, ClientFrame},
};

type Sink = SplitSink<WebSocket, Message>;

struct Writer<'a> {
    sink: Sink,
    hub: &'a Hub,
}

impl Writer<'_> {
    async fn send(&mut self, frame: Bytes) -> bool {
        let len = frame.len() as u64;
        if self.sink.send(Message::Binary(frame)).await.is_err() {
            return false;
        }
        self.hub.counters.frames_sent.fetch_add(1, Relaxed);
        self.hub.counters.bytes_sent.fetch_add(len, Relaxed);
        true
    }
}

/// What the reader tells the writer.
enum FromReader {
    Reply(Bytes),
}

/// Serves one page until it leaves, misbehaves, or shutdown.
pub async fn run(socket: WebSocket, hub: Arc<Hub>, shared: Arc<Shared>, shutdown: Shutdown) {
    let id = hub.next_client_id();
    hub.counters.clients_now.fetch_add(1, Relaxed);
    let (sink, stream) = socket.split();
    let (to_writer, from_reader) = mpsc::channel(16);
    let rejected = Arc::new(AtomicU64::new(0));
    let reader = tokio::spawn(read_loop(stream, Arc::clone(&hub), shared, id, to_writer, Arc::clone(&rejected)));
    write_loop(Writer { sink, hub: &hub }, &hub, id, from_reader, &rejected, &shutdown).await;
    reader.abort();
    if let Some(c) = &hub.controller {
        c.disconnect(id);
    }
    hub.counters.clients_now.fetch_sub(1, Relaxed);
    debug!(client = id, "page disconnected");
}

async fn write_loop(
    mut w: Writer<'_>,
    hub: &Hub,
    id: u64,
    mut from_reader: mpsc::Receiver<FromReader>,
    rejected: &AtomicU64,
    shutdown: &Shutdown,
) {
    let mut arm = hub.arm.subscribe();
    let mut hand = hub.hand.subscribe();
    let mut mesh = hub.mesh.subscribe();
    let mut trial = hub.trial.subscribe();
    let mut status = hub.status.subscribe();
    let mut forces = hub.forces.subscribe();
    let mut events = hub.events.subscribe();
    let forward_forces = hub.controller.is_some();
    if !(w.send(hub.hello.clone()).await && w.send(hub.robot.clone()).await) {
        return;
    }
    // Everything known so far, then changes only.
    let known: Vec<Bytes> = [&mut arm, &mut hand, &mut trial, &mut status]
        .into_iter()
        .filter_map(|rx| rx.borrow_and_update().clone())
        .collect();
    for f in known {
        if !w.send(f).await {
            return;
        }
    }
    mesh.mark_changed();
    let mut control_tick = tokio::time::interval(Duration::from_millis(100));
    let mut last_control = None;
    loop {
        let ok = tokio::select! {
            () = shutdown.wait() => break,
            msg = from_reader.recv() => match msg {
                Some(FromReader::Reply(f)) => w.send(f).await,
                None => break,
            },
            r = arm.changed() => match r { Ok(()) => send_latest(&mut w, &mut arm).await, Err(_) => break },
            r = hand.changed() => match r { Ok(()) => send_latest(&mut w, &mut hand).await, Err(_) => break },
            r = trial.changed() => match r { Ok(()) => send_latest(&mut w, &mut trial).await, Err(_) => break },
            r = status.changed() => match r { Ok(()) => send_latest(&mut w, &mut status).await, Err(_) => break },
            r = forces.changed(), if forward_forces => match r { Ok(()) => send_latest(&mut w, &mut forces).await, Err(_) => break },
            r = mesh.changed() => match r {
                Ok(()) => {
                    let m = mesh.borrow_and_update().clone();
                    match m {
                        Some(m) => {
                            let encoded_ns = now_ns();
                            let frame_bytes = m.frame.len();
                            let ok = w.send(m.frame).await;
                            if ok {
                                let sent_ns = now_ns();
                                hub.record_mesh_sent(MeshSent {
                                    revision: m.revision,
                                    frame_bytes,
                                    bus_to_encoded_ns: encoded_ns - m.stamp_ns,
                                    bus_to_sent_ns: sent_ns - m.stamp_ns,
                                });
                            }
                            ok
                        }
                        None => true,
                    }
                }
                Err(_) => break,
            },
            r = events.recv() => match r {
                Ok(f) => w.send(f).await,
                Err(RecvError::Lagged(n)) => { hub.counters.events_lagged.fetch_add(n, Relaxed); true }
                Err(RecvError::Closed) => break,
            },
            _ = control_tick.tick(), if hub.controller.is_some() => {
                let flags = hub.controller.as_ref().map_or(0, |c| c.flags_for(id));
                let rejected = rejected.load(Relaxed);
                if last_control != Some((flags, rejected)) {
                    last_control = Some((flags, rejected));
                    w.send(wire::encode_control(flags, rejected)).await
                } else {
                    true
                }
            }
        };
        if !ok {
            break;
        }
    }
    let _ = w.sink.close().await;
}

async fn send_latest(w: &mut Writer<'_>, rx: &mut tokio::sync::watch::Receiver<Option<Bytes>>) -> bool {
    let f = rx.borrow_and_update().clone();
    match f {
        Some(f) => w.send(f).await,
        None => true,
    }
}

async fn read_loop(
    mut stream: futures_util::stream::SplitStream<WebSocket>,
    hub: Arc<Hub>,
    shared: Arc<Shared>,
    id: u64,
    to_writer: mpsc::Sender<FromReader>,
    rejected: Arc<AtomicU64>,
) {
    let log = RateLimiter::new(Duration::from_secs(1));
    let mut bad = 0u64;
    let reject = |bad: &mut u64, e: &FrameError| {
        *bad += 1;
        rejected.store(*bad, Relaxed);
        hub.counters.bad_client_frames.fetch_add(1, Relaxed);
        if let Some(suppressed) = log.allow() {
            warn!(client = id, suppressed, "page frame rejected: {e}");
        }
    };
    while let Some(msg) = stream.next().await {
        let msg = match msg {
            Ok(m) => m,
            Err(e) => {
                // tungstenite refuses messages above the configured size before reading them.
                let text = e.to_string();
                if text.contains("too long") || text.contains("Space limit") || text.contains("capacity") {
                    hub.counters.oversized_client_frames.fetch_add(1, Relaxed);
                }
                warn!(client = id, "page connection error: {text}");
                break;
            }
        };
        let data = match msg {
            Message::Binary(b) => b,
            Message::Text(_) => {
                reject(&mut bad, &FrameError::Malformed("text message (the protocol is binary)".into()));
                if bad >= hub.max_bad_frames_per_client {
                    hub.counters.clients_dropped_for_bad_input.fetch_add(1, Relaxed);
                    break;
                }
                continue;
            }
            Message::Close(_) => break,
            Message::Ping(_) | Message::Pong(_) => continue,
        };
        match wire::decode_client_frame(&data, hub.max_client_message_bytes) {
            Ok(ClientFrame::Ping(token)) => {
                // A full reply queue means the page is not reading: dropping a pong is fine.
                let _ = to_writer.try_send(FromReader::Reply(wire::encode_pong(token, now_ns())));
            }
            Ok(ClientFrame::Controller(input)) => {
                let Some(controller) = &hub.controller else {
                    reject(&mut bad, &FrameError::Invalid("controller input is disabled on this bridge".into()));
                    if bad >= hub.max_bad_frames_per_client {
                        hub.counters.clients_dropped_for_bad_input.fetch_add(1, Relaxed);
                        break;
                    }
                    continue;
                };
                let tcp = shared.command_link_pose(Duration::from_millis(500));
                match controller.input(id, input, tcp, Instant::now()) {
                    Ok(InputVerdict::Accepted) => {
                        hub.counters.controller_inputs.fetch_add(1, Relaxed);
                    }
                    Ok(InputVerdict::NotOwner) => {
                        hub.counters.controller_inputs_ignored.fetch_add(1, Relaxed);
                    }
                    Err(e) => reject(&mut bad, &e),
                }
            }
            Err(e) => reject(&mut bad, &e),
        }
        if bad >= hub.max_bad_frames_per_client {
            hub.counters.clients_dropped_for_bad_input.fetch_add(1, Relaxed);
            warn!(client = id, bad, "page disconnected: too many invalid frames");
            break;
        }
    }
}
