//! What a Kubernetes cluster runs: `batch --shard auto` in the pods of an Indexed Job,
//! `batch-summary` after them, the service's readiness while it drains after SIGTERM, and the
//! container arguments of deploy/*.yaml, which must be flags the binary takes.

mod common;

use common::{emoface, speech, stderr};

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use emoface_server::client::request;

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

#[cfg(unix)]
#[test]
fn after_sigterm_the_service_is_not_ready_but_serves_until_it_has_drained() {
    let mut server = Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args(["serve", "--addr", "127.0.0.1:0", "--drain-s", "3"])
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut lines = BufReader::new(server.stderr.take().unwrap()).lines();
    // The server says where it listens once its engine serves.
    let addr: SocketAddr = loop {
        let line = lines
            .next()
            .expect("the server says where it listens")
            .unwrap();
        if let Some(rest) = line.split("http://").nth(1) {
            break rest.split_whitespace().next().unwrap().parse().unwrap();
        }
    };
    let get = |path: &str| request(addr, "GET", path, b"").unwrap();
    assert_eq!(get("/ready").status, 200);
    let killed = Command::new("kill")
        .args(["-TERM", &server.id().to_string()])
        .status()
        .unwrap();
    assert!(killed.success());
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
    let status = server.wait().unwrap();
    assert!(status.success(), "{status:?}");
}
