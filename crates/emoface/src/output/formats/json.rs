//! JSON (`.json`): `{"fps": 60, "controls": [...174 keys...], "frames": [[...174 values...], ...]}`.

use serde::{Deserialize, Serialize};

use crate::animation::Animation;
use crate::rig::{CONTROL_COUNT, Rig};

use super::{FormatError, MAX_FPS, parse_error};

#[derive(Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct JsonAnimation {
    fps: u32,
    controls: Vec<String>,
    frames: Vec<Vec<f64>>,
}

pub(super) fn to_string(anim: &Animation) -> String {
    let rig = Rig::metahuman();
    let doc = JsonAnimation {
        fps: anim.fps(),
        controls: (0..rig.len())
            .map(|i| rig.column_key(i).into_owned())
            .collect(),
        frames: anim
            .frames()
            .iter()
            .map(|f| f.iter().map(|&v| f64::from(v)).collect())
            .collect(),
    };
    // Serialising plain numbers and strings cannot fail.
    serde_json::to_string(&doc).unwrap_or_default()
}

pub(super) fn parse(text: &str, source_name: &str) -> Result<Animation, FormatError> {
    let doc: JsonAnimation = serde_json::from_str(text).map_err(|e| {
        parse_error(
            source_name,
            e.line(),
            e.column(),
            format!("not an emoface JSON animation: {e}"),
        )
    })?;
    let invalid = |problem: String| FormatError::Invalid {
        source_name: source_name.into(),
        problem,
    };
    if !(1..=MAX_FPS).contains(&doc.fps) {
        return Err(invalid(format!(
            "fps must be from 1 to {MAX_FPS}, got {}",
            doc.fps
        )));
    }
    if doc.controls.len() != CONTROL_COUNT {
        return Err(invalid(format!(
            "\"controls\" has {} names, expected {CONTROL_COUNT}",
            doc.controls.len()
        )));
    }
    let rig = Rig::metahuman();
    let mut columns = Vec::with_capacity(CONTROL_COUNT);
    let mut seen = [false; CONTROL_COUNT];
    for (i, name) in doc.controls.iter().enumerate() {
        let c = rig
            .column_of_key(name)
            .ok_or_else(|| invalid(format!("controls[{i}] {name:?} is not a MetaHuman control")))?;
        if std::mem::replace(&mut seen[c], true) {
            return Err(invalid(format!("controls[{i}] {name:?} appears twice")));
        }
        columns.push(c);
    }
    let frames = doc
        .frames
        .iter()
        .enumerate()
        .map(|(t, values)| {
            let frame_error = |problem: String| FormatError::Frame {
                source_name: source_name.into(),
                frame: t,
                problem,
            };
            if values.len() != CONTROL_COUNT {
                return Err(frame_error(format!(
                    "{} values, expected {CONTROL_COUNT}",
                    values.len()
                )));
            }
            let mut frame = [0.0; CONTROL_COUNT];
            for (i, &v) in values.iter().enumerate() {
                let v = v as f32;
                if !v.is_finite() {
                    return Err(frame_error(format!(
                        "value {i} ({}) is not a finite f32",
                        values[i]
                    )));
                }
                frame[columns[i]] = v;
            }
            Ok(frame)
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Animation::new(doc.fps, frames))
}
