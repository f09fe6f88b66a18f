//! The recorder as a service of a site: presence, health every second with its counters,
//! and a clean finish of the last file on shutdown.

use std::time::Duration;

use teleop_bus::{Bus, Service, Shutdown, health::HealthReporter, service::ServiceError};
use teleop_msgs::v1::HealthState;
use tracing::{info, warn};

use crate::{Recorder, RecorderConfig, RecordingContext, SERVICE};

#[derive(Debug, Clone)]
pub struct RecorderService {
    config: RecorderConfig,
    context: RecordingContext,
}

impl RecorderService {
    #[must_use]
    pub fn new(config: RecorderConfig, context: RecordingContext) -> Self {
        Self { config, context }
    }
}

impl Service for RecorderService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let recorder = Recorder::start(&bus, self.config.clone(), self.context).await?;
        let _presence = bus.declare_presence(SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;
        info!(site = %bus.site(), dir = %self.config.out_dir.display(), "recorder running");
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                _ = tick.tick() => {
                    if recorder.writer_finished() {
                        // The writer ended on its own: only an error does that. `stop` returns it.
                        break;
                    }
                    let snap = recorder.snapshot();
                    let dropped = snap.dropped();
                    let (state, issues) = if dropped > 0 {
                        (HealthState::Warn, vec![format!("{dropped} messages dropped: the disk is slower than the streams")])
                    } else {
                        (HealthState::Ok, Vec::new())
                    };
                    let counters = [
                        ("written", snap.written()),
                        ("rejected", snap.rejected()),
                        ("dropped", dropped),
                        ("queued_bytes", recorder.queued_bytes()),
                        ("files", snap.files.len() as u64),
                    ];
                    if let Err(e) = health.report(state, issues, &counters).await {
                        warn!("recorder health not published: {e}");
                    }
                }
            }
        }
        let report = recorder.stop().await?;
        info!(
            written = report.written(),
            rejected = report.rejected(),
            dropped = report.dropped(),
            files = report.files.len(),
            "recorder stopped"
        );
        Ok(())
    }
}
