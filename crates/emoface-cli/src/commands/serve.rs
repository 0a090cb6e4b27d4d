//! `emoface serve`: the service.

use std::net::SocketAddr;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::Args;
use emoface_server::Limits;

use crate::engine::StreamModelArgs;

/// Every default is [`Limits::default`]'s, so the flags and the library cannot disagree.
#[derive(Args)]
pub struct ServeArgs {
    /// Address to listen on; use 0.0.0.0 to accept other machines.
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// Largest request body, in megabytes.
    #[arg(long, default_value_t = (Limits::default().max_body_bytes >> 20) as u64)]
    max_body_mb: u64,
    /// Longest clip or live session, in seconds of audio.
    #[arg(long, default_value_t = Limits::default().max_clip_s)]
    max_clip_s: f64,
    /// Clips animated at once (more wait, then get 503) [default: twice the cores].
    #[arg(long)]
    max_jobs: Option<usize>,
    /// Live WebSocket sessions at once, at most (more get 503); fewer are admitted when the engine
    /// cannot compute that many in real time on this machine (measured at start).
    #[arg(long, default_value_t = Limits::default().max_sessions)]
    max_sessions: usize,
    /// Open connections at once, live sessions included (more get 503).
    #[arg(long, default_value_t = Limits::default().max_connections)]
    max_connections: usize,
    /// Time limit of one HTTP request, in seconds.
    #[arg(long, default_value_t = Limits::default().request_timeout.as_secs())]
    request_timeout_s: u64,
    /// Time a connection has to send its request head, in seconds.
    #[arg(long, default_value_t = Limits::default().header_timeout.as_secs())]
    header_timeout_s: u64,
    /// Time an admitted clip's body has to arrive, in seconds.
    #[arg(long, default_value_t = Limits::default().body_timeout.as_secs())]
    body_timeout_s: u64,
    /// A live session that sends no audio for this long is closed, in seconds.
    #[arg(long, default_value_t = Limits::default().idle_timeout.as_secs())]
    idle_timeout_s: u64,
    /// After SIGTERM, go on serving this long with /ready answering 503 before no longer taking
    /// connections, so that a load balancer stops sending work first, in seconds (Ctrl-C stops at
    /// once).
    #[arg(long, default_value_t = Limits::default().drain.as_secs_f64())]
    drain_s: f64,
    #[command(flatten)]
    engine: StreamModelArgs,
}

/// Largest `--max-body-mb`.
const MAX_BODY_MB: u64 = 4096;

pub fn serve(args: ServeArgs) -> Result<()> {
    let defaults = Limits::default();
    if !(1..=MAX_BODY_MB).contains(&args.max_body_mb) {
        bail!(
            "--max-body-mb must be from 1 to {MAX_BODY_MB}, got {}",
            args.max_body_mb
        );
    }
    if !(args.drain_s.is_finite() && (0.0..=86_400.0).contains(&args.drain_s)) {
        bail!(
            "--drain-s must be from 0 to 86400 seconds, got {}",
            args.drain_s
        );
    }
    let limits = Limits {
        max_body_bytes: usize::try_from(args.max_body_mb << 20)?,
        max_clip_s: args.max_clip_s,
        max_jobs: args.max_jobs.unwrap_or(defaults.max_jobs),
        max_sessions: args.max_sessions,
        max_connections: args.max_connections,
        request_timeout: Duration::from_secs(args.request_timeout_s),
        header_timeout: Duration::from_secs(args.header_timeout_s),
        body_timeout: Duration::from_secs(args.body_timeout_s),
        idle_timeout: Duration::from_secs(args.idle_timeout_s),
        drain: Duration::from_secs_f64(args.drain_s),
        ..defaults
    };
    // Named as the flags are.
    limits.validate().map_err(|e| {
        anyhow::anyhow!(
            "--{} {}",
            match e.setting {
                "max_body_bytes" => "max-body-mb".to_string(),
                s => s.replace('_', "-").replace("-timeout", "-timeout-s"),
            },
            e.problem
        )
    })?;
    let engine = args.engine;
    let runtime = tokio::runtime::Runtime::new().context("cannot start the async runtime")?;
    // The server listens, answering /health and a 503 /ready, while the engine loads.
    runtime.block_on(emoface_server::serve_loading(
        args.addr,
        limits,
        move || engine.engine().map_err(|e| crate::one_line(&e)),
        |addr, capacity| {
            eprintln!(
                "emoface listening on http://{addr} (POST /v1/animate, WebSocket /v1/stream; Ctrl-C stops); \
                 up to {} live sessions (one takes {:.1} % of a core)",
                capacity.sessions,
                capacity.session_cost * 100.0
            );
        },
    ))?;
    Ok(())
}
