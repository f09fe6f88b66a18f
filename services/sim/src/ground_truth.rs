//! The ground-truth publisher: the box's true pose, velocity and the target marker on
//! `keys::GROUND_TRUTH`, for scoring only. It runs on the follower site and nowhere else (the
//! routers' access control keeps the stream there; this service refuses another site too).

use std::time::Duration;

use teleop_bus::service::{Service, ServiceError, Shutdown};
use teleop_bus::{Bus, Site, keys};
use teleop_msgs::{convert, v1};

use crate::runner::SharedTwin;
use crate::world::GroundTruth;

/// The wire form of the ground truth.
#[must_use]
pub fn to_wire(gt: &GroundTruth) -> v1::GroundTruth {
    v1::GroundTruth {
        header: None,
        object: gt.object.to_wire() as i32,
        object_pose: Some(convert::pose(&gt.object_pose)),
        object_velocity: Some(v1::Twist {
            linear_m_s: Some(convert::vec3(&gt.linear_velocity_m_s)),
            angular_rad_s: Some(convert::vec3(&gt.angular_velocity_rad_s)),
        }),
        object_size_m: Some(convert::vec3(&gt.object_size_m)),
        target_pose: Some(convert::pose(&gt.target_pose)),
    }
}

/// Publishes the twin's ground truth at a fixed wall-clock rate.
#[derive(Debug)]
pub struct GroundTruthPublisher {
    twin: SharedTwin,
    rate_hz: f64,
}

/// Why the publisher refused to run.
#[derive(Debug, thiserror::Error)]
pub enum GroundTruthError {
    #[error("the ground truth is follower-only; this bus is the {0} site")]
    WrongSite(Site),
    #[error("rate {0} Hz is not positive")]
    BadRate(f64),
}

impl GroundTruthPublisher {
    #[must_use]
    pub fn new(twin: SharedTwin, rate_hz: f64) -> Self {
        Self { twin, rate_hz }
    }
}

impl Service for GroundTruthPublisher {
    fn name(&self) -> &'static str {
        keys::GROUND_TRUTH.service
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        if bus.site() != Site::Follower {
            return Err(Box::new(GroundTruthError::WrongSite(bus.site())));
        }
        if !(self.rate_hz.is_finite() && self.rate_hz > 0.0) {
            return Err(Box::new(GroundTruthError::BadRate(self.rate_hz)));
        }
        let publisher = bus.publisher(&keys::GROUND_TRUTH, keys::GROUND_TRUTH.service).await?;
        let _presence = bus.declare_presence(keys::GROUND_TRUTH.service).await?;
        let mut tick = tokio::time::interval(Duration::from_secs_f64(1.0 / self.rate_hz));
        tick.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
        loop {
            tokio::select! {
                () = shutdown.wait() => return Ok(()),
                _ = tick.tick() => {
                    let mut msg = to_wire(&self.twin.with(|t| t.ground_truth()));
                    if let Err(e) = publisher.put(&mut msg).await {
                        tracing::warn!(error = %e, "ground truth not published");
                    }
                }
            }
        }
    }
}
