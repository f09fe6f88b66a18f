//! # teleop-vr-bridge: the operator's scene in a WebXR headset
//!
//! A leader-site service that serves a WebXR page (embedded in the binary, three.js vendored
//! under `web/static/vendor`) and streams the scene to it over a WebSocket in a compact
//! binary format ([`wire`]): arm and hand joint states, the GP mesh with its variance, the
//! trial's phase and countdowns, and a latency / health panel. The page draws the robot from
//! the URDF's primitives ([`robot`]), posed from the live joint states.
//!
//! It owns: the HTTP(S) server and its certificate ([`tls`]), the frame format, the hub of
//! latest frames shared by every page ([`hub`]), and the optional controller-input mode
//! ([`controller`]), in which the Quest controllers act as the leader device.
//!
//! It must never let anything a page sends reach the bus unvalidated, never let one page
//! slow down another or the bus (every stream is latest-wins per page), and never command
//! the arm unless the leader's configuration turned controller input on.

pub mod config;
pub mod controller;
pub mod error;
pub mod hub;
pub mod ingest;
pub mod meshgen;
pub mod robot;
pub mod server;
pub mod session;
pub mod synth;
pub mod tls;
pub mod wire;
pub mod ws_client;

use std::{net::SocketAddr, sync::Arc, time::Duration};

use teleop_bus::{Bus, Service, Shutdown, health::HealthReporter, service::ServiceError};
use teleop_msgs::v1::HealthState;
use tokio::{net::TcpListener, sync::watch, task::JoinSet};
use tracing::{info, warn};

pub use config::VrBridgeConfig;
pub use error::{BridgeError, FrameError, RobotError};

/// Name of the service (presence, health, source id of its commands).
pub const SERVICE: &str = "vr";

/// Where the bridge listens, once it does.
#[derive(Debug, Clone, PartialEq)]
pub struct Addresses {
    pub http: SocketAddr,
    pub https: Option<SocketAddr>,
}

impl Addresses {
    /// The page address to open on this host.
    #[must_use]
    pub fn page_url(&self) -> String {
        let host = if self.http.ip().is_unspecified() { "127.0.0.1".to_owned() } else { self.http.ip().to_string() };
        format!("http://{host}:{}/", self.http.port())
    }
}

/// A view of a running bridge: its addresses and its hub (counters, mesh timings).
#[derive(Debug, Clone)]
pub struct VrBridgeHandle {
    addresses: watch::Receiver<Option<Addresses>>,
    hub: watch::Receiver<Option<Arc<hub::Hub>>>,
}

impl VrBridgeHandle {
    /// Waits until the bridge listens (or `timeout`).
    pub async fn addresses(&self, timeout: Duration) -> Option<Addresses> {
        let mut rx = self.addresses.clone();
        let r = tokio::time::timeout(timeout, rx.wait_for(Option::is_some)).await;
        r.ok().and_then(|r| r.ok().and_then(|a| a.clone()))
    }

    #[must_use]
    pub fn hub(&self) -> Option<Arc<hub::Hub>> {
        self.hub.borrow().clone()
    }
}

/// The service.
#[derive(Debug)]
pub struct VrBridge {
    config: VrBridgeConfig,
    addresses: watch::Sender<Option<Addresses>>,
    hub: watch::Sender<Option<Arc<hub::Hub>>>,
}

impl VrBridge {
    #[must_use]
    pub fn new(config: VrBridgeConfig) -> Self {
        Self { config, addresses: watch::Sender::new(None), hub: watch::Sender::new(None) }
    }

    #[must_use]
    pub fn handle(&self) -> VrBridgeHandle {
        VrBridgeHandle { addresses: self.addresses.subscribe(), hub: self.hub.subscribe() }
    }

    fn hello(&self, robot_error: Option<&str>) -> serde_json::Value {
        let s = &self.config.scene;
        let c = &self.config.controller;
        serde_json::json!({
            "protocol": wire::VERSION,
            "service": SERVICE,
            "scene": {
                "eye_m": s.eye_m,
                "look_at_m": s.look_at_m,
                "table_height_m": s.table_height_m,
                "table_center_m": s.table_center_m,
                "table_size_m": s.table_size_m,
                "robot_opacity": s.robot_opacity,
                "default_prior_center_m": s.default_prior_center_m,
                "default_prior_radius_m": s.default_prior_radius_m,
            },
            "controller": {
                "enabled": c.enabled,
                "vibration_full_scale_n": c.vibration_full_scale_n,
            },
            "robot_error": robot_error,
        })
    }

    async fn run_inner(self, bus: Bus, shutdown: Shutdown) -> Result<(), BridgeError> {
        self.config.validate().map_err(BridgeError::Config)?;
        let cfg = &self.config;
        let urdf = robot::resolve(&cfg.urdf);
        let mut command_model = None;
        let (robot_json, robot_issue) = match robot::RobotModel::from_file(&urdf, &cfg.arm_joints, &cfg.hand_joints) {
            Ok(m) => {
                match m.link(&cfg.controller.command_frame) {
                    Some(link) => command_model = Some((m.clone(), link)),
                    None if cfg.controller.enabled => {
                        warn!(frame = %cfg.controller.command_frame, "commanded frame not in the URDF: the clutch cannot engage");
                    }
                    None => {}
                }
                info!(urdf = %m.source, links = m.links.len(), shapes = m.shapes.len(), arm = m.mapped(robot::JointSource::Arm),
                    hand = m.mapped(robot::JointSource::Hand), "robot model loaded");
                if !m.unmapped.is_empty() {
                    warn!("joints not in the URDF (drawn at 0): {}", m.unmapped.join(", "));
                }
                (m.to_json(), None)
            }
            Err(e) => {
                warn!("no robot model, the page shows no robot: {e}");
                (serde_json::Value::Null, Some(e.to_string()))
            }
        };
        let hello = wire::encode_json(wire::Kind::Hello, &self.hello(robot_issue.as_deref()))?;
        let robot = wire::encode_json(wire::Kind::Robot, &robot_json)?;
        let controller = cfg.controller.enabled.then(|| controller::Controller::new(cfg.controller.clone()));
        let hub = Arc::new(hub::Hub::new(hello, robot, controller, cfg));
        let shared = Arc::new(ingest::Shared::new(command_model));
        let mut tasks = JoinSet::new();
        ingest::start(&bus, &hub, &shared, cfg, &shutdown, &mut tasks).await?;
        ingest::start_controller_publisher(&bus, &hub, &shutdown, &mut tasks).await?;

        let app = server::router(Arc::clone(&hub), Arc::clone(&shared), shutdown.clone());
        let http = TcpListener::bind(&cfg.listen)
            .await
            .map_err(|source| BridgeError::Bind { addr: cfg.listen.clone(), source })?;
        let http_addr = http.local_addr().map_err(|source| BridgeError::Bind { addr: cfg.listen.clone(), source })?;
        let mut https_addr = None;
        if let Some(h) = &cfg.https {
            let files = tls::cert_files(h)?;
            if files.generated {
                info!(cert = %files.cert.display(), names = ?tls::subject_names(&h.hostnames), "generated a self-signed certificate");
            }
            let tls_config = tls::server_config(&files)?;
            let listener = TcpListener::bind(&h.listen)
                .await
                .map_err(|source| BridgeError::Bind { addr: h.listen.clone(), source })?;
            https_addr =
                Some(listener.local_addr().map_err(|source| BridgeError::Bind { addr: h.listen.clone(), source })?);
            let (app, sd) = (app.clone(), shutdown.clone());
            tasks.spawn(server::serve_https(listener, app, tls_config, sd));
        }
        {
            let (app, sd) = (app.clone(), shutdown.clone());
            tasks.spawn(async move {
                if let Err(e) = server::serve_http(http, app, sd).await {
                    warn!("http server: {e}");
                }
            });
        }
        let addresses = Addresses { http: http_addr, https: https_addr };
        info!(page = %addresses.page_url(), https = ?https_addr, controller_input = cfg.controller.enabled, "vr bridge listening");
        // The hub first: whoever waited for the addresses finds the hub there too.
        self.hub.send_replace(Some(Arc::clone(&hub)));
        self.addresses.send_replace(Some(addresses));

        let _presence = bus.declare_presence(SERVICE).await?;
        let mut health = HealthReporter::new(&bus, SERVICE).await?;
        let mut tick = tokio::time::interval(Duration::from_secs(1));
        loop {
            tokio::select! {
                () = shutdown.wait() => break,
                _ = tick.tick() => {}
            }
            let issues: Vec<String> = robot_issue.iter().cloned().collect();
            let state = if issues.is_empty() { HealthState::Ok } else { HealthState::Warn };
            if let Err(e) = health.report(state, issues, &hub.counters.snapshot()).await {
                warn!("health report: {e}");
            }
        }
        let _ = health.report(HealthState::Stopped, Vec::new(), &hub.counters.snapshot()).await;
        // Servers and sessions end on the same shutdown; give them a moment, then stop.
        let _ =
            tokio::time::timeout(Duration::from_secs(2), async { while tasks.join_next().await.is_some() {} }).await;
        tasks.abort_all();
        Ok(())
    }
}

impl Service for VrBridge {
    fn name(&self) -> &'static str {
        SERVICE
    }

    async fn run(self, bus: Bus, shutdown: Shutdown) -> Result<(), ServiceError> {
        self.run_inner(bus, shutdown).await.map_err(|e| Box::new(e) as ServiceError)
    }
}
