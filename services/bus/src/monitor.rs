//! The latency monitor every site runs.
//!
//! It pings every other site (four time stamps, NTP style), estimates round-trip time and the
//! offset between the site clocks (from the fastest exchange in the window, which bounds the
//! asymmetry error best), stores the offset where subscribers use it to correct one-way
//! latencies, and publishes [`v1::SiteStats`] (links and every stream of this bus) at ~1 Hz.
//! When a bound of its configuration is exceeded it marks the link degraded, publishes a WARN
//! health and logs it (on transitions only). Other in-process services read the link through
//! a [`MonitorHandle`] (the leader's haptics fade out feedback on a degraded link).

use std::{
    collections::VecDeque,
    sync::{Arc, Mutex},
    time::Duration,
};

use teleop_msgs::v1::{self, HealthState};
use tracing::{info, warn};

use crate::{
    Bus, BusError, Shutdown, SubscribeOptions,
    clock::now_ns,
    health::HealthReporter,
    keys::{self, Site},
    service::{Service, ServiceError},
    stats::summarize_ms,
};

pub const SERVICE: &str = "monitor";

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MonitorConfig {
    /// Period of the pings (ms).
    pub ping_period_ms: u64,
    /// Period of the published statistics (ms).
    pub stats_period_ms: u64,
    /// Sliding window of the RTT figures (s).
    pub window_s: f64,
    /// The link is degraded when RTT p99 over the window exceeds this (ms).
    pub rtt_p99_bound_ms: f64,
    /// … or when no pong arrived for this long (ms) …
    pub silence_bound_ms: f64,
    /// … or when more than this fraction of the window's pings were lost.
    pub loss_bound: f64,
    /// A ping unanswered after this long is lost (ms).
    pub ping_timeout_ms: u64,
}

impl Default for MonitorConfig {
    fn default() -> Self {
        Self {
            ping_period_ms: 50,
            stats_period_ms: 1000,
            window_s: 10.0,
            rtt_p99_bound_ms: 150.0,
            silence_bound_ms: 500.0,
            loss_bound: 0.05,
            ping_timeout_ms: 1000,
        }
    }
}

#[derive(Debug, Clone, Copy)]
struct RttSample {
    at_ns: i64,
    rtt_ns: i64,
    offset_ns: i64,
}

#[derive(Debug, Clone, Copy)]
struct SentPing {
    id: u64,
    t1_ns: i64,
    answered: [bool; 2],
}

#[derive(Debug, Default)]
struct LinkState {
    samples: VecDeque<RttSample>,
    pongs_received: u64,
    pings_lost: u64,
    /// (time, lost) of each ping that expired in the window, for the loss ratio.
    outcomes: VecDeque<(i64, bool)>,
    last_pong_ns: Option<i64>,
    degraded: bool,
    /// Send time of the first ping this link answered: pings sent before it (while the
    /// sites were still connecting) are not losses.
    first_answered_t1_ns: Option<i64>,
}

#[derive(Debug)]
struct MonitorState {
    local: Site,
    config: MonitorConfig,
    pings_sent: u64,
    sent: VecDeque<SentPing>,
    links: [LinkState; 2],
}

impl MonitorState {
    fn window_ns(&self) -> i64 {
        (self.config.window_s * 1e9) as i64
    }

    fn on_sent(&mut self, id: u64, t1_ns: i64) {
        self.pings_sent += 1;
        self.sent.push_back(SentPing { id, t1_ns, answered: [false; 2] });
    }

    fn on_pong(&mut self, pong: &v1::Pong, t4_ns: i64) -> Option<(Site, i64)> {
        let remote: Site = pong.responder_site.parse().ok()?;
        if remote == self.local {
            return None;
        }
        let ping = self.sent.iter_mut().find(|p| p.id == pong.ping_id && p.t1_ns == pong.t1_ns)?;
        if ping.answered[remote.index()] {
            return None;
        }
        ping.answered[remote.index()] = true;
        let (t1, t2, t3, t4) = (pong.t1_ns, pong.t2_ns, pong.t3_ns, t4_ns);
        let rtt_ns = (t4 - t1) - (t3 - t2);
        let offset_ns = ((t2 - t1) + (t3 - t4)) / 2;
        let window = self.window_ns();
        let link = &mut self.links[remote.index()];
        link.pongs_received += 1;
        link.last_pong_ns = Some(t4);
        link.first_answered_t1_ns.get_or_insert(t1);
        link.samples.push_back(RttSample { at_ns: t4, rtt_ns: rtt_ns.max(0), offset_ns });
        while link.samples.front().is_some_and(|s| t4 - s.at_ns > window) {
            link.samples.pop_front();
        }
        let best = link.samples.iter().min_by_key(|s| s.rtt_ns).map_or(offset_ns, |s| s.offset_ns);
        Some((remote, best))
    }

    /// Expires unanswered pings (counting losses) and old samples.
    fn expire(&mut self, now: i64) {
        let timeout = i64::try_from(self.config.ping_timeout_ms).unwrap_or(i64::MAX) * 1_000_000;
        let window = self.window_ns();
        while let Some(p) = self.sent.front().copied() {
            if now - p.t1_ns < timeout {
                break;
            }
            self.sent.pop_front();
            for site in Site::ALL {
                if site == self.local {
                    continue;
                }
                let link = &mut self.links[site.index()];
                if link.first_answered_t1_ns.is_none_or(|first| p.t1_ns < first) {
                    continue;
                }
                let lost = !p.answered[site.index()];
                if lost {
                    link.pings_lost += 1;
                }
                link.outcomes.push_back((now, lost));
            }
        }
        for link in &mut self.links {
            while link.samples.front().is_some_and(|s| now - s.at_ns > window) {
                link.samples.pop_front();
            }
            while link.outcomes.front().is_some_and(|(t, _)| now - t > window) {
                link.outcomes.pop_front();
            }
        }
    }

    fn link_stats(&self, remote: Site, now: i64) -> v1::LinkStats {
        let link = &self.links[remote.index()];
        let mut rtts: Vec<i64> = link.samples.iter().map(|s| s.rtt_ns).collect();
        let rtt = summarize_ms(&mut rtts);
        let offset_ns = link.samples.iter().min_by_key(|s| s.rtt_ns).map_or(0, |s| s.offset_ns);
        let last_pong_age_s = link.last_pong_ns.map_or(-1.0, |t| (now - t) as f64 / 1e9);
        v1::LinkStats {
            local_site: self.local.as_str().into(),
            remote_site: remote.as_str().into(),
            rtt: Some(rtt),
            clock_offset_ms: offset_ns as f64 / 1e6,
            pings_sent: self.pings_sent,
            pongs_received: link.pongs_received,
            pings_lost: link.pings_lost,
            window_s: self.config.window_s,
            degraded: link.degraded,
            last_pong_age_s,
        }
    }

    /// Evaluates the bounds; returns the reasons the link is degraded (empty if it is not).
    fn evaluate(&mut self, remote: Site, now: i64) -> Vec<String> {
        let stats = self.link_stats(remote, now);
        let c = &self.config;
        let mut issues = Vec::new();
        let rtt = stats.rtt.unwrap_or_default();
        if rtt.samples > 0 && rtt.p99_ms > c.rtt_p99_bound_ms {
            issues.push(format!("{remote}: RTT p99 {:.1} ms > {:.1} ms", rtt.p99_ms, c.rtt_p99_bound_ms));
        }
        let silent_ms = if stats.last_pong_age_s >= 0.0 { stats.last_pong_age_s * 1e3 } else { f64::INFINITY };
        if self.pings_sent > 0 && silent_ms > c.silence_bound_ms {
            issues.push(if silent_ms.is_finite() {
                format!("{remote}: no pong for {silent_ms:.0} ms")
            } else {
                format!("{remote}: never answered")
            });
        }
        let link = &self.links[remote.index()];
        let expired = link.outcomes.len();
        if expired > 0 {
            let lost = link.outcomes.iter().filter(|(_, l)| *l).count();
            let ratio = lost as f64 / expired as f64;
            if ratio > c.loss_bound {
                issues.push(format!("{remote}: {:.1}% of pings lost", ratio * 100.0));
            }
        }
        self.links[remote.index()].degraded = !issues.is_empty();
        issues
    }
}

/// Read access to a running monitor's view of its links.
#[derive(Debug, Clone)]
pub struct MonitorHandle {
    state: Arc<Mutex<MonitorState>>,
}

impl MonitorHandle {
    fn lock(&self) -> std::sync::MutexGuard<'_, MonitorState> {
        self.state.lock().unwrap_or_else(|p| p.into_inner())
    }

    /// The link to `remote` as last evaluated.
    #[must_use]
    pub fn link(&self, remote: Site) -> v1::LinkStats {
        self.lock().link_stats(remote, now_ns())
    }

    /// Whether the link to `remote` is degraded (as of the last evaluation, ≤ one stats period).
    #[must_use]
    pub fn degraded(&self, remote: Site) -> bool {
        self.lock().links[remote.index()].degraded
    }
}

/// The monitor service of one site.
#[derive(Debug)]
pub struct LatencyMonitor {
    config: MonitorConfig,
    handle: MonitorHandle,
}

impl LatencyMonitor {
    #[must_use]
    pub fn new(site: Site, config: MonitorConfig) -> Self {
        let handle = MonitorHandle {
            state: Arc::new(Mutex::new(MonitorState {
                local: site,
                config: config.clone(),
                pings_sent: 0,
                sent: VecDeque::new(),
                links: Default::default(),
            })),
        };
        Self { config, handle }
    }

    /// A handle to the monitor's view of its links, for other services of the process.
    #[must_use]
    pub fn handle(&self) -> MonitorHandle {
        self.handle.clone()
    }

    async fn run_inner(self, bus: Bus, shutdown: Shutdown) -> Result<(), BusError> {
        let local = bus.site();
        let handle = self.handle.clone();
        handle.lock().local = local;
        let _presence = bus.declare_presence(SERVICE).await?;
        let ping_pub = bus.publisher(&keys::monitor_ping(local), SERVICE).await?;
        let pong_pub = Arc::new(bus.publisher(&keys::monitor_pong(local), SERVICE).await?);
        let stats_pub = bus.publisher(&keys::monitor_stats(local), SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;

        // Answer other sites' pings on the receive thread, so RTT has no queue hop in it.
        let local_name = local.as_str().to_owned();
        let responder = Arc::clone(&pong_pub);
        let _pings = bus
            .subscribe_callback(
                &keys::monitor_ping(local),
                SubscribeOptions::default().any_site(),
                move |ping: v1::Ping| {
                    let t2 = now_ns();
                    if ping.from_site == local_name {
                        return;
                    }
                    let mut pong = v1::Pong {
                        header: None,
                        ping_id: ping.ping_id,
                        requester_site: ping.from_site,
                        responder_site: local_name.clone(),
                        t1_ns: ping.t1_ns,
                        t2_ns: t2,
                        t3_ns: now_ns(),
                    };
                    if let Err(e) = responder.put_blocking(&mut pong) {
                        warn!("pong not sent: {e}");
                    }
                },
            )
            .await?;

        let pong_state = handle.clone();
        let clock = bus.clock().clone();
        let local_name = local.as_str().to_owned();
        let _pongs = bus
            .subscribe_callback(
                &keys::monitor_pong(local),
                SubscribeOptions::default().any_site(),
                move |pong: v1::Pong| {
                    let t4 = now_ns();
                    if pong.requester_site != local_name {
                        return;
                    }
                    let estimate = pong_state.lock().on_pong(&pong, t4);
                    if let Some((remote, offset_ns)) = estimate {
                        clock.set(remote, offset_ns);
                    }
                },
            )
            .await?;

        info!(site = %local, "latency monitor running");
        let mut ping_tick = tokio::time::interval(Duration::from_millis(self.config.ping_period_ms.max(1)));
        ping_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        // The first evaluation waits one period, so that a peer still connecting is not
        // reported as silent.
        let stats_period = Duration::from_millis(self.config.stats_period_ms.max(1));
        let mut stats_tick = tokio::time::interval_at(tokio::time::Instant::now() + stats_period, stats_period);
        stats_tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        let mut ping_id = 0u64;
        let mut was_degraded = false;
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                _ = ping_tick.tick() => {
                    ping_id += 1;
                    let t1 = now_ns();
                    handle.lock().on_sent(ping_id, t1);
                    let mut ping = v1::Ping { header: None, ping_id, from_site: local.as_str().into(), t1_ns: t1 };
                    if let Err(e) = ping_pub.put(&mut ping).await {
                        warn!("ping not sent: {e}");
                    }
                }
                _ = stats_tick.tick() => {
                    let now = now_ns();
                    let (links, issues) = {
                        let mut st = handle.lock();
                        st.expire(now);
                        let remote = local.peer();
                        let issues = st.evaluate(remote, now);
                        (vec![st.link_stats(remote, now)], issues)
                    };
                    let degraded = !issues.is_empty();
                    if degraded && !was_degraded {
                        warn!(site = %local, "link degraded: {}", issues.join("; "));
                    } else if !degraded && was_degraded {
                        info!(site = %local, "link healthy again");
                    }
                    was_degraded = degraded;
                    let mut msg = v1::SiteStats {
                        header: None,
                        site: local.as_str().into(),
                        links,
                        streams: bus.registry().snapshot(),
                    };
                    if let Err(e) = stats_pub.put(&mut msg).await {
                        warn!("site stats not sent: {e}");
                    }
                    let state = if degraded { HealthState::Warn } else { HealthState::Ok };
                    if let Err(e) = health.report(state, issues, &[]).await {
                        warn!("health not sent: {e}");
                    }
                }
            }
        }
        Ok(())
    }
}

impl Service for LatencyMonitor {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        self.run_inner(bus, shutdown).await.map_err(Into::into)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state() -> MonitorState {
        MonitorState {
            local: Site::Leader,
            config: MonitorConfig::default(),
            pings_sent: 0,
            sent: VecDeque::new(),
            links: Default::default(),
        }
    }

    #[test]
    fn four_timestamps_give_rtt_and_offset() {
        let mut st = state();
        // Remote clock 5 ms ahead; 1 ms each way; 0.2 ms processing.
        let t1 = 1_000_000_000;
        st.on_sent(1, t1);
        let pong = v1::Pong {
            ping_id: 1,
            requester_site: "leader".into(),
            responder_site: "follower".into(),
            t1_ns: t1,
            t2_ns: t1 + 1_000_000 + 5_000_000,
            t3_ns: t1 + 1_200_000 + 5_000_000,
            ..Default::default()
        };
        let (site, offset) = st.on_pong(&pong, t1 + 2_200_000).expect("matched");
        assert_eq!(site, Site::Follower);
        assert_eq!(offset, 5_000_000);
        let link = st.link_stats(Site::Follower, t1 + 2_200_000);
        assert!((link.rtt.expect("rtt").p50_ms - 2.0).abs() < 1e-9);
        assert!(st.on_pong(&pong, t1 + 3_000_000).is_none(), "a duplicate pong is ignored");
    }

    #[test]
    fn pings_before_the_first_answer_are_not_losses() {
        let mut st = state();
        st.on_sent(1, 1_000_000_000);
        st.on_sent(2, 1_050_000_000);
        let pong = v1::Pong {
            ping_id: 2,
            requester_site: "leader".into(),
            responder_site: "follower".into(),
            t1_ns: 1_050_000_000,
            t2_ns: 1_050_100_000,
            t3_ns: 1_050_100_000,
            ..Default::default()
        };
        st.on_pong(&pong, 1_050_200_000);
        st.expire(5_000_000_000);
        assert_eq!(st.links[Site::Follower.index()].pings_lost, 0);
    }

    #[test]
    fn silence_and_loss_degrade_the_link() {
        let mut st = state();
        let mut t = 1_000_000_000i64;
        // Answer the first ping, so the link is known, then lose the next ten.
        st.on_sent(1, t);
        let pong = v1::Pong {
            ping_id: 1,
            requester_site: "leader".into(),
            responder_site: "follower".into(),
            t1_ns: t,
            t2_ns: t,
            t3_ns: t,
            ..Default::default()
        };
        st.on_pong(&pong, t + 1_000_000);
        assert!(st.evaluate(Site::Follower, t + 2_000_000).is_empty());
        for id in 2..12 {
            t += 50_000_000;
            st.on_sent(id, t);
        }
        t += 2_000_000_000;
        st.expire(t);
        let issues = st.evaluate(Site::Follower, t);
        assert_eq!(st.links[Site::Follower.index()].pings_lost, 10);
        assert!(issues.iter().any(|i| i.contains("lost")), "{issues:?}");
        assert!(issues.iter().any(|i| i.contains("no pong")), "{issues:?}");
        assert!(st.links[Site::Follower.index()].degraded);
    }
}
