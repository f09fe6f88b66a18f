//! The `gp` service: contacts in, the GP shape estimate out.
//!
//! Subscribes to the contact detector's points ([`keys::CONTACTS`]), the trial commands (a
//! RESET clears the estimate) and the trial state (whose red hemisphere it adopts as the
//! prior when configured to). Publishes [`v1::ShapeMesh`] on [`keys::SHAPE_MESH`]: the prior
//! hemisphere at start and after every reset, then a new mesh whenever the estimate
//! changed, at most `max_rate_hz`.
//!
//! The heavy work runs on a dedicated thread that owns the estimator; the bus side only
//! validates, counts and appends to an inbox, so it never blocks zenoh. Whatever arrives
//! while a mesh is being built is folded into the next one: under a fast contact stream every
//! mesh includes every contact received before it started, and the rate stays bounded. Bad
//! contacts (missing or non-finite positions) are counted and dropped; they never reach the GP.
//! An empty message is counted and changes nothing; contacts merged into kept ones are
//! counted, and a batch that only merged publishes no new mesh.

use std::{
    sync::{
        Arc, Condvar, Mutex, MutexGuard,
        atomic::{AtomicBool, AtomicU64, Ordering::Relaxed},
    },
    time::{Duration, Instant},
};

use serde::{Deserialize, Serialize};
use teleop_bus::{
    Bus, Publisher, Service, Shutdown, SubscribeOptions, health::HealthReporter, keys, service::ServiceError,
};
use teleop_msgs::v1;
use teleop_shape::{
    Bounds3, CapPolicy, GpConfig, GridSpec, Reconstruction, ShapeError, ShapeEstimator, SpherePrior, VarianceMode,
};
use tracing::{debug, info, warn};

pub const SERVICE: &str = "gp";

/// The `[follower.gp]` section of the configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct GpEstimatorConfig {
    /// The prior sphere (the red hemisphere) until a trial state provides one.
    pub prior_center_m: [f64; 3],
    pub prior_radius_m: f64,
    /// Reconstruction region (world frame).
    pub bounds_min_m: [f64; 3],
    pub bounds_max_m: [f64; 3],
    /// Samples per axis.
    pub grid: usize,
    /// Kernel support R; absent = the diagonal of the bounds.
    pub kernel_radius_m: Option<f64>,
    /// Observation noise σ² (normalised kernel).
    pub noise_var: f64,
    pub jitter: f64,
    /// Contacts closer than this to a kept one are merged into it.
    pub merge_spacing_m: f64,
    pub max_contacts: usize,
    pub cap_policy: CapPolicy,
    /// Upper bound of the mesh rate.
    pub max_rate_hz: f64,
    /// Take the prior from the trial state's red hemisphere when it changes.
    pub adopt_trial_prior: bool,
    /// Vertex variance: `exact` (default) or `local` (each cube of vertices conditioned on
    /// its nearest contacts: an upper bound, error measured by `teleop bench gp
    /// --approx-variance`).
    pub variance_mode: VarianceMode,
}

impl Default for GpEstimatorConfig {
    fn default() -> Self {
        // The start base of the twin's scene: centre (0.45, −0.11) on the table (z = 0).
        Self {
            prior_center_m: [0.45, -0.11, 0.0],
            prior_radius_m: 0.12,
            bounds_min_m: [0.30, -0.26, 0.0],
            bounds_max_m: [0.60, 0.04, 0.20],
            grid: 64,
            kernel_radius_m: None,
            noise_var: 1e-4,
            jitter: 1e-10,
            merge_spacing_m: 0.005,
            max_contacts: 2000,
            cap_policy: CapPolicy::DropOldest,
            max_rate_hz: 20.0,
            adopt_trial_prior: true,
            variance_mode: VarianceMode::Exact,
        }
    }
}

impl GpEstimatorConfig {
    /// The GP parameters, prior and grid this configuration describes.
    pub fn resolve(&self) -> Result<(GpConfig, SpherePrior, GridSpec), ShapeError> {
        let bounds = Bounds3::new(self.bounds_min_m, self.bounds_max_m)?;
        let grid = GridSpec::new(bounds, self.grid)?;
        let prior = SpherePrior::new(self.prior_center_m, self.prior_radius_m)?;
        let gp = GpConfig {
            kernel_radius_m: self.kernel_radius_m.unwrap_or_else(|| bounds.diagonal_m()),
            noise_var: self.noise_var,
            jitter: self.jitter,
            merge_spacing_m: self.merge_spacing_m,
            max_contacts: self.max_contacts,
            cap_policy: self.cap_policy,
        };
        gp.validate()?;
        if !(self.max_rate_hz.is_finite() && self.max_rate_hz > 0.0) {
            return Err(ShapeError::InvalidParameter { what: "max_rate_hz", value: self.max_rate_hz });
        }
        Ok((gp, prior, grid))
    }
}

/// What the service counts (also reported in its health).
#[derive(Debug, Default)]
pub struct GpCounters {
    pub messages: AtomicU64,
    /// Contacts messages without a single point: nothing to do, counted.
    pub messages_empty: AtomicU64,
    pub contacts_received: AtomicU64,
    /// Missing or non-finite positions: dropped before the GP.
    pub contacts_bad: AtomicU64,
    pub contacts_added: AtomicU64,
    pub contacts_merged: AtomicU64,
    pub contacts_evicted: AtomicU64,
    pub contacts_rejected: AtomicU64,
    pub meshes_published: AtomicU64,
    pub publish_errors: AtomicU64,
    pub resets: AtomicU64,
    pub priors_adopted: AtomicU64,
}

impl GpCounters {
    fn snapshot(&self) -> Vec<(&'static str, u64)> {
        vec![
            ("messages", self.messages.load(Relaxed)),
            ("messages_empty", self.messages_empty.load(Relaxed)),
            ("contacts_received", self.contacts_received.load(Relaxed)),
            ("contacts_bad", self.contacts_bad.load(Relaxed)),
            ("contacts_added", self.contacts_added.load(Relaxed)),
            ("contacts_merged", self.contacts_merged.load(Relaxed)),
            ("contacts_evicted", self.contacts_evicted.load(Relaxed)),
            ("contacts_rejected", self.contacts_rejected.load(Relaxed)),
            ("meshes_published", self.meshes_published.load(Relaxed)),
            ("publish_errors", self.publish_errors.load(Relaxed)),
            ("resets", self.resets.load(Relaxed)),
            ("priors_adopted", self.priors_adopted.load(Relaxed)),
        ]
    }
}

/// Work handed from the bus side to the estimator thread.
#[derive(Debug, Default)]
struct Inbox {
    contacts: Vec<[f64; 3]>,
    newest_stamp_ns: i64,
    reset: bool,
    prior: Option<SpherePrior>,
    stop: bool,
}

#[derive(Debug, Default)]
struct Shared {
    inbox: Mutex<Inbox>,
    wake: Condvar,
}

impl Shared {
    fn lock(&self) -> MutexGuard<'_, Inbox> {
        self.inbox.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }
}

/// Extracts the valid positions of a contacts message; counts the bad ones.
fn valid_points(msg: &v1::Contacts, counters: &GpCounters) -> (Vec<[f64; 3]>, i64) {
    let mut out = Vec::with_capacity(msg.points.len());
    let mut newest = 0;
    for c in &msg.points {
        counters.contacts_received.fetch_add(1, Relaxed);
        match &c.position_m {
            Some(p) if p.x.is_finite() && p.y.is_finite() && p.z.is_finite() => {
                out.push([p.x, p.y, p.z]);
                newest = newest.max(c.stamp_ns);
            }
            _ => {
                counters.contacts_bad.fetch_add(1, Relaxed);
            }
        }
    }
    (out, newest)
}

/// The prior a trial state announces, if it is a valid sphere.
fn trial_prior(state: &v1::TrialState) -> Option<SpherePrior> {
    let c = state.prior_center_m.as_ref()?;
    SpherePrior::new([c.x, c.y, c.z], state.prior_radius_m).ok()
}

/// The wire form of a reconstruction (what the VR scene draws): f32 vertices, normals and
/// variances, the prior it started from and the stage times.
#[allow(clippy::cast_possible_truncation)]
#[must_use]
pub fn to_message(rec: &Reconstruction, revision: u64, prior: SpherePrior, valid_ns: i64) -> v1::ShapeMesh {
    let flat = |v: &[[f64; 3]]| v.iter().flat_map(|p| p.map(|x| x as f32)).collect::<Vec<f32>>();
    v1::ShapeMesh {
        header: Some(v1::Header { valid_ns, ..v1::Header::default() }),
        vertices_m: flat(&rec.mesh.vertices),
        indices: rec.mesh.triangles.iter().flatten().copied().collect(),
        variance: rec.mesh.variance.iter().map(|v| *v as f32).collect(),
        normals: flat(&rec.mesh.normals),
        is_prior: rec.is_prior,
        contact_count: u32::try_from(rec.contact_count).unwrap_or(u32::MAX),
        revision,
        prior_center_m: Some(v1::Vector3 { x: prior.center_m[0], y: prior.center_m[1], z: prior.center_m[2] }),
        prior_radius_m: prior.radius_m,
        stage_ms: rec.times.as_array().to_vec(),
    }
}

/// The estimator thread: drains the inbox, updates the GP, publishes at most every
/// `min_interval`, only when something changed.
fn worker(
    mut estimator: ShapeEstimator,
    shared: &Shared,
    publisher: &Publisher<v1::ShapeMesh>,
    counters: &GpCounters,
    min_interval: Duration,
) {
    let mut revision = 0u64;
    let mut dirty = true; // the prior hemisphere goes out first
    let mut last_publish: Option<Instant> = None;
    let mut newest_ns = 0i64;
    loop {
        let inbox = {
            let mut guard = shared.lock();
            loop {
                if guard.stop || guard.reset || guard.prior.is_some() || !guard.contacts.is_empty() {
                    break;
                }
                let wait = if dirty {
                    let due = last_publish.map_or(Duration::ZERO, |t| min_interval.saturating_sub(t.elapsed()));
                    if due.is_zero() {
                        break;
                    }
                    due
                } else {
                    Duration::from_millis(200)
                };
                guard = match shared.wake.wait_timeout(guard, wait) {
                    Ok((g, _)) => g,
                    Err(p) => p.into_inner().0,
                };
            }
            std::mem::take(&mut *guard)
        };
        if inbox.stop {
            return;
        }
        if inbox.reset {
            estimator.reset();
            revision = 0;
            newest_ns = 0;
            dirty = true;
            counters.resets.fetch_add(1, Relaxed);
        }
        if let Some(prior) = inbox.prior {
            estimator.set_prior(prior);
            dirty = true;
            counters.priors_adopted.fetch_add(1, Relaxed);
        }
        if !inbox.contacts.is_empty() {
            let report = estimator.add_contacts(&inbox.contacts);
            counters.contacts_added.fetch_add(report.added as u64, Relaxed);
            counters.contacts_merged.fetch_add(report.merged as u64, Relaxed);
            counters.contacts_evicted.fetch_add(report.evicted as u64, Relaxed);
            counters.contacts_rejected.fetch_add(report.rejected.len() as u64, Relaxed);
            for (_, e) in report.rejected.iter().take(1) {
                debug!("contact refused: {e}");
            }
            newest_ns = newest_ns.max(inbox.newest_stamp_ns);
            dirty |= report.changed();
        }
        let due = last_publish.is_none_or(|t| t.elapsed() >= min_interval);
        if !(dirty && due) {
            continue;
        }
        let started = Instant::now();
        let rec = estimator.update();
        revision += 1;
        let mut msg = to_message(&rec, revision, estimator.gp().prior(), newest_ns);
        last_publish = Some(started);
        dirty = false;
        match publisher.put_blocking(&mut msg) {
            Ok(()) => {
                counters.meshes_published.fetch_add(1, Relaxed);
            }
            Err(e) => {
                counters.publish_errors.fetch_add(1, Relaxed);
                warn!("mesh not published: {e}");
            }
        }
    }
}

/// The GP shape estimator of the follower site.
#[derive(Debug)]
pub struct GpEstimatorService {
    config: GpEstimatorConfig,
    counters: Arc<GpCounters>,
}

impl GpEstimatorService {
    /// Checks the configuration now, so a bad file fails at start-up with a clear message.
    pub fn new(config: GpEstimatorConfig) -> Result<Self, ShapeError> {
        config.resolve()?;
        Ok(Self { config, counters: Arc::new(GpCounters::default()) })
    }

    /// Live counters (tests and the health report read them).
    #[must_use]
    pub fn counters(&self) -> Arc<GpCounters> {
        Arc::clone(&self.counters)
    }
}

impl Service for GpEstimatorService {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        let (gp, prior, grid) = self.config.resolve()?;
        let estimator = ShapeEstimator::new(gp, prior, grid)?.with_variance_mode(self.config.variance_mode);
        let counters = self.counters;
        let _presence = bus.declare_presence(SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;
        let publisher = bus.publisher(&keys::SHAPE_MESH, SERVICE).await?;
        let contacts = bus.subscriber(&keys::CONTACTS, SubscribeOptions::default().queue(8192)).await?;
        let commands = bus.subscriber(&keys::TRIAL_COMMAND, SubscribeOptions::default().queue(64)).await?;
        let states = bus.subscriber(&keys::TRIAL_STATE, SubscribeOptions::latest()).await?;

        let shared = Arc::new(Shared::default());
        let min_interval = Duration::from_secs_f64(1.0 / self.config.max_rate_hz);
        let worker_alive = Arc::new(AtomicBool::new(true));
        let thread = {
            let (shared, counters, alive) = (Arc::clone(&shared), Arc::clone(&counters), Arc::clone(&worker_alive));
            std::thread::Builder::new().name("gp-estimator".into()).spawn(move || {
                worker(estimator, &shared, &publisher, &counters, min_interval);
                alive.store(false, Relaxed);
            })?
        };
        info!(grid = self.config.grid, "gp estimator running");
        let mut current_prior = prior;
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        let result: Result<(), ServiceError> = loop {
            tokio::select! {
                () = shutdown.wait() => break Ok(()),
                msg = contacts.recv() => {
                    counters.messages.fetch_add(1, Relaxed);
                    if msg.points.is_empty() {
                        counters.messages_empty.fetch_add(1, Relaxed);
                    }
                    let (points, newest) = valid_points(&msg, &counters);
                    if !points.is_empty() {
                        let mut inbox = shared.lock();
                        inbox.contacts.extend_from_slice(&points);
                        inbox.newest_stamp_ns = inbox.newest_stamp_ns.max(newest);
                        drop(inbox);
                        shared.wake.notify_one();
                    }
                }
                cmd = commands.recv() => {
                    if cmd.kind == v1::TrialCommandKind::Reset as i32 {
                        let mut inbox = shared.lock();
                        // Contacts queued before the reset belong to the previous trial.
                        inbox.contacts.clear();
                        inbox.reset = true;
                        drop(inbox);
                        shared.wake.notify_one();
                    }
                }
                state = states.recv() => {
                    if self.config.adopt_trial_prior
                        && let Some(p) = trial_prior(&state)
                        && p != current_prior
                    {
                        current_prior = p;
                        shared.lock().prior = Some(p);
                        shared.wake.notify_one();
                    }
                }
                _ = tick.tick() => {
                    let alive = worker_alive.load(Relaxed);
                    let (state, issues) = if alive {
                        (v1::HealthState::Ok, Vec::new())
                    } else {
                        (v1::HealthState::Error, vec!["estimator thread stopped".to_owned()])
                    };
                    if let Err(e) = health.report(state, issues, &counters.snapshot()).await {
                        warn!("health not reported: {e}");
                    }
                    if !alive {
                        break Err("gp estimator thread stopped".into());
                    }
                }
            }
        };
        shared.lock().stop = true;
        shared.wake.notify_one();
        let joined = tokio::task::spawn_blocking(move || thread.join()).await;
        if !matches!(joined, Ok(Ok(()))) {
            warn!("gp estimator thread ended abnormally");
        }
        result
    }
}

#[cfg(test)]
mod tests {
    use std::time::Duration;

    use teleop_bus::{BusConfig, Site, Subscriber, free_loopback_port};
    use teleop_shape::{Mesh, bench::BenchScene, scene::chamfer_to_box};

    use super::*;

    const WAIT: Duration = Duration::from_secs(60);

    fn scene_config(grid: usize) -> GpEstimatorConfig {
        let scene = BenchScene::paper_o1();
        GpEstimatorConfig {
            prior_center_m: scene.prior.center_m,
            prior_radius_m: scene.prior.radius_m,
            bounds_min_m: scene.bounds.min_m,
            bounds_max_m: scene.bounds.max_m,
            grid,
            ..GpEstimatorConfig::default()
        }
    }

    async fn two_sites() -> (Bus, Bus) {
        let port = free_loopback_port().expect("free port");
        let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.expect("follower");
        let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.expect("leader");
        // Wait until the leader's trial commands reach the follower: the peers are connected.
        let probe = follower.subscriber(&keys::TRIAL_COMMAND, SubscribeOptions::default()).await.expect("sub");
        let publisher = leader.publisher(&keys::TRIAL_COMMAND, "experiment").await.expect("pub");
        let deadline = Instant::now() + WAIT;
        loop {
            publisher.put(&mut v1::TrialCommand::default()).await.expect("put");
            if probe.recv_timeout(Duration::from_millis(100)).await.is_ok() {
                break;
            }
            assert!(Instant::now() < deadline, "sites never connected");
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        (leader, follower)
    }

    /// Waits until `meshes` (on the leader) is known to the follower's session: a put before
    /// the subscription has propagated reaches nobody, and the estimator publishes its prior
    /// only once. Probes are empty non-prior meshes, drained before returning.
    async fn mesh_subscription_reaches(follower: &Bus, meshes: &Subscriber<v1::ShapeMesh>) {
        let probe = follower.publisher(&keys::SHAPE_MESH, "probe").await.expect("pub");
        let deadline = Instant::now() + WAIT;
        loop {
            probe.put(&mut v1::ShapeMesh::default()).await.expect("put");
            if meshes.recv_timeout(Duration::from_millis(100)).await.is_ok() {
                break;
            }
            assert!(Instant::now() < deadline, "the mesh subscription never reached the follower");
        }
        tokio::time::sleep(Duration::from_millis(300)).await;
        while meshes.try_recv().is_some() {}
    }

    async fn next_mesh(
        sub: &Subscriber<v1::ShapeMesh>,
        what: &str,
        done: impl Fn(&v1::ShapeMesh) -> bool,
    ) -> v1::ShapeMesh {
        let deadline = Instant::now() + WAIT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match sub.recv_timeout(left).await {
                Ok(m) if done(&m) => return m,
                Ok(_) => {}
                Err(_) => panic!("no mesh {what} within {WAIT:?}"),
            }
        }
    }

    fn to_mesh(msg: &v1::ShapeMesh) -> Mesh {
        Mesh {
            vertices: msg.vertices_m.chunks(3).map(|c| [f64::from(c[0]), f64::from(c[1]), f64::from(c[2])]).collect(),
            triangles: msg.indices.chunks(3).map(|c| [c[0], c[1], c[2]]).collect(),
            normals: msg.normals.chunks(3).map(|c| [f64::from(c[0]), f64::from(c[1]), f64::from(c[2])]).collect(),
            variance: msg.variance.iter().map(|v| f64::from(*v)).collect(),
        }
    }

    fn contacts_msg(points: &[[f64; 3]]) -> v1::Contacts {
        v1::Contacts {
            header: None,
            points: points
                .iter()
                .map(|p| v1::ContactPoint {
                    position_m: Some(v1::Vector3 { x: p[0], y: p[1], z: p[2] }),
                    stamp_ns: teleop_bus::now_ns(),
                    ..v1::ContactPoint::default()
                })
                .collect(),
        }
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn mesh_converges_to_the_box_under_a_fast_contact_stream() {
        let (leader, follower) = two_sites().await;
        let meshes = leader.subscriber(&keys::SHAPE_MESH, SubscribeOptions::default().queue(1024)).await.expect("sub");
        mesh_subscription_reaches(&follower, &meshes).await;
        let service = GpEstimatorService::new(scene_config(40)).expect("config");
        let counters = service.counters();
        let shutdown = Shutdown::new();
        let task = tokio::spawn(service.run(follower.clone(), shutdown.clone()));

        // Before any contact: the prior hemisphere.
        let prior = next_mesh(&meshes, "for the prior", |m| m.is_prior).await;
        assert_eq!(prior.revision, 1);
        assert_eq!(prior.contact_count, 0);
        assert!(!prior.indices.is_empty() && prior.variance.iter().all(|v| *v == 1.0));
        assert_eq!(prior.stage_ms.len(), 4);
        let scene = BenchScene::paper_o1();
        let prior_chamfer = chamfer_to_box(&to_mesh(&prior), &scene.object, 4000, 1).mean_m();

        // 400 contacts/s: 5 per message every 12.5 ms, 240 contacts in 0.6 s, plus bad ones.
        let contacts = scene.contacts(240, 5);
        let publisher = follower.publisher(&keys::CONTACTS, "contacts").await.expect("pub");
        let started = Instant::now();
        let mut sent_messages = 0u64;
        for chunk in contacts.chunks(5) {
            publisher.put(&mut contacts_msg(chunk)).await.expect("put");
            sent_messages += 1;
            tokio::time::sleep(Duration::from_micros(12_500)).await;
        }
        let mut bad = contacts_msg(&[[f64::NAN, 0.0, 0.0], [0.0, f64::INFINITY, 0.0]]);
        bad.points.push(v1::ContactPoint::default()); // no position at all
        publisher.put(&mut bad).await.expect("put");
        sent_messages += 1;
        let streaming_s = started.elapsed().as_secs_f64();

        // The newest contacts are in the mesh once the stream stops.
        let last = next_mesh(&meshes, "with every contact", |m| m.contact_count as usize == contacts.len()).await;
        let total_s = started.elapsed().as_secs_f64();
        assert!(!last.is_prior);
        let stats = meshes.stats().snapshot();
        // At most 20 Hz: the worker starts an update at most every 50 ms (one slack for the prior).
        #[allow(clippy::cast_precision_loss)]
        let received = (stats.received.saturating_sub(1)) as f64;
        assert!(received <= total_s * 20.0 + 2.0, "{received} meshes in {total_s:.2} s");
        assert!(received >= 2.0, "meshes should follow the stream, got {received}");
        // The bad message came last: the mesh with every good contact can arrive before the
        // service has taken it.
        let deadline = Instant::now() + Duration::from_secs(30);
        while counters.messages.load(Relaxed) < sent_messages && Instant::now() < deadline {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        assert_eq!(counters.messages.load(Relaxed), sent_messages);
        assert_eq!(counters.contacts_bad.load(Relaxed), 3);
        assert_eq!(counters.contacts_added.load(Relaxed), contacts.len() as u64);
        // Revisions increase; the mesh is the box.
        assert!(last.revision > 1);
        let chamfer = chamfer_to_box(&to_mesh(&last), &scene.object, 4000, 1).mean_m();
        assert!(chamfer < 0.5 * prior_chamfer, "chamfer {chamfer} vs prior {prior_chamfer}");
        assert!(chamfer < 0.004, "chamfer {chamfer} m at 40³ with {} contacts", contacts.len());
        let v = last.variance.iter().copied().fold(f32::INFINITY, f32::min);
        assert!(v < 1e-3, "variance near contacts {v}");
        assert_eq!(last.vertices_m.len(), last.normals.len());
        assert_eq!(last.vertices_m.len(), 3 * last.variance.len());
        let _ = streaming_s;

        // Nothing changes without contacts: no new mesh.
        tokio::time::sleep(Duration::from_millis(300)).await;
        while meshes.try_recv().is_some() {}
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(meshes.try_recv().is_none(), "a mesh was published without a change");

        // An empty message and a message of contacts identical to a kept one: counted, and
        // still no new mesh (every copy is merged, the estimate is unchanged).
        publisher.put(&mut contacts_msg(&[])).await.expect("put");
        publisher.put(&mut contacts_msg(&[contacts[0]; 5])).await.expect("put");
        sent_messages += 2;
        let deadline = Instant::now() + Duration::from_secs(30);
        while (counters.messages.load(Relaxed) < sent_messages || counters.contacts_merged.load(Relaxed) < 5)
            && Instant::now() < deadline
        {
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
        assert_eq!(counters.messages.load(Relaxed), sent_messages);
        assert_eq!(counters.messages_empty.load(Relaxed), 1);
        assert_eq!(counters.contacts_merged.load(Relaxed), 5);
        assert_eq!(counters.contacts_added.load(Relaxed), contacts.len() as u64);
        tokio::time::sleep(Duration::from_millis(300)).await;
        assert!(meshes.try_recv().is_none(), "a mesh was published for merged contacts only");

        // A trial reset brings the prior back.
        let commands = leader.publisher(&keys::TRIAL_COMMAND, "experiment").await.expect("pub");
        commands
            .put(&mut v1::TrialCommand { kind: v1::TrialCommandKind::Reset as i32, ..v1::TrialCommand::default() })
            .await
            .expect("put");
        let reset = next_mesh(&meshes, "after the reset", |m| m.is_prior).await;
        assert_eq!((reset.revision, reset.contact_count), (1, 0));
        assert_eq!(counters.resets.load(Relaxed), 1);

        shutdown.trigger();
        tokio::time::timeout(WAIT, task).await.expect("stops").expect("joins").expect("runs");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn adopts_the_trial_prior() {
        let (leader, follower) = two_sites().await;
        let meshes = leader.subscriber(&keys::SHAPE_MESH, SubscribeOptions::default().queue(64)).await.expect("sub");
        mesh_subscription_reaches(&follower, &meshes).await;
        let shutdown = Shutdown::new();
        let service = GpEstimatorService::new(scene_config(24)).expect("config");
        let task = tokio::spawn(service.run(follower.clone(), shutdown.clone()));
        next_mesh(&meshes, "for the prior", |m| m.is_prior).await;
        let states = follower.publisher(&keys::TRIAL_STATE, "trial").await.expect("pub");
        let state = v1::TrialState {
            prior_center_m: Some(v1::Vector3 { x: 0.02, y: -0.01, z: 0.0 }),
            prior_radius_m: 0.09,
            ..v1::TrialState::default()
        };
        let deadline = Instant::now() + WAIT;
        let adopted = loop {
            states.put(&mut state.clone()).await.expect("put");
            if let Ok(m) = meshes.recv_timeout(Duration::from_millis(200)).await
                && (m.prior_radius_m - 0.09).abs() < 1e-12
            {
                break m;
            }
            assert!(Instant::now() < deadline, "prior never adopted");
        };
        assert!(adopted.is_prior);
        let c = adopted.prior_center_m.expect("centre");
        assert!((c.x - 0.02).abs() < 1e-12 && (c.y + 0.01).abs() < 1e-12);
        for v in adopted.vertices_m.chunks(3) {
            let r =
                ((f64::from(v[0]) - 0.02).powi(2) + (f64::from(v[1]) + 0.01).powi(2) + f64::from(v[2]).powi(2)).sqrt();
            assert!((r - 0.09).abs() < 0.01, "vertex at radius {r}");
        }
        shutdown.trigger();
        tokio::time::timeout(WAIT, task).await.expect("stops").expect("joins").expect("runs");
    }

    #[test]
    fn configuration_parses_and_bad_values_are_refused() {
        let cfg: GpEstimatorConfig =
            toml::from_str("grid = 48\nnoise_var = 1e-3\nkernel_radius_m = 0.3\ncap_policy = \"reject_new\"\n")
                .expect("parses");
        assert_eq!(cfg.grid, 48);
        assert_eq!(cfg.kernel_radius_m, Some(0.3));
        assert_eq!(cfg.cap_policy, CapPolicy::RejectNew);
        assert!(GpEstimatorService::new(cfg).is_ok());
        assert!(toml::from_str::<GpEstimatorConfig>("gird = 3\n").is_err());
        for bad in [
            GpEstimatorConfig { grid: 1, ..GpEstimatorConfig::default() },
            GpEstimatorConfig { kernel_radius_m: Some(0.0), ..GpEstimatorConfig::default() },
            GpEstimatorConfig { noise_var: -1.0, ..GpEstimatorConfig::default() },
            GpEstimatorConfig { prior_radius_m: 0.0, ..GpEstimatorConfig::default() },
            GpEstimatorConfig { bounds_max_m: [0.30, 0.04, 0.20], ..GpEstimatorConfig::default() },
            GpEstimatorConfig { max_rate_hz: 0.0, ..GpEstimatorConfig::default() },
        ] {
            assert!(GpEstimatorService::new(bad).is_err());
        }
    }
}
