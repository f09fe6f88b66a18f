//! Every key expression of the system, in one place.
//!
//! Keys have the shape `teleop/<site>/<service>/<stream>`: the site is the one that
//! *publishes*, so routers' access control can be written per site ("the leader may publish
//! only under `teleop/leader/**`"). Each stream is a typed [`StreamSpec`]: its message type is
//! checked at compile time, its QoS profile and payload limit are chosen here, once.

use std::{fmt, marker::PhantomData, str::FromStr};

use teleop_msgs::{Stamped, v1};

use crate::qos::Qos;

/// Root of every key of the system.
pub const ROOT: &str = "teleop";

/// The two sites of a bilateral teleoperation system.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Site {
    /// Next to the operator: haptic devices, VR.
    Leader,
    /// Next to the robot: arm, hand, sensors, GP estimator (or the digital twin).
    Follower,
}

impl Site {
    pub const ALL: [Site; 2] = [Site::Leader, Site::Follower];

    #[must_use]
    pub const fn as_str(self) -> &'static str {
        match self {
            Site::Leader => "leader",
            Site::Follower => "follower",
        }
    }

    /// The other site.
    #[must_use]
    pub const fn peer(self) -> Site {
        match self {
            Site::Leader => Site::Follower,
            Site::Follower => Site::Leader,
        }
    }

    #[must_use]
    pub const fn index(self) -> usize {
        match self {
            Site::Leader => 0,
            Site::Follower => 1,
        }
    }
}

impl fmt::Display for Site {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for Site {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "leader" => Ok(Site::Leader),
            "follower" => Ok(Site::Follower),
            other => Err(format!("unknown site '{other}' (expected 'leader' or 'follower')")),
        }
    }
}

/// The site named by a key `teleop/<site>/...` or a source id `<site>/<service>`.
#[must_use]
pub fn site_of(key_or_source: &str) -> Option<Site> {
    let rest = key_or_source.strip_prefix("teleop/").unwrap_or(key_or_source);
    rest.split('/').next().and_then(|s| s.parse().ok())
}

/// A typed stream: where it lives, which message it carries, how it is delivered.
pub struct StreamSpec<M> {
    pub site: Site,
    pub service: &'static str,
    pub stream: &'static str,
    pub qos: Qos,
    /// Payloads larger than this are dropped (and counted) before decoding.
    pub max_payload_bytes: usize,
    _message: PhantomData<fn() -> M>,
}

// Manual impls: derive would require `M: Clone`/`M: Copy`.
impl<M> Clone for StreamSpec<M> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<M> Copy for StreamSpec<M> {}

impl<M> fmt::Debug for StreamSpec<M> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "StreamSpec({} {:?})", self.key(), self.qos)
    }
}

impl<M: Stamped> StreamSpec<M> {
    #[must_use]
    pub const fn new(site: Site, service: &'static str, stream: &'static str, qos: Qos) -> Self {
        Self { site, service, stream, qos, max_payload_bytes: qos.default_max_payload_bytes(), _message: PhantomData }
    }

    #[must_use]
    pub const fn with_max_payload(mut self, bytes: usize) -> Self {
        self.max_payload_bytes = bytes;
        self
    }

    /// The same stream published by another site (for per-site streams such as health).
    #[must_use]
    pub const fn at(mut self, site: Site) -> Self {
        self.site = site;
        self
    }

    #[must_use]
    pub fn type_name(&self) -> &'static str {
        M::TYPE_NAME
    }
}

impl<M> StreamSpec<M> {
    /// `teleop/<site>/<service>/<stream>`.
    #[must_use]
    pub fn key(&self) -> String {
        format!("{ROOT}/{}/{}/{}", self.site.as_str(), self.service, self.stream)
    }

    /// The same stream from every site: `teleop/*/<service>/<stream>`.
    #[must_use]
    pub fn key_any_site(&self) -> String {
        format!("{ROOT}/*/{}/{}", self.service, self.stream)
    }
}

/// The key of a service's liveliness token: `teleop/<site>/<service>`.
#[must_use]
pub fn presence_key(site: Site, service: &str) -> String {
    format!("{ROOT}/{}/{service}", site.as_str())
}

/// The verbatim chunk of the recording taps ([`crate::tap`]): `@` makes wildcards skip it,
/// so `teleop/**` (a raw recorder, a debugging tool, an ACL rule) never matches a tap.
pub const TAP_CHUNK: &str = "@tap";

/// The tap of one bus session: `teleop/<site>/@tap/<session id>`.
#[must_use]
pub fn tap_key(site: Site, session_id: &str) -> String {
    format!("{ROOT}/{}/{TAP_CHUNK}/{session_id}", site.as_str())
}

/// Every tap of every site: what a recorder subscribes to.
pub const TAP_ALL: &str = "teleop/*/@tap/*";

/// Liveliness tokens of every service of every site.
pub const PRESENCE_ALL: &str = "teleop/*/*";

/// The source id a service stamps in its headers: `<site>/<service>`.
#[must_use]
pub fn source_id(site: Site, service: &str) -> String {
    format!("{}/{service}", site.as_str())
}

macro_rules! streams {
    ($($(#[$doc:meta])* $name:ident: $ty:ty = ($site:ident, $service:literal, $stream:literal, $qos:ident $(, max = $max:expr)?);)*) => {
        $(
            $(#[$doc])*
            pub const $name: StreamSpec<$ty> = {
                let spec = StreamSpec::new(Site::$site, $service, $stream, Qos::$qos);
                $(let spec = spec.with_max_payload($max);)?
                spec
            };
        )*

        /// Every fixed stream of the system: (key, message type, QoS). Documentation and ACLs
        /// are generated from this list; per-site streams (monitor, health) are in it for both sites.
        #[must_use]
        pub fn catalogue() -> Vec<(String, &'static str, Qos)> {
            let mut all = vec![$(($name.key(), <$ty as Stamped>::TYPE_NAME, $name.qos)),*];
            for site in Site::ALL {
                all.push((monitor_ping(site).key(), <v1::Ping as Stamped>::TYPE_NAME, Qos::Control));
                all.push((monitor_pong(site).key(), <v1::Pong as Stamped>::TYPE_NAME, Qos::Control));
                all.push((monitor_stats(site).key(), <v1::SiteStats as Stamped>::TYPE_NAME, Qos::State));
                all.push((format!("{ROOT}/{site}/<service>/health"), <v1::ServiceHealth as Stamped>::TYPE_NAME, Qos::State));
            }
            all
        }
    };
}

streams! {
    // ---- leader → follower: commands ----
    /// Target hand pose and enable flag, from the operator mapping (~500 Hz).
    ARM_COMMAND: v1::ArmCommand = (Leader, "operator", "arm_cmd", Control);
    /// Glove angles or joint targets for the hand.
    HAND_COMMAND: v1::HandCommand = (Leader, "operator", "hand_cmd", Control);
    /// Start / reset / abort of a trial (from the experiment runner or an assistant).
    TRIAL_COMMAND: v1::TrialCommand = (Leader, "experiment", "trial_cmd", Bulk);
    /// The operator's (autopilot's) object pose estimate at the end of phase 2, for the scorer.
    OPERATOR_ESTIMATE: v1::PoseEstimate = (Leader, "autopilot", "estimate", Bulk);
    // ---- leader, site-local ----
    /// What the haptic devices measure.
    HAPTIC_DEVICE_STATE: v1::HapticDeviceState = (Leader, "haptics", "device_state", State);
    /// What the haptic devices should render.
    HAPTIC_FORCE_COMMAND: v1::HapticForceCommand = (Leader, "haptics", "force_cmd", Control);
    /// Invalid readings, lost fingers, emergency stops, watchdog and link-fade decisions.
    HAPTIC_EVENTS: v1::HapticEvent = (Leader, "devices", "events", Bulk);
    // ---- follower → leader: feedback ----
    ARM_STATE: v1::ArmState = (Follower, "arm", "state", State);
    /// Protective stops, disconnections, watchdog and safety-gate decisions.
    ARM_EVENTS: v1::ArmEvent = (Follower, "arm", "events", Bulk);
    HAND_STATE: v1::HandState = (Follower, "hand", "state", State);
    TACTILE_FRAMES: v1::TactileFrame = (Follower, "tactile", "frames", State);
    /// Per-finger normal force for the glove.
    FINGER_FORCES: v1::FingerForces = (Follower, "tactile", "finger_forces", Control);
    /// Contact points for the GP estimator (never dropped).
    CONTACTS: v1::Contacts = (Follower, "contacts", "points", Bulk);
    /// The reconstructed mesh, coloured by variance.
    SHAPE_MESH: v1::ShapeMesh = (Follower, "gp", "mesh", Bulk, max = 32 << 20);
    TRIAL_STATE: v1::TrialState = (Follower, "trial", "state", State);
    // ---- follower, site-local (the ACL keeps it there) ----
    /// The twin's true object pose, for scoring only.
    GROUND_TRUTH: v1::GroundTruth = (Follower, "twin", "ground_truth", State);
    // ---- benchmark ----
    BENCH_PING: v1::ArmCommand = (Leader, "bench", "ping", Control);
    BENCH_ECHO: v1::ArmCommand = (Follower, "bench", "echo", Control);
}

/// Pings of a site's latency monitor.
#[must_use]
pub const fn monitor_ping(site: Site) -> StreamSpec<v1::Ping> {
    StreamSpec::new(site, "monitor", "ping", Qos::Control)
}

/// Pongs of a site's latency monitor (replies to the other sites' pings).
#[must_use]
pub const fn monitor_pong(site: Site) -> StreamSpec<v1::Pong> {
    StreamSpec::new(site, "monitor", "pong", Qos::Control)
}

/// Link and stream statistics of a site, ~1 Hz.
#[must_use]
pub const fn monitor_stats(site: Site) -> StreamSpec<v1::SiteStats> {
    StreamSpec::new(site, "monitor", "stats", Qos::State)
}

/// Health of one service.
#[must_use]
pub const fn health(site: Site, service: &'static str) -> StreamSpec<v1::ServiceHealth> {
    StreamSpec::new(site, service, "health", Qos::State)
}

/// Health of every service of every site.
pub const HEALTH_ALL: &str = "teleop/*/*/health";

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keys_have_the_documented_shape() {
        assert_eq!(ARM_COMMAND.key(), "teleop/leader/operator/arm_cmd");
        assert_eq!(SHAPE_MESH.key(), "teleop/follower/gp/mesh");
        assert_eq!(monitor_ping(Site::Follower).key_any_site(), "teleop/*/monitor/ping");
        assert_eq!(health(Site::Leader, "haptics").key(), "teleop/leader/haptics/health");
        for (key, _, _) in catalogue() {
            let parts: Vec<&str> = key.split('/').collect();
            assert_eq!(parts.len(), 4, "{key}");
            assert_eq!(parts[0], ROOT);
            assert!(site_of(&key).is_some(), "{key}");
        }
    }

    #[test]
    fn keys_are_unique() {
        let mut keys: Vec<String> = catalogue().into_iter().map(|(k, _, _)| k).collect();
        let n = keys.len();
        keys.sort();
        keys.dedup();
        assert_eq!(keys.len(), n);
    }

    #[test]
    fn sites_parse() {
        assert_eq!(site_of("teleop/follower/arm/state"), Some(Site::Follower));
        assert_eq!(site_of("leader/operator"), Some(Site::Leader));
        assert_eq!(site_of("teleop/mars/arm/state"), None);
        assert!("nowhere".parse::<Site>().is_err());
        assert_eq!(site_of(&tap_key(Site::Leader, "0a1b")), Some(Site::Leader));
        assert_eq!(Site::Leader.peer(), Site::Follower);
    }
}
