//! Connections: accepted up to a limit, their request heads read here (within a time and a size, or
//! a JSON error), then handed to hyper for one request each.
//!
//! hyper answers a head it cannot take (too long, too many headers, malformed) with an empty body
//! and has no header timeout unless it is given a timer; reading the head here first gives each of
//! these its JSON error and bounds what a slow or huge head can hold: [`MAX_HEAD_BYTES`] for at
//! most [`crate::Limits::header_timeout`].

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};

use axum::Router;
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::service::TowerToHyperService;
use serde_json::json;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore, watch};
use tower_http::add_extension::AddExtension;

use crate::Limits;
use crate::metrics::{Metrics, UNROUTED};

/// Largest request head (request line and headers).
pub const MAX_HEAD_BYTES: usize = 16 << 10;
/// Longest request line (method, target, version).
pub const MAX_REQUEST_LINE: usize = 8 << 10;
/// Most header fields in a request.
pub const MAX_HEADERS: usize = 64;

/// How long shutdown waits for open connections to finish: as long as a request can take (its
/// head, then the request timeout) and a live session's close handshake.
fn shutdown_grace(limits: &Limits) -> std::time::Duration {
    limits.header_timeout + limits.request_timeout + crate::live::CLOSE_WAIT
}

/// An accepted connection, in its requests' extensions: a WebSocket session holds it after the
/// upgrade, so that the session counts as an open connection and shutdown waits for it; `stopping`
/// turns true when the server stops taking connections.
pub(crate) struct OpenConnection {
    _slot: OwnedSemaphorePermit,
    pub(crate) stopping: watch::Receiver<bool>,
}

/// Accept connections until `shutdown`, then let open ones finish (up to [`shutdown_grace`]). Each
/// connection is served by the router `app` holds when it is accepted (the loading one, then the
/// service's); the answers given here, before routing, are counted in `metrics`.
pub(crate) async fn serve(
    listener: TcpListener,
    app: watch::Receiver<Router>,
    limits: Limits,
    metrics: &Arc<Metrics>,
    shutdown: impl std::future::Future<Output = ()>,
) {
    let open = Arc::new(Semaphore::new(limits.max_connections));
    let (stop, stopping) = watch::channel(false);
    let limits = Arc::new(limits);
    tokio::pin!(shutdown);
    loop {
        let stream = tokio::select! {
            () = &mut shutdown => break,
            accepted = listener.accept() => match accepted {
                Ok((stream, _)) => stream,
                // Out of file descriptors or a connection reset before it was accepted: wait a
                // moment rather than spin, and go on.
                Err(_) => {
                    tokio::time::sleep(std::time::Duration::from_millis(20)).await;
                    continue;
                }
            },
        };
        let accepted = Refusals {
            metrics: Arc::clone(metrics),
            since: std::time::Instant::now(),
        };
        let Ok(slot) = Arc::clone(&open).try_acquire_owned() else {
            tokio::spawn(accepted.refuse(
                stream,
                503,
                "Service Unavailable",
                "too many open connections; try again later".into(),
            ));
            continue;
        };
        let app = app.borrow().clone();
        let open = Arc::new(OpenConnection {
            _slot: slot,
            stopping: stopping.clone(),
        });
        let limits = Arc::clone(&limits);
        tokio::spawn(async move { connection(stream, app, &limits, open, accepted).await });
    }
    // Refused from now on, rather than left waiting in the backlog until the process exits.
    drop(listener);
    let _ = stop.send(true);
    let all = u32::try_from(limits.max_connections).unwrap_or(u32::MAX);
    let _ = tokio::time::timeout(shutdown_grace(&limits), open.acquire_many(all)).await;
}

async fn connection(
    mut stream: TcpStream,
    app: Router,
    limits: &Limits,
    open: Arc<OpenConnection>,
    accepted: Refusals,
) {
    let mut stopping = open.stopping.clone();
    let _ = stream.set_nodelay(true);
    let head = match tokio::time::timeout(limits.header_timeout, read_head(&mut stream)).await {
        Err(_) => {
            let message = format!(
                "the request head did not arrive within {} s",
                limits.header_timeout.as_secs_f64()
            );
            return accepted
                .refuse(stream, 408, "Request Timeout", message)
                .await;
        }
        Ok(Err(HeadError::Closed)) => return,
        Ok(Err(HeadError::Refused(status, reason, message))) => {
            return accepted.refuse(stream, status, reason, message).await;
        }
        Ok(Ok(head)) => head,
    };
    let io = TokioIo::new(Rewind {
        prefix: head,
        at: 0,
        inner: stream,
    });
    let conn = hyper::server::conn::http1::Builder::new()
        .timer(TokioTimer::new())
        .keep_alive(false)
        .serve_connection(io, TowerToHyperService::new(AddExtension::new(app, open)))
        .with_upgrades();
    tokio::pin!(conn);
    tokio::select! {
        _ = &mut conn => {}
        () = async {
            // The guard wait_for returns must not live across the await below (it is not Send).
            let _ = stopping.wait_for(|s| *s).await;
        } => {
            conn.as_mut().graceful_shutdown();
            let _ = conn.await;
        }
    }
}

/// Why a head was not taken: the status, its reason phrase and the message for the client.
enum HeadError {
    Closed,
    Refused(u16, &'static str, String),
}

/// Read until the end of the request head; what was read (the head and perhaps the start of the
/// body) is returned for hyper to parse again.
async fn read_head(stream: &mut TcpStream) -> Result<Vec<u8>, HeadError> {
    let mut buf = Vec::with_capacity(1024);
    let mut chunk = [0u8; 4096];
    let mut line_ended = false;
    loop {
        let n = stream
            .read(&mut chunk)
            .await
            .map_err(|_| HeadError::Closed)?;
        if n == 0 {
            return Err(HeadError::Closed);
        }
        // Only the new bytes, and the three before them, can complete the line or the head.
        let from = buf.len().saturating_sub(3);
        buf.extend_from_slice(&chunk[..n]);
        if !line_ended {
            let end = buf[from..].windows(2).position(|w| w == b"\r\n");
            line_ended = end.is_some();
            if end.map_or(buf.len(), |i| from + i) > MAX_REQUEST_LINE {
                return Err(HeadError::Refused(
                    414,
                    "URI Too Long",
                    format!("the request line is longer than {MAX_REQUEST_LINE} bytes"),
                ));
            }
        }
        if check_head(&buf, from)? {
            return Ok(buf);
        }
    }
}

/// Whether `buf` holds a whole request head (`Ok(false)`: not yet), or why it is refused; `from`
/// is where its new bytes start, less three.
fn check_head(buf: &[u8], from: usize) -> Result<bool, HeadError> {
    let new = &buf[from..];
    let ended = new.windows(4).any(|w| w == b"\r\n\r\n") || new.windows(2).any(|w| w == b"\n\n");
    if !ended {
        if buf.len() > MAX_HEAD_BYTES {
            return Err(too_large());
        }
        return Ok(false);
    }
    let mut headers = [httparse::EMPTY_HEADER; MAX_HEADERS];
    let mut request = httparse::Request::new(&mut headers);
    match request.parse(buf) {
        Ok(httparse::Status::Complete(n)) if n <= MAX_HEAD_BYTES => check_request(&request)
            .map(|()| true)
            .map_err(|message| HeadError::Refused(400, "Bad Request", message)),
        Ok(httparse::Status::Complete(_)) => Err(too_large()),
        Ok(httparse::Status::Partial) if buf.len() <= MAX_HEAD_BYTES => Ok(false),
        Ok(httparse::Status::Partial) => Err(too_large()),
        Err(httparse::Error::TooManyHeaders) => Err(HeadError::Refused(
            431,
            "Request Header Fields Too Large",
            format!("the request has more than {MAX_HEADERS} header fields"),
        )),
        Err(e) => Err(HeadError::Refused(
            400,
            "Bad Request",
            format!("malformed HTTP request: {e}"),
        )),
    }
}

/// What hyper checks of a parsed head beyond httparse (its `Server::parse`), checked here so that
/// a refusal gets its JSON body: the method, the target, the headers' names, `Content-Length` (a
/// plain decimal number, the same in every copy) and `Transfer-Encoding` (HTTP/1.1 only, ending
/// with chunked; it overrides `Content-Length`).
fn check_request(request: &httparse::Request<'_, '_>) -> Result<(), String> {
    let method = request.method.unwrap_or_default();
    axum::http::Method::from_bytes(method.as_bytes())
        .map_err(|_| format!("{method:?} is not an HTTP method"))?;
    let target = request.path.unwrap_or_default();
    axum::http::Uri::try_from(target)
        .map_err(|e| format!("the request target is not a URI ({e})"))?;
    let http_11 = request.version == Some(1);
    let (mut length, mut encoded, mut chunked) = (None, false, false);
    for h in request.headers.iter() {
        axum::http::HeaderName::from_bytes(h.name.as_bytes())
            .map_err(|_| format!("{:?} is not a header name", h.name))?;
        if h.name.eq_ignore_ascii_case("transfer-encoding") {
            if !http_11 {
                return Err("an HTTP/1.0 request cannot have a Transfer-Encoding".into());
            }
            encoded = true;
            chunked = std::str::from_utf8(h.value)
                .ok()
                .and_then(|v| v.rsplit(',').next())
                .is_some_and(|last| last.trim().eq_ignore_ascii_case("chunked"));
        } else if h.name.eq_ignore_ascii_case("content-length") && !encoded {
            let n = decimal(h.value)
                .filter(|&n| n < u64::MAX - 1)
                .ok_or("Content-Length is not a number of bytes")?;
            if length.is_some_and(|l| l != n) {
                return Err("the request's Content-Length headers disagree".into());
            }
            length = Some(n);
        }
    }
    if encoded && !chunked {
        return Err("a request's Transfer-Encoding must end with chunked".into());
    }
    Ok(())
}

/// Digits only, as hyper reads a length (no sign, no spaces).
fn decimal(bytes: &[u8]) -> Option<u64> {
    if bytes.is_empty() {
        return None;
    }
    bytes.iter().try_fold(0u64, |n, &b| {
        b.is_ascii_digit()
            .then(|| n.checked_mul(10)?.checked_add(u64::from(b - b'0')))
            .flatten()
    })
}

fn too_large() -> HeadError {
    HeadError::Refused(
        431,
        "Request Header Fields Too Large",
        format!("the request head is longer than {MAX_HEAD_BYTES} bytes"),
    )
}

/// Answer `status` with a JSON error and close.
/// A connection's answers before routing: written here, and counted with [`UNROUTED`] as their route.
struct Refusals {
    metrics: Arc<Metrics>,
    since: std::time::Instant,
}

impl Refusals {
    async fn refuse(self, mut stream: TcpStream, status: u16, reason: &str, message: String) {
        let body = json!({ "error": message }).to_string();
        let response = format!(
            "HTTP/1.1 {status} {reason}\r\ncontent-type: application/json\r\ncontent-length: {}\r\nconnection: close\r\n\r\n{body}",
            body.len()
        );
        let write = async {
            stream.write_all(response.as_bytes()).await?;
            stream.shutdown().await
        };
        // A client that does not read its answer does not hold the task.
        let _ = tokio::time::timeout(std::time::Duration::from_secs(5), write).await;
        self.metrics.request(UNROUTED, status, self.since.elapsed());
    }
}

/// The connection with the bytes already read put back in front.
struct Rewind {
    prefix: Vec<u8>,
    at: usize,
    inner: TcpStream,
}

impl AsyncRead for Rewind {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = &mut *self;
        if this.at < this.prefix.len() {
            let n = buf.remaining().min(this.prefix.len() - this.at);
            buf.put_slice(&this.prefix[this.at..this.at + n]);
            this.at += n;
            if this.at == this.prefix.len() {
                this.prefix = Vec::new();
                this.at = 0;
            }
            return Poll::Ready(Ok(()));
        }
        Pin::new(&mut this.inner).poll_read(cx, buf)
    }
}

impl AsyncWrite for Rewind {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }

    fn poll_write_vectored(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.inner.is_write_vectored()
    }
}
