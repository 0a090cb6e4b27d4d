//! CSV (`.csv`): a header `time,<control>,...` with the [`Rig::column_key`] of every column, then one
//! row per frame, time in seconds. Columns may come in any order when read; all 174 must be present,
//! once. The second frame's time tells the frame rate.

use std::fmt::Write as _;

use crate::animation::{Animation, FPS};
use crate::rig::{CONTROL_COUNT, Rig};

use super::{
    FormatError, MAX_FPS, content_lines, parse_error, parse_row, parse_value, push_values,
};

pub(super) fn to_string(anim: &Animation) -> String {
    let rig = Rig::metahuman();
    let mut out = String::with_capacity((anim.len() + 1) * CONTROL_COUNT * 10);
    out.push_str("time");
    for i in 0..rig.len() {
        out.push(',');
        out.push_str(&rig.column_key(i));
    }
    out.push('\n');
    for (t, frame) in anim.frames().iter().enumerate() {
        let _ = write!(out, "{:.6},", t as f64 / f64::from(anim.fps()));
        push_values(&mut out, frame);
    }
    out
}

pub(super) fn parse(text: &str, source_name: &str) -> Result<Animation, FormatError> {
    let rig = Rig::metahuman();
    let mut lines = content_lines(text);
    let Some((_, header)) = lines.next() else {
        return Err(FormatError::Invalid {
            source_name: source_name.into(),
            problem: "empty file".into(),
        });
    };
    let mut names = header.split(',').map(str::trim);
    if names.next() != Some("time") {
        return Err(parse_error(
            source_name,
            1,
            1,
            "the header must start with a \"time\" column".into(),
        ));
    }
    let mut columns = Vec::with_capacity(CONTROL_COUNT);
    let mut seen = [false; CONTROL_COUNT];
    for (i, name) in names.enumerate() {
        let Some(c) = rig.column_of_key(name) else {
            return Err(parse_error(
                source_name,
                1,
                i + 2,
                format!("{name:?} is not a MetaHuman control"),
            ));
        };
        if std::mem::replace(&mut seen[c], true) {
            return Err(parse_error(
                source_name,
                1,
                i + 2,
                format!("{name:?} appears twice"),
            ));
        }
        columns.push(c);
    }
    if let Some(missing) = seen.iter().position(|s| !s) {
        let problem = format!(
            "the header has no column {:?} ({} of 174 present)",
            rig.column_key(missing),
            columns.len()
        );
        return Err(parse_error(source_name, 1, columns.len() + 2, problem));
    }
    let mut frames = Vec::new();
    let mut fps = FPS;
    for (line, l) in lines {
        let fields: Vec<&str> = l.split(',').collect();
        let time = parse_value(fields[0], source_name, line, 1)?;
        // The second frame's time tells the frame rate of files written at another rate.
        if frames.len() == 1 && time > 0.0 {
            let rate = (1.0 / time).round().max(1.0);
            if rate > MAX_FPS as f32 {
                return Err(parse_error(
                    source_name,
                    line,
                    1,
                    format!(
                        "a time of {time} s for the second frame is {rate} fps; at most {MAX_FPS} fps are read"
                    ),
                ));
            }
            fps = rate as u32;
        }
        frames.push(parse_row(&fields[1..], &columns, 2, source_name, line)?);
    }
    Ok(Animation::new(fps, frames))
}
