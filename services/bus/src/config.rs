//! How a bus session is opened: a zenoh json5 file, or defaults, plus a few overrides that
//! every command line and service config shares (mode, listen, connect, multicast), in the
//! manner of zenoh's own examples.

use std::{
    net::{Ipv4Addr, TcpListener},
    path::PathBuf,
};

use crate::error::BusError;

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BusConfig {
    /// A zenoh json5 configuration file. When set it is the base; the fields below are
    /// applied on top of it only where they are set.
    pub zenoh_config: Option<PathBuf>,
    /// "peer", "client" or "router". Unset: the file's value, else zenoh's default (peer).
    pub mode: Option<String>,
    /// Endpoints to listen on, e.g. `tcp/127.0.0.1:7447`.
    pub listen: Vec<String>,
    /// Endpoints to connect to, e.g. `tcp/leader-router:7447` or `tls/…`.
    pub connect: Vec<String>,
    /// Multicast scouting finds peers on the LAN by itself. Off by default: a teleoperation
    /// system should talk to the hosts it was configured for, not to whatever answers.
    pub multicast_scouting: bool,
    /// When set, opening the session fails unless the `connect` endpoints answer within this
    /// many ms. Tools want that; services leave it unset and keep retrying in the background
    /// (a site waits for the other one to come up).
    pub connect_timeout_ms: Option<u64>,
    /// Batches in each link's transmit queue for the real-time (control) and data-high (state)
    /// priorities, 1–16. zenoh's default is 2: with express messages one batch is one message,
    /// so a transmit task descheduled for a millisecond on a busy host drops control and state
    /// messages to every subscriber, the recorder included. Unset: [`DEFAULT_TX_QUEUE_BATCHES`]
    /// without a zenoh file, the file's (or zenoh's) value with one. A larger queue adds no
    /// latency while the link keeps up; a link that stays behind still drops (newest wins).
    pub tx_queue_batches: Option<u8>,
}

/// See [`BusConfig::tx_queue_batches`]: 16 is zenoh's maximum, about 6 ms of the system's
/// 500 Hz control streams.
pub const DEFAULT_TX_QUEUE_BATCHES: u8 = 16;

impl BusConfig {
    /// A peer that listens on one loopback endpoint.
    #[must_use]
    pub fn loopback_listener(port: u16) -> Self {
        Self { mode: Some("peer".into()), listen: vec![format!("tcp/127.0.0.1:{port}")], ..Self::default() }
    }

    /// A peer that connects to a loopback endpoint and listens nowhere.
    #[must_use]
    pub fn loopback_connector(port: u16) -> Self {
        Self { mode: Some("peer".into()), connect: vec![format!("tcp/127.0.0.1:{port}")], ..Self::default() }
    }

    /// The zenoh configuration this describes.
    pub fn to_zenoh(&self) -> Result<zenoh::Config, BusError> {
        let mut config = match &self.zenoh_config {
            Some(path) => zenoh::Config::from_file(path)
                .map_err(|e| BusError::ConfigFile { path: path.clone(), reason: e.to_string() })?,
            None => zenoh::Config::default(),
        };
        let mut set = |key: &str, value: String| {
            config.insert_json5(key, &value).map_err(|e| BusError::ConfigValue {
                key: key.into(),
                value: value.clone(),
                reason: e.to_string(),
            })
        };
        if let Some(mode) = &self.mode {
            set("mode", json_string(mode))?;
        }
        if !self.listen.is_empty() {
            set("listen/endpoints", json_list(&self.listen))?;
        }
        if !self.connect.is_empty() {
            set("connect/endpoints", json_list(&self.connect))?;
        }
        if let Some(ms) = self.connect_timeout_ms {
            set("connect/timeout_ms", ms.to_string())?;
            set("connect/exit_on_failure", "true".into())?;
        }
        if self.zenoh_config.is_none() || self.multicast_scouting {
            set("scouting/multicast/enabled", self.multicast_scouting.to_string())?;
        }
        let batches = self.tx_queue_batches.or(self.zenoh_config.is_none().then_some(DEFAULT_TX_QUEUE_BATCHES));
        if let Some(n) = batches {
            if !(1..=16).contains(&n) {
                return Err(BusError::ConfigValue {
                    key: "tx_queue_batches".into(),
                    value: n.to_string(),
                    reason: "zenoh allows 1 to 16 batches per priority".into(),
                });
            }
            set("transport/link/tx/queue/size/real_time", n.to_string())?;
            set("transport/link/tx/queue/size/data_high", n.to_string())?;
        }
        Ok(config)
    }
}

fn json_string(s: &str) -> String {
    format!("\"{}\"", s.replace('\\', "\\\\").replace('"', "\\\""))
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| json_string(s)).collect();
    format!("[{}]", quoted.join(","))
}

/// A TCP port on 127.0.0.1 that was free a moment ago, for tests and the loopback demo.
/// (zenoh does not report the port it bound for `:0` on loopback.)
pub fn free_loopback_port() -> std::io::Result<u16> {
    let listener = TcpListener::bind((Ipv4Addr::LOCALHOST, 0))?;
    Ok(listener.local_addr()?.port())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_apply() {
        let cfg = BusConfig { connect: vec!["tcp/127.0.0.1:7447".into()], ..BusConfig::loopback_listener(7000) };
        let z = cfg.to_zenoh().expect("valid");
        let listen = z.get_json("listen/endpoints").expect("key");
        assert!(listen.contains("tcp/127.0.0.1:7000"), "{listen}");
        assert_eq!(z.get_json("scouting/multicast/enabled").expect("key"), "false");
        assert_eq!(z.get_json("mode").expect("key"), "\"peer\"");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn unreachable_endpoint_fails_when_a_timeout_is_set() {
        let port = free_loopback_port().expect("port");
        let cfg = BusConfig { connect_timeout_ms: Some(300), ..BusConfig::loopback_connector(port) };
        let opened =
            tokio::time::timeout(std::time::Duration::from_secs(30), zenoh::open(cfg.to_zenoh().expect("valid"))).await;
        assert!(matches!(opened, Ok(Err(_))), "open must fail, not hang or succeed");
    }

    #[test]
    fn transmit_queues_are_deep_by_default_and_checked() {
        let z = BusConfig::loopback_listener(7000).to_zenoh().expect("valid");
        let q = DEFAULT_TX_QUEUE_BATCHES.to_string();
        assert_eq!(z.get_json("transport/link/tx/queue/size/real_time").expect("key"), q);
        assert_eq!(z.get_json("transport/link/tx/queue/size/data_high").expect("key"), q);
        let z = BusConfig { tx_queue_batches: Some(2), ..BusConfig::default() }.to_zenoh().expect("valid");
        assert_eq!(z.get_json("transport/link/tx/queue/size/real_time").expect("key"), "2");
        for bad in [0, 17] {
            let err =
                BusConfig { tx_queue_batches: Some(bad), ..BusConfig::default() }.to_zenoh().expect_err("out of range");
            assert!(err.to_string().contains("tx_queue_batches"), "{err}");
        }
    }

    #[test]
    fn bad_file_names_the_path() {
        let cfg = BusConfig { zenoh_config: Some("/nonexistent/zenoh.json5".into()), ..BusConfig::default() };
        let err = cfg.to_zenoh().expect_err("missing file").to_string();
        assert!(err.contains("/nonexistent/zenoh.json5"), "{err}");
    }

    #[test]
    fn bad_value_is_an_error() {
        let cfg = BusConfig { mode: Some("spaceship".into()), ..BusConfig::default() };
        assert!(cfg.to_zenoh().is_err());
    }

    #[test]
    fn deserializes_from_toml_like_json() {
        let cfg: BusConfig = json5::from_str("{ mode: 'client', connect: ['tcp/10.0.0.1:7447'] }").expect("parses");
        assert_eq!(cfg.mode.as_deref(), Some("client"));
        assert!(!cfg.multicast_scouting);
    }
}
