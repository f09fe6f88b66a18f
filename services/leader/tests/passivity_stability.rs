//! A simulated bilateral finger channel: the leader's glove finger (held by an operator who
//! closes it onto an object), a channel with 100 ms round trip and 5 % packet loss each way,
//! and a stiff contact at the follower's fingertip under a position controller. Position goes
//! forward, contact force comes back (the system's architecture), 1 kHz.
//!
//! Without the passivity controller the loop is active: the leader lets out energy that the
//! follower never put in, and the contact chatters. With it the observed energy stays ≥ 0 at
//! both ends and the contact settles.

use std::collections::VecDeque;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use teleop_leader::{
    passivity::VelocityPort,
    render::{FingerChannel, FingerRenderConfig},
};

const DT: f64 = 0.001;
const ONE_WAY_STEPS: usize = 50;
const LOSS: f64 = 0.05;
const DURATION_S: f64 = 12.0;

/// A lossy, delayed channel of one value plus the sender's cumulative input energy.
struct Channel {
    queue: VecDeque<Option<(f64, f64)>>,
    held: (f64, f64),
    rng: ChaCha8Rng,
}

impl Channel {
    fn new(seed: u64) -> Self {
        Self {
            queue: (0..ONE_WAY_STEPS).map(|_| None).collect(),
            held: (0.0, 0.0),
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }

    /// Sends this step's packet and returns what arrives (the last received value is held).
    fn step(&mut self, value: f64, energy_j: f64) -> (f64, f64) {
        let lost = self.rng.random::<f64>() < LOSS;
        self.queue.push_back(if lost { None } else { Some((value, energy_j)) });
        if let Some(Some(p)) = self.queue.pop_front() {
            self.held = p;
        }
        self.held
    }
}

struct Run {
    /// Minimum over the run of the observers at the leader and the follower (J).
    min_observed_leader: f64,
    min_observed_follower: f64,
    /// Peak-to-peak of the follower's fingertip and of the contact force over the last 2 s.
    tail_position_p2p_m: f64,
    tail_force_p2p_n: f64,
    mean_tail_force_n: f64,
}

fn simulate(passivity: bool) -> Run {
    // Leader: exoskeleton finger (mass, friction) held by the operator's finger (a spring-damper
    // toward where the operator means to be: 3 cm past the object's surface).
    let (m_l, b_l) = (0.05, 2.0);
    let (k_h, b_h) = (300.0, 3.0);
    let hand_target = 0.04;
    // Follower: fingertip under a PD position controller; object surface at 1 cm, stiff.
    let (m_f, k_p, k_d) = (0.05, 800.0, 15.0);
    let (wall, k_e) = (0.01, 8000.0);
    // Force scaling of the feedback (rendered N per fingertip N), the same in both runs.
    let force_gain = 0.5;

    let mut forward = Channel::new(11);
    let mut backward = Channel::new(23);
    // The leader renders through the service's own finger pipeline (low-pass, rate limit,
    // passivity damper last), with the fingertip speed estimated from the finger pitch.
    // The finger is sampled every millisecond here (the glove: every other), so its speed
    // estimate needs only a light filter.
    let cfg = FingerRenderConfig { passivity, velocity_filter_s: 0.001, ..FingerRenderConfig::default() };
    let mut channel = FingerChannel::new(&cfg);
    let mut follower_port = VelocityPort::new();
    let (mut x_l, mut v_l) = (0.0f64, 0.0f64);
    let (mut x_f, mut v_f) = (0.0f64, 0.0f64);
    let mut x_cmd_used = 0.0f64;
    let mut contact_force = 0.0f64;
    let mut run = Run {
        min_observed_leader: 0.0,
        min_observed_follower: 0.0,
        tail_position_p2p_m: 0.0,
        tail_force_p2p_n: 0.0,
        mean_tail_force_n: 0.0,
    };
    let steps = (DURATION_S / DT) as usize;
    let tail_from = steps - (2.0 / DT) as usize;
    let (mut tail_x, mut tail_f) = (Vec::new(), Vec::new());
    for k in 0..steps {
        // The operator closes the finger over the first second, then holds the intent.
        let t = k as f64 * DT;
        let x_h = hand_target * (t / 1.0).min(1.0);

        // ---- leader: force from the follower (delayed, lossy) → rendered force ----
        let (force_rx, follower_energy) = backward.step(contact_force, follower_port.energy.input_j);
        channel.port.remote.update(follower_energy);
        let wanted = force_gain * force_rx.max(0.0);
        channel.observe_pitch(x_l / cfg.lever_m, DT, &cfg);
        let rendered = channel.step(wanted, 1.0, DT, &cfg);
        let a_l = (k_h * (x_h - x_l) - b_h * v_l - b_l * v_l - rendered) / m_l;
        v_l += a_l * DT;
        x_l += v_l * DT;

        // ---- follower: position from the leader (delayed, lossy) → PD on the fingertip ----
        let (x_rx, leader_energy) = forward.step(x_l, channel.port.energy.input_j);
        follower_port.remote.update(leader_energy);
        let v_cmd = (x_rx - x_cmd_used) / DT;
        let v_used = if passivity {
            follower_port.filter(v_cmd, -contact_force, DT)
        } else {
            follower_port.energy.add(-contact_force * v_cmd, DT);
            v_cmd
        };
        x_cmd_used += v_used * DT;
        contact_force = (k_e * (x_f - wall)).max(0.0);
        let a_f = (k_p * (x_cmd_used - x_f) - k_d * v_f - contact_force) / m_f;
        v_f += a_f * DT;
        x_f += v_f * DT;

        run.min_observed_leader = run.min_observed_leader.min(channel.port.observed_j());
        run.min_observed_follower = run.min_observed_follower.min(follower_port.observed_j());
        if k >= tail_from {
            tail_x.push(x_f);
            tail_f.push(contact_force);
        }
    }
    let p2p = |v: &[f64]| {
        v.iter().copied().fold(f64::NEG_INFINITY, f64::max) - v.iter().copied().fold(f64::INFINITY, f64::min)
    };
    run.tail_position_p2p_m = p2p(&tail_x);
    run.tail_force_p2p_n = p2p(&tail_f);
    run.mean_tail_force_n = tail_f.iter().sum::<f64>() / tail_f.len() as f64;
    run
}

#[test]
fn without_passivity_the_delayed_loop_gains_energy_and_chatters() {
    let run = simulate(false);
    eprintln!(
        "no passivity: min observed leader {:.4} J follower {:.4} J, tail p2p {:.2} mm / {:.2} N",
        run.min_observed_leader,
        run.min_observed_follower,
        run.tail_position_p2p_m * 1e3,
        run.tail_force_p2p_n
    );
    assert!(run.min_observed_leader < -1e-3, "the channel let out energy nobody put in: {}", run.min_observed_leader);
    assert!(run.min_observed_follower < -0.01, "and at the follower: {}", run.min_observed_follower);
    assert!(run.tail_force_p2p_n > 5.0, "sustained oscillation of the contact force: {}", run.tail_force_p2p_n);
}

#[test]
fn with_passivity_observed_energy_stays_non_negative_and_the_contact_settles() {
    let run = simulate(true);
    eprintln!(
        "passivity: min observed leader {:.6} J follower {:.6} J, tail p2p {:.3} mm / {:.3} N, mean force {:.2} N",
        run.min_observed_leader,
        run.min_observed_follower,
        run.tail_position_p2p_m * 1e3,
        run.tail_force_p2p_n,
        run.mean_tail_force_n
    );
    assert!(run.min_observed_leader >= -1e-9, "{}", run.min_observed_leader);
    assert!(run.min_observed_follower >= -1e-9, "{}", run.min_observed_follower);
    assert!(run.tail_position_p2p_m < 0.5e-3, "contact did not settle: {} m", run.tail_position_p2p_m);
    assert!(run.tail_force_p2p_n < 0.5, "contact force did not settle: {} N", run.tail_force_p2p_n);
    assert!(run.mean_tail_force_n > 0.5, "the fingertip still presses the object: {} N", run.mean_tail_force_n);
}
