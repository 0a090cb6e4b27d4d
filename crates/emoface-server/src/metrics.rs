//! What the service has done and holds, for Prometheus: `GET /metrics` in the text exposition format
//! (version 0.0.4). Routes are labelled by their pattern, never by the path a client sent, so that a
//! scan of random URLs cannot grow the series without bound.

use std::time::Duration;

use prometheus::{
    CounterVec, Encoder, HistogramOpts, HistogramVec, IntCounterVec, IntGauge, IntGaugeVec, Opts,
    Registry, TextEncoder,
};

/// Latency buckets, in seconds: a health check takes microseconds, a long clip on the neural
/// engine tens of seconds.
const LATENCY_BUCKETS: [f64; 14] = [
    0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
];

/// Live session length buckets, in seconds: a test call to an hour-long telepresence session.
const SESSION_BUCKETS: [f64; 10] = [
    1.0, 5.0, 10.0, 30.0, 60.0, 120.0, 300.0, 600.0, 1800.0, 3600.0,
];

/// The route label of a request that matched no route, or was answered before routing (a request
/// head over the limits, a connection past `max_connections`).
pub(crate) const UNROUTED: &str = "none";

/// The service's metrics and the registry they are gathered from.
pub(crate) struct Metrics {
    registry: Registry,
    requests: IntCounterVec,
    latency: HistogramVec,
    audio_seconds: CounterVec,
    sessions: HistogramVec,
    pub(crate) jobs_in_use: IntGauge,
    pub(crate) sessions_in_use: IntGauge,
    limits: IntGaugeVec,
    engine: IntGaugeVec,
    ready: IntGauge,
}

impl Metrics {
    /// The metrics of a server whose engine is not loaded yet.
    pub(crate) fn new() -> Metrics {
        let registry = Registry::new();
        let requests = IntCounterVec::new(
            Opts::new(
                "emoface_http_requests_total",
                "HTTP requests answered, by route and status.",
            ),
            &["route", "status"],
        )
        .expect("valid metric");
        let latency = HistogramVec::new(
            HistogramOpts::new(
                "emoface_http_request_duration_seconds",
                "Time the service took to answer a request, from its head read to its answer, by route.",
            )
            .buckets(LATENCY_BUCKETS.to_vec()),
            &["route"],
        )
        .expect("valid metric");
        let audio_seconds = CounterVec::new(
            Opts::new(
                "emoface_audio_seconds_total",
                "Seconds of speech animated, by kind (clip: POST /v1/animate; stream: /v1/stream).",
            ),
            &["kind"],
        )
        .expect("valid metric");
        let sessions = HistogramVec::new(
            HistogramOpts::new(
                "emoface_live_session_duration_seconds",
                "Length of the live sessions that have ended, from the upgrade to the close, by how \
                 they ended (client: its end, close or disconnect; error: a limit or a bad message; \
                 shutdown: the server stopped).",
            )
            .buckets(SESSION_BUCKETS.to_vec()),
            &["end"],
        )
        .expect("valid metric");
        let jobs_in_use = IntGauge::new(
            "emoface_jobs_in_use",
            "Clips holding a job slot now (waiting for their body or being animated).",
        )
        .expect("valid metric");
        let sessions_in_use = IntGauge::new("emoface_sessions_in_use", "Live sessions open now.")
            .expect("valid metric");
        let limits = IntGaugeVec::new(
            Opts::new("emoface_limit", "The service's admission limits."),
            &["limit"],
        )
        .expect("valid metric");
        let info = IntGaugeVec::new(
            Opts::new(
                "emoface_engine_info",
                "The engine that animates, as a label; always 1.",
            ),
            &["engine", "version"],
        )
        .expect("valid metric");
        let ready = IntGauge::new(
            "emoface_ready",
            "1 while the service takes work; 0 while its model loads and while it drains.",
        )
        .expect("valid metric");
        for c in [
            Box::new(requests.clone()) as Box<dyn prometheus::core::Collector>,
            Box::new(latency.clone()),
            Box::new(audio_seconds.clone()),
            Box::new(sessions.clone()),
            Box::new(jobs_in_use.clone()),
            Box::new(sessions_in_use.clone()),
            Box::new(limits.clone()),
            Box::new(info.clone()),
            Box::new(ready.clone()),
        ] {
            registry.register(c).expect("distinct metric names");
        }
        Metrics {
            registry,
            requests,
            latency,
            audio_seconds,
            sessions,
            jobs_in_use,
            sessions_in_use,
            limits,
            engine: info,
            ready,
        }
    }

    /// Name the loaded engine (e.g. `acoustic`, `emoface`) and the limits it is served with.
    pub(crate) fn set_engine(&self, name: &str, max_jobs: usize, max_sessions: usize) {
        self.engine
            .with_label_values(&[name, env!("CARGO_PKG_VERSION")])
            .set(1);
        self.limits
            .with_label_values(&["jobs"])
            .set(max_jobs as i64);
        self.limits
            .with_label_values(&["sessions"])
            .set(max_sessions as i64);
    }

    /// Count one answered request.
    pub(crate) fn request(&self, route: &str, status: u16, took: Duration) {
        self.requests
            .with_label_values(&[route, &status.to_string()])
            .inc();
        self.latency
            .with_label_values(&[route])
            .observe(took.as_secs_f64());
    }

    /// Count seconds of speech animated.
    pub(crate) fn audio(&self, kind: &'static str, seconds: f64) {
        if seconds.is_finite() && seconds > 0.0 {
            self.audio_seconds
                .with_label_values(&[kind])
                .inc_by(seconds);
        }
    }

    /// Record a live session that has ended: its length, and `end` (client, error or shutdown).
    pub(crate) fn session_ended(&self, end: &'static str, lasted: Duration) {
        self.sessions
            .with_label_values(&[end])
            .observe(lasted.as_secs_f64());
    }

    pub(crate) fn set_ready(&self, ready: bool) {
        self.ready.set(i64::from(ready));
    }

    /// The text exposition of every metric.
    pub(crate) fn render(&self) -> String {
        let mut out = Vec::new();
        // Encoding into a Vec fails only on a metric with an invalid name, which `new` rules out.
        let _ = TextEncoder::new().encode(&self.registry.gather(), &mut out);
        String::from_utf8(out).unwrap_or_default()
    }
}
