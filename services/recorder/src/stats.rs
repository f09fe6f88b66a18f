//! What the recorder received, wrote and dropped, per stream and per file.

use std::{collections::BTreeMap, path::PathBuf};

use serde::Serialize;

/// Counts of one key. `received = written + rejected` once the queue is drained; messages
/// dropped at the intake (over the memory budget) never reached the writer.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub struct StreamCount {
    pub received: u64,
    pub written: u64,
    /// Not in the catalogue, or no decodable header: not recorded.
    pub rejected: u64,
    pub dropped_at_intake: u64,
    pub bytes: u64,
}

/// One MCAP file the recorder wrote.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FileReport {
    pub path: PathBuf,
    pub trial_id: Option<String>,
    pub messages: u64,
}

/// The recorder's account, live (snapshot at every flush) and at the end.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
pub struct RecorderReport {
    pub streams: BTreeMap<String, StreamCount>,
    pub files: Vec<FileReport>,
    pub flushes: u64,
}

impl RecorderReport {
    #[must_use]
    pub fn written(&self) -> u64 {
        self.streams.values().map(|s| s.written).sum()
    }

    #[must_use]
    pub fn rejected(&self) -> u64 {
        self.streams.values().map(|s| s.rejected).sum()
    }

    #[must_use]
    pub fn dropped(&self) -> u64 {
        self.streams.values().map(|s| s.dropped_at_intake).sum()
    }

    pub(crate) fn merge_drops(&mut self, drops: &BTreeMap<String, u64>) {
        for (key, n) in drops {
            self.streams.entry(key.clone()).or_default().dropped_at_intake = *n;
        }
    }
}
