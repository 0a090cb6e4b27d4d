//! Helpers shared by the service's tests.
#![allow(dead_code)] // each test file uses its own subset

use std::net::SocketAddr;
use std::path::Path;

use emoface::engine::Engine;
use emoface_server::client::{Reply, request};
use emoface_server::{Limits, default_engine, serve_listener};

/// The committed 16 kHz sentence, as a file's bytes.
pub fn speech_bytes() -> Vec<u8> {
    std::fs::read(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../emoface/tests/fixtures/speech/speech_16k.wav"),
    )
    .unwrap()
}

/// Start the service on an ephemeral loopback port; it lives until the test's runtime ends.
pub async fn start(limits: Limits) -> SocketAddr {
    start_with(default_engine(), limits).await
}

pub async fn start_with(engine: Box<dyn Engine + Send + Sync>, limits: Limits) -> SocketAddr {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(serve_listener(
        listener,
        engine,
        limits,
        std::future::pending(),
    ));
    addr
}

pub type Socket =
    tokio_tungstenite::WebSocketStream<tokio_tungstenite::MaybeTlsStream<tokio::net::TcpStream>>;

/// Open a live session with `query`.
pub async fn connect(addr: SocketAddr, query: &str) -> Socket {
    let (socket, _) = tokio_tungstenite::connect_async(format!("ws://{addr}/v1/stream?{query}"))
        .await
        .unwrap();
    socket
}

/// One request through the blocking client, off the runtime's threads.
pub async fn call(addr: SocketAddr, method: &'static str, path: &str, body: Vec<u8>) -> Reply {
    let path = path.to_string();
    tokio::task::spawn_blocking(move || request(addr, method, &path, &body))
        .await
        .unwrap()
        .unwrap()
}
