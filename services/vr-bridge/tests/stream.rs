//! The scene stream end to end on loopback: bus (follower) → bridge (leader) → WebSocket →
//! the Rust decoder of the page's format. Generous timeouts; no timing assertions.

use std::{net::SocketAddr, path::PathBuf, time::Duration};

use teleop_bus::{Bus, BusConfig, Service, Shutdown, Site, SubscribeOptions, free_loopback_port, keys};
use teleop_msgs::v1;
use teleop_vr_bridge::{
    VrBridge, VrBridgeConfig, VrBridgeHandle, meshgen,
    wire::{self, ServerFrame},
    ws_client::{ClientError, SceneClient},
};

const WAIT: Duration = Duration::from_secs(20);

struct Rig {
    follower: Bus,
    leader: Bus,
    handle: VrBridgeHandle,
    addr: SocketAddr,
    shutdown: Shutdown,
    task: tokio::task::JoinHandle<Result<(), teleop_bus::service::ServiceError>>,
}

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures").join(name)
}

async fn rig(mut config: VrBridgeConfig) -> Rig {
    let port = free_loopback_port().expect("port");
    let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.expect("follower bus");
    let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.expect("leader bus");
    config.listen = "127.0.0.1:0".into();
    config.urdf = fixture("two_joint_arm.urdf");
    let bridge = VrBridge::new(config);
    let handle = bridge.handle();
    let shutdown = Shutdown::new();
    let task = tokio::spawn(bridge.run(leader.clone(), shutdown.clone()));
    let addr = handle.addresses(WAIT).await.expect("bridge listens").http;
    Rig { follower, leader, handle, addr, shutdown, task }
}

impl Rig {
    async fn stop(self) {
        self.shutdown.trigger();
        let r = tokio::time::timeout(WAIT, self.task).await.expect("bridge stops").expect("no panic");
        r.expect("bridge ran cleanly");
        let _ = self.leader.close().await;
        let _ = self.follower.close().await;
    }
}

fn mesh(tris: usize, revision: u64) -> v1::ShapeMesh {
    let m = meshgen::sphere(tris, [0.55, 0.0, 0.05], 0.06);
    let nv = m.vertex_count();
    v1::ShapeMesh {
        // Variance values whose bit patterns are all different: any reordering or rounding shows.
        variance: (0..nv).map(|i| (i as f32 * 0.618_034).fract()).collect(),
        vertices_m: m.vertices,
        normals: m.normals,
        indices: m.indices,
        is_prior: false,
        contact_count: 17,
        revision,
        prior_center_m: Some(v1::Vector3 { x: 0.55, y: 0.0, z: 0.0 }),
        prior_radius_m: 0.12,
        ..Default::default()
    }
}

/// Publishes `msg` every 100 ms until `client` sees a mesh of its revision (zenoh needs a
/// moment to propagate the subscription across the link); returns that frame.
async fn publish_mesh_until_seen(rig: &Rig, client: &mut SceneClient, msg: &v1::ShapeMesh) -> wire::MeshFrame {
    let publisher = rig.follower.publisher(&keys::SHAPE_MESH, "gp").await.expect("publisher");
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        assert!(tokio::time::Instant::now() < deadline, "mesh never arrived");
        publisher.put(&mut msg.clone()).await.expect("put");
        let got = client
            .wait_for(Duration::from_millis(150), |f| match f {
                ServerFrame::Mesh(m) if m.revision == msg.revision => Some(m.clone()),
                _ => None,
            })
            .await;
        match got {
            Ok(m) => return m,
            Err(ClientError::Timeout(_)) => {}
            Err(e) => panic!("client failed: {e}"),
        }
    }
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|f| f.to_bits()).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_mesh_from_the_bus_arrives_byte_exact() {
    let rig = rig(VrBridgeConfig::default()).await;
    let mut client = SceneClient::connect(rig.addr).await.expect("connects");
    let hello =
        client.wait_for(WAIT, |f| matches!(f, ServerFrame::Hello(_)).then_some(f.clone())).await.expect("hello");
    let ServerFrame::Hello(h) = hello else { unreachable!() };
    assert_eq!(h["controller"]["enabled"], false, "controller input is off by default");
    let robot = client
        .wait_for(WAIT, |f| if let ServerFrame::Robot(r) = f { Some(r.clone()) } else { None })
        .await
        .expect("robot");
    assert_eq!(robot["links"].as_array().map(Vec::len), Some(3));
    assert_eq!(robot["shapes"].as_array().map(Vec::len), Some(3));

    for (tris, revision) in [(1_000, 1), (20_000, 2)] {
        let sent = mesh(tris, revision);
        let got = publish_mesh_until_seen(&rig, &mut client, &sent).await;
        assert_eq!(bits(&got.vertices_m), bits(&sent.vertices_m), "vertices");
        assert_eq!(bits(&got.normals), bits(&sent.normals), "normals");
        assert_eq!(bits(&got.variance), bits(&sent.variance), "variance");
        assert_eq!(got.indices, sent.indices, "indices");
        assert_eq!((got.contact_count, got.is_prior), (17, false));
        assert!(got.seq > 0 && got.stamp_ns > 0, "the bus header's seq and stamp travel along");
        assert_eq!(got.prior_radius_m, 0.12);
    }
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_meshes_from_the_bus_are_counted_not_shown() {
    let rig = rig(VrBridgeConfig { max_mesh_triangles: 5_000, ..VrBridgeConfig::default() }).await;
    let mut client = SceneClient::connect(rig.addr).await.expect("connects");
    publish_mesh_until_seen(&rig, &mut client, &mesh(1_000, 1)).await;
    let publisher = rig.follower.publisher(&keys::SHAPE_MESH, "gp").await.expect("publisher");
    let hub = rig.handle.hub().expect("hub");
    let refused = || hub.counters.meshes_refused.load(std::sync::atomic::Ordering::Relaxed);
    let mut broken = mesh(1_000, 2);
    broken.indices[10] = 1 << 30;
    // The mesh stream is latest-wins: publish each bad mesh until it has been looked at.
    for (i, mut bad) in [broken, mesh(20_000, 3)].into_iter().enumerate() {
        let deadline = tokio::time::Instant::now() + WAIT;
        while refused() < i as u64 + 1 {
            assert!(tokio::time::Instant::now() < deadline, "bad mesh {i} not refused");
            publisher.put(&mut bad).await.expect("put");
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }
    let got = publish_mesh_until_seen(&rig, &mut client, &mesh(1_000, 4)).await;
    assert_eq!(got.revision, 4, "the page never saw revisions 2 and 3");
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn malformed_and_oversized_client_frames_do_not_affect_other_pages() {
    let config = VrBridgeConfig { max_bad_frames_per_client: 6, ..VrBridgeConfig::default() };
    let rig = rig(config).await;
    let mut good = SceneClient::connect(rig.addr).await.expect("good page");
    let mut noisy = SceneClient::connect(rig.addr).await.expect("noisy page");
    let mut huge = SceneClient::connect(rig.addr).await.expect("huge page");
    publish_mesh_until_seen(&rig, &mut good, &mesh(1_000, 1)).await;

    // Garbage of every kind: wrong version, unknown kind, length mismatch, server-only kind,
    // text, controller input while the controller mode is off.
    let ping = wire::encode_ping(1).to_vec();
    let mut wrong_version = ping.clone();
    wrong_version[0] = 2;
    let mut unknown_kind = ping.clone();
    unknown_kind[1] = 0x99;
    let mut wrong_len = ping.clone();
    wrong_len.push(0);
    noisy.send_raw(wrong_version).await.expect("send");
    noisy.send_raw(unknown_kind).await.expect("send");
    noisy.send_raw(wrong_len).await.expect("send");
    noisy.send_raw(wire::encode_pong(1, 1)).await.expect("send");
    noisy.send_text("{\"json\": true}").await.expect("send");
    let input = wire::ControllerInput {
        seq: 1,
        grip: true,
        tracked: true,
        trigger: 0.0,
        position_m: [0.0; 3],
        orientation: [0.0, 0.0, 0.0, 1.0],
    };
    // The sixth bad frame reaches the limit: the bridge hangs up on this page.
    noisy.send_raw(wire::encode_controller_input(&input)).await.expect("send");
    let closed = noisy.wait_for(WAIT, |_| None::<()>).await;
    assert!(
        matches!(closed, Err(ClientError::Closed) | Err(ClientError::Ws(_))),
        "noisy page disconnected: {closed:?}"
    );

    // A message above max_client_message_bytes is refused by the WebSocket layer itself.
    let _ = huge.send_raw(vec![0u8; 64 * 1024]).await;
    let closed = huge.wait_for(WAIT, |_| None::<()>).await;
    assert!(matches!(closed, Err(ClientError::Closed) | Err(ClientError::Ws(_))), "huge page disconnected: {closed:?}");

    // The well-behaved page still gets everything, and a valid ping is answered.
    good.send_raw(wire::encode_ping(42)).await.expect("ping");
    let token = good
        .wait_for(WAIT, |f| if let ServerFrame::Pong { token, .. } = f { Some(*token) } else { None })
        .await
        .expect("pong");
    assert_eq!(token, 42);
    let got = publish_mesh_until_seen(&rig, &mut good, &mesh(5_000, 2)).await;
    assert_eq!(got.indices.len(), mesh(5_000, 2).indices.len());

    let hub = rig.handle.hub().expect("hub");
    let c = |name: &str| hub.counters.snapshot().into_iter().find(|(n, _)| *n == name).map_or(0, |(_, v)| v);
    assert!(c("bad_client_frames") >= 6, "{:?}", hub.counters.snapshot());
    assert_eq!(c("clients_dropped_for_bad_input"), 1);
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn states_and_trial_reach_the_page() {
    let rig = rig(VrBridgeConfig::default()).await;
    let mut client = SceneClient::connect(rig.addr).await.expect("connects");
    let arm = rig.follower.publisher(&keys::ARM_STATE, "arm").await.expect("publisher");
    let trial = rig.follower.publisher(&keys::TRIAL_STATE, "trial").await.expect("publisher");
    let deadline = tokio::time::Instant::now() + WAIT;
    let (mut saw_arm, mut saw_trial) = (false, false);
    while !(saw_arm && saw_trial) {
        assert!(tokio::time::Instant::now() < deadline, "arm {saw_arm} trial {saw_trial}");
        arm.put(&mut v1::ArmState {
            joint_positions_rad: vec![0.25, -1.0],
            mode: v1::ArmMode::Running as i32,
            ..Default::default()
        })
        .await
        .expect("put");
        trial
            .put(&mut v1::TrialState {
                phase: v1::TrialPhase::Refine as i32,
                phase_remaining_s: 12.5,
                phase_duration_s: 20.0,
                trial_id: "t-1".into(),
                ..Default::default()
            })
            .await
            .expect("put");
        while let Ok((f, _)) = client.next_frame(Duration::from_millis(100)).await {
            match f {
                ServerFrame::Arm(a) => {
                    assert_eq!(a.positions_rad, vec![0.25, -1.0]);
                    saw_arm = true;
                }
                ServerFrame::Trial(t) => {
                    assert_eq!((t.phase, t.remaining_s, t.trial_id.as_str()), (3, 12.5, "t-1"));
                    saw_trial = true;
                }
                _ => {}
            }
        }
    }
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn controller_input_commands_the_arm_only_when_enabled_and_valid() {
    let mut config = VrBridgeConfig::default();
    config.controller.enabled = true;
    config.controller.command_frame = "tool0".into();
    config.controller.command_rate_hz = 100.0;
    let rig = rig(config).await;
    let commands =
        rig.follower.subscriber(&keys::ARM_COMMAND, SubscribeOptions::default().queue(4096)).await.expect("sub");
    let hand = rig.follower.subscriber(&keys::HAND_COMMAND, SubscribeOptions::latest()).await.expect("sub");
    let arm = rig.follower.publisher(&keys::ARM_STATE, "arm").await.expect("publisher");
    // The fixture arm straight up: tool0 at (0, 0, 0.5) in the base frame.
    let arm_state = || v1::ArmState { joint_positions_rad: vec![0.0, 0.0], ..Default::default() };
    let mut client = SceneClient::connect(rig.addr).await.expect("connects");
    let hello = client
        .wait_for(WAIT, |f| if let ServerFrame::Hello(h) = f { Some(h.clone()) } else { None })
        .await
        .expect("hello");
    assert_eq!(hello["controller"]["enabled"], true);
    let mut seq = 0;
    let mut sample = |grip: bool, x: f32, trigger: f32| {
        seq += 1;
        wire::encode_controller_input(&wire::ControllerInput {
            seq,
            grip,
            tracked: true,
            trigger,
            position_m: [x, 0.0, 1.0],
            orientation: [0.0, 0.0, 0.0, 1.0],
        })
    };
    // Grip while the arm reports its joints: the clutch anchors on tool0's pose, the target is it.
    let deadline = tokio::time::Instant::now() + WAIT;
    let enabled_at = |x: f64| loop {
        if let Some(c) = commands.try_recv() {
            if c.enable
                && c.target_pose.as_ref().and_then(|p| p.position_m.as_ref()).is_some_and(|p| (p.x - x).abs() < 1e-6)
            {
                return Some(c);
            }
        } else {
            return None;
        }
    };
    loop {
        assert!(tokio::time::Instant::now() < deadline, "clutch never engaged");
        arm.put(&mut arm_state()).await.expect("put");
        client.send_raw(sample(true, 0.0, 0.5)).await.expect("send");
        tokio::time::sleep(Duration::from_millis(30)).await;
        if enabled_at(0.0).is_some() {
            break;
        }
    }
    // Move the controller 5 cm along x: the target follows by 5 cm.
    let target = loop {
        assert!(tokio::time::Instant::now() < deadline, "target never moved");
        client.send_raw(sample(true, 0.05, 0.5)).await.expect("send");
        tokio::time::sleep(Duration::from_millis(30)).await;
        if let Some(c) = enabled_at(0.05) {
            break c;
        }
    };
    assert_eq!(target.frame, "tool0");
    let p = target.target_pose.and_then(|p| p.position_m).expect("target");
    assert!((p.x - 0.05).abs() < 1e-6 && p.y.abs() < 1e-6 && (p.z - 0.5).abs() < 1e-6, "{p:?}");
    let h = hand.recv_timeout(WAIT).await.expect("hand command");
    assert_eq!(h.joint_targets_rad.len(), 16);

    // A jump of 1 m is a tracking glitch: rejected, and the clutch releases.
    client.send_raw(sample(true, 1.05, 0.5)).await.expect("send");
    tokio::time::sleep(Duration::from_millis(100)).await;
    while commands.try_recv().is_some() {}
    tokio::time::sleep(Duration::from_millis(100)).await;
    let after: Vec<v1::ArmCommand> = std::iter::from_fn(|| commands.try_recv()).collect();
    assert!(!after.is_empty(), "the command stream keeps flowing");
    assert!(after.iter().all(|c| !c.enable), "no enabled command after a rejected sample");
    let rejected = client
        .wait_for(WAIT, |f| {
            if let ServerFrame::Control { rejected_inputs, .. } = f {
                (*rejected_inputs > 0).then_some(*rejected_inputs)
            } else {
                None
            }
        })
        .await
        .expect("control frame");
    assert_eq!(rejected, 1);

    // Grip again (the clutch re-anchors where the controller now is), then the page leaves
    // while the arm follows: the stream tells the follower to hold.
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        assert!(tokio::time::Instant::now() < deadline, "clutch never re-engaged");
        arm.put(&mut arm_state()).await.expect("put");
        client.send_raw(sample(true, 1.05, 0.5)).await.expect("send");
        tokio::time::sleep(Duration::from_millis(30)).await;
        if std::iter::from_fn(|| commands.try_recv()).any(|c| c.enable) {
            break;
        }
    }
    drop(client);
    let deadline = tokio::time::Instant::now() + WAIT;
    loop {
        assert!(tokio::time::Instant::now() < deadline, "no hold after the page left");
        if let Ok(c) = commands.recv_timeout(WAIT).await
            && !c.enable
            && c.hold
        {
            break;
        }
    }
    rig.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_is_served_from_the_binary() {
    let rig = rig(VrBridgeConfig::default()).await;
    for (path, needle) in
        [("/", "importmap"), ("/js/app.js", "immersive-vr"), ("/js/vendor/three/three.module.js", "three")]
    {
        let (status, headers, body) = http_get(rig.addr, path, None).await;
        assert_eq!(status, 200, "{path}");
        assert!(body.contains(needle), "{path}");
        let etag = headers.lines().find_map(|l| l.strip_prefix("etag: ")).expect("etag").trim().to_owned();
        let (status, _, _) = http_get(rig.addr, path, Some(&etag)).await;
        assert_eq!(status, 304, "{path} revalidates");
    }
    assert_eq!(http_get(rig.addr, "/nope.js", None).await.0, 404);
    rig.stop().await;
}

/// A minimal HTTP/1.1 GET (no client library needed for three requests).
async fn http_get(addr: SocketAddr, path: &str, etag: Option<&str>) -> (u16, String, String) {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let mut s = tokio::net::TcpStream::connect(addr).await.expect("connect");
    let extra = etag.map(|e| format!("If-None-Match: {e}\r\n")).unwrap_or_default();
    s.write_all(format!("GET {path} HTTP/1.1\r\nHost: localhost\r\n{extra}Connection: close\r\n\r\n").as_bytes())
        .await
        .expect("write");
    let mut buf = Vec::new();
    tokio::time::timeout(WAIT, s.read_to_end(&mut buf)).await.expect("response in time").expect("read");
    let text = String::from_utf8_lossy(&buf).to_string();
    let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
    let status = head.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
    (status, head.to_ascii_lowercase(), body.to_owned())
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn https_with_a_generated_certificate_serves_the_page() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    use tokio_rustls::rustls::{
        self,
        pki_types::{CertificateDer, ServerName, pem::PemObject},
    };
    let dir = std::env::temp_dir().join(format!("vr-https-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let mut config = VrBridgeConfig::default();
    config.https = Some(teleop_vr_bridge::config::HttpsConfig {
        listen: "127.0.0.1:0".into(),
        self_signed_dir: dir.clone(),
        ..Default::default()
    });
    let rig = rig(config).await;
    let https = rig.handle.addresses(WAIT).await.and_then(|a| a.https).expect("https address");
    let cert = CertificateDer::from_pem_file(dir.join("cert.pem")).expect("generated certificate");
    let mut roots = rustls::RootCertStore::empty();
    roots.add(cert).expect("trust it");
    #[allow(deprecated)]
    let provider = std::sync::Arc::new(rustls::crypto::ring::default_provider());
    let client = rustls::ClientConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .expect("versions")
        .with_root_certificates(roots)
        .with_no_client_auth();
    let connector = tokio_rustls::TlsConnector::from(std::sync::Arc::new(client));
    let tcp = tokio::net::TcpStream::connect(https).await.expect("connect");
    let mut tls = tokio::time::timeout(WAIT, connector.connect(ServerName::try_from("localhost").expect("name"), tcp))
        .await
        .expect("handshake in time")
        .expect("the certificate verifies for localhost");
    tls.write_all(b"GET / HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n").await.expect("write");
    let mut buf = Vec::new();
    let _ = tokio::time::timeout(WAIT, tls.read_to_end(&mut buf)).await.expect("response in time");
    let text = String::from_utf8_lossy(&buf);
    assert!(text.starts_with("HTTP/1.1 200"), "{}", text.lines().next().unwrap_or(""));
    assert!(text.contains("importmap"));
    rig.stop().await;
    let _ = std::fs::remove_dir_all(&dir);
}
