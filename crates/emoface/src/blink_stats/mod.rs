//! Blink statistics: from face-landmark tracks to the distribution the blink controller draws from
//! (the EmoFace paper's "blink statistics", whose fit gives the post-processing's default mu and sigma).
//!
//! ```text
//! landmark track ──> EAR per frame ──> closed / open per frame ──> blinks (>= 3 closed frames)
//!  (landmarks)         (ear)            (svm: 7-frame windows,        (detect)
//!                                        or a plain EAR threshold)
//!      ──> intervals between blinks ──> blinks per minute ──> log-normal fit ──> settings file, PNG
//!           (detect)                      (fit)                 (fit)             (fit, plot)
//! ```
//!
//! Frames without a usable face are gaps (`None`) all the way down: a window that touches one is not
//! classified, a run of closed frames stops at one, and no interval is measured across one.

pub mod detect;
pub mod ear;
mod error;
pub mod fit;
pub mod landmarks;
pub mod plot;
pub mod svm;

use std::path::Path;

pub use detect::{
    Blink, DEFAULT_MIN_CLOSED, DEFAULT_THRESHOLD, Detection, EyeClosure, blink_runs, detect_blinks,
    intervals_between,
};
pub use ear::{FrameEar, LEFT_EYE, RIGHT_EYE, ear_track, eye_aspect_ratio, frame_ear};
pub use fit::{
    DEFAULT_MAX_RATE, LogNormalFit, fit_log_normal, log_normal_pdf, post_settings,
    post_settings_json, rates_per_minute, read_intervals, write_post_settings,
};
pub use landmarks::{
    DEFAULT_MIN_CONFIDENCE, LANDMARK_COUNT, LandmarkFormat, LandmarkTrack, Point, ReadOptions,
    parse_landmarks, read_landmarks,
};
pub use plot::{rate_histogram_png, write_rate_histogram};
pub use svm::{
    EarWindow, HALF_WINDOW, LinearSvm, SvmModel, SvmParams, TrainReport, WINDOW, parse_windows,
    read_windows, train,
};

pub use error::BlinkStatsError;

/// Result with [`BlinkStatsError`].
pub type Result<T, E = BlinkStatsError> = std::result::Result<T, E>;

/// A whole file as text, with errors that name it.
fn read_text(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).map_err(|source| BlinkStatsError::Read {
        path: path.to_path_buf(),
        source,
    })?;
    let text = String::from_utf8(bytes).map_err(|e| BlinkStatsError::Invalid {
        path: path.to_path_buf(),
        problem: format!("not UTF-8 text ({e})"),
    })?;
    // Spreadsheet programs start UTF-8 files with a byte-order mark; it is not part of the first field.
    Ok(match text.strip_prefix('\u{feff}') {
        Some(rest) => rest.to_string(),
        None => text,
    })
}

/// A number field of a text file, or an error naming its place.
fn parse_number(field: &str, path: &Path, line: usize, column: usize, what: &str) -> Result<f64> {
    let field = field.trim();
    field.parse::<f64>().map_err(|_| BlinkStatsError::Parse {
        path: path.to_path_buf(),
        line,
        column: Some(column),
        problem: if field.is_empty() {
            format!("{what}: empty field, expected a number")
        } else {
            format!("{what}: expected a number, found '{field}'")
        },
    })
}
