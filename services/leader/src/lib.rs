//! # teleop-leader: the services of the operator's site
//!
//! Owns what the leader does with its devices (the devices themselves are
//! `teleop-virtuose`'s):
//!
//! - the operator mapping ([`operator`], [`mapping`], [`calibration`]): the Virtuose's pose
//!   to the follower's target hand pose at 500 Hz (clutch, scaling, calibrated frames, the
//!   workspace box) and the glove angles to finger commands through the operator's
//!   calibration, with enable from the dead-man and hold on anything untrustworthy;
//! - the haptic rendering ([`haptics`], [`render`]): finger forces from the follower's
//!   fingertip forces, the virtual fixture, the glove's weight compensation, time-domain
//!   passivity per channel ([`passivity`]), and the fade-out of feedback when the link
//!   degrades ([`link`]).
//!
//! It must never render a force that the follower's stale or delayed data would make active
//! (that is what the passivity observers and the fade are for), never let the follower's
//! target leave the workspace box, and never enable the follower without the dead-man.

// Per-finger × per-axis loops index several parallel arrays at once; indices read clearer
// there than zipped iterators.
#![allow(clippy::needless_range_loop)]

pub mod calibration;
pub mod config;
pub mod haptics;
pub mod link;
pub mod mapping;
pub mod operator;
pub mod passivity;
pub mod render;
pub mod shared;

pub use config::{HapticsConfig, OperatorConfig};
pub use haptics::HapticsService;
pub use operator::OperatorService;
pub use shared::LeaderShared;

/// The operator and haptics services of one site, sharing their mapping.
pub fn leader_services(
    operator: OperatorConfig,
    haptics: HapticsConfig,
    monitor: Option<teleop_bus::monitor::MonitorHandle>,
) -> Result<(OperatorService, HapticsService), String> {
    let shared = LeaderShared::new(mapping::OperatorMapping::new(operator.mapping.clone())?);
    Ok((OperatorService::new(operator, shared.clone(), monitor.clone()), HapticsService::new(haptics, shared, monitor)))
}
