//! The twin on its own thread, stepped in real time (or a multiple of it): the only place
//! where the wall clock meets the simulation. It measures the achieved real-time factor and
//! the step time, warns when the physics falls behind, and lets protocol emulators wait for
//! the next physics step or controller cycle, or run their part of a controller cycle on
//! this thread at the cycle's start ([`SharedTwin::on_cycle_start`]).

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::world::Twin;

/// How the stepping thread paces itself.
#[derive(Debug, Clone)]
pub struct RunnerConfig {
    /// Simulated seconds per wall second: 1.0 is real time.
    pub speed: f64,
    /// How far behind the schedule the thread may fall before it drops the debt and warns.
    pub max_lag_s: f64,
    /// Period of the statistics window (and of the log line).
    pub report_period_s: f64,
}

impl Default for RunnerConfig {
    fn default() -> Self {
        Self { speed: 1.0, max_lag_s: 0.05, report_period_s: 5.0 }
    }
}

/// What the stepping thread measured over its last window.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunnerStats {
    pub steps: u64,
    pub sim_time_s: f64,
    /// Simulated time over wall time in the last window (≈ `speed` when keeping up).
    pub real_time_factor: f64,
    /// How fast the physics could go: simulated time over the time spent stepping.
    pub capacity_factor: f64,
    pub mean_step_us: f64,
    pub max_step_us: f64,
    /// Times the schedule was missed by more than `max_lag_s`.
    pub behind_events: u64,
}

/// Work run by the stepping thread at the start of every controller cycle; dropped once it
/// returns `false`.
pub type CycleHook = Box<dyn FnMut(&mut Twin) -> bool + Send>;

struct Shared {
    twin: Mutex<Twin>,
    /// The step and cycle indices after the newest step of the stepping thread, with its own
    /// lock: waiting for a step never contends for the twin's lock with the stepping thread
    /// (woken on the twin's lock, a waiter lost it to the next step again and again).
    progress: Mutex<(u64, u64)>,
    stepped: Condvar,
    stats: Mutex<RunnerStats>,
    cycle_hooks: Mutex<Vec<CycleHook>>,
    /// Threads waiting in [`SharedTwin::with`] for the twin's lock.
    waiting: AtomicUsize,
}

impl std::fmt::Debug for Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Shared").field("twin", &self.twin).field("stats", &self.stats).finish_non_exhaustive()
    }
}

/// A handle to a twin that another thread steps. Cloning is cheap.
#[derive(Debug, Clone)]
pub struct SharedTwin {
    shared: Arc<Shared>,
}

fn relock<'a, T>(r: Result<MutexGuard<'a, T>, PoisonError<MutexGuard<'a, T>>>) -> MutexGuard<'a, T> {
    // A panic while holding the lock leaves a twin that is still a valid world.
    r.unwrap_or_else(PoisonError::into_inner)
}

impl SharedTwin {
    #[must_use]
    pub fn new(twin: Twin) -> Self {
        let progress = (twin.step_index(), twin.cycle_index());
        Self {
            shared: Arc::new(Shared {
                twin: Mutex::new(twin),
                progress: Mutex::new(progress),
                stepped: Condvar::new(),
                stats: Mutex::new(RunnerStats::default()),
                cycle_hooks: Mutex::new(Vec::new()),
                waiting: AtomicUsize::new(0),
            }),
        }
    }

    /// Runs `f` with the twin locked (keep it short: the physics waits).
    pub fn with<R>(&self, f: impl FnOnce(&mut Twin) -> R) -> R {
        self.shared.waiting.fetch_add(1, Ordering::SeqCst);
        let mut guard = relock(self.shared.twin.lock());
        self.shared.waiting.fetch_sub(1, Ordering::SeqCst);
        f(&mut guard)
    }

    /// Before the stepping thread takes the twin again: a thread waiting for it in
    /// [`Self::with`] gets it first (for at most `limit`). A physics running behind real time
    /// steps back to back, and the lock, free only for an instant between two steps, would
    /// otherwise go back to the stepping thread again and again while others starve.
    fn give_way(&self, limit: Duration) {
        let t0 = Instant::now();
        while self.shared.waiting.load(Ordering::SeqCst) > 0 && t0.elapsed() < limit {
            std::thread::yield_now();
        }
    }

    /// Waits until the twin has stepped past `after_step`; returns the new step index, or
    /// `None` on timeout.
    #[must_use]
    pub fn wait_step(&self, after_step: u64, timeout: Duration) -> Option<u64> {
        let guard = relock(self.shared.progress.lock());
        let (guard, result) = self
            .shared
            .stepped
            .wait_timeout_while(guard, timeout, |p| p.0 <= after_step)
            .unwrap_or_else(PoisonError::into_inner);
        if result.timed_out() && guard.0 <= after_step { None } else { Some(guard.0) }
    }

    /// Waits for the next controller cycle after `after_cycle`; returns its index.
    #[must_use]
    pub fn wait_cycle(&self, after_cycle: u64, timeout: Duration) -> Option<u64> {
        let guard = relock(self.shared.progress.lock());
        let (guard, result) = self
            .shared
            .stepped
            .wait_timeout_while(guard, timeout, |p| p.1 <= after_cycle)
            .unwrap_or_else(PoisonError::into_inner);
        if result.timed_out() && guard.1 <= after_cycle { None } else { Some(guard.1) }
    }

    /// Runs `hook` on the stepping thread, with the twin locked, right before every physics
    /// step that starts a controller cycle: what the hook sets (e.g. the arm's targets) is what
    /// that cycle's controller uses, on the twin's own clock, however the threads beside it
    /// are scheduled. Keep it short (the physics waits) and never lock the twin in it (it
    /// already has it). Dropped once it returns `false`.
    pub fn on_cycle_start(&self, hook: CycleHook) {
        relock(self.shared.cycle_hooks.lock()).push(hook);
    }

    /// One physics step, after the cycle hooks when it starts a cycle; then the waiters for
    /// a step are told.
    fn step(&self) -> (u64, f64) {
        let (step, cycle, time_s) = self.with(|t| {
            if t.next_step_starts_cycle() {
                relock(self.shared.cycle_hooks.lock()).retain_mut(|hook| hook(t));
            }
            t.step();
            (t.step_index(), t.cycle_index(), t.time_s())
        });
        *relock(self.shared.progress.lock()) = (step, cycle);
        self.shared.stepped.notify_all();
        (step, time_s)
    }

    #[must_use]
    pub fn stats(&self) -> RunnerStats {
        relock(self.shared.stats.lock()).clone()
    }
}

/// The stepping thread. Dropping it stops the thread.
#[derive(Debug)]
pub struct Runner {
    twin: SharedTwin,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Runner {
    /// Starts stepping `twin` on a new thread.
    pub fn start(twin: SharedTwin, config: RunnerConfig) -> std::io::Result<Runner> {
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let twin = twin.clone();
            let stop = stop.clone();
            std::thread::Builder::new().name("twin-physics".into()).spawn(move || step_loop(&twin, &config, &stop))?
        };
        Ok(Runner { twin, stop, thread: Some(thread) })
    }

    #[must_use]
    pub fn twin(&self) -> &SharedTwin {
        &self.twin
    }

    /// Stops the thread and waits for it.
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for Runner {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Longest the stepping thread waits for the threads waiting for the twin before a step.
const GIVE_WAY: Duration = Duration::from_millis(2);

fn step_loop(twin: &SharedTwin, config: &RunnerConfig, stop: &AtomicBool) {
    let dt = twin.with(|t| t.dt_s());
    let speed = if config.speed.is_finite() && config.speed > 0.0 { config.speed } else { 1.0 };
    let period = Duration::from_secs_f64(dt / speed);
    let max_lag = Duration::from_secs_f64(config.max_lag_s.max(dt));
    let report = Duration::from_secs_f64(config.report_period_s.max(0.1));
    let mut next = Instant::now() + period;
    let mut window_start = Instant::now();
    let mut window_sim_start = twin.with(|t| t.time_s());
    let mut window_steps: u64 = 0;
    let mut window_busy = Duration::ZERO;
    let mut window_max = Duration::ZERO;
    let mut behind: u64 = 0;
    while !stop.load(Ordering::Relaxed) {
        twin.give_way(GIVE_WAY);
        let t0 = Instant::now();
        let (steps, sim_time) = twin.step();
        let busy = t0.elapsed();
        window_busy += busy;
        window_max = window_max.max(busy);
        window_steps += 1;

        let now = Instant::now();
        if now < next {
            std::thread::sleep(next - now);
        } else if now - next > max_lag {
            behind += 1;
            tracing::warn!(
                lag_ms = (now - next).as_secs_f64() * 1e3,
                "twin physics fell behind real time; dropping the backlog"
            );
            next = now;
        }
        next += period;

        let wall = window_start.elapsed();
        if wall >= report {
            let sim = sim_time - window_sim_start;
            #[allow(clippy::cast_precision_loss)]
            let stats = RunnerStats {
                steps,
                sim_time_s: sim_time,
                real_time_factor: sim / wall.as_secs_f64(),
                capacity_factor: if window_busy.is_zero() { 0.0 } else { sim / window_busy.as_secs_f64() },
                mean_step_us: window_busy.as_secs_f64() * 1e6 / window_steps.max(1) as f64,
                max_step_us: window_max.as_secs_f64() * 1e6,
                behind_events: behind,
            };
            tracing::info!(
                rtf = stats.real_time_factor,
                capacity = stats.capacity_factor,
                mean_step_us = stats.mean_step_us,
                max_step_us = stats.max_step_us,
                behind,
                "twin physics"
            );
            if stats.real_time_factor < 0.95 * speed {
                tracing::warn!(rtf = stats.real_time_factor, wanted = speed, "twin physics is slower than requested");
            }
            *relock(twin.shared.stats.lock()) = stats;
            window_start = Instant::now();
            window_sim_start = sim_time;
            window_steps = 0;
            window_busy = Duration::ZERO;
            window_max = Duration::ZERO;
        }
    }
}
