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

/// Ask `check` every 20 ms until it gives a value, for at most 10 s: for a state that the server
/// reaches just after the event a test saw (a slot freed once a closed connection is noticed).
pub async fn eventually<T>(what: &str, mut check: impl AsyncFnMut() -> Option<T>) -> T {
    let since = std::time::Instant::now();
    loop {
        if let Some(found) = check().await {
            return found;
        }
        assert!(
            since.elapsed() < std::time::Duration::from_secs(10),
            "{what}: not within 10 s"
        );
        tokio::time::sleep(std::time::Duration::from_millis(20)).await;
    }
}

/// A live session with `query`, once the server has a slot for it (a 503 is asked again).
pub async fn connect_when_free(addr: SocketAddr, query: &str) -> Socket {
    let url = format!("ws://{addr}/v1/stream?{query}");
    eventually(
        "a free live session slot",
        async || match tokio_tungstenite::connect_async(&url).await {
            Ok((socket, _)) => Some(socket),
            Err(tokio_tungstenite::tungstenite::Error::Http(r)) if r.status() == 503 => None,
            Err(e) => panic!("{e}"),
        },
    )
    .await
}

/// `/health` answers 200.
pub async fn healthy(addr: SocketAddr) {
    eventually("a 200 from /health", async || {
        let status = tokio::task::spawn_blocking(move || request(addr, "GET", "/health", &[]))
            .await
            .unwrap()
            .map_or(0, |r| r.status);
        (status == 200).then_some(())
    })
    .await
}

/// One request through the blocking client, off the runtime's threads.
pub async fn call(addr: SocketAddr, method: &'static str, path: &str, body: Vec<u8>) -> Reply {
    let path = path.to_string();
    tokio::task::spawn_blocking(move || request(addr, method, &path, &body))
        .await
        .unwrap()
        .unwrap()
}
