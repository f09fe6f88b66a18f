//! HTTP(S): the embedded page, `/ws` (the scene stream), `/api/state` (counters, JSON).

use std::{net::SocketAddr, sync::Arc};

use axum::{
    Router,
    extract::{State, WebSocketUpgrade},
    http::{HeaderMap, HeaderValue, StatusCode, Uri, header},
    response::{IntoResponse, Response},
    routing::get,
};
use hyper_util::{
    rt::{TokioExecutor, TokioIo},
    server::conn::auto,
    service::TowerToHyperService,
};
use teleop_bus::Shutdown;
use tokio::net::TcpListener;
use tracing::{debug, warn};

use crate::{hub::Hub, ingest::Shared, session};

/// One embedded file of the page.
#[derive(Debug)]
pub struct Asset {
    pub path: &'static str,
    pub bytes: &'static [u8],
    pub mime: &'static str,
    pub etag: &'static str,
}

include!(concat!(env!("OUT_DIR"), "/assets.rs"));

#[must_use]
pub fn asset(path: &str) -> Option<&'static Asset> {
    let path = path.trim_start_matches('/');
    let path = if path.is_empty() { "index.html" } else { path };
    ASSETS.iter().find(|a| a.path == path)
}

#[derive(Clone)]
struct AppState {
    hub: Arc<Hub>,
    shared: Arc<Shared>,
    shutdown: Shutdown,
}

async fn static_file(uri: Uri, headers: HeaderMap) -> Response {
    let Some(a) = asset(uri.path()) else {
        return (StatusCode::NOT_FOUND, "not found").into_response();
    };
    let etag = HeaderValue::from_static(a.etag);
    if headers.get(header::IF_NONE_MATCH) == Some(&etag) {
        return (StatusCode::NOT_MODIFIED, [(header::ETAG, etag)]).into_response();
    }
    (
        [
            (header::CONTENT_TYPE, HeaderValue::from_static(a.mime)),
            // Revalidate every load: a headset must never run a stale page against a new bridge.
            (header::CACHE_CONTROL, HeaderValue::from_static("no-cache")),
            (header::ETAG, etag),
        ],
        a.bytes,
    )
        .into_response()
}

async fn ws(State(st): State<AppState>, upgrade: WebSocketUpgrade) -> Response {
    use std::sync::atomic::Ordering::Relaxed;
    if st.hub.counters.clients_now.load(Relaxed) as usize >= st.hub.max_clients {
        st.hub.counters.clients_refused.fetch_add(1, Relaxed);
        return (StatusCode::SERVICE_UNAVAILABLE, "too many pages connected").into_response();
    }
    st.hub.counters.clients_accepted.fetch_add(1, Relaxed);
    let limit = st.hub.max_client_message_bytes;
    upgrade
        .max_message_size(limit)
        .max_frame_size(limit)
        .on_upgrade(move |socket| session::run(socket, st.hub, st.shared, st.shutdown))
}

async fn api_state(State(st): State<AppState>) -> Response {
    let counters: serde_json::Map<String, serde_json::Value> = st
        .hub
        .counters
        .snapshot()
        .into_iter()
        .map(|(k, v)| (k.to_owned(), v.into()))
        .collect();
    axum::Json(serde_json::json!({ "counters": counters })).into_response()
}

pub fn router(hub: Arc<Hub>, shared: Arc<Shared>, shutdown: Shutdown) -> Router {
    Router::new()
        .route("/ws", get(ws))
        .route("/api/state", get(api_state))
        .fallback(get(static_file))
        .with_state(AppState {
            hub,
            shared,
            shutdown,
        })
}

/// Serves plain HTTP until shutdown.
pub async fn serve_http(
    listener: TcpListener,
    app: Router,
    shutdown: Shutdown,
) -> std::io::Result<()> {
    axum::serve(listener, app)
        .with_graceful_shutdown(async move { shutdown.wait().await })
        .await
}

/// Serves HTTPS until shutdown: TLS per connection, then HTTP/1.1 or 2 with upgrades.
pub async fn serve_https(
    listener: TcpListener,
    app: Router,
    tls: Arc<tokio_rustls::rustls::ServerConfig>,
    shutdown: Shutdown,
) {
    let acceptor = tokio_rustls::TlsAcceptor::from(tls);
    loop {
        let (tcp, peer): (_, SocketAddr) = tokio::select! {
            () = shutdown.wait() => break,
            r = listener.accept() => match r {
                Ok(x) => x,
                Err(e) => {
                    warn!("https accept: {e}");
                    tokio::time::sleep(std::time::Duration::from_millis(50)).await;
                    continue;
                }
            },
        };
        let (acceptor, app, sd) = (acceptor.clone(), app.clone(), shutdown.clone());
        tokio::spawn(async move {
            let stream = match tokio::time::timeout(
                std::time::Duration::from_secs(10),
                acceptor.accept(tcp),
            )
            .await
            {
                Ok(Ok(s)) => s,
                // Browsers probe and drop connections while the user accepts the certificate.
                Ok(Err(e)) => return debug!(%peer, "TLS handshake: {e}"),
                Err(_) => return debug!(%peer, "TLS handshake timed out"),
            };
            let builder = auto::Builder::new(TokioExecutor::new());
            let conn = builder.serve_connection_with_upgrades(
                TokioIo::new(stream),
                TowerToHyperService::new(app),
            );
            tokio::select! {
                () = sd.wait() => {}
                r = conn => if let Err(e) = r { debug!(%peer, "https connection: {e}") },
            }
        });
    }
}
