//! What the haptics service renders, as pure step functions: the finger-force pipeline
//! (gain, clamp, low-pass, rate limit, fade, passivity damper) and the Virtuose's wrench
//! (virtual fixture walls of the workspace box, constant weight compensation of the glove).

use nalgebra::Vector3;

use crate::passivity::ForcePort;

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FingerRenderConfig {
    /// Rendered newtons per newton of fingertip normal force.
    pub gain: f64,
    pub limit_n: f64,
    /// Cut-off of the first-order low-pass (Hz); 0 disables it.
    pub lowpass_hz: f64,
    /// Largest change of the rendered force (N/s); 0 disables the limit.
    pub rate_limit_n_s: f64,
    /// Converts the finger-pitch rate (rad/s) to the fingertip speed (m/s) that the passivity
    /// observer multiplies with the force: the lever of the glove's finger.
    pub lever_m: f64,
    /// Time-domain passivity on each finger channel.
    pub passivity: bool,
    /// Largest damping the passivity controller may add (N·s/m). The damper only ever moves
    /// the force toward zero (never beyond the wanted force), so it needs no bound for the
    /// device's sake; a finite bound trades strict passivity for smoothness.
    pub max_damping_n_s_m: f64,
    /// Fingertip speeds below this are encoder noise, not motion (m/s): without it, noise
    /// alone would look like energy leaving the channel and switch the damper on and off.
    pub velocity_deadband_m_s: f64,
    /// Time constant of the fingertip-speed estimate (s): the glove is sampled every other
    /// device cycle, and the filter turns the alternating zero / double differences into a speed.
    pub velocity_filter_s: f64,
}

impl Default for FingerRenderConfig {
    fn default() -> Self {
        Self {
            gain: 1.0,
            limit_n: 10.0,
            lowpass_hz: 40.0,
            rate_limit_n_s: 400.0,
            lever_m: 0.05,
            passivity: true,
            max_damping_n_s_m: 1.0e9,
            velocity_deadband_m_s: 0.003,
            velocity_filter_s: 0.004,
        }
    }
}

/// One finger channel.
#[derive(Debug, Clone, Copy)]
pub struct FingerChannel {
    filtered_n: f64,
    pub port: ForcePort,
    last_pitch: Option<f64>,
    velocity_m_s: f64,
}

impl FingerChannel {
    #[must_use]
    pub fn new(cfg: &FingerRenderConfig) -> Self {
        Self { filtered_n: 0.0, port: ForcePort::new(cfg.max_damping_n_s_m), last_pitch: None, velocity_m_s: 0.0 }
    }

    /// Closing speed of the fingertip (m/s), from the finger pitch sampled every `dt_s`.
    pub fn observe_pitch(&mut self, pitch_rad: f64, dt_s: f64, cfg: &FingerRenderConfig) -> f64 {
        if let Some(prev) = self.last_pitch
            && dt_s > 0.0
        {
            let raw = (pitch_rad - prev) / dt_s * cfg.lever_m;
            let alpha = (dt_s / (cfg.velocity_filter_s.max(0.0) + dt_s)).min(1.0);
            self.velocity_m_s += alpha * (raw - self.velocity_m_s);
        }
        self.last_pitch = Some(pitch_rad);
        self.velocity_m_s
    }

    /// One step: the fingertip force wanted (N, ≥ 0), the fade gain, `dt_s`; returns the force
    /// to render.
    pub fn step(&mut self, wanted_n: f64, fade: f64, dt_s: f64, cfg: &FingerRenderConfig) -> f64 {
        let target = if wanted_n.is_finite() { (cfg.gain * wanted_n).clamp(0.0, cfg.limit_n) } else { 0.0 };
        let mut next = if cfg.lowpass_hz > 0.0 {
            let tau = 1.0 / (std::f64::consts::TAU * cfg.lowpass_hz);
            self.filtered_n + dt_s / (tau + dt_s) * (target - self.filtered_n)
        } else {
            target
        };
        if cfg.rate_limit_n_s > 0.0 {
            let max_step = cfg.rate_limit_n_s * dt_s;
            next = self.filtered_n + (next - self.filtered_n).clamp(-max_step, max_step);
        }
        self.filtered_n = next;
        let faded = next * fade.clamp(0.0, 1.0);
        let v = if self.velocity_m_s.abs() < cfg.velocity_deadband_m_s { 0.0 } else { self.velocity_m_s };
        if cfg.passivity {
            self.port.filter(faded, v, dt_s)
        } else {
            self.port.energy.add(faded * v, dt_s);
            faded
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArmRenderConfig {
    /// Spring and damper of the workspace walls (per leader metre past the wall).
    pub fixture_stiffness_n_m: f64,
    pub fixture_damping_n_s_m: f64,
    /// Constant force that carries the glove's weight (N, device base frame) and torque (N·m).
    pub weight_compensation_n: [f64; 3],
    pub weight_compensation_nm: [f64; 3],
}

impl Default for ArmRenderConfig {
    fn default() -> Self {
        Self {
            fixture_stiffness_n_m: 400.0,
            fixture_damping_n_s_m: 4.0,
            // HGlove ≈ 0.35 kg (unconfirmed: a configuration value), carried upward.
            weight_compensation_n: [0.0, 0.0, 0.35 * 9.81],
            weight_compensation_nm: [0.0, 0.0, 0.0],
        }
    }
}

/// The wall force for a leader penetration `penetration_m` (leader frame) at velocity
/// `velocity_m_s`: a spring along the penetration, and a damper on the speed into the wall
/// (never pulling the handle into it).
#[must_use]
pub fn fixture_force(penetration_m: &Vector3<f64>, velocity_m_s: &Vector3<f64>, cfg: &ArmRenderConfig) -> Vector3<f64> {
    let depth = penetration_m.norm();
    if depth <= 0.0 || !depth.is_finite() {
        return Vector3::zeros();
    }
    let n = penetration_m / depth;
    let speed_in = velocity_m_s.dot(&n);
    let magnitude = (cfg.fixture_stiffness_n_m * depth + cfg.fixture_damping_n_s_m * speed_in).max(0.0);
    -n * magnitude
}

/// The Virtuose's wrench: fixture plus weight compensation.
#[must_use]
pub fn arm_wrench(penetration_m: &Vector3<f64>, velocity_m_s: &Vector3<f64>, cfg: &ArmRenderConfig) -> [f64; 6] {
    let f = fixture_force(penetration_m, velocity_m_s, cfg) + Vector3::from(cfg.weight_compensation_n);
    let t = cfg.weight_compensation_nm;
    [f.x, f.y, f.z, t[0], t[1], t[2]]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fixture_is_a_spring_damper_that_never_pulls() {
        let cfg = ArmRenderConfig::default();
        let f = fixture_force(&Vector3::new(0.02, 0.0, 0.0), &Vector3::zeros(), &cfg);
        assert!((f - Vector3::new(-8.0, 0.0, 0.0)).norm() < 1e-12);
        let f = fixture_force(&Vector3::new(0.001, 0.0, 0.0), &Vector3::new(-1.0, 0.0, 0.0), &cfg);
        assert_eq!(f, Vector3::zeros(), "fast retreat: no attraction");
        assert_eq!(fixture_force(&Vector3::zeros(), &Vector3::new(1.0, 0.0, 0.0), &cfg), Vector3::zeros());
    }

    #[test]
    fn finger_pipeline_filters_clamps_and_fades() {
        let cfg = FingerRenderConfig { passivity: false, ..FingerRenderConfig::default() };
        let mut ch = FingerChannel::new(&cfg);
        let first = ch.step(50.0, 1.0, 0.001, &cfg);
        assert!(first <= 0.4 + 1e-12, "rate limited: {first}");
        let mut out = 0.0;
        for _ in 0..2000 {
            out = ch.step(50.0, 1.0, 0.001, &cfg);
        }
        assert!((out - 10.0).abs() < 1e-6, "clamped at the limit: {out}");
        assert!((ch.step(50.0, 0.5, 0.001, &cfg) - 5.0).abs() < 1e-6);
        assert!(ch.step(f64::NAN, 1.0, 0.001, &cfg) >= 0.0);
    }
}
