//! Wall-clock time stamps and the estimated offsets between site clocks.
//!
//! Headers carry the publisher's wall clock (ns since the UNIX epoch). Two hosts' clocks
//! differ; the latency monitor estimates the offset of every remote site (NTP style) and
//! stores it here, so that subscribers can correct one-way latencies.

use std::{
    sync::{
        Arc,
        atomic::{AtomicBool, AtomicI64, Ordering},
    },
    time::{SystemTime, UNIX_EPOCH},
};

use crate::keys::Site;

/// Nanoseconds since the UNIX epoch on this host's clock.
#[must_use]
pub fn now_ns() -> i64 {
    match SystemTime::now().duration_since(UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_nanos()).unwrap_or(i64::MAX),
        Err(_) => 0,
    }
}

/// Offset of each site's clock relative to the local clock (remote − local), in ns.
#[derive(Debug, Clone, Default)]
pub struct ClockOffsets {
    inner: Arc<[SiteOffset; 2]>,
}

#[derive(Debug, Default)]
struct SiteOffset {
    offset_ns: AtomicI64,
    known: AtomicBool,
}

impl ClockOffsets {
    pub fn set(&self, site: Site, offset_ns: i64) {
        let slot = &self.inner[site.index()];
        slot.offset_ns.store(offset_ns, Ordering::Relaxed);
        slot.known.store(true, Ordering::Release);
    }

    /// The estimated offset, or `None` before the monitor has measured it.
    #[must_use]
    pub fn get(&self, site: Site) -> Option<i64> {
        let slot = &self.inner[site.index()];
        slot.known.load(Ordering::Acquire).then(|| slot.offset_ns.load(Ordering::Relaxed))
    }

    /// Offset used to correct a stamp from `site` seen at `local`: zero for the local site,
    /// and zero (uncorrected) while unknown.
    #[must_use]
    pub fn correction(&self, site: Option<Site>, local: Site) -> i64 {
        match site {
            Some(s) if s != local => self.get(s).unwrap_or(0),
            _ => 0,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn offsets() {
        let c = ClockOffsets::default();
        assert_eq!(c.get(Site::Follower), None);
        c.set(Site::Follower, -1234);
        assert_eq!(c.get(Site::Follower), Some(-1234));
        assert_eq!(c.correction(Some(Site::Follower), Site::Leader), -1234);
        assert_eq!(c.correction(Some(Site::Leader), Site::Leader), 0);
        assert!(now_ns() > 1_600_000_000_000_000_000);
    }
}
