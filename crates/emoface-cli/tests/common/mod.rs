//! Helpers shared by the binary's integration tests.
#![allow(dead_code)] // each test file uses its own subset

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Output, Stdio};
use std::time::Duration;

/// A file under the library's committed test fixtures.
pub fn fixture(path: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../emoface/tests/fixtures")
        .join(path)
}

/// A committed speech clip.
pub fn speech(name: &str) -> PathBuf {
    fixture(&format!("speech/{name}"))
}

/// Run the `emoface` binary to completion.
pub fn emoface(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args(args)
        .output()
        .expect("the binary runs")
}

/// Standard error of a run, as text.
pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// Where a training run's state file says the run stands (all zero while there is none).
#[derive(Debug, Default)]
pub struct Saved {
    pub epochs_done: u64,
    pub steps: u64,
}

/// The names of the temporary files (`*.tmp`) in `dir`: what a killed or failed write leaves.
pub fn temp_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.ends_with(".tmp"))
        .collect()
}

/// Read a training state file's header (a safetensors file whose metadata holds the run's state).
pub fn saved(state: &Path) -> Saved {
    let Ok(bytes) = std::fs::read(state) else {
        return Saved::default();
    };
    let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
    let meta = header["__metadata__"]["emoface.train_state"]
        .as_str()
        .unwrap();
    let meta: serde_json::Value = serde_json::from_str(meta).unwrap();
    Saved {
        epochs_done: meta["epochs_done"].as_u64().unwrap(),
        steps: meta["steps"].as_u64().unwrap(),
    }
}

/// The `[default: ...]` clap prints for `flag` in `emoface <command> --help`.
pub fn help_default(command: &str, flag: &str) -> String {
    let out = emoface(&[command, "--help"]);
    assert!(out.status.success(), "{command} --help: {}", stderr(&out));
    let help = String::from_utf8_lossy(&out.stdout);
    // An option's entry is its line (`-` at most 6 spaces in) and the help indented under it,
    // which clap wraps anywhere, the default included.
    let mut entries: Vec<String> = Vec::new();
    for line in help.lines() {
        let body = line.trim_start();
        let starts_entry = body.starts_with('-') && line.len() - body.len() <= 6;
        match entries.last_mut() {
            Some(entry) if !starts_entry => {
                entry.push(' ');
                entry.push_str(line.trim());
            }
            _ => entries.push(line.trim().to_string()),
        }
    }
    let named = format!("--{flag}");
    let entry = entries
        .iter()
        .find(|e| {
            // The entry's own names: the words before its help, `-o, --output <FILE>`.
            e.split([' ', ','])
                .take_while(|w| w.is_empty() || w.starts_with(['-', '<']))
                .any(|w| w == named)
        })
        .unwrap_or_else(|| panic!("{command} --help has no {named}"));
    let value = entry
        .split_once("[default: ")
        .unwrap_or_else(|| panic!("{command} {named} shows no default: {entry}"))
        .1;
    value[..value.find(']').unwrap()].to_string()
}

/// `emoface serve` on a free loopback port, killed if the test ends before it stops.
pub struct Server {
    child: Child,
    pub addr: SocketAddr,
    log: Option<std::thread::JoinHandle<String>>,
}

impl Server {
    /// Start it with `args` and wait until its engine serves. Its standard error is read to the
    /// end on a thread, so that the server never writes to a closed pipe.
    pub fn start(args: &[&str]) -> Server {
        let mut child = Command::new(env!("CARGO_BIN_EXE_emoface"))
            .args(["serve", "--addr", "127.0.0.1:0"])
            .args(args)
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let lines = BufReader::new(child.stderr.take().unwrap()).lines();
        let (tx, rx) = std::sync::mpsc::channel();
        let log = std::thread::spawn(move || {
            let mut log = String::new();
            for line in lines.map_while(Result::ok) {
                // The server says where it listens once its engine serves.
                if let Some(rest) = line.split("http://").nth(1) {
                    let _ = tx.send(rest.split_whitespace().next().unwrap_or("").to_string());
                }
                log.push_str(&line);
                log.push('\n');
            }
            log
        });
        let addr = rx
            .recv_timeout(Duration::from_secs(60))
            .expect("the server says where it listens")
            .parse()
            .unwrap();
        Server {
            child,
            addr,
            log: Some(log),
        }
    }

    /// Send it SIGTERM.
    pub fn sigterm(&self) {
        let sent = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        assert!(sent.success());
    }

    /// Wait for it to exit: its status and standard error.
    pub fn wait(mut self) -> (ExitStatus, String) {
        let status = self.child.wait().unwrap();
        let log = self
            .log
            .take()
            .map(|l| l.join().unwrap())
            .unwrap_or_default();
        (status, log)
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}
