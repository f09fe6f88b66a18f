//! The recorder's settings (`[leader.recorder]` or `[follower.recorder]` of the service
//! configuration; the recorder runs on whichever site lists it in `services`).

use std::{path::PathBuf, time::Duration};

use serde::{Deserialize, Serialize};

use crate::error::RecorderError;

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Compression {
    Zstd,
    Lz4,
    None,
}

/// Where the recorder takes the messages from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Source {
    /// The recording taps of the bus sessions (`teleop/*/@tap/*`, see `teleop_bus::tap`):
    /// every session of the system sends its own publications in one batch every 20 ms, so
    /// recording costs the control services one message per batch instead of a second copy
    /// of every message. Publications from outside the system's bus (another zenoh
    /// application) are not in the taps and are not recorded.
    Tap,
    /// A plain subscription to `key_expr`: records any publisher on those keys, including
    /// ones outside the system's bus, and costs every publisher one more send per message.
    Subscription,
}

/// How long the writer holds a tapped message before writing it, so that the messages of
/// several sessions' batches go into the file in log-time order (a batch leaves every 20 ms;
/// a message older than this on arrival is written at once, out of order, never dropped).
pub const TAP_REORDER_WINDOW: Duration = Duration::from_millis(80);

/// What the taps add to the time a message waits before it is written: one batch interval
/// and the reorder window (100 ms). A crash loses at most this plus `flush_interval_ms`.
pub const TAP_DELAY_MS: u64 = (teleop_bus::tap::TAP_INTERVAL.as_millis() + TAP_REORDER_WINDOW.as_millis()) as u64;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RecorderConfig {
    /// Directory the MCAP files go to (created if missing).
    pub out_dir: PathBuf,
    /// Where the messages come from (default: the taps).
    pub source: Source,
    /// Key expression to record (with `source = "tap"`, a filter on the tapped keys).
    pub key_expr: String,
    /// One file per trial (a new file whenever the trial id of the trial state changes).
    pub split_by_trial: bool,
    /// A chunk is closed and written out at least this often: what a crash can lose. ≤ 1000.
    pub flush_interval_ms: u64,
    /// A chunk is also closed once this many uncompressed bytes are in it.
    pub chunk_size_bytes: u64,
    pub compression: Compression,
    /// zstd level (1 is fast; 0 means the library default, 3) or lz4 level.
    pub compression_level: u32,
    /// Messages waiting for the writer may use this much memory; beyond it new messages are
    /// dropped and counted (the recorder never makes a publisher wait).
    pub max_queue_bytes: u64,
    /// The robot model attached to every file; a missing file is noted in the metadata.
    pub urdf: Option<PathBuf>,
    /// `fsync` after every chunk: survives power loss, not only a crash of the process.
    pub fsync: bool,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            out_dir: PathBuf::from("recordings"),
            source: Source::Tap,
            key_expr: "teleop/**".into(),
            split_by_trial: true,
            flush_interval_ms: 500,
            chunk_size_bytes: 8 << 20,
            compression: Compression::Zstd,
            compression_level: 1,
            max_queue_bytes: 512 << 20,
            urdf: Some(PathBuf::from("urdf/ur5_allegro.urdf")),
            fsync: false,
        }
    }
}

impl RecorderConfig {
    /// Checks the values that would silently break the guarantees.
    pub fn validate(&self) -> Result<(), RecorderError> {
        if self.flush_interval_ms == 0 || self.flush_interval_ms > 1000 {
            return Err(RecorderError::Config(format!(
                "flush_interval_ms = {} (must be 1..=1000: a crash loses at most this much)",
                self.flush_interval_ms
            )));
        }
        if self.source == Source::Tap && self.flush_interval_ms + TAP_DELAY_MS > 1000 {
            return Err(RecorderError::Config(format!(
                "flush_interval_ms = {} with source = \"tap\" (at most {}: the taps' batching and reordering add \
                 {TAP_DELAY_MS} ms, and a crash must lose at most one second)",
                self.flush_interval_ms,
                1000 - TAP_DELAY_MS
            )));
        }
        if self.chunk_size_bytes < 1024 {
            return Err(RecorderError::Config(format!("chunk_size_bytes = {} (at least 1024)", self.chunk_size_bytes)));
        }
        if self.max_queue_bytes < 1 << 20 {
            return Err(RecorderError::Config(format!("max_queue_bytes = {} (at least 1 MiB)", self.max_queue_bytes)));
        }
        if self.key_expr.trim().is_empty() {
            return Err(RecorderError::Config("key_expr is empty".into()));
        }
        Ok(())
    }

    /// How long the writer holds a message for ordering (zero for a subscription: messages
    /// arrive in order of arrival, which is their log time).
    #[must_use]
    pub fn reorder_window(&self) -> Duration {
        match self.source {
            Source::Tap => TAP_REORDER_WINDOW,
            Source::Subscription => Duration::ZERO,
        }
    }

    #[must_use]
    pub fn flush_interval(&self) -> Duration {
        Duration::from_millis(self.flush_interval_ms)
    }

    pub(crate) fn write_options(&self) -> mcap::WriteOptions {
        let compression = match self.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        mcap::WriteOptions::new()
            .profile(crate::PROFILE)
            .compression(compression)
            .compression_level(self.compression_level)
            // One compression thread: ours. zstd's worker pool would compete with the
            // control services for the two cores.
            .compression_threads(0)
            .chunk_size(Some(self.chunk_size_bytes))
            // Chunks are assembled in memory and written whole: the file on disk is always a
            // sequence of complete records (at most the very last one torn by a crash),
            // which streaming readers recover without the summary.
            .disable_seeking(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_valid_and_bad_values_named() {
        RecorderConfig::default().validate().expect("defaults");
        let bad = RecorderConfig { flush_interval_ms: 5000, ..RecorderConfig::default() };
        assert!(bad.validate().expect_err("too slow").to_string().contains("flush_interval_ms"));
        let cfg: RecorderConfig = toml::from_str("out_dir = 'x'\ncompression = 'lz4'\n").expect("parses");
        assert_eq!(cfg.compression, Compression::Lz4);
        assert_eq!(cfg.flush_interval_ms, 500);
        assert!(toml::from_str::<RecorderConfig>("flush_every = 3\n").is_err(), "unknown keys are errors");
        assert_eq!(cfg.source, Source::Tap);
        let tapped = RecorderConfig { flush_interval_ms: 950, ..RecorderConfig::default() };
        assert!(tapped.validate().expect_err("too slow with the taps' delay").to_string().contains("at most 900"));
        let subscribed = RecorderConfig { source: Source::Subscription, ..tapped };
        subscribed.validate().expect("a subscription adds no delay");
        let cfg: RecorderConfig = toml::from_str("source = 'subscription'\n").expect("parses");
        assert_eq!(cfg.reorder_window(), Duration::ZERO);
    }
}
