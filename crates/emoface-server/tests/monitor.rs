//! The monitors' routes: `/metrics` read back with an independent parser of Prometheus' text format,
//! `/ready` while the engine loads and once it serves, `/health` throughout.

mod common;

use std::net::SocketAddr;
use std::sync::mpsc;

use common::call;
use emoface_server::{Limits, ServeError, default_engine, serve_listener_loading};
use futures_util::{SinkExt, StreamExt};
use prometheus_parse::{Sample, Scrape, Value};
use tokio_tungstenite::tungstenite::Message;

async fn scrape(addr: SocketAddr) -> Vec<Sample> {
    let reply = call(addr, "GET", "/metrics", Vec::new()).await;
    assert_eq!(reply.status, 200, "{}", reply.text());
    let text = reply.text();
    Scrape::parse(text.lines().map(|l| Ok(l.to_string())))
        .unwrap()
        .samples
}

/// The value of the one sample named `metric` with all of `labels`.
fn value(samples: &[Sample], metric: &str, labels: &[(&str, &str)]) -> Option<f64> {
    let mut found = samples
        .iter()
        .filter(|s| s.metric == metric && labels.iter().all(|(k, v)| s.labels.get(k) == Some(*v)));
    let sample = found.next()?;
    assert!(found.next().is_none(), "two samples of {metric} {labels:?}");
    Some(match &sample.value {
        Value::Counter(v) | Value::Gauge(v) | Value::Untyped(v) => *v,
        Value::Histogram(buckets) => buckets.iter().map(|b| b.count).fold(0.0, f64::max),
        Value::Summary(_) => panic!("{metric} is a summary"),
    })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_count_requests_by_route_and_status_and_the_audio_animated() {
    let addr = common::start(Limits::default()).await;
    let speech = common::speech_bytes();
    let clip_s = emoface::audio::decode(speech.clone(), None)
        .unwrap()
        .duration_s();
    assert_eq!(call(addr, "GET", "/health", Vec::new()).await.status, 200);
    assert_eq!(call(addr, "GET", "/health", Vec::new()).await.status, 200);
    assert_eq!(call(addr, "POST", "/v1/animate", speech).await.status, 200);
    assert_eq!(
        call(addr, "POST", "/v1/animate", b"not audio".to_vec())
            .await
            .status,
        422
    );
    assert_eq!(
        call(addr, "GET", "/no/such/page", Vec::new()).await.status,
        404
    );

    let m = scrape(addr).await;
    let requests = "emoface_http_requests_total";
    assert_eq!(
        value(&m, requests, &[("route", "/health"), ("status", "200")]),
        Some(2.0)
    );
    assert_eq!(
        value(&m, requests, &[("route", "/v1/animate"), ("status", "200")]),
        Some(1.0)
    );
    assert_eq!(
        value(&m, requests, &[("route", "/v1/animate"), ("status", "422")]),
        Some(1.0)
    );
    // A path that matched no route is counted under one label, not under the path it asked for.
    assert_eq!(
        value(&m, requests, &[("route", "none"), ("status", "404")]),
        Some(1.0)
    );
    assert!(
        m.iter()
            .all(|s| s.labels.get("route") != Some("/no/such/page"))
    );
    // Every request answered before this scrape was timed: the histogram's +Inf bucket holds them.
    let latency = "emoface_http_request_duration_seconds";
    assert_eq!(value(&m, latency, &[("route", "/v1/animate")]), Some(2.0));
    assert_eq!(value(&m, latency, &[("route", "/health")]), Some(2.0));
    let audio = value(&m, "emoface_audio_seconds_total", &[("kind", "clip")]).unwrap();
    assert!(
        (audio - clip_s).abs() < 1e-9,
        "{audio} s counted for a {clip_s} s clip"
    );
    assert_eq!(
        value(&m, "emoface_engine_info", &[("engine", "acoustic")]),
        Some(1.0)
    );
    assert_eq!(value(&m, "emoface_ready", &[]), Some(1.0));
    assert_eq!(value(&m, "emoface_jobs_in_use", &[]), Some(0.0));
    assert_eq!(value(&m, "emoface_sessions_in_use", &[]), Some(0.0));
    let jobs = Limits::default().max_jobs as f64;
    assert_eq!(value(&m, "emoface_limit", &[("limit", "jobs")]), Some(jobs));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ended_live_sessions_are_timed_by_how_they_ended() {
    let addr = common::start(Limits::default()).await;
    let audio: Vec<u8> = (0..8_000)
        .flat_map(|i| (((i as f32 * 0.05).sin() * 8000.0) as i16).to_le_bytes())
        .collect();
    // One that the client ends, one ended by a bad message, each read to its close.
    for last in [r#"{"type":"end"}"#, r#"{"type":"dance"}"#] {
        let mut socket = common::connect(addr, "").await;
        socket
            .send(Message::Binary(audio.clone().into()))
            .await
            .unwrap();
        socket.send(Message::Text(last.into())).await.unwrap();
        while let Some(Ok(_)) = socket.next().await {}
    }
    // Each is recorded once its close handshake is over, just after the client sees it.
    let metric = "emoface_live_session_duration_seconds";
    let m = common::eventually("both sessions recorded", async || {
        let m = scrape(addr).await;
        ["client", "error"]
            .iter()
            .all(|end| value(&m, metric, &[("end", end)]).is_some())
            .then_some(m)
    })
    .await;
    assert_eq!(value(&m, metric, &[("end", "client")]), Some(1.0));
    assert_eq!(value(&m, metric, &[("end", "error")]), Some(1.0));
    assert_eq!(value(&m, metric, &[("end", "shutdown")]), None);
    assert_eq!(value(&m, "emoface_sessions_in_use", &[]), Some(0.0));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn ready_is_false_while_the_engine_loads_and_health_answers_throughout() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (release, loading) = mpsc::channel::<()>();
    let (served, serving) = tokio::sync::oneshot::channel();
    tokio::spawn(serve_listener_loading(
        listener,
        Limits::default(),
        move || {
            // The engine is not made until the test has seen the server loading.
            loading.recv().map_err(|e| e.to_string())?;
            Ok(default_engine())
        },
        move |_| {
            let _ = served.send(());
        },
        std::future::pending(),
    ));

    let ready = call(addr, "GET", "/ready", Vec::new()).await;
    assert_eq!(ready.status, 503, "{}", ready.text());
    let body: serde_json::Value = serde_json::from_slice(&ready.body).unwrap();
    assert_eq!(body["stage"], "loading");
    assert_eq!(call(addr, "GET", "/health", Vec::new()).await.status, 200);
    let work = call(addr, "POST", "/v1/animate", common::speech_bytes()).await;
    assert_eq!(work.status, 503, "{}", work.text());
    assert!(work.text().contains("loading"), "{}", work.text());
    let m = scrape(addr).await;
    assert_eq!(value(&m, "emoface_ready", &[]), Some(0.0));
    assert_eq!(value(&m, "emoface_engine_info", &[]), None);

    release.send(()).unwrap();
    serving.await.unwrap();
    let ready = call(addr, "GET", "/ready", Vec::new()).await;
    assert_eq!(ready.status, 200, "{}", ready.text());
    assert_eq!(
        call(addr, "POST", "/v1/animate", common::speech_bytes())
            .await
            .status,
        200
    );
    let m = scrape(addr).await;
    assert_eq!(value(&m, "emoface_ready", &[]), Some(1.0));
    // The loading answers were counted too.
    let requests = "emoface_http_requests_total";
    assert_eq!(
        value(&m, requests, &[("route", "/ready"), ("status", "503")]),
        Some(1.0)
    );
    assert_eq!(
        value(&m, requests, &[("route", "none"), ("status", "503")]),
        Some(1.0)
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_engine_that_fails_to_load_stops_the_server_with_its_reason() {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let result = serve_listener_loading(
        listener,
        Limits::default(),
        || Err("no checkpoint at model.pth".to_string()),
        |_| panic!("a server whose engine failed must not call ready"),
        std::future::pending(),
    )
    .await;
    match result {
        Err(ServeError::Load(reason)) => assert_eq!(reason, "no checkpoint at model.pth"),
        other => panic!("expected a load error, got {other:?}"),
    }
}
