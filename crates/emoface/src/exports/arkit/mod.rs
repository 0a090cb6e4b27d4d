//! ARKit blendshape weights and head/eye rotations, per frame, through [`mapping`]; and the reader
//! of the Live Link Face app's takes.
//!
//! - `.arkit.csv`: a Live Link Face take, as the app writes it, so that tools which import takes load
//!   it: a header `Timecode,BlendshapeCount,EyeBlinkLeft,...,RightEyeRoll`, then one row per frame: the
//!   timecode `HH:MM:SS:FF.fff` (frame `FF` of the second at the animation's rate, with the fraction of
//!   a frame), the count 61, and the 52 weights (0..1) and 9 rotations (radians) with 10 decimals. The
//!   columns are in the take's order ([`TAKE_ORDER`]): Apple's order, except that the app lists
//!   `JawRight` before `JawLeft` and `MouthRight` before `MouthLeft`. The timecode starts at
//!   `00:00:00:00.000`.
//! - `.arkit.json`: `{"fps": 60, "blendshapes": [52 names], "rotations": [9 names], "rotation_unit":
//!   "radians", "frames": [[61 values], ...]}`, each frame the 52 weights then the 9 rotations: the values
//!   of a Live Link Face packet, in its order.
//!
//! [`LiveLinkFaceTake`] reads a take (the app's or emoface's): per-frame times in seconds from the
//! take's start, the timecode's frame rate, and each column by its ARKit name.

use std::fmt::Write as _;
use std::path::Path;

use serde::Serialize;

use crate::animation::Animation;
pub mod mapping;

use self::mapping::{self as arkit, NAMES, ROTATION_NAMES};
use crate::live::live_link::VALUE_COUNT;
use crate::output::formats::{self, FormatError, content_lines, parse_error, parse_value};

/// The take's columns after `Timecode` and `BlendshapeCount`, as indices into
/// [`arkit::live_link_values`]: Apple's order with `JawRight`/`JawLeft` and `MouthRight`/`MouthLeft`
/// swapped, as the Live Link Face app writes its CSV.
pub const TAKE_ORDER: [usize; VALUE_COUNT] = take_order();

const fn take_order() -> [usize; VALUE_COUNT] {
    let mut order = [0; VALUE_COUNT];
    let mut i = 0;
    while i < VALUE_COUNT {
        order[i] = i;
        i += 1;
    }
    let swaps = [
        (arkit::index("JawLeft"), arkit::index("JawRight")),
        (arkit::index("MouthLeft"), arkit::index("MouthRight")),
    ];
    let mut k = 0;
    while k < swaps.len() {
        let (a, b) = swaps[k];
        order[a] = b;
        order[b] = a;
        k += 1;
    }
    order
}

/// The names of the take's first two columns, as the app spells them in its takes. NeuroSync's loader
/// drops the columns by exactly these names; Unreal's take importer (`LiveLinkFaceImporterFactory`)
/// checks for `Timecode` and `BlendShapeCount` with `FString` comparisons, which ignore case.
const TIMECODE: &str = "Timecode";
const COUNT: &str = "BlendshapeCount";

/// Render the ARKit CSV (a Live Link Face take) of an animation.
pub fn csv_string(anim: &Animation) -> String {
    let mut out = String::with_capacity((anim.len() + 1) * VALUE_COUNT * 14);
    out.push_str(TIMECODE);
    out.push(',');
    out.push_str(COUNT);
    for &i in &TAKE_ORDER {
        out.push(',');
        out.push_str(arkit::value_name(i).unwrap_or_default());
    }
    out.push('\n');
    let fps = anim.fps().max(1);
    for (t, frame) in anim.frames().iter().enumerate() {
        let (seconds, frames) = (t / fps as usize, t % fps as usize);
        // Writing to a String cannot fail. A time of day: past 24 hours it starts again at 00.
        let _ = write!(
            out,
            "{:02}:{:02}:{:02}:{:06.3},{VALUE_COUNT}",
            seconds / 3600 % 24,
            seconds / 60 % 60,
            seconds % 60,
            frames as f64
        );
        let values = arkit::live_link_values(frame);
        for &i in &TAKE_ORDER {
            let _ = write!(out, ",{:.10}", values[i]);
        }
        out.push('\n');
    }
    out
}

#[derive(Serialize)]
struct ArkitJson {
    fps: u32,
    blendshapes: &'static [&'static str],
    rotations: &'static [&'static str],
    rotation_unit: &'static str,
    frames: Vec<Vec<f64>>,
}

/// Render the ARKit JSON of an animation.
pub fn json_string(anim: &Animation) -> String {
    let doc = ArkitJson {
        fps: anim.fps(),
        blendshapes: &NAMES,
        rotations: &ROTATION_NAMES,
        rotation_unit: "radians",
        frames: anim
            .frames()
            .iter()
            .map(|f| {
                arkit::live_link_values(f)
                    .iter()
                    // Six decimals, as the other formats: f32 noise in JSON helps no one.
                    .map(|&v| (f64::from(v) * 1e6).round() / 1e6)
                    .collect()
            })
            .collect(),
    };
    // Names and finite numbers always serialise.
    serde_json::to_string(&doc).unwrap_or_default()
}

/// A Live Link Face take: the CSV the app records (`Timecode`, `BlendshapeCount`, then one column per
/// blendshape or rotation), or emoface's `.arkit.csv`.
///
/// ```no_run
/// use emoface::exports::arkit::LiveLinkFaceTake;
///
/// let take = LiveLinkFaceTake::read("MySlate_7_iPhone.csv".as_ref())?;
/// let jaw = take.column("JawOpen").expect("an ARKit take has JawOpen");
/// for (t, v) in take.times().iter().zip(jaw) {
///     println!("{t:.3} s: {v}");
/// }
/// # Ok::<(), emoface::formats::FormatError>(())
/// ```
///
/// The timecode `HH:MM:SS:FF.fff` counts frames `FF` (with the fraction of a frame) at the take's
/// timecode rate, which the file does not state: [`read`](Self::read) takes the smallest common rate
/// (24, 25, 30, 48, 50, 60) above every frame number in a take that crosses a second, and
/// [`read_with_frame_rate`](Self::read_with_frame_rate) is told it. A `;` before the frames is
/// drop-frame timecode (29.97 or 59.94 fps). A take that runs past midnight goes on counting.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveLinkFaceTake {
    times: Vec<f64>,
    frame_rate: f64,
    names: Vec<String>,
    /// One column per name, one value per frame.
    columns: Vec<Vec<f32>>,
}

/// Timecode rates a take's frame numbers are counted in.
const COMMON_RATES: [u32; 6] = [24, 25, 30, 48, 50, 60];

/// One parsed timecode: the time of day as (whole seconds, frames into the second), and whether it is
/// drop-frame.
#[derive(Clone, Copy)]
struct Timecode {
    hours: u32,
    minutes: u32,
    seconds: u32,
    frames: f64,
    drop_frame: bool,
}

impl Timecode {
    fn parse(text: &str) -> Option<Timecode> {
        let (hms, frames, drop_frame) = match text.rfind([':', ';']) {
            Some(at) => (&text[..at], &text[at + 1..], text.as_bytes()[at] == b';'),
            None => return None,
        };
        let mut parts = hms.split(':').map(|p| p.parse::<u32>().ok());
        let (Some(Some(hours)), Some(Some(minutes)), Some(Some(seconds)), None) =
            (parts.next(), parts.next(), parts.next(), parts.next())
        else {
            return None;
        };
        let frames: f64 = frames.parse().ok()?;
        let in_range = hours < 24 && minutes < 60 && seconds < 60;
        (in_range && frames.is_finite() && frames >= 0.0).then_some(Timecode {
            hours,
            minutes,
            seconds,
            frames,
            drop_frame,
        })
    }

    /// Seconds after midnight at a nominal rate (30 or 60 for drop-frame timecode).
    fn seconds_of_day(self, nominal_rate: u32) -> f64 {
        let whole = f64::from(self.hours * 3600 + self.minutes * 60 + self.seconds);
        if !self.drop_frame {
            return whole + self.frames / f64::from(nominal_rate);
        }
        // SMPTE drop-frame: frame numbers 0 and 1 (0-3 at 60) are skipped at every minute not
        // divisible by ten, so the count of frames is the label minus those skipped labels.
        let dropped = f64::from(nominal_rate / 15);
        let minutes = f64::from(self.hours * 60 + self.minutes);
        let label = whole * f64::from(nominal_rate) + self.frames;
        let frame = label - dropped * (minutes - (minutes / 10.0).floor());
        frame * 1001.0 / (f64::from(nominal_rate) * 1000.0)
    }
}

impl LiveLinkFaceTake {
    /// Read a take, telling the timecode's frame rate from its frame numbers (see the type's
    /// documentation).
    pub fn read(path: &Path) -> Result<LiveLinkFaceTake, FormatError> {
        Self::parse(
            &formats::read_text(path)?,
            None,
            &path.display().to_string(),
        )
    }

    /// Read a take whose timecode counts `frame_rate` frames a second (drop-frame timecode: 30 or 60,
    /// the nominal rate).
    pub fn read_with_frame_rate(
        path: &Path,
        frame_rate: u32,
    ) -> Result<LiveLinkFaceTake, FormatError> {
        Self::parse(
            &formats::read_text(path)?,
            Some(frame_rate),
            &path.display().to_string(),
        )
    }

    /// Parse a take from text; `source_name` names it in errors. `frame_rate` is the timecode's rate,
    /// or `None` to tell it from the frame numbers.
    pub fn parse(
        text: &str,
        frame_rate: Option<u32>,
        source_name: &str,
    ) -> Result<LiveLinkFaceTake, FormatError> {
        let invalid = |problem: String| FormatError::Invalid {
            source_name: source_name.into(),
            problem,
        };
        let mut lines = content_lines(text.strip_prefix('\u{feff}').unwrap_or(text));
        let Some((header_line, header)) = lines.next() else {
            return Err(invalid("empty file: no take header".into()));
        };
        let header: Vec<&str> = header.split(',').map(str::trim).collect();
        for (i, want) in [TIMECODE, COUNT].into_iter().enumerate() {
            if !header
                .get(i)
                .is_some_and(|name| name.eq_ignore_ascii_case(want))
            {
                return Err(parse_error(
                    source_name,
                    header_line,
                    i + 1,
                    format!(
                        "a Live Link Face take starts with the columns {TIMECODE},{COUNT}, found {:?}",
                        header.get(i).copied().unwrap_or_default()
                    ),
                ));
            }
        }
        let names: Vec<String> = header[2..].iter().map(|n| n.to_string()).collect();
        for (i, name) in names.iter().enumerate() {
            if name.is_empty() {
                return Err(parse_error(
                    source_name,
                    header_line,
                    i + 3,
                    "empty column name".into(),
                ));
            }
            if names[..i].iter().any(|n| n.eq_ignore_ascii_case(name)) {
                return Err(parse_error(
                    source_name,
                    header_line,
                    i + 3,
                    format!("column {name:?} appears twice"),
                ));
            }
        }

        let mut timecodes = Vec::new();
        let mut columns = vec![Vec::new(); names.len()];
        for (line, text) in lines {
            let fields: Vec<&str> = text.split(',').collect();
            if fields.len() != header.len() {
                return Err(parse_error(
                    source_name,
                    line,
                    1,
                    format!(
                        "expected {} fields as in the header, found {}",
                        header.len(),
                        fields.len()
                    ),
                ));
            }
            let timecode = Timecode::parse(fields[0].trim()).ok_or_else(|| {
                parse_error(
                    source_name,
                    line,
                    1,
                    format!("{:?} is not a timecode HH:MM:SS:FF.fff", fields[0].trim()),
                )
            })?;
            if fields[1].trim().parse::<u32>().is_err() {
                return Err(parse_error(
                    source_name,
                    line,
                    2,
                    format!("{COUNT} {:?} is not a whole number", fields[1].trim()),
                ));
            }
            for (c, (column, field)) in columns.iter_mut().zip(&fields[2..]).enumerate() {
                column.push(parse_value(field, source_name, line, c + 3)?);
            }
            timecodes.push((line, timecode));
        }
        if timecodes.is_empty() {
            return Err(invalid("the take has a header but no frames".into()));
        }
        if timecodes
            .iter()
            .any(|(_, t)| t.drop_frame != timecodes[0].1.drop_frame)
        {
            return Err(invalid(
                "the take mixes drop-frame (;) and non-drop-frame (:) timecodes".into(),
            ));
        }

        let nominal = match frame_rate {
            Some(0) => return Err(invalid("a timecode frame rate must be at least 1".into())),
            Some(rate) => rate,
            None => infer_rate(&timecodes).map_err(invalid)?,
        };
        let drop_frame = timecodes[0].1.drop_frame;
        if drop_frame && nominal != 30 && nominal != 60 {
            return Err(invalid(format!(
                "drop-frame timecode is counted at 30 or 60 frames a second, not {nominal}"
            )));
        }
        if let Some((line, t)) = timecodes
            .iter()
            .find(|(_, t)| t.frames >= f64::from(nominal))
        {
            return Err(parse_error(
                source_name,
                *line,
                1,
                format!(
                    "frame {} of the timecode is past the last frame of a second at {nominal} fps",
                    t.frames
                ),
            ));
        }

        let mut times = Vec::with_capacity(timecodes.len());
        let mut day = 0.0;
        let mut previous = f64::NEG_INFINITY;
        let start = timecodes[0].1.seconds_of_day(nominal);
        for (line, t) in &timecodes {
            let mut s = t.seconds_of_day(nominal) + day;
            // More than half a day back is the clock passing midnight, not the take going back.
            if s < previous - 43_200.0 {
                day += 86_400.0;
                s += 86_400.0;
            }
            if s <= previous {
                return Err(parse_error(
                    source_name,
                    *line,
                    1,
                    "the timecode does not go forward from the line before".into(),
                ));
            }
            previous = s;
            times.push(s - start);
        }
        let frame_rate = if drop_frame {
            f64::from(nominal) * 1000.0 / 1001.0
        } else {
            f64::from(nominal)
        };
        Ok(LiveLinkFaceTake {
            times,
            frame_rate,
            names,
            columns,
        })
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// True when the take has no frames (never, for a take that was read).
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// Each frame's time in seconds from the take's first frame (0 for the first).
    pub fn times(&self) -> &[f64] {
        &self.times
    }

    /// Frames a second of the take's timecode (e.g. 60, or 29.97 for drop-frame timecode at 30).
    pub fn frame_rate(&self) -> f64 {
        self.frame_rate
    }

    /// The columns after `Timecode` and `BlendshapeCount`, in the file's order.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.names.iter().map(String::as_str)
    }

    /// The values of a column, one per frame, by its name (`JawOpen`, `MouthPucker`, `LeftEyeYaw`;
    /// ASCII case is ignored, so ARKit's own `jawOpen` finds it too).
    pub fn column(&self, name: &str) -> Option<&[f32]> {
        self.names
            .iter()
            .position(|n| n.eq_ignore_ascii_case(name))
            .map(|i| self.columns[i].as_slice())
    }
}

/// The smallest common rate above every frame number, in a take that crosses a second: the frame
/// numbers before that crossing reach the rate's last frame.
fn infer_rate(timecodes: &[(usize, Timecode)]) -> Result<u32, String> {
    let crosses = timecodes.windows(2).any(|w| {
        let (a, b) = (w[0].1, w[1].1);
        (a.hours, a.minutes, a.seconds) != (b.hours, b.minutes, b.seconds)
    });
    if !crosses {
        return Err(
            "cannot tell the timecode's frame rate: the take does not cross a whole \
                    second; give the rate (read_with_frame_rate)"
                .into(),
        );
    }
    let highest = timecodes.iter().map(|(_, t)| t.frames).fold(0.0, f64::max);
    COMMON_RATES
        .into_iter()
        .find(|&rate| f64::from(rate) > highest)
        .ok_or_else(|| {
            format!(
                "cannot tell the timecode's frame rate: frame {highest} is past the common rates \
                 (up to 60); give the rate (read_with_frame_rate)"
            )
        })
}
