//! The link to the follower as the latency monitor sees it, and the fade of the feedback.
//!
//! Rendering stale forces over a slow link is worse than rendering none: when the monitor
//! says the link is degraded, or its RTT passes our bound, or the follower's force stream is
//! stale, feedback fades out smoothly (a ramp, never a step the operator would feel as a
//! kick) and the operator mapping tells the follower to hold. When the link is healthy again
//! for `recover_s`, feedback fades back in.

use std::time::{Duration, Instant};

use teleop_bus::{Site, monitor::MonitorHandle};

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LinkConfig {
    /// Feedback fades out when the link's RTT p99 exceeds this (ms), or the monitor marks the
    /// link degraded (its own bounds: RTT, loss, silence).
    pub max_rtt_ms: f64,
    /// Duration of the fade out and of the fade back in (s).
    pub fade_out_s: f64,
    pub fade_in_s: f64,
    /// The link must be healthy this long before feedback returns (s).
    pub recover_s: f64,
    /// How often the monitor is consulted (ms).
    pub check_period_ms: u64,
}

impl Default for LinkConfig {
    fn default() -> Self {
        Self { max_rtt_ms: 150.0, fade_out_s: 0.3, fade_in_s: 1.0, recover_s: 1.0, check_period_ms: 20 }
    }
}

/// Reads the monitor at a bounded rate.
#[derive(Debug)]
pub struct LinkGuard {
    monitor: Option<MonitorHandle>,
    cfg: LinkConfig,
    last_check: Option<Instant>,
    degraded: Option<String>,
}

impl LinkGuard {
    #[must_use]
    pub fn new(monitor: Option<MonitorHandle>, cfg: LinkConfig) -> Self {
        Self { monitor, cfg, last_check: None, degraded: None }
    }

    /// Why the link is unusable for feedback, if it is (re-evaluated every `check_period_ms`).
    pub fn degraded(&mut self) -> Option<&str> {
        let due = self.last_check.is_none_or(|t| t.elapsed() >= Duration::from_millis(self.cfg.check_period_ms));
        if due {
            self.last_check = Some(Instant::now());
            self.degraded = self.monitor.as_ref().and_then(|m| {
                let l = m.link(Site::Follower);
                let rtt = l.rtt.unwrap_or_default();
                if l.degraded {
                    Some(format!(
                        "monitor: link to the follower degraded (RTT p99 {:.1} ms, {} pings lost)",
                        rtt.p99_ms, l.pings_lost
                    ))
                } else if rtt.samples > 0 && rtt.p99_ms > self.cfg.max_rtt_ms {
                    Some(format!("RTT p99 {:.1} ms exceeds {:.1} ms", rtt.p99_ms, self.cfg.max_rtt_ms))
                } else {
                    None
                }
            });
        }
        self.degraded.as_deref()
    }
}

/// The gain applied to the follower's feedback, ramping between 0 and 1.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fade {
    gain: f64,
    healthy_for_s: f64,
}

impl Default for Fade {
    fn default() -> Self {
        Self { gain: 1.0, healthy_for_s: f64::INFINITY }
    }
}

impl Fade {
    /// Advances by `dt_s` with the link `healthy` or not; returns the gain.
    pub fn step(&mut self, healthy: bool, dt_s: f64, cfg: &LinkConfig) -> f64 {
        if healthy {
            self.healthy_for_s += dt_s;
            if self.healthy_for_s >= cfg.recover_s {
                self.gain = (self.gain + dt_s / cfg.fade_in_s.max(1e-3)).min(1.0);
            }
        } else {
            self.healthy_for_s = 0.0;
            self.gain = (self.gain - dt_s / cfg.fade_out_s.max(1e-3)).max(0.0);
        }
        self.gain
    }

    #[must_use]
    pub fn gain(&self) -> f64 {
        self.gain
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fades_out_smoothly_and_back_after_recovery() {
        let cfg = LinkConfig::default();
        let mut f = Fade::default();
        let mut prev = f.gain();
        for _ in 0..150 {
            let g = f.step(false, 0.001, &cfg);
            assert!(prev - g <= 0.001 / cfg.fade_out_s + 1e-12, "a ramp, not a step");
            prev = g;
        }
        assert!((f.gain() - 0.5).abs() < 1e-9);
        for _ in 0..200 {
            f.step(false, 0.001, &cfg);
        }
        assert_eq!(f.gain(), 0.0);
        for _ in 0..999 {
            f.step(true, 0.001, &cfg);
        }
        assert_eq!(f.gain(), 0.0, "waits for the link to stay healthy");
        for _ in 0..2001 {
            f.step(true, 0.001, &cfg);
        }
        assert_eq!(f.gain(), 1.0);
    }

    #[test]
    fn no_monitor_means_no_verdict() {
        let mut g = LinkGuard::new(None, LinkConfig::default());
        assert_eq!(g.degraded(), None);
    }
}
