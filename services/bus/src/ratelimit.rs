//! Logging that cannot flood: a bad stream may deliver thousands of garbage payloads a
//! second, and each must be counted, but only about one per second may be logged.

use std::sync::Mutex;
use std::time::{Duration, Instant};

#[derive(Debug)]
pub struct RateLimiter {
    period: Duration,
    state: Mutex<LimiterState>,
}

#[derive(Debug)]
struct LimiterState {
    last: Option<Instant>,
    suppressed: u64,
}

impl RateLimiter {
    #[must_use]
    pub fn new(period: Duration) -> Self {
        Self { period, state: Mutex::new(LimiterState { last: None, suppressed: 0 }) }
    }

    /// `Some(suppressed)` if the caller may log now (with the number of events not logged
    /// since the last time), `None` if it must stay quiet.
    pub fn allow(&self) -> Option<u64> {
        let mut s = self.state.lock().unwrap_or_else(|p| p.into_inner());
        let now = Instant::now();
        match s.last {
            Some(t) if now.duration_since(t) < self.period => {
                s.suppressed += 1;
                None
            }
            _ => {
                s.last = Some(now);
                Some(std::mem::take(&mut s.suppressed))
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn allows_once_per_period() {
        let r = RateLimiter::new(Duration::from_secs(3600));
        assert_eq!(r.allow(), Some(0));
        for _ in 0..10 {
            assert_eq!(r.allow(), None);
        }
        let r = RateLimiter::new(Duration::ZERO);
        assert_eq!(r.allow(), Some(0));
        assert_eq!(r.allow(), Some(0));
    }
}
