//! # teleop-experiment: the paper's blind pick-and-place trial
//!
//! What it owns: the scoring of a trial from the twin's ground truth ([`scoring`]: position
//! error d, orientation error α modulo the box's symmetry, completion time, failure), the
//! trial protocol ([`protocol`]: phase 1 exploration of the red hemisphere, the 20 s green
//! refinement countdown, the 2 min blue pick-and-place countdown, scoring, scene reset), the
//! schedules of the paper's experiment ([`schedule`]) and the trials file written in the
//! schema of `teleop-analysis` ([`trials_csv`]).
//!
//! Two operators play the human's part: [`scripted_operator`], a sighted reference that plans
//! from the twin's ground truth (what `teleop demo` and `teleop experiment` still run), and
//! [`blind_operator`], the autopilot on the follower's own perception path (taxels, contact
//! detector, GP mesh; `--operator blind`); it completes some trials, not yet the paper's share
//! (its test says what fails).
//!
//! What it must never do: let the truth reach the operator. The ground truth is read on the
//! follower site only, by the scorer; the operator's side gets phases, timers and the target
//! marker (what the paper's VR scene shows) and nothing about where the object really is.

pub mod blind_operator;
pub mod error;
/// The mesh pose estimate lives with the blind operator that uses it; re-exported for callers of this crate.
pub use teleop_autopilot::mesh_pose;
pub mod protocol;
pub mod runner;
pub mod schedule;
pub mod scoring;
pub mod scripted_operator;
pub mod service;
pub mod trials_csv;
pub mod twin_trial;

pub use error::ExperimentError;
pub use schedule::{Schedule, ScheduledTrial};
pub use scoring::{Failure, PlacedState, Score, ScoringConfig};
