//! What a service is: a value with `run(self, bus, shutdown)`. Binaries construct services
//! from configuration and wire them; tests call `run` directly.

use std::future::Future;

use tokio_util::sync::CancellationToken;

use crate::Bus;

/// Error type of a service's `run`: services wrap their own typed errors.
pub type ServiceError = Box<dyn std::error::Error + Send + Sync>;

/// A long-running part of a site.
pub trait Service: Send + 'static {
    /// Short name, also its presence and health key (`teleop/<site>/<name>`).
    fn name(&self) -> &'static str;

    /// Runs until `shutdown` fires (then returns `Ok`) or a fatal error.
    fn run(self, bus: Bus, shutdown: Shutdown) -> impl Future<Output = Result<(), ServiceError>> + Send;
}

/// Cooperative shutdown shared by every service of a process.
#[derive(Debug, Clone, Default)]
pub struct Shutdown {
    token: CancellationToken,
}

impl Shutdown {
    #[must_use]
    pub fn new() -> Self {
        Self::default()
    }

    pub fn trigger(&self) {
        self.token.cancel();
    }

    #[must_use]
    pub fn is_triggered(&self) -> bool {
        self.token.is_cancelled()
    }

    /// Resolves once shutdown is triggered.
    pub async fn wait(&self) {
        self.token.cancelled().await;
    }

    /// A shutdown that fires with this one, and can also be fired alone.
    #[must_use]
    pub fn child(&self) -> Shutdown {
        Shutdown { token: self.token.child_token() }
    }
}
