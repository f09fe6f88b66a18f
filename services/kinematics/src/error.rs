//! The crate's typed errors: loading a model, evaluating it, solving IK.

/// Why a URDF could not become a [`Model`](crate::Model). Every variant names the file (as
/// given to the loader), the element and the problem.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    #[error("{file}: cannot read: {source}")]
    Io {
        file: String,
        #[source]
        source: std::io::Error,
    },
    #[error("{file}: not a valid URDF document: {message}")]
    Parse { file: String, message: String },
    #[error("{file}: the robot has no links")]
    NoLinks { file: String },
    #[error("{file}: link '{name}' is defined more than once")]
    DuplicateLink { file: String, name: String },
    #[error("{file}: joint '{name}' is defined more than once")]
    DuplicateJoint { file: String, name: String },
    #[error("{file}: joint '{joint}': its {role} link '{link}' is not defined")]
    MissingLink { file: String, joint: String, role: &'static str, link: String },
    #[error("{file}: joint '{joint}': mimics joint '{target}', which is not defined")]
    MissingJoint { file: String, joint: String, target: String },
    #[error("{file}: kinematic loop: {detail} (a URDF must be a tree)")]
    Loop { file: String, detail: String, joints: Vec<String> },
    #[error(
        "{file}: link '{link}' is not connected to the tree rooted at '{root}': no joint links it (a missing joint)"
    )]
    Disconnected { file: String, link: String, root: String },
    #[error("{file}: {element}: value {value} is not finite")]
    NonFinite { file: String, element: String, value: f64 },
    #[error("{file}: joint '{joint}': lower limit {lower} is above upper limit {upper}")]
    ReversedLimits { file: String, joint: String, lower: f64, upper: f64 },
    #[error("{file}: joint '{joint}': lower and upper limits are both {value} (is <limit> missing?)")]
    EmptyLimits { file: String, joint: String, value: f64 },
    #[error("{file}: joint '{joint}': {what} is negative ({value})")]
    NegativeLimit { file: String, joint: String, what: &'static str, value: f64 },
    #[error("{file}: joint '{joint}': axis has zero length")]
    ZeroAxis { file: String, joint: String },
    #[error("{file}: joint '{joint}': {what} is not supported")]
    Unsupported { file: String, joint: String, what: String },
    #[error("{file}: link '{link}': {element}: {problem}")]
    InvalidGeometry { file: String, link: String, element: &'static str, problem: String },
    #[error("{file}: link '{link}': inertial: {problem}")]
    InvalidInertial { file: String, link: String, problem: String },
}

/// Why a model could not be evaluated for the given input.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[non_exhaustive]
pub enum KinematicsError {
    #[error("expected {expected} joint values, got {got}")]
    WrongJointCount { expected: usize, got: usize },
    #[error("joint {index} ('{name}') value {value} is not finite")]
    NonFiniteJoint { index: usize, name: String, value: f64 },
    #[error("no link or frame named '{0}'")]
    UnknownFrame(String),
    #[error("no joint named '{0}'")]
    UnknownJoint(String),
    #[error("joint '{0}' is fixed: it has no value")]
    FixedJoint(String),
    #[error("output buffer has {got} columns/slots, the model needs {expected}")]
    WrongBufferSize { expected: usize, got: usize },
}
