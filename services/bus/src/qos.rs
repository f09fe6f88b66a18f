//! The three delivery profiles of the system, and what each means in zenoh terms.
//!
//! | profile | priority  | express | congestion | for                                   |
//! |---------|-----------|---------|------------|---------------------------------------|
//! | control | real-time | yes     | drop       | commands and forces: newest wins, now  |
//! | state   | data-high | no      | drop       | periodic state: a lost sample is replaced by the next |
//! | bulk    | data-low  | no      | block      | meshes, contacts, events: nothing lost |

use zenoh::qos::{CongestionControl, Priority};

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Qos {
    Control,
    State,
    Bulk,
}

impl Qos {
    #[must_use]
    pub const fn priority(self) -> Priority {
        match self {
            Qos::Control => Priority::RealTime,
            Qos::State => Priority::DataHigh,
            Qos::Bulk => Priority::DataLow,
        }
    }

    /// Express messages skip zenoh's batching: lower latency, more packets.
    #[must_use]
    pub const fn express(self) -> bool {
        matches!(self, Qos::Control)
    }

    #[must_use]
    pub const fn congestion_control(self) -> CongestionControl {
        match self {
            Qos::Control | Qos::State => CongestionControl::Drop,
            Qos::Bulk => CongestionControl::Block,
        }
    }

    /// Default payload limit, checked before decoding. Streams may set their own.
    #[must_use]
    pub const fn default_max_payload_bytes(self) -> usize {
        match self {
            Qos::Control => 16 << 10,
            Qos::State => 1 << 20,
            Qos::Bulk => 4 << 20,
        }
    }

    /// Default subscriber queue length.
    #[must_use]
    pub const fn default_queue(self) -> usize {
        match self {
            Qos::Control | Qos::State => 16,
            Qos::Bulk => 4096,
        }
    }

    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Qos::Control => "control",
            Qos::State => "state",
            Qos::Bulk => "bulk",
        }
    }
}
