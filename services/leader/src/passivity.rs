//! Time-domain passivity for a delayed, lossy channel (energy observers and variable dampers,
//! after Ryu & Artigas' time-domain passivity approach).
//!
//! Each end of a channel counts the energy that crosses its port, split by direction: what
//! enters the channel (`input_j`) and what leaves it (`output_j`). Each end sends its
//! *cumulative* input energy to the other. Because the values are cumulative, a lost packet
//! loses no energy information: the next one carries the total. Passivity of the channel,
//! delay and loss included, holds if neither end lets out more energy than the other end has
//! put in: the observer `W = remote input − local output` must stay ≥ 0. When a step would
//! drive it negative, a variable damper at that end dissipates exactly the excess.
//!
//! Sign convention at a port: `velocity` is the port's motion coordinate, `force` the force
//! the port's side pushes on the channel with, so the power into the channel is
//! `force · velocity`. For a glove finger (closing positive) the rendered force resists
//! closing, so the operator pushes on the channel with `+F` while closing. At the follower's
//! fingertip the environment resists closing with the contact force `Fc`, so that side pushes
//! with `−Fc`.
//!
//! This module is pure arithmetic: both ends of the system use it (the leader renders forces,
//! the follower commands positions).

/// Cumulative energy through one port (J).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct PortEnergy {
    pub input_j: f64,
    pub output_j: f64,
}

impl PortEnergy {
    /// Accounts `power_w` (into the channel) during `dt_s`.
    pub fn add(&mut self, power_w: f64, dt_s: f64) {
        if !(power_w.is_finite() && dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        if power_w > 0.0 {
            self.input_j += power_w * dt_s;
        } else {
            self.output_j -= power_w * dt_s;
        }
    }
}

/// The other end's cumulative input energy as received: keeps the largest value seen, so a
/// reordered or duplicated packet never lowers it, and a non-finite one is ignored.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct RemoteEnergy {
    input_j: f64,
}

impl RemoteEnergy {
    pub fn update(&mut self, cumulative_input_j: f64) {
        if cumulative_input_j.is_finite() && cumulative_input_j > self.input_j {
            self.input_j = cumulative_input_j;
        }
    }

    #[must_use]
    pub fn input_j(&self) -> f64 {
        self.input_j
    }
}

/// The end of a channel that renders a force and measures a velocity (the leader's glove
/// finger): an energy observer and a variable damper on the force.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ForcePort {
    pub energy: PortEnergy,
    pub remote: RemoteEnergy,
    /// Upper bound of the damper (N·s/m): the device's stability limit.
    pub max_damping: f64,
    /// Energy the damper dissipated (J), and the damping of the last step.
    pub dissipated_j: f64,
    pub last_damping: f64,
}

impl ForcePort {
    #[must_use]
    pub fn new(max_damping: f64) -> Self {
        Self {
            energy: PortEnergy::default(),
            remote: RemoteEnergy::default(),
            max_damping,
            dissipated_j: 0.0,
            last_damping: 0.0,
        }
    }

    /// The observer: energy the other end put in minus energy let out here (J).
    #[must_use]
    pub fn observed_j(&self) -> f64 {
        self.remote.input_j() - self.energy.output_j
    }

    /// The force to render instead of `force_n` at `velocity`, for one step of `dt_s`, with
    /// the energy of the step accounted.
    pub fn filter(&mut self, force_n: f64, velocity: f64, dt_s: f64) -> f64 {
        self.last_damping = 0.0;
        let mut f = force_n;
        let power = f * velocity;
        if power < 0.0 && dt_s > 0.0 {
            let need = -power * dt_s;
            let available = self.observed_j().max(0.0);
            if need > available {
                // Damping α added along the motion: f' = f + α·v lets out exactly `available`.
                let target = -available / (velocity * dt_s);
                let alpha = ((target - f) / velocity).clamp(0.0, self.max_damping);
                f += alpha * velocity;
                self.last_damping = alpha;
                self.dissipated_j += alpha * velocity * velocity * dt_s;
            }
        }
        self.energy.add(f * velocity, dt_s);
        f
    }
}

/// The end of a channel that commands a velocity (or position) and measures a force (the
/// follower's fingertip): an energy observer and a series damper on the commanded velocity.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VelocityPort {
    pub energy: PortEnergy,
    pub remote: RemoteEnergy,
    pub dissipated_j: f64,
}

impl Default for VelocityPort {
    fn default() -> Self {
        Self::new()
    }
}

impl VelocityPort {
    #[must_use]
    pub fn new() -> Self {
        Self { energy: PortEnergy::default(), remote: RemoteEnergy::default(), dissipated_j: 0.0 }
    }

    #[must_use]
    pub fn observed_j(&self) -> f64 {
        self.remote.input_j() - self.energy.output_j
    }

    /// The velocity to command instead of `velocity` while the environment pushes on the
    /// channel with `force_n` (−contact force when it resists the motion), for one step.
    pub fn filter(&mut self, velocity: f64, force_n: f64, dt_s: f64) -> f64 {
        let mut v = velocity;
        let power = force_n * v;
        if power < 0.0 && dt_s > 0.0 {
            let need = -power * dt_s;
            let available = self.observed_j().max(0.0);
            if need > available {
                let scaled = v * available / need;
                self.dissipated_j += (v - scaled) * -force_n * dt_s;
                v = scaled;
            }
        }
        self.energy.add(force_n * v, dt_s);
        v
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn force_port_never_lets_out_more_than_it_received() {
        let mut port = ForcePort::new(f64::INFINITY);
        port.remote.update(0.01);
        let mut delivered = 0.0;
        for _ in 0..1000 {
            // A 5 N force pushing the finger open while it opens at 0.1 m/s: 0.5 W out.
            let f = port.filter(5.0, -0.1, 0.001);
            delivered += -f * -0.1 * 0.001;
            assert!(port.observed_j() >= -1e-12);
        }
        assert!((delivered - 0.01).abs() < 1e-9, "{delivered}");
        assert!(port.dissipated_j > 0.0);
        // Input (pushing against the force) is never damped.
        assert_eq!(port.filter(5.0, 0.1, 0.001), 5.0);
    }

    #[test]
    fn remote_energy_is_monotone_and_ignores_garbage() {
        let mut r = RemoteEnergy::default();
        r.update(2.0);
        r.update(1.0);
        r.update(f64::NAN);
        assert_eq!(r.input_j(), 2.0);
    }

    #[test]
    fn velocity_port_scales_the_command() {
        let mut port = VelocityPort::new();
        port.remote.update(0.001);
        // Pressing into a 10 N contact at 0.1 m/s would deliver 1 mJ per ms: only the budget goes.
        let v = port.filter(0.1, -10.0, 0.001);
        assert!((v - 0.1).abs() < 1e-12);
        let v = port.filter(0.1, -10.0, 0.001);
        assert!(v.abs() < 1e-12, "{v}");
        assert!(port.observed_j() >= -1e-12);
    }
}
