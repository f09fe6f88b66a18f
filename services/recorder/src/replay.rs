//! Republishing a recording on the bus with its original timing.
//!
//! Payloads go out verbatim, headers and all (sequence numbers and stamps are the original
//! publishers'), each on its recorded key with the QoS recorded in its channel. Message `i`
//! is published at `start + (log_time_i − log_time_0) / speed`: the schedule is absolute, so
//! a late message does not delay the ones after it. The timing runs on a thread of its
//! own, off the async runtime, sleeping until each deadline.

use std::{
    collections::{BTreeMap, HashMap},
    ops::ControlFlow,
    path::{Path, PathBuf},
    time::{Duration, Instant},
};

use serde::Serialize;
use teleop_bus::{Bus, Qos, Shutdown};

use crate::{
    channels::ChannelTable,
    error::RecorderError,
    read::{self, ReadEnd},
};

/// Messages decoded ahead of their time.
const READ_AHEAD: usize = 512;

#[derive(Debug, Clone)]
pub struct ReplayOptions {
    /// 1.0 is real time, 2.0 twice as fast.
    pub speed: f64,
    /// Wait this long after declaring the publishers before the first message, so that
    /// subscribers' routes exist when it goes out.
    pub lead_in: Duration,
    /// Only keys starting with one of these (all when empty).
    pub include: Vec<String>,
}

impl Default for ReplayOptions {
    fn default() -> Self {
        Self { speed: 1.0, lead_in: Duration::from_millis(500), include: Vec::new() }
    }
}

impl ReplayOptions {
    pub fn validate(&self) -> Result<(), RecorderError> {
        if !self.speed.is_finite() || self.speed <= 0.0 || self.speed > 1000.0 {
            return Err(RecorderError::ReplayOptions(format!("speed {} (must be > 0 and ≤ 1000)", self.speed)));
        }
        Ok(())
    }

    fn includes(&self, topic: &str) -> bool {
        self.include.is_empty() || self.include.iter().any(|p| topic.starts_with(p.as_str()))
    }
}

/// What a replay did.
#[derive(Debug, Clone, Serialize)]
pub struct ReplayReport {
    pub path: PathBuf,
    pub messages: u64,
    pub per_topic: BTreeMap<String, u64>,
    /// Recorded span (first to last log time), s.
    pub recorded_span_s: f64,
    /// How long publishing took, s.
    pub wall_s: f64,
    /// Publication instant minus its deadline: p50 / p99 / max, ms.
    pub lateness_p50_ms: f64,
    pub lateness_p99_ms: f64,
    pub lateness_max_ms: f64,
    /// Whether the file ended cleanly, or where it was cut short.
    pub truncated: Option<String>,
    pub stopped_early: bool,
}

fn qos_of(channel: &mcap::Channel<'_>, table: &ChannelTable) -> Qos {
    match channel.metadata.get("qos").map(String::as_str) {
        Some("control") => Qos::Control,
        Some("state") => Qos::State,
        Some("bulk") => Qos::Bulk,
        _ => table.lookup(&channel.topic).map_or(Qos::Bulk, |i| i.qos),
    }
}

/// Replays `path` on `bus`, until the end or until `shutdown` fires.
pub async fn replay(
    bus: &Bus,
    path: &Path,
    options: ReplayOptions,
    shutdown: Shutdown,
) -> Result<ReplayReport, RecorderError> {
    let bus = bus.clone();
    let path = path.to_owned();
    tokio::task::spawn_blocking(move || replay_blocking(&bus, &path, &options, &|| shutdown.is_triggered()))
        .await
        .map_err(|e| RecorderError::WriterThread(format!("replay task failed: {e}")))?
}

/// The same, on the calling thread (which it blocks for the length of the recording).
pub fn replay_blocking(
    bus: &Bus,
    path: &Path,
    options: &ReplayOptions,
    stop: &dyn Fn() -> bool,
) -> Result<ReplayReport, RecorderError> {
    options.validate()?;
    let table = ChannelTable::from_catalogue();

    // Pass 1: which keys, how many messages, and whether the file reads at all, before
    // anything is published.
    let mut channels: BTreeMap<String, Qos> = BTreeMap::new();
    let mut first_last: Option<(u64, u64)> = None;
    let (total, _) = read::for_each_message(path, |m| {
        if options.includes(&m.channel.topic) {
            channels.entry(m.channel.topic.clone()).or_insert_with(|| qos_of(&m.channel, &table));
            first_last =
                Some(first_last.map_or((m.log_time, m.log_time), |(a, b)| (a.min(m.log_time), b.max(m.log_time))));
        }
        ControlFlow::Continue(())
    })?;
    if total == 0 || channels.is_empty() {
        return Err(RecorderError::EmptyRecording { path: path.to_owned() });
    }
    let mut publishers = HashMap::new();
    for (topic, qos) in &channels {
        let publisher = bus.raw_publisher_blocking(topic, *qos).map_err(RecorderError::Bus)?;
        publishers.insert(topic.clone(), publisher);
    }
    sleep_interruptible(options.lead_in, stop);

    // Pass 2: play. A reader thread decompresses ahead (chunk by chunk) so that this thread
    // only sleeps and publishes: a chunk boundary must not make a message late.
    let (tx, rx) = std::sync::mpsc::sync_channel::<(String, u64, Vec<u8>)>(READ_AHEAD);
    let reader_path = path.to_owned();
    let wanted: std::collections::HashSet<String> = channels.keys().cloned().collect();
    let reader = std::thread::Builder::new()
        .name("replay-reader".into())
        .spawn(move || {
            read::for_each_message(&reader_path, |m| {
                if !wanted.contains(&m.channel.topic) {
                    return ControlFlow::Continue(());
                }
                match tx.send((m.channel.topic.clone(), m.log_time, m.data.into_owned())) {
                    Ok(()) => ControlFlow::Continue(()),
                    Err(_) => ControlFlow::Break(()),
                }
            })
        })
        .map_err(|e| RecorderError::WriterThread(format!("replay reader did not start: {e}")))?;
    let mut per_topic: BTreeMap<String, u64> = BTreeMap::new();
    let mut lateness_ns: Vec<i64> = Vec::new();
    let mut publish_error = None;
    let mut first_log: Option<u64> = None;
    let mut last_offset_ns = 0_u64;
    let mut stopped_early = false;
    let start = Instant::now();
    for (topic, log_time, data) in rx.iter() {
        let Some(publisher) = publishers.get(&topic) else {
            continue;
        };
        let log0 = *first_log.get_or_insert(log_time);
        // Never back in time: a clock step in the recording replays as "at once".
        let offset_ns = log_time.saturating_sub(log0).max(last_offset_ns);
        last_offset_ns = offset_ns;
        let deadline = start + Duration::from_secs_f64(offset_ns as f64 / 1e9 / options.speed);
        if !sleep_until(deadline, stop) {
            stopped_early = true;
            break;
        }
        let late = Instant::now().saturating_duration_since(deadline);
        if let Err(e) = publisher.put_blocking(data) {
            publish_error = Some(RecorderError::Bus(e));
            break;
        }
        lateness_ns.push(i64::try_from(late.as_nanos()).unwrap_or(i64::MAX));
        *per_topic.entry(topic).or_insert(0) += 1;
    }
    drop(rx);
    let (_, end) = reader.join().map_err(|_| RecorderError::WriterThread("replay reader panicked".into()))??;
    if let Some(e) = publish_error {
        return Err(e);
    }
    let wall_s = start.elapsed().as_secs_f64();
    let summary = teleop_bus::stats::summarize_ms(&mut lateness_ns);
    let (first, last) = first_last.unwrap_or((0, 0));
    Ok(ReplayReport {
        path: path.to_owned(),
        messages: per_topic.values().sum(),
        per_topic,
        recorded_span_s: (last - first) as f64 / 1e9,
        wall_s,
        lateness_p50_ms: summary.p50_ms,
        lateness_p99_ms: summary.p99_ms,
        lateness_max_ms: summary.max_ms,
        truncated: match end {
            ReadEnd::Truncated(reason) => Some(reason),
            ReadEnd::Complete | ReadEnd::Stopped => None,
        },
        stopped_early,
    })
}

/// Within this of a deadline the thread yields instead of sleeping: a sleeping thread can
/// wake a scheduler tick late on a busy machine, a yielding one is back within microseconds.
const SPIN: Duration = Duration::from_micros(200);

/// Sleeps until `deadline`, waking every 100 ms to check `stop`. False if stopped.
fn sleep_until(deadline: Instant, stop: &dyn Fn() -> bool) -> bool {
    loop {
        if stop() {
            return false;
        }
        let now = Instant::now();
        if now >= deadline {
            return true;
        }
        let left = deadline - now;
        if left > SPIN {
            std::thread::sleep((left - SPIN).min(Duration::from_millis(100)));
        } else {
            std::thread::yield_now();
        }
    }
}

fn sleep_interruptible(d: Duration, stop: &dyn Fn() -> bool) {
    let _ = sleep_until(Instant::now() + d, stop);
}
