//! Outside programs some tests run (a python with torch, Chromium, ffmpeg). Without one a test
//! skips and says so; under CI (`CI=true`, where .ci/run installs them all) it fails instead, so
//! that a green run has skipped nothing.
#![allow(dead_code)] // each test file uses its own subset

use std::path::PathBuf;

/// Say why the test skips, or fail it under CI.
pub fn missing(what: &str) {
    assert!(
        std::env::var_os("CI").is_none_or(|v| v != "true"),
        "{what}, and CI=true: .ci/run installs it, so the test fails instead of skipping"
    );
    eprintln!("skipped: {what}");
}

/// The python that has torch, transformers and safetensors: `$EMOFACE_PYTHON` (.ci/run sets it
/// to its venv's), or `None` after [`missing`].
pub fn torch_python() -> Option<PathBuf> {
    let python = std::env::var_os("EMOFACE_PYTHON").map(PathBuf::from);
    if python.is_none() {
        missing("EMOFACE_PYTHON (a python with torch, transformers and safetensors) is not set");
    }
    python
}
