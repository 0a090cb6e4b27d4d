//! Files for the tools that animators load animation into, all from one [`Animation`]:
//!
//! | [`Export`] | extension | what it is |
//! |---|---|---|
//! | Maya `.anim` | `.anim` | animImportExport ASCII: one curve per face-board attribute, `timeUnit ntscf` (60 fps), pasted onto the selection in the file's order |
//! | Maya ATOM | `.atom` | atomImportExport: the same curves in one block per node, matched to the scene by name |
//! | Maya Python | `.py` | a script that keys the face board with `maya.cmds`, for users without the plug-in |
//! | Unreal | `.ue.csv` | a CurveTable CSV: a row of times in seconds, then one row per attribute |
//! | ARKit CSV | `.arkit.csv` | a Live Link Face take: timecode, count, the 52 ARKit blendshapes and 9 head/eye rotations per frame |
//! | ARKit JSON | `.arkit.json` | the same values with their names and the frame rate |
//!
//! Maya and Unreal get one curve per real attribute ([`Rig::attribute_columns`]: for the duplicated
//! tongue-tip names the later column wins). ARKit values come from [`crate::exports::arkit::mapping`], the mapping the
//! Live Link output uses. Keys land on whole 60 fps frames when the animation is at 60 fps; an
//! animation at another rate keeps its times (Maya frames `i * 60 / fps`).
//!
//! Every file is written with [`formats::write_atomically`]: a failure never leaves a partial file.

pub mod arkit;
mod error;
pub mod maya_anim;
pub mod maya_atom;
pub mod maya_py;
pub mod unreal;

use std::fmt::Write as _;
use std::path::Path;

use crate::animation::Animation;
use crate::output::formats::{self};
use crate::rig::Rig;

pub use error::ExportError;

/// An export format.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Export {
    /// Maya animImportExport ASCII (`.anim`).
    MayaAnim,
    /// Maya atomImportExport (`.atom`).
    MayaAtom,
    /// Maya Python script keying the face board (`.py`).
    MayaPython,
    /// Unreal Engine CurveTable CSV (`.ue.csv`).
    UnrealCurveTable,
    /// ARKit blendshape weights and rotations as a Live Link Face take (`.arkit.csv`).
    ArkitCsv,
    /// ARKit blendshape weights and rotations as JSON (`.arkit.json`).
    ArkitJson,
}

impl Export {
    /// Every export, in documentation order.
    pub const ALL: [Export; 6] = [
        Export::MayaAnim,
        Export::MayaAtom,
        Export::MayaPython,
        Export::UnrealCurveTable,
        Export::ArkitCsv,
        Export::ArkitJson,
    ];

    /// The name `emoface export --to` takes.
    pub fn name(self) -> &'static str {
        match self {
            Export::MayaAnim => "maya-anim",
            Export::MayaAtom => "maya-atom",
            Export::MayaPython => "maya-py",
            Export::UnrealCurveTable => "unreal",
            Export::ArkitCsv => "arkit-csv",
            Export::ArkitJson => "arkit-json",
        }
    }

    /// The file extension, without the leading dot (`ue.csv` for Unreal).
    pub fn extension(self) -> &'static str {
        match self {
            Export::MayaAnim => "anim",
            Export::MayaAtom => "atom",
            Export::MayaPython => "py",
            Export::UnrealCurveTable => "ue.csv",
            Export::ArkitCsv => "arkit.csv",
            Export::ArkitJson => "arkit.json",
        }
    }

    /// The export with this [`name`](Export::name) or [`extension`](Export::extension)
    /// (case-insensitive, a leading dot allowed).
    pub fn from_name(name: &str) -> Result<Export, ExportError> {
        let wanted = name.trim().trim_start_matches('.').to_ascii_lowercase();
        Export::ALL
            .into_iter()
            .find(|e| e.name() == wanted || e.extension() == wanted)
            .ok_or_else(|| ExportError::UnknownName(name.to_string()))
    }

    /// The export a file name's extension asks for, if any. Double extensions are matched as a whole:
    /// `out.ue.csv` is Unreal, while a plain `out.csv` is no export (it is the CSV animation format).
    pub fn from_extension(path: &Path) -> Option<Export> {
        Export::ALL
            .into_iter()
            .find(|e| has_extension(path, e.extension()))
    }

    /// [`Export::from_extension`], or an error naming the path.
    pub fn from_path(path: &Path) -> Result<Export, ExportError> {
        Export::from_extension(path)
            .ok_or_else(|| ExportError::UnknownExtension(path.to_path_buf()))
    }
}

/// True when the file name ends in `.ext` (case-insensitive); `ext` may hold dots (`ue.csv`).
pub(crate) fn has_extension(path: &Path, ext: &str) -> bool {
    let Some(name) = path.file_name().and_then(|n| n.to_str()) else {
        return false;
    };
    let name = name.to_ascii_lowercase();
    name.len() > ext.len() + 1
        && name.ends_with(ext)
        && name.as_bytes()[name.len() - ext.len() - 1] == b'.'
}

/// Render an animation in an export format.
pub fn to_string(anim: &Animation, export: Export) -> Result<String, ExportError> {
    if anim.is_empty() {
        return Err(ExportError::Empty);
    }
    Ok(match export {
        Export::MayaAnim => maya_anim::to_string(anim),
        Export::MayaAtom => maya_atom::to_string(anim),
        Export::MayaPython => maya_py::to_string(anim),
        Export::UnrealCurveTable => unreal::to_string(anim),
        Export::ArkitCsv => arkit::csv_string(anim),
        Export::ArkitJson => arkit::json_string(anim),
    })
}

/// Write an animation to `path` in an export format, atomically.
pub fn write_file(anim: &Animation, path: &Path, export: Export) -> Result<(), ExportError> {
    formats::write_atomically(path, to_string(anim, export)?.as_bytes())?;
    Ok(())
}

/// Append a number with at most 6 decimals and no trailing zeros (`0.25`, `-1`, `0`): compact, and
/// exact to the reference format's precision.
pub(crate) fn push_number(out: &mut String, v: f64) {
    let start = out.len();
    // Writing to a String cannot fail.
    let _ = write!(out, "{v:.6}");
    if out[start..].contains('.') {
        let trimmed = out[start..]
            .trim_end_matches('0')
            .trim_end_matches('.')
            .len();
        out.truncate(start + trimmed);
    }
    if &out[start..] == "-0" {
        out.truncate(start);
        out.push('0');
    }
}

/// Time of animation frame `t` in Maya frames at 60 fps (`ntscf`).
pub(crate) fn maya_frame(anim: &Animation, t: usize) -> f64 {
    t as f64 * 60.0 / f64::from(anim.fps())
}

/// The real attributes as (node, [(attribute, column)]), nodes in order of first appearance, so that
/// the attributes of one node stay together.
pub(crate) fn attributes_by_node() -> Vec<(&'static str, Vec<(&'static str, usize)>)> {
    let rig = Rig::metahuman();
    let mut nodes: Vec<(&'static str, Vec<(&'static str, usize)>)> = Vec::new();
    for (_, column) in rig.attribute_columns() {
        let Some(control) = rig.control(column) else {
            continue;
        };
        let entry = (control.attribute(), column);
        match nodes.iter_mut().find(|(n, _)| *n == control.node()) {
            Some((_, attrs)) => attrs.push(entry),
            None => nodes.push((control.node(), vec![entry])),
        }
    }
    nodes
}
