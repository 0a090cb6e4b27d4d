//! Per-frame 68-point face landmarks, as common trackers write them.
//!
//! Two formats are read:
//!
//! - **OpenFace 2.x CSV** (`FeatureExtraction`, `FaceLandmarkVidMulti`): a header row naming the columns,
//!   `frame, face_id, timestamp, confidence, success, ..., x_0, ..., x_67, y_0, ..., y_67, ...`. Names
//!   are trimmed (OpenFace writes a space after each comma) and matched exactly, so `eye_lmk_x_0` or
//!   `X_0` are not taken for `x_0`. Only the 136 landmark columns are required. A row with `success` 0
//!   or a `confidence` below [`ReadOptions::min_confidence`] is a frame without a face; so are frame
//!   numbers that the file skips. Several rows of one frame (several faces) keep the most confident
//!   usable one.
//! - **Plain CSV**: no header, one frame per line, the 136 numbers in dlib's order
//!   `x0,y0,x1,y1,...,x67,y67` (comma-separated, or separated by whitespace). A row of `nan`, or of
//!   empty fields only, is a frame without a face. Blank lines and lines starting with `#` are skipped
//!   and are not frames.
//!
//! A face whose landmarks are not all finite is a frame without a face: a gap, never zeros.

use std::path::Path;

use super::{BlinkStatsError, Result, parse_number, read_text};

/// Points of the 68-point (iBUG 300-W / dlib) layout.
pub const LANDMARK_COUNT: usize = 68;

/// An image position, `[x, y]` in pixels.
pub type Point = [f64; 2];

/// OpenFace rows below this confidence are dropped: below it OpenFace's landmarks are often off the
/// face, and a misplaced eye reads as a blink.
pub const DEFAULT_MIN_CONFIDENCE: f64 = 0.8;

/// Longest run of frame numbers a file may skip: a bigger jump is a broken file, not a lost face, and
/// would otherwise allocate a gap of that size.
const MAX_FRAME_JUMP: u64 = 10_000_000;

/// Most frames a track may have: 37 hours at 30 fps. A frame without a face costs 32 bytes, so the
/// gaps a short file can ask for cost at most 128 MB.
pub const MAX_FRAMES: u64 = 4_000_000;

/// Which landmark format a file is in.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum LandmarkFormat {
    /// OpenFace when the first row names OpenFace columns (`x_0`, `frame`, `confidence`, `success`,
    /// an action unit such as `AU01_r`, ...), plain otherwise.
    #[default]
    Auto,
    /// OpenFace 2.x CSV with a header.
    OpenFace,
    /// 136 numbers a line, dlib order, no header.
    Plain,
}

/// How to read a landmark file.
#[derive(Clone, Debug, PartialEq)]
pub struct ReadOptions {
    pub format: LandmarkFormat,
    /// OpenFace rows with a lower `confidence` are frames without a face.
    pub min_confidence: f64,
}

impl Default for ReadOptions {
    fn default() -> Self {
        Self {
            format: LandmarkFormat::Auto,
            min_confidence: DEFAULT_MIN_CONFIDENCE,
        }
    }
}

/// The landmarks of consecutive frames of one video.
#[derive(Clone, Debug, PartialEq)]
pub struct LandmarkTrack {
    /// One entry per frame; `None` where the tracker found no usable face (boxed: a gap costs a
    /// pointer, not 68 points).
    pub frames: Vec<Option<Box<[Point; LANDMARK_COUNT]>>>,
    /// The tracker's number of `frames[0]` (OpenFace counts from 1; plain files count rows from 0).
    pub first_frame: u64,
    /// Time of each frame in seconds, where the file gives it (OpenFace's `timestamp`).
    pub timestamps: Option<Vec<Option<f64>>>,
}

impl LandmarkTrack {
    /// Frames with a usable face.
    pub fn face_frames(&self) -> usize {
        self.frames.iter().filter(|f| f.is_some()).count()
    }

    /// Frame rate implied by the timestamps: frames between the first and the last timestamped frame
    /// over the seconds between them. `None` without at least two increasing timestamps.
    pub fn fps_from_timestamps(&self) -> Option<f64> {
        let stamps = self.timestamps.as_ref()?;
        let mut known = stamps
            .iter()
            .enumerate()
            .filter_map(|(i, t)| t.map(|t| (i, t)));
        let (i0, t0) = known.next()?;
        let (i1, t1) = known.next_back()?;
        let fps = (i1 - i0) as f64 / (t1 - t0);
        (fps.is_finite() && fps > 0.0).then_some(fps)
    }
}

/// Read a landmark file (see the module documentation for the formats).
pub fn read_landmarks(path: &Path, options: &ReadOptions) -> Result<LandmarkTrack> {
    parse_landmarks(&read_text(path)?, path, options)
}

/// Parse landmark text; `path` only names the source in errors.
pub fn parse_landmarks(text: &str, path: &Path, options: &ReadOptions) -> Result<LandmarkTrack> {
    let mut rows = text
        .lines()
        .enumerate()
        .map(|(i, l)| (i + 1, l))
        .filter(|(_, l)| !l.trim().is_empty() && !l.trim_start().starts_with('#'))
        .peekable();
    let Some(&(_, first)) = rows.peek() else {
        return Err(BlinkStatsError::Invalid {
            path: path.to_path_buf(),
            problem: "empty file: no landmark frames".into(),
        });
    };
    let format = match options.format {
        LandmarkFormat::Auto if is_openface_header(first) => LandmarkFormat::OpenFace,
        LandmarkFormat::Auto => LandmarkFormat::Plain,
        f => f,
    };
    match format {
        LandmarkFormat::OpenFace => parse_openface(rows, path, options.min_confidence),
        _ => parse_plain(rows, path),
    }
}

/// Columns OpenFace writes ahead of its features: a first row naming one of them, a landmark or an
/// action unit (`AU01_r`, `AU45_c`) is an OpenFace header, whose missing columns can then be named.
const OPENFACE_COLUMNS: [&str; 5] = ["frame", "face_id", "timestamp", "confidence", "success"];

fn is_openface_header(first: &str) -> bool {
    first
        .split(',')
        .map(str::trim)
        .any(|f| f == "x_0" || OPENFACE_COLUMNS.contains(&f) || is_action_unit(f))
}

fn is_action_unit(name: &str) -> bool {
    name.starts_with("AU") && (name.ends_with("_r") || name.ends_with("_c"))
}

/// `None` when any coordinate is not finite: trackers write NaN for a face they lost.
fn finite_face(points: [Point; LANDMARK_COUNT]) -> Option<Box<[Point; LANDMARK_COUNT]>> {
    points
        .iter()
        .flatten()
        .all(|v| v.is_finite())
        .then(|| Box::new(points))
}

fn parse_plain<'a>(
    rows: impl Iterator<Item = (usize, &'a str)>,
    path: &Path,
) -> Result<LandmarkTrack> {
    let mut frames = Vec::new();
    for (line, text) in rows {
        let fields: Vec<&str> = if text.contains(',') {
            text.split(',').collect()
        } else {
            text.split_whitespace().collect()
        };
        if fields.len() != 2 * LANDMARK_COUNT {
            return Err(BlinkStatsError::Parse {
                path: path.to_path_buf(),
                line,
                column: None,
                problem: format!(
                    "expected {} values (x0,y0,x1,y1,...,x67,y67 in dlib order), found {}",
                    2 * LANDMARK_COUNT,
                    fields.len()
                ),
            });
        }
        if fields.iter().all(|f| f.trim().is_empty()) {
            frames.push(None);
            continue;
        }
        let mut points = [[0.0; 2]; LANDMARK_COUNT];
        for (k, field) in fields.iter().enumerate() {
            let axis = if k % 2 == 0 { "x" } else { "y" };
            points[k / 2][k % 2] = parse_number(
                field,
                path,
                line,
                k + 1,
                &format!("{axis}{}", k / 2),
            )
            .map_err(|e| match e {
                // A header is the usual reason for text in the first row: say what the formats are.
                BlinkStatsError::Parse { problem, .. } if frames.is_empty() => {
                    BlinkStatsError::Parse {
                        path: path.to_path_buf(),
                        line,
                        column: Some(k + 1),
                        problem: format!(
                            "{problem} (a plain landmark file has no header; an OpenFace CSV \
                                 needs columns x_0..x_67 and y_0..y_67)"
                        ),
                    }
                }
                e => e,
            })?;
        }
        frames.push(finite_face(points));
    }
    Ok(LandmarkTrack {
        frames,
        first_frame: 0,
        timestamps: None,
    })
}

/// Column positions of an OpenFace header.
struct OpenFaceColumns {
    count: usize,
    x: [usize; LANDMARK_COUNT],
    y: [usize; LANDMARK_COUNT],
    frame: Option<usize>,
    timestamp: Option<usize>,
    confidence: Option<usize>,
    success: Option<usize>,
}

impl OpenFaceColumns {
    fn from_header(names: &[&str], path: &Path, line: usize) -> Result<Self> {
        let find = |name: &str| names.iter().position(|n| *n == name);
        let mut x = [0; LANDMARK_COUNT];
        let mut y = [0; LANDMARK_COUNT];
        let mut missing = Vec::new();
        for (axis, columns) in [("x", &mut x), ("y", &mut y)] {
            for (k, column) in columns.iter_mut().enumerate() {
                let name = format!("{axis}_{k}");
                match find(&name) {
                    Some(c) => *column = c,
                    None => missing.push(name),
                }
            }
        }
        if missing.len() == 2 * LANDMARK_COUNT {
            let action_units = names.iter().filter(|n| is_action_unit(n)).count();
            let has = if action_units > 0 {
                format!(" (it has {action_units} action-unit columns)")
            } else {
                String::new()
            };
            return Err(BlinkStatsError::Parse {
                path: path.to_path_buf(),
                line,
                column: None,
                problem: format!(
                    "OpenFace CSV without 2-D landmarks: no columns x_0..x_67 and y_0..y_67{has}; \
                     run OpenFace's FeatureExtraction with -2Dfp to write them"
                ),
            });
        }
        if !missing.is_empty() {
            const SHOWN: usize = 8;
            let more = missing.len().saturating_sub(SHOWN);
            missing.truncate(SHOWN);
            let mut list = missing.join(", ");
            if more > 0 {
                list.push_str(&format!(" and {more} more"));
            }
            return Err(BlinkStatsError::Parse {
                path: path.to_path_buf(),
                line,
                column: None,
                problem: format!(
                    "OpenFace header lacks landmark columns {list} (x_0..x_67 and y_0..y_67 are \
                     needed)"
                ),
            });
        }
        Ok(Self {
            count: names.len(),
            x,
            y,
            frame: find("frame"),
            timestamp: find("timestamp"),
            confidence: find("confidence"),
            success: find("success"),
        })
    }
}

fn parse_openface<'a>(
    mut rows: impl Iterator<Item = (usize, &'a str)>,
    path: &Path,
    min_confidence: f64,
) -> Result<LandmarkTrack> {
    let Some((header_line, header)) = rows.next() else {
        return Err(BlinkStatsError::Invalid {
            path: path.to_path_buf(),
            problem: "empty file: no landmark frames".into(),
        });
    };
    let names: Vec<&str> = header.split(',').map(str::trim).collect();
    let columns = OpenFaceColumns::from_header(&names, path, header_line)?;

    let mut frames: Vec<Option<Box<[Point; LANDMARK_COUNT]>>> = Vec::new();
    let mut timestamps = Vec::new();
    // Confidence of the row kept for each frame, to choose between several faces of one frame.
    let mut kept_confidence: Vec<f64> = Vec::new();
    let mut first_frame = 0;
    for (row_index, (line, text)) in rows.enumerate() {
        let fields: Vec<&str> = text.split(',').collect();
        if fields.len() != columns.count {
            return Err(BlinkStatsError::Parse {
                path: path.to_path_buf(),
                line,
                column: None,
                problem: format!(
                    "expected {} fields as in the header, found {}",
                    columns.count,
                    fields.len()
                ),
            });
        }
        let number = |c: usize| parse_number(fields[c], path, line, c + 1, names[c]);

        let frame = match columns.frame {
            Some(c) => {
                let v = number(c)?;
                if !(v >= 0.0 && v.fract() == 0.0 && v < u64::MAX as f64) {
                    return Err(BlinkStatsError::Parse {
                        path: path.to_path_buf(),
                        line,
                        column: Some(c + 1),
                        problem: format!("frame: expected a whole frame number, found '{v}'"),
                    });
                }
                v as u64
            }
            None => row_index as u64,
        };
        let timestamp = columns.timestamp.map(number).transpose()?;
        let confidence = columns.confidence.map(number).transpose()?.unwrap_or(1.0);
        let success = columns
            .success
            .map(number)
            .transpose()?
            .is_none_or(|s| s != 0.0);
        let mut points = [[0.0; 2]; LANDMARK_COUNT];
        for (k, point) in points.iter_mut().enumerate() {
            *point = [number(columns.x[k])?, number(columns.y[k])?];
        }
        let face = if success && confidence >= min_confidence {
            finite_face(points)
        } else {
            None
        };

        if frames.is_empty() {
            first_frame = frame;
        }
        let next = first_frame + frames.len() as u64;
        if frame + 1 == next {
            // Another face of the frame just read: keep the more confident usable one.
            let last = frames.len() - 1;
            if face.is_some() && (frames[last].is_none() || confidence > kept_confidence[last]) {
                frames[last] = face;
                kept_confidence[last] = confidence;
            }
            continue;
        }
        if frame < next {
            return Err(BlinkStatsError::Parse {
                path: path.to_path_buf(),
                line,
                column: columns.frame.map(|c| c + 1),
                problem: format!(
                    "frame numbers must increase: frame {frame} comes after frame {}",
                    next - 1
                ),
            });
        }
        if frame - first_frame >= MAX_FRAMES {
            return Err(BlinkStatsError::Parse {
                path: path.to_path_buf(),
                line,
                column: columns.frame.map(|c| c + 1),
                problem: format!(
                    "frame {frame} would make the track longer than {MAX_FRAMES} frames"
                ),
            });
        }
        if frame - next > MAX_FRAME_JUMP {
            return Err(BlinkStatsError::Parse {
                path: path.to_path_buf(),
                line,
                column: columns.frame.map(|c| c + 1),
                problem: format!(
                    "frame number jumps from {} to {frame}",
                    next.saturating_sub(1)
                ),
            });
        }
        // Frames the file skips are frames without a face.
        for _ in next..frame {
            frames.push(None);
            timestamps.push(None);
            kept_confidence.push(f64::NEG_INFINITY);
        }
        frames.push(face);
        timestamps.push(timestamp);
        kept_confidence.push(confidence);
    }
    if frames.is_empty() {
        return Err(BlinkStatsError::Invalid {
            path: path.to_path_buf(),
            problem: "has an OpenFace header but no frames".into(),
        });
    }
    Ok(LandmarkTrack {
        frames,
        first_frame,
        timestamps: columns.timestamp.map(|_| timestamps),
    })
}
