//! # teleop-recorder: every stream of both sites into MCAP, and back onto the bus
//!
//! Owns the recording format of the system and the two tools around it:
//!
//! - [`Recorder`] / [`RecorderService`]: takes every stream of both sites from one site's bus
//!   and writes every payload **verbatim** (never re-encoded) into MCAP files, one per trial
//!   (the trial id of `teleop/follower/trial/state` decides), with the protobuf schemas as
//!   `FileDescriptorSet`s (Foxglove and the `mcap` tools decode them), `log_time` on the
//!   recorder's clock (one clock for both sites), `publish_time` = the publisher's header
//!   stamp, the URDF and the configuration as attachments and the trial as metadata. Chunks
//!   are zstd/lz4 compressed and closed at least every `flush_interval_ms` (≤ 1 s), so a
//!   crash loses at most that much.
//!
//!   Where the messages come from ([`Source`]): by default the **taps** of the bus sessions
//!   (`teleop_bus::tap`): each session sends its own publications in one batch every 20 ms
//!   while a recorder listens, so recording costs the control services one send per batch,
//!   not one more send per message (measured under `teleop demo`: see the README). A tapped
//!   message's `log_time` is the batch's arrival less the message's age when the batch left,
//!   and the writer holds messages for 80 ms to put the batches of several sessions in
//!   log-time order. Or a plain **subscription** to `key_expr`, which also records
//!   publishers outside the system's bus and is what a routed deployment uses (there the
//!   site router fans out, so a subscription costs the sessions nothing more; and its
//!   access control, which filters by key, keeps the ground truth on the follower site,
//!   which a tap batch could not).
//! - [`replay`]: republishes a recording with its original timing (scaled by a speed factor).
//! - [`read`]: reads recordings, including ones cut short by a crash (no summary, a torn
//!   last record).
//!
//! What it must never do: slow the streams it records. The zenoh callback only clones two
//! reference-counted handles (or unpacks a tap batch), reads the clock and pushes onto an
//! unbounded queue (bounded in bytes: over the budget a message is dropped and counted, never
//! waited for; a tap counts what it leaves out the same way and says so in its batches); decoding,
//! compression and disk I/O happen on the recorder's own thread. It never decodes more of a
//! message than its header, and never publishes on a recorded key except when replaying.

pub mod channels;
pub mod config;
pub mod error;
pub mod intake;
pub mod naming;
pub mod read;
pub mod recorder;
pub mod replay;
pub mod service;
pub mod sink;
pub mod stats;
pub mod trial;

pub use channels::{ChannelTable, StreamInfo};
pub use config::{Compression, RecorderConfig, Source};
pub use error::RecorderError;
pub use recorder::{Recorder, RecordingContext};
pub use replay::{ReplayOptions, ReplayReport};
pub use service::RecorderService;
pub use stats::{RecorderReport, StreamCount};

/// Name of the recorder service (its presence and health key).
pub const SERVICE: &str = "recorder";

/// MCAP profile string written in the header: plain protobuf channels, no ROS.
pub const PROFILE: &str = "teleop";
