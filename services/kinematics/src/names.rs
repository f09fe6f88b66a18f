//! Names of the joints and frames of `urdf/ur5_allegro.urdf` that other services rely on.
//! Changing one is a contract change: the twin, the VR view and the contact detector look
//! frames up by these names.

/// The arm joints, in joint-vector order (positions 0–5 of the assembly's `q`).
pub const ARM_JOINTS: [&str; 6] =
    ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"];

/// The hand joints, in the hand's order 4 · finger + joint (positions 6–21 of the assembly's `q`).
pub const HAND_JOINTS: [&str; 16] = [
    "index_joint_0",
    "index_joint_1",
    "index_joint_2",
    "index_joint_3",
    "middle_joint_0",
    "middle_joint_1",
    "middle_joint_2",
    "middle_joint_3",
    "ring_joint_0",
    "ring_joint_1",
    "ring_joint_2",
    "ring_joint_3",
    "thumb_joint_0",
    "thumb_joint_1",
    "thumb_joint_2",
    "thumb_joint_3",
];

/// Root of every model (REP 103, on the table top).
pub const BASE_LINK: &str = "base_link";
/// The UR controller's base frame (base_link turned by π about z), in which RTDE reports
/// the TCP pose.
pub const CONTROLLER_BASE: &str = "base";
/// The tool flange.
pub const TOOL0: &str = "tool0";
/// The hand's wrist face, on the flange adapter.
pub const HAND_ROOT: &str = "hand_root";
/// The palm (knuckle plane; z towards the fingers, x out of the palm).
pub const PALM: &str = "palm";
/// The centre of the palm's front face, palm axes: the default IK target frame.
pub const HAND_TCP: &str = "hand_tcp";
/// Finger names, in the hand's order.
pub const FINGERS: [&str; 4] = crate::urdf_gen::FINGERS;
/// Fingertip frames (centre of each fingertip's hemisphere), in the hand's order.
pub const FINGERTIPS: [&str; 4] = ["index_tip", "middle_tip", "ring_tip", "thumb_tip"];

/// Name of taxel `k` of finger `finger` (0 index … 3 thumb): `"<finger>_taxel_<k>"`, with
/// `k = row · cols + col` of the layout. Returns `None` for a finger index above 3.
#[must_use]
pub fn taxel_frame(finger: usize, k: usize) -> Option<String> {
    FINGERS.get(finger).map(|f| format!("{f}_taxel_{k}"))
}
