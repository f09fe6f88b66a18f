//! The recorder itself: a zenoh subscription feeding the [`intake`](crate::intake), and the
//! writer thread that turns samples into MCAP files.

use std::{
    cmp::Reverse,
    collections::{BinaryHeap, HashMap},
    path::Path,
    sync::{Arc, Mutex, mpsc},
    thread::JoinHandle,
    time::{Duration, Instant},
};

use prost::Message as _;
use teleop_bus::{Bus, Site, keys, now_ns, ratelimit::RateLimiter, tap};
use teleop_msgs::v1;
use tracing::{info, warn};
use zenoh::{bytes::ZBytes, key_expr::KeyExpr};

use crate::{
    channels::ChannelTable,
    config::{RecorderConfig, Source},
    error::RecorderError,
    intake::{Intake, Item, Sample},
    naming,
    sink::McapFile,
    stats::{FileReport, RecorderReport, StreamCount},
    trial::{self, Segment, TrialTracker},
};

/// What every file of a recording carries besides the messages.
#[derive(Debug, Clone)]
pub struct RecordingContext {
    /// The site the recorder runs on (whose clock `log_time` is).
    pub site: Site,
    /// The configuration, as (attachment name, text).
    pub config: Option<(String, String)>,
    /// The robot model, as (attachment name, bytes).
    pub urdf: Option<(String, Vec<u8>)>,
    /// Why there is no robot model, when there is none.
    pub urdf_note: String,
}

impl RecordingContext {
    #[must_use]
    pub fn new(site: Site) -> Self {
        Self { site, config: None, urdf: None, urdf_note: "not configured".into() }
    }

    #[must_use]
    pub fn with_config(mut self, name: impl Into<String>, text: impl Into<String>) -> Self {
        self.config = Some((name.into(), text.into()));
        self
    }

    /// Attaches the URDF at `path` if it can be read; otherwise notes why not (the model is
    /// useful, not essential: its absence never stops a recording).
    #[must_use]
    pub fn with_urdf(mut self, path: Option<&Path>) -> Self {
        let Some(path) = path else {
            self.urdf_note = "not configured".into();
            return self;
        };
        match std::fs::read(path) {
            Ok(bytes) => {
                let name = path.file_name().map_or_else(|| "robot.urdf".into(), |n| n.to_string_lossy().into_owned());
                self.urdf = Some((name, bytes));
            }
            Err(e) => {
                warn!("recording without the robot model: {}: {e}", path.display());
                self.urdf_note = format!("absent ({}: {e})", path.display());
            }
        }
        self
    }
}

/// Only the common header of any message of the contract (field 1); prost skips the rest
/// without decoding it.
#[derive(Clone, PartialEq, prost::Message)]
struct HeaderOnly {
    #[prost(message, optional, tag = "1")]
    header: Option<v1::Header>,
}

/// A running recorder. Stop it with [`Recorder::stop`] to finish the last file cleanly.
pub struct Recorder {
    intake: Arc<Intake>,
    report: Arc<Mutex<RecorderReport>>,
    thread: Option<JoinHandle<Result<RecorderReport, RecorderError>>>,
    subscriber: Option<zenoh::pubsub::Subscriber<()>>,
}

impl std::fmt::Debug for Recorder {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Recorder({:?})", self.intake)
    }
}

impl Recorder {
    /// Starts the writer thread, then subscribes on `bus`.
    pub async fn start(bus: &Bus, config: RecorderConfig, context: RecordingContext) -> Result<Self, RecorderError> {
        config.validate()?;
        std::fs::create_dir_all(&config.out_dir).map_err(|e| RecorderError::io(&config.out_dir, e))?;
        let (intake, rx) = Intake::new(config.max_queue_bytes);
        let report = Arc::new(Mutex::new(RecorderReport::default()));
        let key_expr = config.key_expr.clone();
        let source = config.source;
        let writer = WriterLoop::new(config, context, Arc::clone(&intake), Arc::clone(&report));
        let thread = std::thread::Builder::new()
            .name("recorder-writer".into())
            .spawn(move || writer.run(&rx))
            .map_err(|e| RecorderError::WriterThread(format!("could not start: {e}")))?;
        let offer = Arc::clone(&intake);
        let subscriber = match source {
            Source::Subscription => {
                bus.session()
                    .declare_subscriber(key_expr)
                    .callback(move |sample| offer.offer(sample.key_expr(), sample.payload()))
                    .await
            }
            Source::Tap => {
                let filter = KeyExpr::try_from(key_expr.clone())
                    .map_err(|e| RecorderError::Config(format!("key_expr = {key_expr:?}: {e}")))?;
                let last_log_times = Mutex::new(HashMap::new());
                bus.session()
                    .declare_subscriber(keys::TAP_ALL)
                    .callback(move |sample| offer_batch(&offer, &filter, &last_log_times, &sample))
                    .await
            }
        }
        .map_err(|e| RecorderError::zenoh("declare subscriber", e))?;
        if source == Source::Tap {
            // zenoh tells the taps that a recorder listens in the background, even the tap of
            // this very session. Waiting for that one gives the guarantee a subscription gives:
            // from the return on, everything this session publishes is recorded.
            let deadline = Instant::now() + Duration::from_secs(2);
            while !bus.tap_stats().listening && Instant::now() < deadline {
                tokio::time::sleep(Duration::from_millis(1)).await;
            }
            if !bus.tap_stats().listening {
                warn!("this session's tap did not see the recorder within 2 s; recording what arrives");
            }
        }
        Ok(Self { intake, report, thread: Some(thread), subscriber: Some(subscriber) })
    }

    /// Counts as of the last flush (at most `flush_interval_ms` old).
    #[must_use]
    pub fn snapshot(&self) -> RecorderReport {
        let mut r = self.report.lock().unwrap_or_else(|p| p.into_inner()).clone();
        r.merge_drops(&self.intake.dropped());
        r
    }

    /// Bytes waiting for the writer.
    #[must_use]
    pub fn queued_bytes(&self) -> u64 {
        self.intake.queued_bytes()
    }

    /// Whether the writer thread has ended (it only ends early on an error).
    #[must_use]
    pub fn writer_finished(&self) -> bool {
        self.thread.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Unsubscribes, writes what is queued, finishes the file (summary, footer) and returns
    /// the final account.
    pub async fn stop(mut self) -> Result<RecorderReport, RecorderError> {
        if let Some(sub) = self.subscriber.take()
            && let Err(e) = sub.undeclare().await
        {
            warn!("undeclaring the recorder's subscriber: {e}");
        }
        self.intake.stop();
        let thread = self.thread.take();
        let intake = Arc::clone(&self.intake);
        let joined = tokio::task::spawn_blocking(move || thread.map(JoinHandle::join))
            .await
            .map_err(|e| RecorderError::WriterThread(format!("join task failed: {e}")))?;
        let mut report = match joined {
            Some(Ok(result)) => result?,
            Some(Err(_)) => return Err(RecorderError::WriterThread("panicked".into())),
            None => return Err(RecorderError::WriterThread("was already stopped".into())),
        };
        report.merge_drops(&intake.dropped());
        Ok(report)
    }
}

/// Unpacks one tap batch onto the intake (on zenoh's receive thread: decoding only). An
/// undecodable batch is counted as one drop on the tap's key: its messages are lost, and
/// the gap shows in their sequence numbers.
///
/// Log times never go back within one session's tap (`last_log_times`, per tap key): a
/// batch that took longer on its way than the next one would otherwise put its messages
/// after that one's, and a stream's messages out of their order.
fn offer_batch(
    intake: &Intake,
    filter: &KeyExpr<'_>,
    last_log_times: &Mutex<HashMap<String, i64>>,
    sample: &zenoh::sample::Sample,
) {
    let arrival_ns = now_ns();
    let Ok(batch) = v1::TapBatch::decode(sample.payload().to_bytes().as_ref()) else {
        warn_undecodable(sample.key_expr().as_str());
        intake.count_drops(sample.key_expr().as_str(), 1);
        return;
    };
    let mut last_log_times = last_log_times.lock().unwrap_or_else(std::sync::PoisonError::into_inner);
    let last = last_log_times.entry(sample.key_expr().as_str().to_owned()).or_insert(i64::MIN);
    for entry in batch.entries {
        let log_time_ns = tap::log_time(batch.sent_ns, entry.put_ns, arrival_ns).max(*last);
        *last = log_time_ns;
        match KeyExpr::try_from(entry.key) {
            Ok(key) if filter.includes(&key) => intake.offer_at(&key, &ZBytes::from(entry.payload), log_time_ns),
            Ok(_) => {}
            Err(_) => intake.count_drops(sample.key_expr().as_str(), 1),
        }
    }
    for dropped in batch.dropped {
        intake.count_drops(&dropped.key, dropped.count);
    }
}

fn warn_undecodable(tap_key: &str) {
    static LIMIT: std::sync::OnceLock<RateLimiter> = std::sync::OnceLock::new();
    if let Some(suppressed) = LIMIT.get_or_init(|| RateLimiter::new(Duration::from_secs(1))).allow() {
        warn!(tap_key, suppressed, "a tap batch that does not decode: its messages are lost");
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // Without `stop` the last file is still finished, by the writer thread on its own.
        self.intake.stop();
    }
}

struct WriterLoop {
    config: RecorderConfig,
    context: RecordingContext,
    table: ChannelTable,
    trial_key: String,
    tracker: TrialTracker,
    file: Option<(McapFile, Option<String>)>,
    report: RecorderReport,
    shared: Arc<Mutex<RecorderReport>>,
    intake: Arc<Intake>,
}

impl WriterLoop {
    fn new(
        config: RecorderConfig,
        context: RecordingContext,
        intake: Arc<Intake>,
        shared: Arc<Mutex<RecorderReport>>,
    ) -> Self {
        Self {
            config,
            context,
            table: ChannelTable::from_catalogue(),
            trial_key: keys::TRIAL_STATE.key(),
            tracker: TrialTracker::default(),
            file: None,
            report: RecorderReport::default(),
            shared,
            intake,
        }
    }

    fn run(mut self, rx: &mpsc::Receiver<Item>) -> Result<RecorderReport, RecorderError> {
        let interval = self.config.flush_interval();
        let mut pending = Reorder::new(self.config.reorder_window());
        let mut next_flush = Instant::now() + interval;
        let result = loop {
            let wait = next_flush.saturating_duration_since(Instant::now()).min(pending.next_due());
            match rx.recv_timeout(wait) {
                Ok(Item::Sample(sample)) => pending.push(sample),
                Ok(Item::Stop) | Err(mpsc::RecvTimeoutError::Disconnected) => {
                    // What was queued before the stop is still recorded, in order.
                    while let Ok(Item::Sample(sample)) = rx.try_recv() {
                        pending.push(sample);
                    }
                    break pending.drain_all().try_for_each(|sample| self.handle(&sample));
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {}
            }
            if let Err(e) = pending.drain_due().try_for_each(|sample| self.handle(&sample)) {
                break Err(e);
            }
            if Instant::now() >= next_flush {
                if let Err(e) = self.flush() {
                    break Err(e);
                }
                // From now, not from the missed deadline: a stall must not cause a burst.
                next_flush = Instant::now() + interval;
            }
        };
        let closed = self.close_file();
        self.publish_snapshot();
        result?;
        closed?;
        Ok(self.report)
    }

    fn count(&mut self, key: &str) -> &mut StreamCount {
        if !self.report.streams.contains_key(key) {
            self.report.streams.insert(key.to_owned(), StreamCount::default());
        }
        self.report.streams.get_mut(key).expect("inserted above")
    }

    fn handle(&mut self, sample: &Sample) -> Result<(), RecorderError> {
        let key = sample.key.as_str();
        let data = sample.payload.to_bytes();
        let len = data.len() as u64;
        let result = self.record(key, &data, sample.log_time_ns);
        self.intake.release(len);
        result
    }

    fn record(&mut self, key: &str, data: &[u8], log_time_ns: i64) -> Result<(), RecorderError> {
        self.count(key).received += 1;
        let Some(info) = self.table.lookup(key) else {
            self.count(key).rejected += 1;
            if self.report.streams.get(key).is_some_and(|c| c.rejected == 1) {
                warn!(key, "not recorded: the key is not in the catalogue (no schema)");
            }
            return Ok(());
        };
        let header = HeaderOnly::decode(data).ok().and_then(|h| h.header).filter(|h| h.seq > 0 && h.stamp_ns > 0);
        let Some(header) = header else {
            self.count(key).rejected += 1;
            return Ok(());
        };
        if self.config.split_by_trial && key == self.trial_key {
            let previous = self.tracker.last_state().cloned();
            if let Segment::Start(id) = self.tracker.observe(data) {
                self.rotate(previous.as_ref(), id, log_time_ns)?;
            }
        }
        if self.file.is_none() {
            self.open(None, log_time_ns)?;
        }
        let Some((file, _)) = self.file.as_mut() else {
            return Err(RecorderError::WriterThread("no file open".into()));
        };
        file.write(
            key,
            &info,
            // MCAP's sequence is 32 bits; the full one is in the payload's header.
            (header.seq & u64::from(u32::MAX)) as u32,
            u64::try_from(log_time_ns).unwrap_or(0),
            u64::try_from(header.stamp_ns).unwrap_or(0),
            data,
        )?;
        let count = self.count(key);
        count.written += 1;
        count.bytes += data.len() as u64;
        Ok(())
    }

    fn open(&mut self, trial_id: Option<String>, now: i64) -> Result<(), RecorderError> {
        let stem = match &trial_id {
            Some(id) => naming::sanitize(id),
            None => format!("run-{}", naming::utc_stamp(now)),
        };
        let path = naming::unique_path(&self.config.out_dir, &stem);
        let trial_meta = trial_id.as_ref().and(self.tracker.last_state()).map(trial::trial_metadata);
        let file = McapFile::create(&path, &self.config, &self.context, trial_meta, now)?;
        info!(path = %path.display(), trial = trial_id.as_deref().unwrap_or("-"), "recording");
        self.file = Some((file, trial_id));
        Ok(())
    }

    fn rotate(&mut self, previous: Option<&v1::TrialState>, id: Option<String>, now: i64) -> Result<(), RecorderError> {
        if let Some((file, _)) = self.file.as_mut()
            && let Some(result) = previous.and_then(trial::result_metadata)
        {
            file.metadata("trial_result", result)?;
        }
        self.close_file()?;
        self.open(id, now)
    }

    fn close_file(&mut self) -> Result<(), RecorderError> {
        let Some((mut file, trial_id)) = self.file.take() else {
            return Ok(());
        };
        if trial_id.is_some()
            && trial_id.as_deref() == self.tracker.current()
            && let Some(result) = self.tracker.last_state().and_then(trial::result_metadata)
        {
            file.metadata("trial_result", result)?;
        }
        let (path, messages) = file.finish()?;
        info!(path = %path.display(), messages, "recording finished");
        self.report.files.push(FileReport { path, trial_id, messages });
        Ok(())
    }

    fn flush(&mut self) -> Result<(), RecorderError> {
        if let Some((file, _)) = self.file.as_mut() {
            file.flush()?;
            self.report.flushes += 1;
        }
        self.publish_snapshot();
        Ok(())
    }

    fn publish_snapshot(&self) {
        let mut shared = self.shared.lock().unwrap_or_else(|p| p.into_inner());
        shared.clone_from(&self.report);
        if let Some((file, trial_id)) = &self.file {
            shared.files.push(FileReport {
                path: file.path().to_owned(),
                trial_id: trial_id.clone(),
                messages: file.messages(),
            });
        }
    }
}

/// Samples held for the reorder window, released in log-time order (ties: arrival order).
struct Reorder {
    window_ns: i64,
    heap: BinaryHeap<Reverse<Pending>>,
    arrivals: u64,
}

struct Pending {
    log_time_ns: i64,
    arrival: u64,
    sample: Sample,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.log_time_ns, self.arrival) == (other.log_time_ns, other.arrival)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.log_time_ns, self.arrival).cmp(&(other.log_time_ns, other.arrival))
    }
}

impl Reorder {
    fn new(window: Duration) -> Self {
        Self { window_ns: i64::try_from(window.as_nanos()).unwrap_or(i64::MAX), heap: BinaryHeap::new(), arrivals: 0 }
    }

    fn push(&mut self, sample: Sample) {
        self.arrivals += 1;
        self.heap.push(Reverse(Pending { log_time_ns: sample.log_time_ns, arrival: self.arrivals, sample }));
    }

    /// How long until the oldest held sample is due (an hour when none is held).
    fn next_due(&self) -> Duration {
        self.heap.peek().map_or(Duration::from_secs(3600), |Reverse(p)| {
            let due = p.log_time_ns.saturating_add(self.window_ns);
            Duration::from_nanos(u64::try_from(due.saturating_sub(now_ns())).unwrap_or(0))
        })
    }

    /// The samples whose window has passed, oldest first.
    fn drain_due(&mut self) -> impl Iterator<Item = Sample> + '_ {
        let now = now_ns();
        std::iter::from_fn(move || {
            let Reverse(top) = self.heap.peek()?;
            if top.log_time_ns.saturating_add(self.window_ns) > now {
                return None;
            }
            self.heap.pop().map(|Reverse(p)| p.sample)
        })
    }

    fn drain_all(&mut self) -> impl Iterator<Item = Sample> + '_ {
        std::iter::from_fn(move || self.heap.pop().map(|Reverse(p)| p.sample))
    }
}

/// Waits until `recorder` has written `n` messages in total, up to `timeout`.
pub async fn wait_written(recorder: &Recorder, n: u64, timeout: Duration) -> bool {
    let deadline = Instant::now() + timeout;
    while Instant::now() < deadline {
        if recorder.snapshot().written() >= n {
            return true;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sample(log_time_ns: i64, tag: u8) -> Sample {
        Sample {
            key: KeyExpr::new("teleop/follower/arm/state").expect("key"),
            payload: ZBytes::from(vec![tag]),
            log_time_ns,
        }
    }

    fn tags(samples: impl Iterator<Item = Sample>) -> Vec<u8> {
        samples.map(|s| s.payload.to_bytes()[0]).collect()
    }

    #[test]
    fn held_samples_leave_in_log_time_order_once_their_window_passed() {
        let now = now_ns();
        let mut reorder = Reorder::new(Duration::from_secs(10));
        reorder.push(sample(now - 20_000_000_000, 2));
        reorder.push(sample(now - 30_000_000_000, 1));
        reorder.push(sample(now - 20_000_000_000, 3)); // a tie: arrival order
        reorder.push(sample(now, 4)); // not due for 10 s
        assert!(reorder.next_due() == Duration::ZERO);
        assert_eq!(tags(reorder.drain_due()), vec![1, 2, 3]);
        assert!(reorder.next_due() > Duration::from_secs(5));
        assert!(tags(reorder.drain_due()).is_empty());
        assert_eq!(tags(reorder.drain_all()), vec![4]);
        assert_eq!(reorder.next_due(), Duration::from_secs(3600), "nothing held");
    }

    #[test]
    fn without_a_window_every_sample_is_due_at_once() {
        let mut reorder = Reorder::new(Duration::ZERO);
        reorder.push(sample(now_ns(), 1));
        assert_eq!(tags(reorder.drain_due()), vec![1]);
    }
}
