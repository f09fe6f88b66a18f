//! # teleop-bus: typed protobuf messaging over zenoh
//!
//! Owns everything about how the services talk: opening a zenoh session ([`BusConfig`]),
//! every key expression ([`keys`]), the three QoS profiles ([`Qos`]), typed publishers that
//! stamp the common header and typed subscribers that check it ([`Publisher`],
//! [`Subscriber`]), per-stream statistics ([`stats`]), liveliness tokens for service
//! presence, service health, the latency monitor that every site runs ([`monitor`]), and
//! each session's recording tap ([`tap`]: its own publications in one batch every 20 ms for
//! recorders, instead of a second send of every message).
//!
//! It must never know what a message *means*: no robot, device or trial logic here. And its
//! receive path must never panic on what arrives from the network.
//!
//! ```no_run
//! # async fn demo() -> Result<(), teleop_bus::BusError> {
//! use teleop_bus::{Bus, BusConfig, Site, SubscribeOptions, keys};
//! use teleop_msgs::v1;
//! let bus = Bus::open(Site::Leader, &BusConfig::default()).await?;
//! let arm = bus.publisher(&keys::ARM_COMMAND, "operator").await?;
//! arm.put(&mut v1::ArmCommand { enable: true, ..Default::default() }).await?;
//! let state = bus.subscriber(&keys::ARM_STATE, SubscribeOptions::latest()).await?;
//! let _latest: v1::ArmState = state.recv().await;
//! # Ok(()) }
//! ```

pub mod clock;
pub mod config;
pub mod echo;
pub mod error;
pub mod health;
pub mod keys;
pub mod monitor;
pub mod publisher;
pub mod qos;
pub mod queue;
pub mod ratelimit;
pub mod service;
pub mod stats;
pub mod subscriber;
pub mod tap;

use std::{sync::Arc, time::Duration};

use teleop_msgs::Stamped;
use zenoh::Wait;

pub use clock::{ClockOffsets, now_ns};
pub use config::{BusConfig, free_loopback_port};
pub use error::BusError;
pub use keys::{Site, StreamSpec};
pub use publisher::{Publisher, RawPublisher};
pub use qos::Qos;
pub use service::{Service, Shutdown};
pub use stats::StatsRegistry;
pub use subscriber::{CallbackSubscriber, SubscribeOptions, Subscriber};
pub use tap::TapStats;

use crate::{ratelimit::RateLimiter, stats::StreamStats, subscriber::Receiver};

/// One zenoh session of one site, with the clock offsets and statistics its subscribers
/// share. Cheap to clone; every service of a site in one process can share it.
#[derive(Clone)]
pub struct Bus {
    inner: Arc<BusInner>,
}

struct BusInner {
    // First, so that it drops (sending its last batch) before the session closes.
    tap: tap::Tap,
    session: zenoh::Session,
    site: Site,
    clock: ClockOffsets,
    registry: StatsRegistry,
}

impl std::fmt::Debug for Bus {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Bus({} {})", self.inner.site, self.inner.session.zid())
    }
}

impl Bus {
    /// Opens a session for `site` as `config` says.
    pub async fn open(site: Site, config: &BusConfig) -> Result<Self, BusError> {
        let zenoh_config = config.to_zenoh()?;
        let session = zenoh::open(zenoh_config).await.map_err(|e| BusError::zenoh("open", e))?;
        Self::from_session(site, session).await
    }

    /// Wraps an existing zenoh session (and starts its recording tap).
    pub async fn from_session(site: Site, session: zenoh::Session) -> Result<Self, BusError> {
        let tap = tap::Tap::start(&session, site).await?;
        Ok(Self {
            inner: Arc::new(BusInner {
                session,
                site,
                clock: ClockOffsets::default(),
                registry: StatsRegistry::default(),
                tap,
            }),
        })
    }

    #[must_use]
    pub fn site(&self) -> Site {
        self.inner.site
    }

    #[must_use]
    pub fn session(&self) -> &zenoh::Session {
        &self.inner.session
    }

    #[must_use]
    pub fn clock(&self) -> &ClockOffsets {
        &self.inner.clock
    }

    #[must_use]
    pub fn registry(&self) -> &StatsRegistry {
        &self.inner.registry
    }

    /// The counters of this session's recording tap ([`tap`]).
    #[must_use]
    pub fn tap_stats(&self) -> TapStats {
        self.inner.tap.stats()
    }

    /// Declares a typed publisher on `spec`, stamping `<site>/<service>` as the source. The
    /// site of the source is this bus's site, whatever site the key names (a stream is
    /// normally published from the site its key names; tools such as replay may differ).
    pub async fn publisher<M: Stamped>(&self, spec: &StreamSpec<M>, service: &str) -> Result<Publisher<M>, BusError> {
        let key = spec.key();
        let inner =
            self.publisher_builder(key.clone(), spec.qos).await.map_err(|e| BusError::zenoh("declare publisher", e))?;
        Ok(Publisher::new(
            inner,
            key,
            keys::source_id(self.inner.site, service),
            spec.max_payload_bytes,
            self.inner.tap.shared(),
        ))
    }

    /// Declares a publisher of payloads that are already encoded (a recording's, forwarded
    /// verbatim), on any key, with `qos`. Like every publisher of the bus it feeds the tap.
    /// Blocking: for tools' own threads, not a runtime's.
    pub fn raw_publisher_blocking(&self, key: &str, qos: Qos) -> Result<RawPublisher, BusError> {
        let inner =
            self.publisher_builder(key.to_owned(), qos).wait().map_err(|e| BusError::zenoh("declare publisher", e))?;
        Ok(RawPublisher::new(inner, key, self.inner.tap.shared()))
    }

    /// A zenoh publisher on `key` with what `qos` means in zenoh terms: the one place for it.
    fn publisher_builder(&self, key: String, qos: Qos) -> zenoh::pubsub::PublisherBuilder<'_, 'static> {
        self.inner
            .session
            .declare_publisher(key)
            .congestion_control(qos.congestion_control())
            .priority(qos.priority())
            .express(qos.express())
    }

    fn receiver<M: Stamped>(
        &self,
        key: &str,
        spec: &StreamSpec<M>,
        stale_after: Option<Duration>,
        deliver: Box<dyn Fn(M) -> bool + Send + Sync>,
    ) -> Arc<Receiver<M>> {
        let stats = Arc::new(StreamStats::new(
            key.to_owned(),
            stale_after.map(|d| i64::try_from(d.as_nanos()).unwrap_or(i64::MAX)),
        ));
        self.inner.registry.register(&stats);
        Arc::new(Receiver {
            stats,
            clock: self.inner.clock.clone(),
            local_site: self.inner.site,
            max_payload_bytes: spec.max_payload_bytes,
            log_limit: RateLimiter::new(Duration::from_secs(1)),
            deliver,
        })
    }

    async fn declare_raw(
        &self,
        key: String,
        on_payload: impl Fn(&[u8]) + Send + Sync + 'static,
    ) -> Result<zenoh::pubsub::Subscriber<()>, BusError> {
        self.inner
            .session
            .declare_subscriber(key)
            .callback(move |sample| {
                let payload = sample.payload().to_bytes();
                on_payload(&payload);
            })
            .await
            .map_err(|e| BusError::zenoh("declare subscriber", e))
    }

    fn key_for<M>(spec: &StreamSpec<M>, any_site: bool) -> String {
        if any_site { spec.key_any_site() } else { spec.key() }
    }

    /// Declares a typed subscriber with a queue.
    pub async fn subscriber<M: Stamped>(
        &self,
        spec: &StreamSpec<M>,
        options: SubscribeOptions,
    ) -> Result<Subscriber<M>, BusError> {
        let key = Self::key_for(spec, options.any_site);
        let queue = Arc::new(queue::DropOldestQueue::new(options.queue.unwrap_or(spec.qos.default_queue())));
        let q = Arc::clone(&queue);
        let receiver = self.receiver(&key, spec, options.stale_after, Box::new(move |m| q.push(m)));
        let stats = Arc::clone(&receiver.stats);
        let zenoh = self.declare_raw(key, move |payload| {
            receiver.on_payload(payload);
        });
        Ok(Subscriber { queue, stats, _zenoh: zenoh.await? })
    }

    /// Declares a typed subscriber that calls `on_message` on zenoh's receive thread. For
    /// echo and relay paths where a queue hop would add latency; `on_message` must not block.
    pub async fn subscribe_callback<M: Stamped>(
        &self,
        spec: &StreamSpec<M>,
        options: SubscribeOptions,
        on_message: impl Fn(M) + Send + Sync + 'static,
    ) -> Result<CallbackSubscriber, BusError> {
        let key = Self::key_for(spec, options.any_site);
        let receiver = self.receiver(
            &key,
            spec,
            options.stale_after,
            Box::new(move |m| {
                on_message(m);
                false
            }),
        );
        let stats = Arc::clone(&receiver.stats);
        let zenoh = self
            .declare_raw(key, move |payload| {
                receiver.on_payload(payload);
            })
            .await?;
        Ok(CallbackSubscriber { stats, _zenoh: zenoh })
    }

    /// Announces that `service` of this site is alive, for as long as the token lives.
    pub async fn declare_presence(&self, service: &str) -> Result<zenoh::liveliness::LivelinessToken, BusError> {
        self.inner
            .session
            .liveliness()
            .declare_token(keys::presence_key(self.inner.site, service))
            .await
            .map_err(|e| BusError::zenoh("declare liveliness token", e))
    }

    /// The services that are alive now, on every site reachable from here, as
    /// `<site>/<service>`, sorted.
    pub async fn live_services(&self, timeout: Duration) -> Result<Vec<String>, BusError> {
        let replies = self
            .inner
            .session
            .liveliness()
            .get(keys::PRESENCE_ALL)
            .timeout(timeout)
            .await
            .map_err(|e| BusError::zenoh("liveliness get", e))?;
        let mut out = Vec::new();
        while let Ok(reply) = replies.recv_async().await {
            if let Ok(sample) = reply.result() {
                let key = sample.key_expr().as_str();
                out.push(key.strip_prefix("teleop/").unwrap_or(key).to_owned());
            }
        }
        out.sort();
        out.dedup();
        Ok(out)
    }

    /// Closes the session (undeclaring everything). Other clones become unusable.
    pub async fn close(&self) -> Result<(), BusError> {
        self.inner.tap.close();
        self.inner.session.close().await.map_err(|e| BusError::zenoh("close", e))
    }

    /// Blocking close for drop paths outside a runtime.
    pub fn close_blocking(&self) -> Result<(), BusError> {
        self.inner.tap.close();
        self.inner.session.close().wait().map_err(|e| BusError::zenoh("close", e))
    }
}
