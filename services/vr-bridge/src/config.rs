//! Configuration of the bridge (the `[leader.vr]` section of the service config). Every field
//! has a default: an empty section serves plain HTTP on 127.0.0.1:8090, for a headset on USB
//! (`adb reverse`) or a desktop browser, with controller input off.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VrBridgeConfig {
    /// Plain HTTP address. Browsers treat `localhost` as a secure context, so WebXR works over
    /// it; keep it on loopback and use `https` for the LAN.
    pub listen: String,
    /// HTTPS for a headset on the LAN; off when absent.
    pub https: Option<HttpsConfig>,
    /// The robot's URDF (arm + hand). A relative path is looked up from the working directory,
    /// then from the source tree's root.
    pub urdf: PathBuf,
    /// URDF joint names fed by `ArmState.joint_positions_rad`, in its order.
    pub arm_joints: Vec<String>,
    /// URDF joint names fed by `HandState.joint_positions_rad` (Allegro order 4·finger + joint).
    pub hand_joints: Vec<String>,
    /// Arm and hand states are forwarded at most this often (the headset draws at 72–90 Hz).
    pub state_rate_hz: f64,
    /// Meshes with more triangles are refused (and counted).
    pub max_mesh_triangles: usize,
    /// Largest message a page may send; larger ones close that page's connection.
    pub max_client_message_bytes: usize,
    /// A page that sends this many invalid frames is disconnected.
    pub max_bad_frames_per_client: u64,
    pub max_clients: usize,
    /// Arm and hand states older than this are reported stale on the panel.
    pub stale_after_ms: u64,
    pub scene: SceneConfig,
    pub controller: ControllerConfig,
}

impl Default for VrBridgeConfig {
    fn default() -> Self {
        Self {
            listen: "127.0.0.1:8090".into(),
            https: None,
            urdf: PathBuf::from("urdf/ur5_allegro.urdf"),
            arm_joints: [
                "shoulder_pan_joint",
                "shoulder_lift_joint",
                "elbow_joint",
                "wrist_1_joint",
                "wrist_2_joint",
                "wrist_3_joint",
            ]
            .map(String::from)
            .to_vec(),
            hand_joints: ["index", "middle", "ring", "thumb"]
                .iter()
                .flat_map(|f| (0..4).map(move |j| format!("{f}_joint_{j}")))
                .collect(),
            state_rate_hz: 90.0,
            max_mesh_triangles: 200_000,
            max_client_message_bytes: 1024,
            max_bad_frames_per_client: 100,
            max_clients: 8,
            stale_after_ms: 500,
            scene: SceneConfig::default(),
            controller: ControllerConfig::default(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct HttpsConfig {
    /// e.g. `0.0.0.0:8443` to reach it from the headset on the LAN.
    pub listen: String,
    /// PEM certificate chain and key. When both are absent, a self-signed pair is generated
    /// in `self_signed_dir` (once; reused after, so the headset's exception stays valid).
    pub cert: Option<PathBuf>,
    pub key: Option<PathBuf>,
    pub self_signed_dir: PathBuf,
    /// Names and addresses the certificate is for, besides `localhost` and 127.0.0.1: the
    /// host's LAN address or name as typed in the headset.
    pub hostnames: Vec<String>,
}

impl Default for HttpsConfig {
    fn default() -> Self {
        Self {
            listen: "0.0.0.0:8443".into(),
            cert: None,
            key: None,
            self_signed_dir: PathBuf::from("runs/vr-tls"),
            hostnames: Vec::new(),
        }
    }
}

/// What the page draws besides the live streams. Positions in the robot's base frame (m).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneConfig {
    /// Where the operator's eyes are: near the robot's shoulder, so that the arm on screen
    /// lines up with the operator's own arm (the paper's viewpoint).
    pub eye_m: [f64; 3],
    /// The point the view is centred on (the workspace on the table).
    pub look_at_m: [f64; 3],
    /// Height of the table top.
    pub table_height_m: f64,
    pub table_center_m: [f64; 2],
    pub table_size_m: [f64; 2],
    pub robot_opacity: f64,
    /// Prior hemisphere shown until the trial or the GP says where it is.
    pub default_prior_center_m: [f64; 3],
    pub default_prior_radius_m: f64,
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            eye_m: [-0.35, 0.2, 0.6],
            look_at_m: [0.5, 0.0, 0.0],
            table_height_m: 0.0,
            table_center_m: [0.45, 0.0],
            table_size_m: [1.2, 1.4],
            robot_opacity: 0.45,
            default_prior_center_m: [0.55, 0.0, 0.0],
            default_prior_radius_m: 0.12,
        }
    }
}

/// The Quest controllers as a leader device (for people without a Virtuose).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControllerConfig {
    /// Off by default: only one leader device may command the arm.
    pub enabled: bool,
    /// Rate of the arm and hand command streams while a page is the controller.
    pub command_rate_hz: f64,
    /// Input older than this holds the arm (the headset stopped sending).
    pub input_timeout_ms: u64,
    /// Hand displacement per controller displacement.
    pub position_scale: f64,
    /// A controller jump larger than this between two samples is a tracking glitch: the
    /// clutch releases and the sample is counted as rejected.
    pub max_step_m: f64,
    /// Frame (URDF link) of the commanded pose. The clutch anchors on its pose in the URDF's
    /// root frame, computed from the arm's reported joint positions.
    pub command_frame: String,
    /// Controller positions outside this box (base frame) are rejected.
    pub input_box_min_m: [f64; 3],
    pub input_box_max_m: [f64; 3],
    /// Hand joint targets at trigger 0 and 1 (Allegro order).
    pub hand_open_rad: [f64; 16],
    pub hand_closed_rad: [f64; 16],
    /// Finger force giving full vibration.
    pub vibration_full_scale_n: f64,
}

impl Default for ControllerConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            command_rate_hz: 250.0,
            input_timeout_ms: 150,
            position_scale: 1.0,
            max_step_m: 0.08,
            command_frame: "hand_tcp".into(),
            input_box_min_m: [-1.5, -1.5, -0.5],
            input_box_max_m: [1.5, 1.5, 2.0],
            hand_open_rad: [0.0; 16],
            // A power grasp inside the Allegro v4 limits: fingers flex, the thumb opposes.
            hand_closed_rad: [
                0.0, 1.2, 1.2, 1.0, //
                0.0, 1.2, 1.2, 1.0, //
                0.0, 1.2, 1.2, 1.0, //
                1.3, 0.6, 0.9, 1.0,
            ],
            vibration_full_scale_n: 10.0,
        }
    }
}

impl VrBridgeConfig {
    /// Checks what serde cannot.
    pub fn validate(&self) -> Result<(), String> {
        let positive = |v: f64, what: &str| {
            if v.is_finite() && v > 0.0 { Ok(()) } else { Err(format!("{what} must be > 0 (got {v})")) }
        };
        positive(self.state_rate_hz, "state_rate_hz")?;
        positive(self.controller.command_rate_hz, "controller.command_rate_hz")?;
        positive(self.controller.position_scale, "controller.position_scale")?;
        positive(self.controller.max_step_m, "controller.max_step_m")?;
        positive(self.controller.vibration_full_scale_n, "controller.vibration_full_scale_n")?;
        if self.max_client_message_bytes < 64 {
            return Err("max_client_message_bytes must be at least 64".into());
        }
        if (0..3).any(|i| self.controller.input_box_min_m[i] >= self.controller.input_box_max_m[i]) {
            return Err("controller.input_box_min_m must be below input_box_max_m".into());
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn empty_section_is_valid_and_safe() {
        let c: VrBridgeConfig = toml::from_str("").expect("parses");
        assert!(!c.controller.enabled, "controller input is off by default");
        assert!(c.https.is_none());
        c.validate().expect("valid");
    }

    #[test]
    fn unknown_keys_and_bad_values_are_errors() {
        assert!(toml::from_str::<VrBridgeConfig>("lisen = 'x'").is_err());
        let c: VrBridgeConfig = toml::from_str("state_rate_hz = 0.0").expect("parses");
        assert!(c.validate().is_err());
        let c: VrBridgeConfig =
            toml::from_str("[https]\nhostnames = ['192.168.1.20']\n[controller]\nenabled = true").expect("parses");
        assert_eq!(c.https.expect("https").listen, "0.0.0.0:8443");
        assert!(c.controller.enabled);
    }
}
