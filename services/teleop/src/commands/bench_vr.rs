//! `teleop bench vr`: how long a GP mesh takes from the bus to the headset's socket, and how
//! big its frame is, for meshes of 1k / 5k / 20k triangles.
//!
//! Both sites run in this process over TCP loopback, as in `teleop demo`. A follower publisher
//! puts a mesh on the bus; the bridge (leader) decodes, validates, encodes and writes it to a
//! WebSocket page. Per mesh we record, from the bus message's stamp (taken in `put`): the frame
//! encoded, the frame written to the page's socket ("leaving the bridge"), and the frame
//! received and decoded by a Rust client of the page's format. Sizes alternate in blocks so
//! that machine load hits every size alike.

use std::time::Duration;

use anyhow::{Context as _, bail};
use prost::Message as _;
use teleop_bus::{Bus, BusConfig, Service, Shutdown, Site, free_loopback_port, keys, now_ns};
use teleop_msgs::v1;
use teleop_vr_bridge::{VrBridge, VrBridgeConfig, meshgen, wire::ServerFrame, ws_client::SceneClient};

use crate::{cli::BenchVrArgs, runtime};

#[derive(Default)]
struct Samples {
    encoded_ns: Vec<i64>,
    sent_ns: Vec<i64>,
    received_ns: Vec<i64>,
    frame_bytes: usize,
    proto_bytes: usize,
    vertices: usize,
    triangles: usize,
}

/// The samples are kept in arrival order; percentiles want them sorted.
fn percentile_ms(v: &[i64], p: f64) -> f64 {
    let mut s = v.to_vec();
    s.sort_unstable();
    super::percentile::percentile_ms(&s, p)
}

fn mesh_msg(triangles: usize, revision: u64) -> v1::ShapeMesh {
    let m = meshgen::sphere(triangles, [0.55, 0.0, 0.06], 0.06);
    let nv = m.vertex_count();
    v1::ShapeMesh {
        variance: (0..nv).map(|i| (i as f32 * 0.618_034).fract()).collect(),
        vertices_m: m.vertices,
        normals: m.normals,
        indices: m.indices,
        contact_count: 50,
        revision,
        prior_center_m: Some(v1::Vector3 { x: 0.55, y: 0.0, z: 0.0 }),
        prior_radius_m: 0.12,
        ..Default::default()
    }
}

pub fn run(args: BenchVrArgs) -> anyhow::Result<()> {
    if args.samples == 0 || args.triangles.is_empty() {
        bail!("--samples and --triangles must not be empty");
    }
    let rt = runtime::build_runtime()?;
    rt.block_on(async move {
        let port = free_loopback_port().context("free port")?;
        let follower = Bus::open(Site::Follower, &BusConfig::loopback_listener(port)).await.context("follower bus")?;
        let leader = Bus::open(Site::Leader, &BusConfig::loopback_connector(port)).await.context("leader bus")?;
        let bridge = VrBridge::new(VrBridgeConfig { listen: "127.0.0.1:0".into(), ..VrBridgeConfig::default() });
        let handle = bridge.handle();
        let shutdown = Shutdown::new();
        let task = tokio::spawn(bridge.run(leader.clone(), shutdown.clone()));
        let addr = handle.addresses(Duration::from_secs(20)).await.context("the bridge did not start")?.http;
        let hub = handle.hub().context("bridge hub")?;
        let mut client = SceneClient::connect(addr).await.context("connecting a page")?;
        let publisher = follower.publisher(&keys::SHAPE_MESH, "gp").await?;

        let mut revision = 0u64;
        let meshes: Vec<v1::ShapeMesh> = args.triangles.iter().map(|&t| mesh_msg(t, 0)).collect();
        let mut results: Vec<Samples> = meshes
            .iter()
            .map(|m| Samples {
                proto_bytes: m.encoded_len(),
                vertices: m.vertices_m.len() / 3,
                triangles: m.indices.len() / 3,
                ..Samples::default()
            })
            .collect();
        // One mesh through: the link and the subscription are up.
        let mut first = meshes[0].clone();
        let deadline = tokio::time::Instant::now() + Duration::from_secs(30);
        loop {
            revision += 1;
            first.revision = revision;
            publisher.put(&mut first).await?;
            let r = revision;
            let seen = client.wait_for(Duration::from_millis(300), |f| matches!(f, ServerFrame::Mesh(m) if m.revision == r).then_some(())).await;
            if seen.is_ok() {
                break;
            }
            if tokio::time::Instant::now() > deadline {
                bail!("no mesh reached the page in 30 s");
            }
        }
        let warmup = 3;
        let blocks = 4.min(args.samples);
        let per_block = args.samples.div_ceil(blocks);
        for block in 0..blocks {
            for (i, base) in meshes.iter().enumerate() {
                for k in 0..per_block + if block == 0 { warmup } else { 0 } {
                    let mut m = base.clone();
                    revision += 1;
                    m.revision = revision;
                    let _ = hub.take_mesh_timings();
                    publisher.put(&mut m).await?;
                    let stamp = m.header.as_ref().map_or(0, |h| h.stamp_ns);
                    let r = revision;
                    let received = client
                        .wait_for(Duration::from_secs(10), |f| matches!(f, ServerFrame::Mesh(x) if x.revision == r).then(now_ns))
                        .await
                        .map_err(|e| anyhow::anyhow!("mesh {r}: {e}"))?;
                    // The page can hold the frame before the bridge's sender has recorded
                    // that it finished sending it: give the record a moment to land.
                    let mut timing = None;
                    for _ in 0..200 {
                        timing = hub.take_mesh_timings().into_iter().find(|t| t.revision == r);
                        if timing.is_some() {
                            break;
                        }
                        tokio::time::sleep(Duration::from_millis(5)).await;
                    }
                    let timing = timing.with_context(|| format!("the bridge recorded no send time for mesh {r}"))?;
                    if block == 0 && k < warmup {
                        continue;
                    }
                    let s = &mut results[i];
                    s.frame_bytes = timing.frame_bytes;
                    s.encoded_ns.push(timing.bus_to_encoded_ns);
                    s.sent_ns.push(timing.bus_to_sent_ns);
                    s.received_ns.push(received - stamp);
                    // The GP republishes at most at 20 Hz: leave the bridge the same room.
                    tokio::time::sleep(Duration::from_millis(50)).await;
                }
            }
        }
        shutdown.trigger();
        let _ = tokio::time::timeout(Duration::from_secs(10), task).await;
        let _ = leader.close().await;
        let _ = follower.close().await;

        println!("teleop bench vr: GP mesh from the bus to the page (both sites in this process, TCP loopback)");
        println!("  times from the bus message's stamp; median / p99 over {} meshes per size", results[0].sent_ns.len());
        println!(
            "  {:>9} {:>8} {:>11} {:>11} {:>6}   {:>17} {:>17} {:>17}",
            "triangles", "vertices", "protobuf B", "frame B", "ratio", "encoded ms", "left bridge ms", "page decoded ms"
        );
        let mut json = Vec::new();
        for s in &results {
            let f = |v: &[i64]| format!("{:>7.2} / {:>7.2}", percentile_ms(v, 0.5), percentile_ms(v, 0.99));
            println!(
                "  {:>9} {:>8} {:>11} {:>11} {:>6.3}   {} {} {}",
                s.triangles,
                s.vertices,
                s.proto_bytes,
                s.frame_bytes,
                s.frame_bytes as f64 / s.proto_bytes as f64,
                f(&s.encoded_ns),
                f(&s.sent_ns),
                f(&s.received_ns)
            );
            json.push(format!(
                "{{\"triangles\":{},\"vertices\":{},\"protobuf_bytes\":{},\"frame_bytes\":{},\"encoded_p50_ms\":{:.3},\"sent_p50_ms\":{:.3},\"sent_p99_ms\":{:.3},\"received_p50_ms\":{:.3},\"received_p99_ms\":{:.3}}}",
                s.triangles,
                s.vertices,
                s.proto_bytes,
                s.frame_bytes,
                percentile_ms(&s.encoded_ns, 0.5),
                percentile_ms(&s.sent_ns, 0.5),
                percentile_ms(&s.sent_ns, 0.99),
                percentile_ms(&s.received_ns, 0.5),
                percentile_ms(&s.received_ns, 0.99)
            ));
        }
        if args.json {
            println!("{{\"bench\":\"vr\",\"sizes\":[{}]}}", json.join(","));
        }
        Ok(())
    })
}
