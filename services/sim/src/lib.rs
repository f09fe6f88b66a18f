//! The digital twin of the follower site: the paper's scene (table, start base with its raised
//! edge, the 0.30 kg cardboard box in configuration O1, O2 or O3, the target marker), the UR5 +
//! Allegro robot from `urdf/`, and the tactile fingertips, in a rapier3d world stepped at 1 kHz.
//!
//! What it owns: the physics ([`world::Twin`]), the UR-controller emulation of the arm
//! ([`arm_controller`]), the hand's joint dynamics ([`robot`]), the tactile sensor model
//! ([`tactile`]), the real-time stepping thread ([`runner`]) and the ground-truth publisher
//! ([`ground_truth`]). Device protocols (RTDE, Allegro CAN, the tactile stream) are built on
//! top of [`world::Twin`]'s API by other crates; this crate speaks no wire protocol itself.
//!
//! What it must never do: read the wall clock inside the physics (runs are reproducible from
//! the seed and the commands), let a bad command reach the physics (it is refused with a typed
//! error and counted), or publish the ground truth anywhere but the follower site.

pub mod allegro_can;
pub mod arm_controller;
pub mod bench;
pub mod chain;
pub mod error;
pub mod ground_truth;
pub mod math;
pub mod robot;
pub mod runner;
pub mod scene;
pub mod scripted;
pub mod tactile;
pub mod ur_controller;
pub mod world;
pub mod xela;

pub use arm_controller::{ARM_DOF, ArmControllerConfig, ServoFilter, StopReason};
pub use error::SimError;
pub use robot::{HAND_DOF, HandDynamicsConfig, RobotConfig};
pub use scene::{ObjectConfig, SceneLayout};
pub use tactile::{TactileConfig, TactileSample, TaxelLayoutKind};
pub use world::{ArmState, GroundTruth, HandState, Twin, TwinConfig};
