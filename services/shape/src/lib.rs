//! # teleop-shape: the GP shape estimate of a touched object
//!
//! Turns tactile contact points into a triangle mesh of the object's surface coloured by the
//! estimate's uncertainty, as in the paper's VR view: a Gaussian-process implicit surface
//! (signed distance, thin-plate covariance normalised to k(0) = 1, spherical prior mean,
//! equations (1) and (2)), sampled on a grid only where the surface can be ([`narrowband`]),
//! meshed by marching cubes with outward normals ([`mc`]), with the posterior variance at
//! every vertex ([`variance`]).
//!
//! Owns: the GP and its incremental Cholesky factor ([`gp`]), the exact variance's
//! forward-substitution kernel ([`forward`]), the fast mean evaluator
//! ([`eval`]), surface extraction, meshes and their checks ([`mesh`]), the PLY writer
//! ([`ply`]), the contacts CSV reader ([`contacts_csv`]) and the paper's box scene with the
//! Chamfer metric used by tests and benchmarks ([`scene`]).
//!
//! Must never: do I/O other than the explicit file helpers, know about the bus or the wire
//! format, or panic on caller input (bad input is a [`ShapeError`]). Linear algebra is f64
//! throughout: the posterior variance near a contact is ~1e-5 of k(0) and is the difference
//! of two numbers close to 1, beyond what f32 can resolve.

pub mod bench;
pub mod contacts_csv;
pub mod error;
pub mod estimator;
pub mod eval;
pub mod forward;
pub mod gp;
pub mod grid;
pub mod kernel;
pub mod mc;
pub mod mesh;
pub mod narrowband;
pub mod ply;
pub mod prior;
pub mod scene;
pub mod variance;

pub use error::ShapeError;
pub use estimator::{Reconstruction, Sampling, ShapeEstimator, StageTimes, reconstruct};
pub use gp::{AddOutcome, AddReport, CapPolicy, GpConfig, GpSurface};
pub use grid::{Bounds3, GridSpec};
pub use mesh::{Mesh, Topology};
pub use prior::SpherePrior;
pub use variance::{ColourMap, VarianceMode};
