//! What a Kubernetes cluster runs: `batch --shard auto` in the pods of an Indexed Job,
//! `batch-summary` after them, the service's readiness while it drains after SIGTERM, a request and
//! a live session in flight at SIGTERM, and the
//! container arguments of deploy/*.yaml, which must be flags the binary takes.

mod common;

use common::{Server, emoface, help_default, speech, stderr};

use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use emoface_server::client::request;
use tungstenite::{Message, WebSocket};

const ITEMS: usize = 5;

fn manifest(dir: &Path) -> PathBuf {
    let mut text = String::from("audio,emotion,output\n");
    for i in 0..ITEMS {
        text.push_str(&format!(
            "{},happy,item{i}\n",
            speech("speech_16k.wav").display()
        ));
    }
    let path = dir.join("manifest.csv");
    std::fs::write(&path, text).unwrap();
    path
}

/// `emoface batch --shard auto` as a pod of an Indexed Job runs it: with the Job's variables only.
fn job_pod(manifest: &Path, out: &Path, vars: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(env!("CARGO_BIN_EXE_emoface"));
    cmd.args(["batch", "--shard", "auto", "-j", "1", "-o"])
        .arg(out)
        .arg(manifest)
        .env_remove("JOB_COMPLETION_INDEX")
        .env_remove("JOB_COMPLETIONS");
    for (k, v) in vars {
        cmd.env(k, v);
    }
    cmd.output().unwrap()
}

fn json(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn an_indexed_job_splits_the_manifest_and_batch_summary_joins_the_shards() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = manifest(dir.path());
    let out = dir.path().join("out");
    let clip = hound::WavReader::open(speech("speech_16k.wav")).unwrap();
    let clip_s = f64::from(clip.duration()) / f64::from(clip.spec().sample_rate);
    for index in 0..3 {
        let i = index.to_string();
        let run = job_pod(
            &manifest,
            &out,
            &[("JOB_COMPLETION_INDEX", &i), ("JOB_COMPLETIONS", "3")],
        );
        assert!(run.status.success(), "{}", stderr(&run));
        let shard = json(&out.join(format!("batch-summary-{index}-of-3.json")));
        assert_eq!(
            shard["shard"],
            serde_json::json!({"index": index, "count": 3})
        );
        // Item k belongs to shard k % 3: that shard made it, and no other made it before.
        for k in 0..ITEMS {
            let made = out.join(format!("item{k}.txt")).is_file();
            assert_eq!(made, k % 3 <= index, "item {k} after shard {index}");
        }
        if index == 1 {
            let early = emoface(&["batch-summary", out.to_str().unwrap()]);
            assert_eq!(early.status.code(), Some(1));
            assert!(
                stderr(&early).contains("shard 2 of 3 has no summary"),
                "{}",
                stderr(&early)
            );
            assert!(!out.join("batch-summary.json").exists());
        }
    }
    let joined = emoface(&["batch-summary", out.to_str().unwrap()]);
    assert!(joined.status.success(), "{}", stderr(&joined));
    let all = json(&out.join("batch-summary.json"));
    assert_eq!(all["shard"], serde_json::json!({"index": 0, "count": 1}));
    assert_eq!(all["manifest_items"], ITEMS);
    assert_eq!(all["items"], ITEMS);
    assert_eq!(all["done"], ITEMS);
    assert_eq!(all["failed"], serde_json::json!([]));
    let hours = all["audio_hours"].as_f64().unwrap();
    assert!(
        (hours * 3600.0 - ITEMS as f64 * clip_s).abs() < 1e-6,
        "{hours} h for {ITEMS} clips of {clip_s} s"
    );
    let stdout = String::from_utf8_lossy(&joined.stdout);
    assert!(
        stdout.contains(&format!("({ITEMS} of {ITEMS} items)")),
        "{stdout}"
    );
}

#[test]
fn shard_auto_names_the_job_variable_that_is_missing_or_wrong() {
    let dir = tempfile::tempdir().unwrap();
    let manifest = manifest(dir.path());
    let out = dir.path().join("out");
    for (vars, needle) in [
        (vec![], "JOB_COMPLETION_INDEX is not set"),
        (
            vec![("JOB_COMPLETION_INDEX", "0")],
            "JOB_COMPLETIONS is not set",
        ),
        (
            vec![("JOB_COMPLETION_INDEX", "x"), ("JOB_COMPLETIONS", "2")],
            "JOB_COMPLETION_INDEX is \"x\", not a whole number",
        ),
        (
            vec![("JOB_COMPLETION_INDEX", "2"), ("JOB_COMPLETIONS", "2")],
            "JOB_COMPLETION_INDEX is 2, but JOB_COMPLETIONS is 2",
        ),
    ] {
        let run = job_pod(&manifest, &out, &vars);
        assert_eq!(run.status.code(), Some(1), "{vars:?}");
        assert!(stderr(&run).contains(needle), "{vars:?}: {}", stderr(&run));
        assert!(!out.exists(), "{vars:?} made the output folder");
    }
}

/// Container arguments of deploy/*.yaml (written as one-line JSON arrays).
fn deploy_args() -> Vec<(String, Vec<String>)> {
    let deploy = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy");
    let mut found = Vec::new();
    for entry in std::fs::read_dir(&deploy).unwrap() {
        let path = entry.unwrap().path();
        let text = std::fs::read_to_string(&path).unwrap();
        for line in text.lines() {
            if let Some(args) = line.trim().strip_prefix("args: ") {
                let args: Vec<String> = serde_json::from_str(args)
                    .unwrap_or_else(|e| panic!("{}: {line}: {e}", path.display()));
                found.push((path.display().to_string(), args));
            }
        }
    }
    found
}

#[test]
fn the_deploy_manifests_run_flags_the_binary_takes() {
    let all = deploy_args();
    let commands: Vec<&str> = all.iter().map(|(_, a)| a[0].as_str()).collect();
    for command in ["batch", "batch-summary", "serve"] {
        assert!(
            commands.contains(&command),
            "no {command} in deploy/: {commands:?}"
        );
    }
    for (file, args) in &all {
        // clap checks every flag and value before --help; a misspelt one exits 2.
        let mut with_help: Vec<&str> = args.iter().map(String::as_str).collect();
        with_help.push("--help");
        let run = emoface(&with_help);
        assert!(run.status.success(), "{file}: {args:?}: {}", stderr(&run));
    }
    // The shard count the Job's pods read is the Job's completions.
    let job = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/batch-job.yaml"),
    )
    .unwrap();
    let field = |name: &str| -> Vec<String> {
        job.lines()
            .filter_map(|l| l.trim().strip_prefix(name))
            .map(|v| v.trim().trim_matches('"').to_string())
            .collect()
    };
    let completions = field("completions:");
    assert_eq!(completions.len(), 1);
    let lines: Vec<&str> = job.lines().map(str::trim).collect();
    let at = lines
        .iter()
        .position(|l| *l == "- name: JOB_COMPLETIONS")
        .expect("the Job sets JOB_COMPLETIONS");
    let value = lines[at + 1]
        .strip_prefix("value: ")
        .unwrap()
        .trim_matches('"');
    assert_eq!(value, completions[0]);
}

/// The seconds a `serve` flag is given in `args`, or its default as `serve --help` states it.
fn serve_seconds(args: &[String], flag: &str) -> f64 {
    match args.iter().position(|a| *a == format!("--{flag}")) {
        Some(at) => args[at + 1].parse().unwrap(),
        None => help_default("serve", flag).parse().unwrap(),
    }
}

#[test]
fn the_pod_s_grace_period_covers_the_drain_and_a_request_in_flight() {
    let (_, args) = deploy_args()
        .into_iter()
        .find(|(_, a)| a[0] == "serve")
        .unwrap();
    let service = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/service.yaml"),
    )
    .unwrap();
    let grace: f64 = service
        .lines()
        .find_map(|l| l.trim().strip_prefix("terminationGracePeriodSeconds: "))
        .expect("the Deployment sets terminationGracePeriodSeconds")
        .parse()
        .unwrap();
    // After SIGTERM: the drain, then a request that has just come in may take its head and the
    // request timeout, and a live session's close handshake 5 s.
    let needed = serve_seconds(&args, "drain-s")
        + serve_seconds(&args, "header-timeout-s")
        + serve_seconds(&args, "request-timeout-s")
        + 5.0;
    assert!(
        grace >= needed,
        "terminationGracePeriodSeconds {grace} < {needed}"
    );
}

#[cfg(unix)]
#[test]
fn after_sigterm_the_service_is_not_ready_but_serves_until_it_has_drained() {
    let server = Server::start(&["--drain-s", "3"]);
    let addr = server.addr;
    let get = |path: &str| request(addr, "GET", path, b"").unwrap();
    assert_eq!(get("/ready").status, 200);
    server.sigterm();
    let since = Instant::now();
    let ready = loop {
        let ready = get("/ready");
        if ready.status != 200 || since.elapsed() > Duration::from_secs(2) {
            break ready;
        }
    };
    assert_eq!(ready.status, 503, "{}", ready.text());
    assert!(ready.text().contains("draining"), "{}", ready.text());
    // Still serving while it drains: liveness and work both answer.
    assert_eq!(get("/health").status, 200);
    let clip = std::fs::read(speech("speech_16k.wav")).unwrap();
    let work = request(addr, "POST", "/v1/animate", &clip).unwrap();
    assert_eq!(work.status, 200, "{}", work.text());
    let (status, log) = server.wait();
    assert!(status.success(), "{status:?}: {log}");
}

/// The next text message of a live session, as JSON.
fn next_json(socket: &mut WebSocket<TcpStream>) -> serde_json::Value {
    loop {
        match socket.read().expect("the session goes on") {
            Message::Text(t) => return serde_json::from_str(&t).unwrap(),
            Message::Close(c) => panic!("closed early: {c:?}"),
            _ => {}
        }
    }
}

#[cfg(unix)]
#[test]
fn sigterm_during_a_request_and_a_live_session_lets_both_finish() {
    let server = Server::start(&[]);
    let addr = server.addr;
    let clip = std::fs::read(speech("speech_16k.wav")).unwrap();
    let (half, rest) = clip.split_at(clip.len() / 2);

    // A clip whose job the server has admitted (it asked for the body) and half sent.
    let mut post = TcpStream::connect(addr).unwrap();
    post.set_read_timeout(Some(Duration::from_secs(60)))
        .unwrap();
    let head = format!(
        "POST /v1/animate?format=json HTTP/1.1\r\nHost: x\r\nContent-Length: {}\r\nExpect: 100-continue\r\n\r\n",
        clip.len()
    );
    post.write_all(head.as_bytes()).unwrap();
    let mut answer = [0u8; 25];
    post.read_exact(&mut answer).unwrap();
    assert_eq!(&answer, b"HTTP/1.1 100 Continue\r\n\r\n");
    post.write_all(half).unwrap();

    // A live session with one second of audio sent, whose first frames have come back.
    let url = format!("ws://{addr}/v1/stream?encoding=f32");
    let (mut session, _) = tungstenite::client(url, TcpStream::connect(addr).unwrap()).unwrap();
    assert_eq!(next_json(&mut session)["type"], "ready");
    let second: Vec<u8> = (0..16_000)
        .flat_map(|i| ((i as f32 * 0.05).sin() * 0.3).to_le_bytes())
        .collect();
    session.send(Message::Binary(second.into())).unwrap();
    let first = next_json(&mut session);
    assert_eq!(first["type"], "frames", "{first}");
    let mut frames = first["frames"].as_array().unwrap().len();

    server.sigterm();
    // The session gets the rest of its frames, an end that says why, and a close: 1001, going away.
    let end = loop {
        let m = next_json(&mut session);
        match m["type"].as_str() {
            Some("frames") => frames += m["frames"].as_array().unwrap().len(),
            _ => break m,
        }
    };
    assert_eq!(end["type"], "end", "{end}");
    assert_eq!(end["reason"], "the server is shutting down", "{end}");
    assert_eq!(end["frames"], 60, "{end}");
    assert_eq!(frames, 60);
    let close = loop {
        match session.read() {
            Ok(Message::Close(c)) => break c,
            Ok(_) => {}
            Err(e) => panic!("no close frame: {e}"),
        }
    };
    assert_eq!(close.map(|c| u16::from(c.code)), Some(1001));

    // New connections are refused once the server stops taking them.
    let since = Instant::now();
    while TcpStream::connect(addr).is_ok() {
        assert!(since.elapsed() < Duration::from_secs(10), "still accepting");
        std::thread::sleep(Duration::from_millis(10));
    }

    // The admitted clip still gets its whole answer.
    post.write_all(rest).unwrap();
    let mut reply = Vec::new();
    post.read_to_end(&mut reply).unwrap();
    let reply = String::from_utf8_lossy(&reply);
    assert!(reply.starts_with("HTTP/1.1 200"), "{reply}");
    let body = reply.split_once("\r\n\r\n").unwrap().1;
    let json: serde_json::Value = serde_json::from_str(body).unwrap();
    assert_eq!(
        json["frames"].as_array().map(Vec::len),
        Some(278),
        "{body:.200}"
    );

    let (status, log) = server.wait();
    assert!(status.success(), "{status:?}: {log}");
}
