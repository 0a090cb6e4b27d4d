//! The reference text format (`.txt`): no header, one line per frame, 174 comma-separated values
//! with 6 decimals, as the reference dataset's `VALID_CTR` files and the reference Maya scripts use.

use crate::animation::{Animation, FPS};
use crate::rig::CONTROL_COUNT;

use super::{FormatError, content_lines, parse_row, push_values};

pub(super) fn to_string(anim: &Animation) -> String {
    let mut out = String::with_capacity(anim.len() * CONTROL_COUNT * 10);
    for frame in anim.frames() {
        push_values(&mut out, frame);
    }
    out
}

pub(super) fn parse(text: &str, source_name: &str) -> Result<Animation, FormatError> {
    let columns: Vec<usize> = (0..CONTROL_COUNT).collect();
    let frames = content_lines(text)
        .map(|(line, l)| {
            parse_row(
                &l.split(',').collect::<Vec<_>>(),
                &columns,
                1,
                source_name,
                line,
            )
        })
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Animation::new(FPS, frames))
}
