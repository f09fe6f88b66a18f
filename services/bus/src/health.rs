//! Service health on `teleop/<site>/<service>/health`.

use teleop_msgs::v1::{self, HealthState};

use crate::{Bus, BusError, Publisher, keys};

pub struct HealthReporter {
    publisher: Publisher<v1::ServiceHealth>,
    site: String,
    service: &'static str,
    last: Option<(HealthState, Vec<String>)>,
}

impl std::fmt::Debug for HealthReporter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "HealthReporter({}/{})", self.site, self.service)
    }
}

impl HealthReporter {
    pub async fn new(bus: &Bus, service: &'static str) -> Result<Self, BusError> {
        let publisher = bus.publisher(&keys::health(bus.site(), service), service).await?;
        Ok(Self { publisher, site: bus.site().as_str().to_owned(), service, last: None })
    }

    /// Publishes the health; returns whether it changed since the last report.
    pub async fn report(
        &mut self,
        state: HealthState,
        issues: Vec<String>,
        counters: &[(&str, u64)],
    ) -> Result<bool, BusError> {
        let changed = self.last.as_ref().is_none_or(|(s, i)| *s != state || *i != issues);
        let mut msg = v1::ServiceHealth {
            header: None,
            site: self.site.clone(),
            service: self.service.to_owned(),
            state: state as i32,
            issues: issues.clone(),
            counters: counters.iter().map(|(n, v)| v1::Counter { name: (*n).to_owned(), value: *v }).collect(),
        };
        self.publisher.put(&mut msg).await?;
        self.last = Some((state, issues));
        Ok(changed)
    }
}
