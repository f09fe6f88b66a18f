//! A WebSocket client of the scene stream, for tests, the benchmark and tools: it decodes
//! frames with [`crate::wire::decode_server_frame`], the Rust twin of the page's decoder.

use std::time::Duration;

use bytes::Bytes;
use futures_util::{SinkExt, StreamExt};
use tokio::net::TcpStream;
use tokio_tungstenite::{MaybeTlsStream, WebSocketStream, tungstenite::Message};

use crate::wire::{self, ServerFrame};

#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    #[error("websocket: {0}")]
    Ws(#[from] tokio_tungstenite::tungstenite::Error),
    #[error("timed out after {0:?}")]
    Timeout(Duration),
    #[error("connection closed")]
    Closed,
    #[error("undecodable frame: {0}")]
    Frame(#[from] crate::FrameError),
}

pub struct SceneClient {
    ws: WebSocketStream<MaybeTlsStream<TcpStream>>,
}

impl std::fmt::Debug for SceneClient {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("SceneClient")
    }
}

impl SceneClient {
    /// Connects to `ws://addr/ws`.
    pub async fn connect(addr: std::net::SocketAddr) -> Result<Self, ClientError> {
        let (ws, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/ws")).await?;
        Ok(Self { ws })
    }

    /// The next binary message, raw.
    pub async fn next_raw(&mut self, timeout: Duration) -> Result<Bytes, ClientError> {
        loop {
            let msg = tokio::time::timeout(timeout, self.ws.next()).await.map_err(|_| ClientError::Timeout(timeout))?;
            match msg {
                Some(Ok(Message::Binary(b))) => return Ok(b),
                Some(Ok(Message::Close(_))) | None => return Err(ClientError::Closed),
                Some(Ok(_)) => {}
                Some(Err(e)) => return Err(e.into()),
            }
        }
    }

    pub async fn next_frame(&mut self, timeout: Duration) -> Result<(ServerFrame, usize), ClientError> {
        let raw = self.next_raw(timeout).await?;
        Ok((wire::decode_server_frame(&raw)?, raw.len()))
    }

    /// Reads frames until `pick` accepts one (or the deadline passes).
    pub async fn wait_for<T>(
        &mut self,
        timeout: Duration,
        mut pick: impl FnMut(&ServerFrame) -> Option<T>,
    ) -> Result<T, ClientError> {
        let deadline = tokio::time::Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(tokio::time::Instant::now());
            let (f, _) = self.next_frame(left).await?;
            if let Some(t) = pick(&f) {
                return Ok(t);
            }
        }
    }

    pub async fn send_raw(&mut self, bytes: impl Into<Bytes>) -> Result<(), ClientError> {
        self.ws.send(Message::Binary(bytes.into())).await?;
        Ok(())
    }

    pub async fn send_text(&mut self, text: &str) -> Result<(), ClientError> {
        self.ws.send(Message::Text(text.into())).await?;
        Ok(())
    }
}
