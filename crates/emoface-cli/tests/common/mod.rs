//! Helpers shared by the binary's integration tests.
#![allow(dead_code)] // each test file uses its own subset

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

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
