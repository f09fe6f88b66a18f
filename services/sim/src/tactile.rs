//! The tactile fingertips: per fingertip a layout of 3-axis taxels, and the sensor model that
//! turns the contact forces near each taxel into raw counts (rest offset + gain × force +
//! slow drift + noise, quantised and saturated), sampled at the sensor's own rate.
//!
//! Two presets: the paper's fingertips (4 MLX90393 Hall-effect chips, signed 16-bit raw
//! values around a per-chip offset) and a uSkin-like 4 × 4 patch (unsigned 16-bit, ≈ 32000
//! at rest). The model only sees forces; it never reads the physics world itself, so the
//! world decides what a contact is and this module decides what the sensor makes of it.

use nalgebra::{Isometry3, Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Which taxel layout the fingertips carry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TaxelLayoutKind {
    /// Four taxels per fingertip, like the paper's four MLX90393 chips.
    Paper4,
    /// A 4 × 4 patch, like a uSkin uSPa44.
    Uskin4x4,
}

impl TaxelLayoutKind {
    #[must_use]
    pub fn taxels_per_fingertip(self) -> usize {
        match self {
            TaxelLayoutKind::Paper4 => 4,
            TaxelLayoutKind::Uskin4x4 => 16,
        }
    }
}

/// The sensor model. Counts are raw sensor units; forces in N.
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TactileConfig {
    pub layout: TaxelLayoutKind,
    /// Rate at which the sensor produces readings (forces are averaged in between).
    pub sample_rate_hz: f64,
    /// Nominal rest reading per axis (x, y shear; z normal).
    pub rest_counts: [f64; 3],
    /// Per-taxel, per-axis spread of the rest reading around the nominal (uniform ±, seeded).
    pub rest_spread_counts: f64,
    /// Counts per newton on the taxel's x, y (shear) and z (pressing) axes.
    pub gain_counts_per_n: [f64; 3],
    /// Standard deviation of the white noise of one reading.
    pub noise_counts: f64,
    /// Stationary standard deviation and time constant of the slow drift (Ornstein–Uhlenbeck).
    pub drift_counts: f64,
    pub drift_time_constant_s: f64,
    /// The converter's range: readings saturate here.
    pub min_counts: i32,
    pub max_counts: i32,
    /// How far a contact spreads over the skin (Gaussian σ of the taxel weight).
    pub spread_m: f64,
    /// Distance between neighbouring taxels of a generated layout.
    pub pitch_m: f64,
}

impl TactileConfig {
    /// The paper's fingertips: four MLX90393 per tip, signed 16-bit raw values.
    #[must_use]
    pub fn paper() -> Self {
        Self {
            layout: TaxelLayoutKind::Paper4,
            sample_rate_hz: 100.0,
            rest_counts: [0.0, 0.0, 0.0],
            rest_spread_counts: 1500.0,
            gain_counts_per_n: [150.0, 150.0, 300.0],
            noise_counts: 4.0,
            drift_counts: 6.0,
            drift_time_constant_s: 120.0,
            min_counts: i32::from(i16::MIN),
            max_counts: i32::from(i16::MAX),
            spread_m: 0.008,
            pitch_m: 0.009,
        }
    }

    /// A uSkin-like 4 × 4 patch per fingertip: unsigned 16-bit, ≈ 32000 at rest.
    #[must_use]
    pub fn uskin() -> Self {
        Self {
            layout: TaxelLayoutKind::Uskin4x4,
            sample_rate_hz: 100.0,
            rest_counts: [32000.0, 32000.0, 32000.0],
            rest_spread_counts: 400.0,
            gain_counts_per_n: [800.0, 800.0, 1600.0],
            noise_counts: 6.0,
            drift_counts: 10.0,
            drift_time_constant_s: 120.0,
            min_counts: 0,
            max_counts: i32::from(u16::MAX),
            spread_m: 0.004,
            pitch_m: 0.0045,
        }
    }
}

impl Default for TactileConfig {
    fn default() -> Self {
        Self::paper()
    }
}

/// One contact on a fingertip, in the fingertip link's frame: where, and the force the object
/// exerts on the fingertip.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TipContact {
    pub point_m: Point3<f64>,
    pub force_n: Vector3<f64>,
}

/// Taxel frames of one fingertip (in the fingertip link's frame): z is the skin's outward
/// normal at the taxel.
#[derive(Debug, Clone)]
pub struct FingertipLayout {
    pub name: String,
    pub taxels: Vec<Isometry3<f64>>,
}

impl FingertipLayout {
    /// A grid of `rows × cols` taxels on a pad centred at `pad` (z outward), `pitch_m` apart,
    /// bent around `pad`'s x axis on a cylinder of radius `curvature_radius_m` (a fingertip's
    /// rounded skin).
    #[must_use]
    pub fn grid(
        name: &str,
        pad: &Isometry3<f64>,
        rows: usize,
        cols: usize,
        pitch_m: f64,
        curvature_radius_m: f64,
    ) -> Self {
        let mut taxels = Vec::with_capacity(rows * cols);
        for r in 0..rows {
            for c in 0..cols {
                let u = (r as f64 - 0.5 * (rows as f64 - 1.0)) * pitch_m;
                let v = (c as f64 - 0.5 * (cols as f64 - 1.0)) * pitch_m;
                // Arc length u along the pad's y, wrapped on the cylinder.
                let angle = u / curvature_radius_m;
                let local = Isometry3::new(
                    Vector3::new(v, curvature_radius_m * angle.sin(), curvature_radius_m * (angle.cos() - 1.0)),
                    Vector3::new(-angle, 0.0, 0.0),
                );
                taxels.push(pad * local);
            }
        }
        Self { name: name.to_owned(), taxels }
    }
}

/// One reading of one fingertip: raw (x, y, z) counts per taxel, and the sim time of sampling.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FingertipReading {
    pub name: String,
    pub raw: Vec<[i32; 3]>,
}

/// One reading of every fingertip.
#[derive(Debug, Clone, PartialEq)]
pub struct TactileSample {
    /// Simulated time of the sample, s.
    pub time_s: f64,
    /// Counter of samples since the reset (0 before the first one).
    pub index: u64,
    pub fingertips: Vec<FingertipReading>,
}

struct TaxelState {
    frame: Isometry3<f64>,
    rest: [f64; 3],
    drift: [f64; 3],
    /// Force accumulated since the last sample (taxel frame), and the count of steps.
    accumulated: Vector3<f64>,
}

/// The sensors of every fingertip, with their rest offsets, drift and noise generator.
pub struct TactileArray {
    config: TactileConfig,
    tips: Vec<(String, Vec<TaxelState>)>,
    rng: ChaCha8Rng,
    accumulated_steps: u32,
    next_sample_s: f64,
    sample: TactileSample,
}

impl std::fmt::Debug for TactileArray {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TactileArray").field("layout", &self.config.layout).field("tips", &self.tips.len()).finish()
    }
}

/// A standard normal sample (Box–Muller): the only distribution the model needs.
fn gaussian(rng: &mut ChaCha8Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(f64::MIN_POSITIVE);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl TactileArray {
    #[must_use]
    pub fn new(config: TactileConfig, layouts: &[FingertipLayout], seed: u64) -> Self {
        let mut a = Self {
            config,
            tips: Vec::new(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            accumulated_steps: 0,
            next_sample_s: 0.0,
            sample: TactileSample { time_s: 0.0, index: 0, fingertips: Vec::new() },
        };
        a.tips = layouts
            .iter()
            .map(|l| {
                (
                    l.name.clone(),
                    l.taxels
                        .iter()
                        .map(|f| TaxelState {
                            frame: *f,
                            rest: [0.0; 3],
                            drift: [0.0; 3],
                            accumulated: Vector3::zeros(),
                        })
                        .collect(),
                )
            })
            .collect();
        a.reset(seed);
        a
    }

    /// New rest offsets and drift state from `seed`; the first sample comes at t = 0.
    pub fn reset(&mut self, seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(seed ^ 0x7461_6374_696c_6531);
        let spread = self.config.rest_spread_counts;
        let drift0 = self.config.drift_counts;
        for (_, taxels) in &mut self.tips {
            for t in taxels.iter_mut() {
                for axis in 0..3 {
                    t.rest[axis] = self.config.rest_counts[axis] + spread * (2.0 * self.rng.random::<f64>() - 1.0);
                    t.drift[axis] = drift0 * gaussian(&mut self.rng);
                }
                t.accumulated = Vector3::zeros();
            }
        }
        self.accumulated_steps = 0;
        self.next_sample_s = 0.0;
        self.sample = TactileSample {
            time_s: 0.0,
            index: 0,
            fingertips: self
                .tips
                .iter()
                .map(|(name, taxels)| FingertipReading { name: name.clone(), raw: vec![[0; 3]; taxels.len()] })
                .collect(),
        };
        self.write_sample(0.0);
    }

    #[must_use]
    pub fn config(&self) -> &TactileConfig {
        &self.config
    }

    #[must_use]
    pub fn fingertip_names(&self) -> Vec<&str> {
        self.tips.iter().map(|(n, _)| n.as_str()).collect()
    }

    /// The taxel frames of fingertip `tip` (in its link frame).
    #[must_use]
    pub fn taxel_frames(&self, tip: usize) -> Vec<Isometry3<f64>> {
        self.tips.get(tip).map(|(_, t)| t.iter().map(|s| s.frame).collect()).unwrap_or_default()
    }

    /// Adds one physics step's contacts of fingertip `tip`.
    pub fn add_contacts(&mut self, tip: usize, contacts: &[TipContact]) {
        let Some((_, taxels)) = self.tips.get_mut(tip) else {
            return;
        };
        let two_sigma2 = 2.0 * self.config.spread_m * self.config.spread_m;
        for c in contacts {
            for t in taxels.iter_mut() {
                let local_p = t.frame.inverse_transform_point(&c.point_m);
                let weight = (-local_p.coords.norm_squared() / two_sigma2).exp();
                if weight < 1e-6 {
                    continue;
                }
                // The reaction seen by the skin: pressing in gives +z.
                let f = t.frame.inverse_transform_vector(&c.force_n);
                t.accumulated += weight * Vector3::new(f.x, f.y, (-f.z).max(0.0));
            }
        }
    }

    /// The part of `contacts` that presses on the sensorised skin of fingertip `tip`: the
    /// normal force (into the skin) of each contact that lands within one spread σ of a taxel,
    /// along that taxel's normal, N. Contacts elsewhere on the link (its back, the phalanx
    /// below the pad) are real contacts the sensor barely sees; this is the force the sensor is
    /// expected to report, which tests compare the readings against.
    #[must_use]
    pub fn skin_force_n(&self, tip: usize, contacts: &[TipContact]) -> f64 {
        let Some((_, taxels)) = self.tips.get(tip) else {
            return 0.0;
        };
        let reach2 = self.config.spread_m * self.config.spread_m;
        let mut total = 0.0;
        for c in contacts {
            let nearest = taxels
                .iter()
                .map(|t| (t.frame.inverse_transform_point(&c.point_m).coords.norm_squared(), t))
                .min_by(|a, b| a.0.total_cmp(&b.0));
            if let Some((d2, t)) = nearest
                && d2 <= reach2
            {
                total += (-t.frame.inverse_transform_vector(&c.force_n).z).max(0.0);
            }
        }
        total
    }

    /// Ends one physics step at sim time `now_s`; returns `true` when a new sample was taken.
    pub fn end_step(&mut self, now_s: f64) -> bool {
        self.accumulated_steps += 1;
        if now_s + 1e-9 < self.next_sample_s {
            return false;
        }
        let period = 1.0 / self.config.sample_rate_hz;
        self.advance_drift(period);
        self.write_sample(now_s);
        self.next_sample_s += period;
        if self.next_sample_s < now_s {
            self.next_sample_s = now_s + period;
        }
        true
    }

    fn advance_drift(&mut self, dt: f64) {
        let tau = self.config.drift_time_constant_s.max(1e-3);
        let a = (-dt / tau).exp();
        let b = self.config.drift_counts * (1.0 - a * a).sqrt();
        for (_, taxels) in &mut self.tips {
            for t in taxels.iter_mut() {
                for d in &mut t.drift {
                    *d = a * *d + b * gaussian(&mut self.rng);
                }
            }
        }
    }

    #[allow(clippy::cast_possible_truncation)]
    fn write_sample(&mut self, now_s: f64) {
        let n = f64::from(self.accumulated_steps.max(1));
        let cfg = &self.config;
        for (k, (_, taxels)) in self.tips.iter_mut().enumerate() {
            let out = &mut self.sample.fingertips[k].raw;
            for (j, t) in taxels.iter_mut().enumerate() {
                let f = t.accumulated / n;
                for axis in 0..3 {
                    let v = t.rest[axis]
                        + t.drift[axis]
                        + cfg.gain_counts_per_n[axis] * f[axis]
                        + cfg.noise_counts * gaussian(&mut self.rng);
                    out[j][axis] = v.round().clamp(f64::from(cfg.min_counts), f64::from(cfg.max_counts)) as i32;
                }
                t.accumulated = Vector3::zeros();
            }
        }
        self.accumulated_steps = 0;
        self.sample.time_s = now_s;
        self.sample.index += 1;
    }

    /// The latest sample.
    #[must_use]
    pub fn sample(&self) -> &TactileSample {
        &self.sample
    }

    /// The noise-free rest reading of a taxel (what an offset capture converges to).
    #[must_use]
    pub fn rest_counts(&self, tip: usize, taxel: usize) -> Option<[f64; 3]> {
        self.tips.get(tip).and_then(|(_, t)| t.get(taxel)).map(|t| t.rest)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> Vec<FingertipLayout> {
        vec![
            FingertipLayout::grid("a", &Isometry3::identity(), 2, 2, 0.009, 0.012),
            FingertipLayout::grid("b", &Isometry3::identity(), 2, 2, 0.009, 0.012),
        ]
    }

    fn run(array: &mut TactileArray, steps: usize, contacts: &[TipContact], t0: f64) -> f64 {
        let mut t = t0;
        for _ in 0..steps {
            array.add_contacts(0, contacts);
            t += 0.001;
            array.end_step(t);
        }
        t
    }

    #[test]
    fn pressing_raises_the_normal_axis_near_the_contact_and_not_elsewhere() {
        let mut a = TactileArray::new(TactileConfig::paper(), &layout(), 7);
        let rest: Vec<[i32; 3]> = a.sample().fingertips[0].raw.clone();
        let press = [TipContact {
            point_m: a.taxel_frames(0)[0].translation.vector.into(),
            force_n: Vector3::new(0.0, 0.0, -2.0),
        }];
        run(&mut a, 100, &press, 0.0);
        let s = a.sample();
        let dz = s.fingertips[0].raw[0][2] - rest[0][2];
        assert!(dz > 400, "normal rise {dz}");
        for (j, r) in s.fingertips[1].raw.iter().enumerate() {
            let rest_b = a.rest_counts(1, j).expect("taxel");
            assert!((f64::from(r[2]) - rest_b[2]).abs() < 60.0, "untouched tip moved: {r:?} vs {rest_b:?}");
        }
    }

    #[test]
    fn skin_force_counts_only_contacts_on_the_pad() {
        let a = TactileArray::new(TactileConfig::paper(), &layout(), 7);
        let frame = a.taxel_frames(0)[0];
        let on_pad = TipContact {
            point_m: frame.translation.vector.into(),
            force_n: frame.rotation * Vector3::new(0.3, 0.0, -2.0),
        };
        assert!((a.skin_force_n(0, &[on_pad]) - 2.0).abs() < 1e-9);
        // The same force 3 cm below the pad (on the phalanx) is a contact the pad does not feel.
        let below = TipContact { point_m: (frame * Point3::new(0.0, 0.0, -0.03)), ..on_pad };
        assert!(a.skin_force_n(0, &[below]).abs() < 1e-12);
        // Pulling away is not pressing.
        let pulling = TipContact { force_n: -on_pad.force_n, ..on_pad };
        assert!(a.skin_force_n(0, &[pulling]).abs() < 1e-12);
    }

    #[test]
    fn readings_saturate_at_the_converter_range() {
        let mut a = TactileArray::new(
            TactileConfig::uskin(),
            &[FingertipLayout::grid("a", &Isometry3::identity(), 4, 4, 0.0045, 0.012)],
            1,
        );
        let press = [TipContact { point_m: Point3::origin(), force_n: Vector3::new(0.0, 0.0, -500.0) }];
        run(&mut a, 20, &press, 0.0);
        assert!(a.sample().fingertips[0].raw.iter().any(|r| r[2] == 65535));
        let rest = a.rest_counts(0, 0).expect("taxel");
        assert!((rest[0] - 32000.0).abs() <= 400.0);
    }

    #[test]
    fn samples_come_at_the_sensor_rate_and_are_seeded() {
        let mut a = TactileArray::new(TactileConfig::paper(), &layout(), 3);
        let mut b = TactileArray::new(TactileConfig::paper(), &layout(), 3);
        let mut c = TactileArray::new(TactileConfig::paper(), &layout(), 4);
        let mut samples = 0;
        let mut t = 0.0;
        for _ in 0..1000 {
            t += 0.001;
            if a.end_step(t) {
                samples += 1;
            }
            b.end_step(t);
            c.end_step(t);
        }
        assert!((99..=101).contains(&samples), "{samples}");
        assert_eq!(a.sample(), b.sample());
        assert_ne!(a.sample().fingertips, c.sample().fingertips);
    }

    #[test]
    fn drift_is_slow() {
        let mut cfg = TactileConfig::paper();
        cfg.noise_counts = 0.0;
        let mut a = TactileArray::new(cfg, &layout(), 9);
        let first = a.sample().fingertips[0].raw[0];
        run(&mut a, 1000, &[], 0.0);
        let after = a.sample().fingertips[0].raw[0];
        for axis in 0..3 {
            assert!((after[axis] - first[axis]).abs() < 20, "{first:?} → {after:?}");
        }
    }
}
