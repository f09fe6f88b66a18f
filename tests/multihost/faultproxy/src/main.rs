//! `teleop-faultproxy --listen A --upstream B --control C`: a TCP proxy between A and B whose
//! faults a test sets through the control port C (127.0.0.1), one command per line, answered
//! `ok` or `err <reason>`:
//!
//! - `latency <ms> [jitter_ms]`: delay both directions by ms ± jitter (replaces an earlier one)
//! - `blackhole`: nothing gets through either way and the connections stay open, as when a
//!   route is lost: the bytes wait (TCP would retransmit them) and flow again on `restore`
//! - `drop`: Toxiproxy's blackhole (noxious' `timeout` toxic with timeout 0): what arrives is
//!   discarded, so a TLS stream is broken and the peers must reconnect; `restore` removes it
//! - `clear`: remove every fault
//!
//! A → noxious proxy (blackhole) → delay line → B. The delay line is here because noxious'
//! latency toxic sleeps chunk after chunk (`then(sleep)`), so on a link with more than
//! 1/latency chunks per second the delays queue up (a 50 ms toxic gave a 400 ms RTT on the
//! sites' link); Toxiproxy, and this delay line, release each chunk at its arrival time plus
//! the delay, never reordering bytes.
//!
//! It only forwards bytes: it never reads or changes what the link carries (TLS stays end to
//! end between the routers).

use std::{
    collections::BTreeSet,
    sync::{
        Arc,
        atomic::{AtomicU64, Ordering},
    },
    time::Duration,
};

use anyhow::{Context as _, bail};
use noxious::{
    proxy::{ProxyConfig, ProxyRunner, Runner, Toxics},
    signal::{Close, Stop},
    socket::TcpListener,
    toxic::{StreamDirection, Toxic, ToxicEvent, ToxicEventKind, ToxicEventResult, ToxicKind},
};
use rand::Rng as _;
use tokio::{
    io::{AsyncBufReadExt, AsyncReadExt, AsyncWriteExt, BufReader},
    net::{
        TcpStream,
        tcp::{OwnedReadHalf, OwnedWriteHalf},
    },
    sync::mpsc,
    time::Instant,
};

const NAME: &str = "link";

type Sender = bmrng::RequestSender<ToxicEvent, ToxicEventResult>;

struct Args {
    listen: String,
    upstream: String,
    control: String,
}

fn parse_args() -> anyhow::Result<Args> {
    let mut it = std::env::args().skip(1);
    let (mut listen, mut upstream, mut control) = (None, None, None);
    while let Some(flag) = it.next() {
        let value = it.next().with_context(|| format!("{flag} needs a value"))?;
        match flag.as_str() {
            "--listen" => listen = Some(value),
            "--upstream" => upstream = Some(value),
            "--control" => control = Some(value),
            other => bail!("unknown argument {other}"),
        }
    }
    Ok(Args {
        listen: listen.context("--listen HOST:PORT is required")?,
        upstream: upstream.context("--upstream HOST:PORT is required")?,
        control: control.context("--control 127.0.0.1:PORT is required")?,
    })
}

fn toxic(name: &str, kind: ToxicKind, direction: StreamDirection) -> Toxic {
    Toxic { kind, name: name.to_owned(), toxicity: 1.0, direction }
}

async fn send(tx: &Sender, kind: ToxicEventKind) -> anyhow::Result<()> {
    let event = ToxicEvent { proxy_name: NAME.to_owned(), kind };
    match tx.send_receive(event).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => bail!("{e}"),
        Err(e) => bail!("proxy gone: {e:?}"),
    }
}

/// Toxics this process added, so `restore`/`latency` replace only their own.
struct Controller {
    tx: Sender,
    active: BTreeSet<String>,
    delay: Arc<Delay>,
}

/// The delay line's setting, read for every chunk.
#[derive(Default)]
struct Delay {
    latency_ms: AtomicU64,
    jitter_ms: AtomicU64,
    /// While set, chunks wait in the line (the blackhole).
    held: std::sync::atomic::AtomicBool,
}

impl Delay {
    fn sample(&self) -> Duration {
        let latency = self.latency_ms.load(Ordering::Relaxed);
        let jitter = self.jitter_ms.load(Ordering::Relaxed);
        let ms = if jitter == 0 {
            latency
        } else {
            (latency + rand::thread_rng().gen_range(0..=2 * jitter)).saturating_sub(jitter)
        };
        Duration::from_millis(ms)
    }
}

impl Controller {
    async fn remove(&mut self, prefix: &str) -> anyhow::Result<()> {
        let names: Vec<String> = self.active.iter().filter(|n| n.starts_with(prefix)).cloned().collect();
        for name in names {
            send(&self.tx, ToxicEventKind::RemoveToxic(name.clone())).await?;
            self.active.remove(&name);
        }
        Ok(())
    }

    async fn add_both(&mut self, prefix: &str, kind: ToxicKind) -> anyhow::Result<()> {
        for (suffix, direction) in [("up", StreamDirection::Upstream), ("down", StreamDirection::Downstream)] {
            let name = format!("{prefix}-{suffix}");
            send(&self.tx, ToxicEventKind::AddToxic(toxic(&name, kind, direction))).await?;
            self.active.insert(name);
        }
        Ok(())
    }

    async fn command(&mut self, line: &str) -> anyhow::Result<()> {
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            ["latency", ms, rest @ ..] => {
                let latency: u64 = ms.parse().context("latency ms")?;
                let jitter: u64 = match rest {
                    [] => 0,
                    [j] => j.parse().context("jitter ms")?,
                    _ => bail!("usage: latency <ms> [jitter_ms]"),
                };
                self.delay.latency_ms.store(latency, Ordering::Relaxed);
                self.delay.jitter_ms.store(jitter, Ordering::Relaxed);
                Ok(())
            }
            ["blackhole"] => {
                self.delay.held.store(true, Ordering::SeqCst);
                Ok(())
            }
            ["drop"] => {
                self.remove("drop").await?;
                self.add_both("drop", ToxicKind::Timeout { timeout: 0 }).await
            }
            ["restore"] => {
                self.delay.held.store(false, Ordering::SeqCst);
                self.remove("drop").await
            }
            ["clear"] => {
                self.delay.held.store(false, Ordering::SeqCst);
                self.delay.latency_ms.store(0, Ordering::Relaxed);
                self.delay.jitter_ms.store(0, Ordering::Relaxed);
                self.remove("").await
            }
            _ => bail!("unknown command '{line}' (latency <ms> [jitter], blackhole, drop, restore, clear)"),
        }
    }
}

async fn serve_control(mut controller: Controller, address: String) -> anyhow::Result<()> {
    let listener = tokio::net::TcpListener::bind(&address).await.with_context(|| format!("control {address}"))?;
    println!("faultproxy: control on {address}");
    loop {
        let (stream, _) = listener.accept().await?;
        if let Err(e) = handle(&mut controller, stream).await {
            eprintln!("faultproxy: control connection: {e}");
        }
    }
}

async fn handle(controller: &mut Controller, stream: TcpStream) -> anyhow::Result<()> {
    let (read, mut write) = stream.into_split();
    let mut lines = BufReader::new(read).lines();
    while let Some(line) = lines.next_line().await? {
        let reply = match controller.command(line.trim()).await {
            Ok(()) => "ok\n".to_owned(),
            Err(e) => format!("err {e}\n"),
        };
        println!("faultproxy: {} -> {}", line.trim(), reply.trim());
        write.write_all(reply.as_bytes()).await?;
    }
    Ok(())
}

/// One direction of the delay line: chunks are stamped when read and written at stamp +
/// delay (never before the previous chunk: bytes keep their order).
async fn delayed_copy(mut from: OwnedReadHalf, mut to: OwnedWriteHalf, delay: Arc<Delay>) {
    let (tx, mut rx) = mpsc::unbounded_channel::<(Instant, Vec<u8>)>();
    let held = Arc::clone(&delay);
    let reader = async move {
        let mut buf = vec![0u8; 32 * 1024];
        let mut last = Instant::now();
        loop {
            match from.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    let due = (Instant::now() + delay.sample()).max(last);
                    last = due;
                    if tx.send((due, buf[..n].to_vec())).is_err() {
                        break;
                    }
                }
            }
        }
    };
    let writer = async move {
        while let Some((due, chunk)) = rx.recv().await {
            tokio::time::sleep_until(due).await;
            while held.held.load(Ordering::SeqCst) {
                tokio::time::sleep(Duration::from_millis(2)).await;
            }
            if to.write_all(&chunk).await.is_err() {
                break;
            }
        }
        let _ = to.shutdown().await;
    };
    tokio::join!(reader, writer);
}

async fn serve_delay(listener: tokio::net::TcpListener, upstream: String, delay: Arc<Delay>) -> anyhow::Result<()> {
    loop {
        let (client, _) = listener.accept().await?;
        let server = match TcpStream::connect(&upstream).await {
            Ok(s) => s,
            Err(e) => {
                eprintln!("faultproxy: upstream {upstream}: {e}");
                continue;
            }
        };
        let _ = client.set_nodelay(true);
        let _ = server.set_nodelay(true);
        let (cr, cw) = client.into_split();
        let (sr, sw) = server.into_split();
        let (d1, d2) = (Arc::clone(&delay), Arc::clone(&delay));
        // When one side closes, both sockets close (dropping the other direction): a
        // half-open link would hide the closure from the peer that must reconnect.
        tokio::spawn(async move {
            tokio::select! {
                () = delayed_copy(cr, sw, d1) => {}
                () = delayed_copy(sr, cw, d2) => {}
            }
        });
    }
}

#[tokio::main(flavor = "multi_thread", worker_threads = 2)]
async fn main() -> anyhow::Result<()> {
    let args = parse_args()?;
    let delay = Arc::new(Delay::default());
    let line = tokio::net::TcpListener::bind("127.0.0.1:0").await.context("delay line")?;
    let line_addr = line.local_addr()?.to_string();
    let delay_task = tokio::spawn(serve_delay(line, args.upstream.clone(), Arc::clone(&delay)));
    let config = ProxyConfig {
        name: NAME.to_owned(),
        listen: args.listen.clone(),
        upstream: line_addr,
        enabled: true,
        rand_seed: None,
    };
    let empty = Toxics { upstream: Vec::new(), downstream: Vec::new() };
    let (listener, info) = ProxyRunner::initialize_proxy::<TcpListener>(config, empty)
        .await
        .with_context(|| format!("listening on {}", args.listen))?;
    let (tx, rx) = bmrng::channel(16);
    let (stop, stopper) = Stop::new();
    let (_close, closer) = Close::new();
    println!("faultproxy: {} -> {}", args.listen, args.upstream);
    let proxy = tokio::spawn(ProxyRunner::run_proxy(listener, info, rx, stop, closer));
    let control = tokio::spawn(serve_control(Controller { tx, active: BTreeSet::new(), delay }, args.control));
    tokio::select! {
        r = delay_task => r.context("delay task")??,
        r = proxy => r.context("proxy task")?.context("proxy")?,
        r = control => r.context("control task")??,
        _ = tokio::signal::ctrl_c() => {}
    }
    stopper.stop();
    Ok(())
}
