//! The follower's echo service: republishes every bench ping on the echo stream, from the
//! receive thread (no queue hop), so `teleop bench latency` measures the typed stack itself.

use teleop_msgs::v1;
use tracing::warn;

use crate::{
    Bus, Shutdown, SubscribeOptions, keys,
    service::{Service, ServiceError},
};

pub const SERVICE: &str = "echo";

#[derive(Debug, Default)]
pub struct EchoService;

impl Service for EchoService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let _presence = bus.declare_presence(SERVICE).await?;
        let echo = bus.publisher(&keys::BENCH_ECHO, SERVICE).await?;
        let _sub = bus
            .subscribe_callback(&keys::BENCH_PING, SubscribeOptions::default(), move |mut msg: v1::ArmCommand| {
                // The echo is a publisher of its own: it restamps the header. The body,
                // where the bench keeps its ping counter, comes back unchanged.
                if let Err(e) = echo.put_blocking(&mut msg) {
                    warn!("echo not sent: {e}");
                }
            })
            .await?;
        shutdown.wait().await;
        Ok(())
    }
}
