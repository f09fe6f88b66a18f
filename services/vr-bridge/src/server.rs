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
    let counters: serde_json::Map<String, serde_json::Value> =
        st.hub.counters.snapshot().into_iter().map(|(k, v)| (k.to_owned(), v.into())).collect();
    axum::Json(serde_json::json!({ "counters": counters })).into_response()
}

pub fn router(hub: Arc<Hub>, shared: Arc<Shared>, shutdown: Shutdown) -> Router {
    Router::new()
        .route("/ws", get(ws))
        .route("/api/state", get(api_state))
        .fallback(get(static_file))
        .with_state(AppState { hub, shared, shutdown })
}

/// Serves plain HTTP until shutdown.
pub async fn serve_http(listener: TcpListener, app: Router, shutdown: Shutdown) -> std::io::Result<()> {
    axum::serve(listener, app).with_graceful_shutdown(async move { shutdown.wait().await }).await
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
            let stream = match tokio::time::timeout(std::time::Duration::from_secs(10), acceptor.accept(tcp)).await {
                Ok(Ok(s)) => s,
                // Browsers probe and drop connections while the user accepts the certificate.
                Ok(Err(e)) => return debug!(%peer, "TLS handshake: {e}"),
                Err(_) => return debug!(%peer, "TLS handshake timed out"),
            };
            let builder = auto::Builder::new(TokioExecutor::new());
            let conn = builder.serve_connection_with_upgrades(TokioIo::new(stream), TowerToHyperService::new(app));
            tokio::select! {
                () = sd.wait() => {}
                r = conn => if let Err(e) = r { debug!(%peer, "https connection: {e}") },
            }
        });
    }
}

#[cfg(test)]
mod tests {
    use super::asset;

    /// The values of `attr="…"` in `html` that name a file of the page (not a URL elsewhere).
    fn local_refs<'a>(html: &'a str, attr: &str) -> Vec<&'a str> {
        let needle = format!("{attr}=\"");
        html.match_indices(&needle)
            .filter_map(|(i, _)| {
                let rest = &html[i + needle.len()..];
                rest.find('"').map(|end| &rest[..end])
            })
            .filter(|v| !v.contains("://") && !v.starts_with("data:"))
            .collect()
    }

    // Every file the page asks for is embedded: a missing one is a 404 in the browser's
    // console (the browser asks for /favicon.ico on its own unless the page names an icon).
    #[test]
    fn every_file_the_page_names_is_embedded() {
        let index = asset("/").expect("index.html embedded");
        let html = std::str::from_utf8(index.bytes).expect("utf-8 page");
        let mut refs = local_refs(html, "href");
        refs.extend(local_refs(html, "src"));
        // The import map's module addresses ("three": "./js/…").
        refs.extend(html.split('"').filter(|s| s.starts_with("./") && s.ends_with(".js")));
        assert!(refs.len() >= 4, "page references found: {refs:?}");
        for r in &refs {
            let path = r.trim_start_matches("./");
            assert!(asset(path).is_some(), "{r} is named by index.html but not embedded");
        }
        assert!(
            local_refs(html, "href").iter().any(|r| asset(r).is_some_and(|a| a.mime == "image/svg+xml")),
            "the page names its icon"
        );
    }

    #[test]
    fn unknown_paths_are_not_found_and_root_is_the_page() {
        assert!(asset("/favicon.ico").is_none());
        assert_eq!(asset("/").map(|a| a.path), Some("index.html"));
    }
}
