//! The exports, each read back by a parser written here from its format's description, and the ARKit
//! mapping against values worked out by hand.

#[path = "support/tools.rs"]
mod tools;

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

use emoface::exports::arkit::LiveLinkFaceTake;
use emoface::exports::arkit::mapping::{
    self as arkit, EYE_PITCH_RAD_PER_WEIGHT, EYE_YAW_RAD_PER_WEIGHT, NAMES, ROTATION_NAMES,
};
use emoface::exports::{self, Export, ExportError};
use emoface::{Animation, CONTROL_COUNT, Frame, Rig};

/// A clip with a different value in every control and frame, inside each control's range, and the two
/// tongue-tip duplicates different from each other.
fn varied(frames: usize, fps: u32) -> Animation {
    let rig = Rig::metahuman();
    let frames = (0..frames)
        .map(|t| {
            let mut f = [0.0; CONTROL_COUNT];
            for (i, c) in rig.controls().iter().enumerate() {
                let phase = (t * 7 + i * 13) as f32 * 0.37;
                let u = 0.5 + 0.5 * phase.sin();
                f[i] = ((c.min + (c.max - c.min) * u) * 1e6).round() / 1e6;
            }
            f
        })
        .collect();
    Animation::new(fps, frames)
}

/// attribute name -> column, from the rig's one-column-per-attribute list.
fn attribute_map() -> HashMap<&'static str, usize> {
    Rig::metahuman().attribute_columns().into_iter().collect()
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn export_names_and_extensions() {
    for e in Export::ALL {
        assert_eq!(Export::from_name(e.name()).unwrap(), e);
        assert_eq!(Export::from_name(e.extension()).unwrap(), e);
        let file = format!("clip.{}", e.extension().to_uppercase());
        assert_eq!(Export::from_extension(Path::new(&file)), Some(e));
    }
    assert_eq!(
        Export::from_extension(Path::new("x.ue.csv")),
        Some(Export::UnrealCurveTable)
    );
    assert_eq!(Export::from_extension(Path::new("x.csv")), None);
    assert_eq!(Export::from_extension(Path::new("x.json")), None);
    assert_eq!(Export::from_extension(Path::new(".anim")), None);
    assert!(matches!(
        Export::from_name("fbx"),
        Err(ExportError::UnknownName(_))
    ));
}

/// A port of the text reading of Maya's devkit plug-ins: `streamIO` in
/// `devkit/plug-ins/atomImportExport/atomNodeNameReplacer.cpp` (`animImportExport/animFileUtils.cpp`
/// has the same methods), as in the devkit copy of DerekMRoberts/VertexJointTracker.
struct MayaStream<'a> {
    text: &'a [u8],
    at: usize,
}

impl<'a> MayaStream<'a> {
    fn new(text: &'a str) -> Self {
        Self {
            text: text.as_bytes(),
            at: 0,
        }
    }
    fn peek(&self) -> Option<u8> {
        self.text.get(self.at).copied()
    }
    fn eof(&mut self) -> bool {
        self.advance();
        self.at >= self.text.len()
    }
    /// `advance`: skip whitespace, `;` and `#` comment lines.
    fn advance(&mut self) {
        while let Some(c) = self.peek() {
            if c.is_ascii_whitespace() || c == b';' {
                self.at += 1;
            } else if c == b'#' {
                self.ignore_line();
            } else {
                break;
            }
        }
    }
    /// `ignore(INT_MAX, '\n')`.
    fn ignore_line(&mut self) {
        while let Some(c) = self.peek() {
            self.at += 1;
            if c == b'\n' {
                break;
            }
        }
    }
    /// `asWord`: `{` or `}` alone, else up to a space, tab or `;` (consumed); with `include_ws`, up
    /// to `;` only. A newline does not end a word.
    fn as_word(&mut self, include_ws: bool) -> String {
        self.advance();
        let start = self.at;
        if matches!(self.peek(), Some(b'{' | b'}')) {
            self.at += 1;
            return String::from_utf8_lossy(&self.text[start..self.at]).into_owned();
        }
        while let Some(c) = self.peek() {
            if c == b';' || (!include_ws && (c == b' ' || c == b'\t')) {
                break;
            }
            self.at += 1;
        }
        let word = String::from_utf8_lossy(&self.text[start..self.at]).into_owned();
        if self.peek().is_some() {
            self.at += 1;
        }
        word
    }
    /// `asDouble`: `advance`, then `ifstream >> double`.
    fn as_double(&mut self) -> f64 {
        self.advance();
        let start = self.at;
        while let Some(c) = self.peek() {
            if c.is_ascii_digit() || matches!(c, b'.' | b'-' | b'+' | b'e' | b'E') {
                self.at += 1;
            } else {
                break;
            }
        }
        let text = std::str::from_utf8(&self.text[start..self.at]).unwrap();
        text.parse()
            .unwrap_or_else(|_| panic!("not a number: {text:?}"))
    }
    /// `isNextNumeric`.
    fn is_next_numeric(&mut self) -> bool {
        self.advance();
        matches!(self.peek(), Some(b'0'..=b'9' | b'.' | b'-'))
    }
}

/// A curve read from an `animData` block: its settings and its keys as (time, value).
#[derive(Default)]
struct MayaCurve {
    settings: HashMap<String, String>,
    keys: Vec<(f64, f64)>,
}

/// `readAnimCurve` of animFileUtils.cpp and atomFileUtils.cpp (the same code): keywords up to `keys`,
/// then one key a line (`time value inTangent outTangent tanLocked weightLocked breakdown`) up to
/// `}`, then the `}` closing `animData`. Where the plug-in reports an error, this panics.
fn read_anim_curve(r: &mut MayaStream) -> MayaCurve {
    let mut curve = MayaCurve::default();
    loop {
        assert!(!r.eof(), "end of file inside animData");
        let word = r.as_word(false);
        match word.as_str() {
            "input" | "output" | "preInfinity" | "postInfinity" | "inputUnit" | "outputUnit"
            | "tangentAngleUnit" => {
                let value = r.as_word(false);
                curve.settings.insert(word, value);
            }
            "weighted" => {
                let value = r.as_double();
                curve.settings.insert(word, value.to_string());
            }
            "keys" => {
                r.ignore_line();
                break;
            }
            "{" => continue,
            other => panic!("kUnknownKeyword: {other:?} in animData"),
        }
    }
    r.advance();
    while r.peek() != Some(b'}') {
        assert!(r.peek().is_some(), "end of file inside keys");
        let time = r.as_double();
        let value = r.as_double();
        let tangents = (r.as_word(false), r.as_word(false));
        // Fixed tangents would be followed by angles and weights: emoface writes linear ones.
        assert_eq!(tangents, ("linear".to_string(), "linear".to_string()));
        let locks = (r.as_double(), r.as_double(), r.as_double());
        assert_eq!(
            locks,
            (1.0, 1.0, 0.0),
            "tangents and weights locked, no breakdown"
        );
        curve.keys.push((time, value));
        r.ignore_line();
        r.advance();
    }
    r.ignore_line();
    r.advance();
    assert_eq!(
        r.peek(),
        Some(b'}'),
        "kMissingBrace: animData is not closed"
    );
    r.ignore_line();
    curve
}

/// The header statements both readers take (`readHeader` of animFileUtils.cpp and atomFileUtils.cpp),
/// up to the first other word, which is returned.
fn read_maya_header(r: &mut MayaStream) -> (HashMap<String, String>, String) {
    let mut header = HashMap::new();
    loop {
        let word = r.as_word(false);
        let value = match word.as_str() {
            "animVersion" | "atomVersion" | "timeUnit" | "linearUnit" | "angularUnit" => {
                r.as_word(false)
            }
            "mayaVersion" | "mayaSceneFile" => r.as_word(true),
            "startTime" | "endTime" | "startUnitless" | "endUnitless" => r.as_double().to_string(),
            _ => return (header, word),
        };
        header.insert(word, value);
    }
}

/// One curve as Maya's clipboard holds it (`MAnimCurveClipboardItem`): the addressing info and the
/// names, as the readers set them.
struct ClipboardItem {
    node: String,
    full: String,
    leaf: String,
    row: u32,
    child_count: u32,
    attr: u32,
    curve: MayaCurve,
}

/// `animReader::readClipboard` (animFileUtils.cpp): header, then `anim [full [leaf node]] row child
/// attr;` statements, each followed by `animData` (a curve) or not (a place holder).
fn read_anim_file(text: &str) -> (HashMap<String, String>, Vec<ClipboardItem>) {
    let mut r = MayaStream::new(text);
    let (header, mut word) = read_maya_header(&mut r);
    assert!(
        header.contains_key("animVersion"),
        "kMissingKeyword animVersion"
    );
    let mut items = Vec::new();
    loop {
        match word.as_str() {
            "anim" => {
                let (mut full, mut leaf, mut node) = (String::new(), String::new(), String::new());
                if !r.is_next_numeric() {
                    full = r.as_word(false);
                    if !r.is_next_numeric() {
                        leaf = r.as_word(false);
                        node = r.as_word(false);
                    }
                }
                let (row, child_count, attr) = (r.as_double(), r.as_double(), r.as_double());
                let next = r.as_word(false);
                assert_eq!(
                    next, "animData",
                    "{node}.{leaf}: a curve, not a place holder"
                );
                items.push(ClipboardItem {
                    node,
                    full,
                    leaf,
                    row: row as u32,
                    child_count: child_count as u32,
                    attr: attr as u32,
                    curve: read_anim_curve(&mut r),
                });
            }
            "" if r.eof() => break,
            other => panic!("kUnknownKeyword: {other:?}"),
        }
        if r.eof() {
            break;
        }
        word = r.as_word(false);
    }
    (header, items)
}

/// What `pasteKey` does with a clipboard read from a `.anim` onto the selected objects: row `r` goes
/// to the `r`-th selected object (Maya's clipboard is a table of one row per object; the plug-in keeps
/// each item's row with `setAddressingInfo`). Returns `node.attribute` per item.
fn paste_by_row(items: &[ClipboardItem], selection: &[String]) -> Vec<String> {
    items
        .iter()
        .map(|i| format!("{}.{}", selection[i.row as usize], i.leaf))
        .collect()
}

/// The selection the README's snippet makes: each node in the order the `.anim` first names it.
fn selection_in_file_order(text: &str) -> Vec<String> {
    let mut nodes: Vec<String> = Vec::new();
    for line in text.lines().filter(|l| l.starts_with("anim ")) {
        let node = line.split_whitespace().nth(3).unwrap().to_string();
        if !nodes.contains(&node) {
            nodes.push(node);
        }
    }
    nodes
}

/// Check the curves of every face-board attribute against the animation: one per attribute, every
/// frame keyed at Maya frame `t` with its value, the later tongue-tip column winning.
fn check_curves(anim: &Animation, curves: &[(String, &MayaCurve)]) {
    let attrs = attribute_map();
    assert_eq!(curves.len(), attrs.len());
    assert_eq!(
        curves.len(),
        CONTROL_COUNT - 2,
        "174 columns, two duplicated"
    );
    let mut seen = std::collections::HashSet::new();
    for (name, c) in curves {
        assert!(seen.insert(name.clone()), "{name} twice");
        for (k, v) in [
            ("input", "time"),
            ("output", "linear"),
            ("weighted", "0"),
            ("preInfinity", "constant"),
            ("postInfinity", "constant"),
        ] {
            assert_eq!(c.settings[k], v, "{name} {k}");
        }
        let column = attrs[name.replace('.', "-").as_str()];
        assert_eq!(c.keys.len(), anim.len());
        for (t, &(time, value)) in c.keys.iter().enumerate() {
            assert_eq!(time, t as f64, "frame t keyed at Maya frame t");
            let want = f64::from(anim.frames()[t][column]);
            assert!(
                close(value, want, 5e-7),
                "{name} frame {t}: {value} vs {want}"
            );
        }
    }
    let tip: Vec<usize> = Rig::metahuman()
        .indices_of("CTRL_C_tongue_tip-translateX")
        .collect();
    let (_, c) = curves
        .iter()
        .find(|(n, _)| n == "CTRL_C_tongue_tip.translateX")
        .unwrap();
    assert_ne!(anim.frames()[3][tip[0]], anim.frames()[3][tip[1]]);
    assert!(close(
        c.keys[3].1,
        f64::from(anim.frames()[3][tip[1]]),
        5e-7
    ));
}

#[test]
fn maya_anim_pastes_every_curve_onto_its_own_control() {
    let anim = varied(37, 60);
    let text = exports::to_string(&anim, Export::MayaAnim).unwrap();
    let (header, items) = read_anim_file(&text);
    assert_eq!(header["animVersion"], "1.1");
    assert!(header.contains_key("mayaVersion"));
    assert_eq!(header["timeUnit"], "ntscf");
    assert_eq!(header["linearUnit"], "cm");
    assert_eq!(header["angularUnit"], "deg");
    assert_eq!(header["startTime"], "0");
    assert_eq!(header["endTime"], "36");

    // As animWriter::writeAnim writes a clipboard copied from a flat selection: one row per object,
    // in order, no children, each object's curves numbered from 0.
    let selection = selection_in_file_order(&text);
    let mut next_attr: HashMap<&str, u32> = HashMap::new();
    for (i, item) in items.iter().enumerate() {
        assert_eq!(item.full, format!("translate.{}", item.leaf));
        assert!(item.leaf == "translateX" || item.leaf == "translateY");
        assert_eq!(item.child_count, 0);
        assert_eq!(
            selection[item.row as usize], item.node,
            "row {} is its node",
            item.row
        );
        let attr = next_attr.entry(&item.node).or_insert(0);
        assert_eq!(item.attr, *attr, "{}: curves numbered per node", item.node);
        *attr += 1;
        if i > 0 {
            let step = item.row - items[i - 1].row;
            assert!(step <= 1, "rows go up one object at a time");
        }
    }
    assert_eq!(
        items.last().unwrap().row as usize + 1,
        selection.len(),
        "one row per face-board node"
    );
    // Pasted onto the controls selected in the file's order, every curve reaches its attribute.
    let pasted = paste_by_row(&items, &selection);
    let curves: Vec<(String, &MayaCurve)> = pasted
        .into_iter()
        .zip(items.iter().map(|i| &i.curve))
        .collect();
    for ((name, _), item) in curves.iter().zip(&items) {
        assert_eq!(*name, format!("{}.{}", item.node, item.leaf));
    }
    check_curves(&anim, &curves);
}

#[test]
fn maya_anim_of_a_30_fps_animation_keeps_its_times() {
    let anim = varied(5, 30);
    let (header, items) = read_anim_file(&exports::to_string(&anim, Export::MayaAnim).unwrap());
    assert_eq!(header["endTime"], "8");
    let times: Vec<f64> = items[0].curve.keys.iter().map(|k| k.0).collect();
    assert_eq!(times, [0.0, 2.0, 4.0, 6.0, 8.0]);
}

/// `atomNodeNameReplacer::findNode` with `match=string` (eSearchReplace, atomNodeNameReplacer.cpp):
/// the file's node name with `search` replaced and `prefix` added must name a node of the scene that
/// is selected; otherwise `readNodes` skips the node's block.
fn find_node_by_name(name: &str, prefix: &str, selected_scene: &[String]) -> Option<String> {
    let name = format!("{prefix}{name}");
    selected_scene.contains(&name).then_some(name)
}

/// `atomReader::readAtom` / `readNodes` (atomFileUtils.cpp) with name matching: the header (where
/// `atomVersion` is required), then `dagNode { name depth childCount; anim full leaf attr [layer];
/// animData {...} ... }` blocks. Returns the header and the clipboard items, named after the scene's
/// nodes.
fn read_atom_file(
    text: &str,
    prefix: &str,
    selected_scene: &[String],
) -> (HashMap<String, String>, Vec<ClipboardItem>) {
    let mut r = MayaStream::new(text);
    let (header, mut word) = read_maya_header(&mut r);
    assert!(
        header.contains_key("atomVersion"),
        "kMissingKeyword atomVersion"
    );
    let mut items = Vec::new();
    let (mut node, mut depth, mut child_count) = (None::<String>, 0, 0);
    loop {
        match word.as_str() {
            "dagNode" | "node" | "shape" | "animLayer" => {
                assert_eq!(r.as_word(false), "{");
                let name = r.as_word(false);
                depth = r.as_double() as u32;
                child_count = r.as_double() as u32;
                node = find_node_by_name(&name, prefix, selected_scene);
                assert!(
                    node.is_some(),
                    "{name}: not found in the scene, its keys would be skipped"
                );
            }
            "anim" => {
                let node = node.clone().expect("an anim statement inside a node block");
                let (mut full, mut leaf) = (String::new(), String::new());
                if !r.is_next_numeric() {
                    full = r.as_word(false);
                    if !r.is_next_numeric() {
                        leaf = r.as_word(false);
                    }
                }
                let attr = r.as_double() as u32;
                // A word before the `;` would be an animation layer.
                assert_eq!(r.peek(), Some(b';'), "{node}.{leaf}: no layer");
                assert_eq!(r.as_word(false), "animData", "{node}.{leaf}: a curve");
                items.push(ClipboardItem {
                    node,
                    full,
                    leaf,
                    row: depth,
                    child_count,
                    attr,
                    curve: read_anim_curve(&mut r),
                });
            }
            "}" => node = None,
            other => panic!("kUnknownKeyword: {other:?}"),
        }
        if r.eof() {
            break;
        }
        word = r.as_word(false);
    }
    (header, items)
}

#[test]
fn maya_atom_reaches_every_control_by_name() {
    let anim = varied(37, 60);
    let text = exports::to_string(&anim, Export::MayaAtom).unwrap();
    assert!(
        text.starts_with("atomVersion 1.0;\n"),
        "atomWriter::writeHeader's first line"
    );
    // A referenced MetaHuman: the face board under the namespace MH:, every control selected, and
    // the import's prefix option MH:.
    let nodes = selection_in_file_order(&exports::to_string(&anim, Export::MayaAnim).unwrap());
    let scene: Vec<String> = nodes.iter().map(|n| format!("MH:{n}")).collect();
    let (header, items) = read_atom_file(&text, "MH:", &scene);
    assert_eq!(header["atomVersion"], "1.0");
    assert_eq!(header["timeUnit"], "ntscf");
    assert_eq!(header["linearUnit"], "cm");
    assert_eq!(header["startTime"], "0");
    assert_eq!(header["endTime"], "36");
    let mut next_attr: HashMap<&str, u32> = HashMap::new();
    for item in &items {
        assert_eq!(item.full, format!("translate.{}", item.leaf));
        assert_eq!(
            (item.row, item.child_count),
            (0, 0),
            "depth and children unused by name"
        );
        let attr = next_attr.entry(&item.node).or_insert(0);
        assert_eq!(item.attr, *attr, "{}: curves numbered per node", item.node);
        *attr += 1;
    }
    assert_eq!(
        next_attr.len(),
        nodes.len(),
        "every face-board node has its block"
    );
    let curves: Vec<(String, &MayaCurve)> = items
        .iter()
        .map(|i| {
            let node = i.node.strip_prefix("MH:").unwrap();
            (format!("{node}.{}", i.leaf), &i.curve)
        })
        .collect();
    check_curves(&anim, &curves);
}

/// The text of a Python list assignment `NAME = [ ... ]` (up to the `]` that starts a line).
fn python_list<'a>(text: &'a str, name: &str) -> &'a str {
    let start = text.find(&format!("\n{name} = [\n")).expect("list present") + name.len() + 6;
    let end = start + text[start..].find("\n]\n").expect("list closes");
    &text[start..end]
}

#[test]
fn maya_python_script_embeds_every_attribute_and_frame() {
    let anim = varied(23, 60);
    let text = exports::to_string(&anim, Export::MayaPython).unwrap();
    assert!(text.contains("cmds.currentUnit(time=\"ntscf\")"));
    assert!(text.contains("\nFRAME_STEP = 1\n"));
    let attributes: Vec<String> = python_list(&text, "ATTRIBUTES")
        .lines()
        .map(|l| {
            l.trim()
                .trim_end_matches(',')
                .trim_matches('"')
                .replace('.', "-")
        })
        .collect();
    let attrs = attribute_map();
    assert_eq!(attributes.len(), attrs.len());
    let rows: Vec<Vec<f64>> = python_list(&text, "FRAMES")
        .lines()
        .map(|l| {
            l.trim()
                .trim_end_matches(',')
                .trim_start_matches('[')
                .trim_end_matches(']')
                .split(", ")
                .map(|v| v.parse().unwrap())
                .collect()
        })
        .collect();
    assert_eq!(rows.len(), 23);
    for (t, row) in rows.iter().enumerate() {
        assert_eq!(row.len(), attributes.len());
        for (name, &v) in attributes.iter().zip(row) {
            let want = f64::from(anim.frames()[t][attrs[name.as_str()]]);
            assert!(close(v, want, 5e-7), "{name} frame {t}");
        }
    }
}

/// A stand-in for `maya.cmds` that records what the script asks for.
const FAKE_MAYA: &str = r#"
import json, atexit
calls = {"unit": None, "keys": [], "cut": [], "range": None}
def currentUnit(time=None): calls["unit"] = time
def objExists(plug): return not plug.startswith("CTRL_neck_throatUpDown")
def cutKey(node, attribute=None, clear=False): calls["cut"].append(node + "." + attribute)
def setKeyframe(node, attribute=None, time=None, value=None, inTangentType=None, outTangentType=None):
    calls["keys"].append([node + "." + attribute, time, value, inTangentType, outTangentType])
def playbackOptions(minTime=None, maxTime=None): calls["range"] = [minTime, maxTime]
def warning(text): calls["warning"] = text
atexit.register(lambda: json.dump(calls, open(__import__("os").environ["EMOFACE_CALLS"], "w")))
"#;

#[test]
fn maya_python_script_keys_the_face_board_when_run() {
    if Command::new("python3").arg("--version").output().is_err() {
        tools::missing("python3 is not installed, so the Maya script is not run");
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let anim = varied(4, 60);
    let script = dir.path().join("keys.py");
    exports::write_file(&anim, &script, Export::MayaPython).unwrap();
    std::fs::create_dir(dir.path().join("maya")).unwrap();
    std::fs::write(dir.path().join("maya/__init__.py"), "").unwrap();
    std::fs::write(dir.path().join("maya/cmds.py"), FAKE_MAYA).unwrap();
    let calls_path = dir.path().join("calls.json");
    let out = Command::new("python3")
        .arg(&script)
        .env("PYTHONPATH", dir.path())
        .env("EMOFACE_CALLS", &calls_path)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let calls: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&calls_path).unwrap()).unwrap();
    assert_eq!(calls["unit"], "ntscf");
    assert_eq!(calls["range"], serde_json::json!([0, 3]));
    assert!(
        calls["warning"]
            .as_str()
            .unwrap()
            .contains("1 face-board attributes")
    );
    let attrs = attribute_map();
    let keys = calls["keys"].as_array().unwrap();
    assert_eq!(
        keys.len(),
        (attrs.len() - 1) * 4,
        "all but the missing attribute, every frame"
    );
    for k in keys {
        let plug = k[0].as_str().unwrap();
        let t = k[1].as_f64().unwrap() as usize;
        let want = f64::from(anim.frames()[t][attrs[plug.replace('.', "-").as_str()]]);
        assert!(
            close(k[2].as_f64().unwrap(), want, 5e-7),
            "{plug} frame {t}"
        );
        assert_eq!(
            (k[3].as_str(), k[4].as_str()),
            (Some("linear"), Some("linear"))
        );
    }
    let compiled = Command::new("python3")
        .args(["-m", "py_compile"])
        .arg(&script)
        .status()
        .unwrap();
    assert!(compiled.success());
}

#[test]
fn unreal_curve_table_has_a_time_row_and_one_row_per_attribute() {
    let anim = varied(29, 60);
    let text = exports::to_string(&anim, Export::UnrealCurveTable).unwrap();
    let mut lines = text.lines();
    let times: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert_eq!(
        times[0], "",
        "the first cell of the key row is skipped by Unreal"
    );
    let times: Vec<f64> = times[1..].iter().map(|t| t.parse().unwrap()).collect();
    assert_eq!(times.len(), 29);
    for (t, &time) in times.iter().enumerate() {
        assert!(close(time, t as f64 / 60.0, 5e-7));
    }
    assert!(times.windows(2).all(|w| w[0] < w[1]), "distinct key times");
    let attrs = attribute_map();
    let mut rows = 0;
    for line in lines {
        let cells: Vec<&str> = line.split(',').collect();
        let column = attrs[cells[0]];
        assert_eq!(cells.len(), 30, "{}: a value per time", cells[0]);
        for (t, v) in cells[1..].iter().enumerate() {
            let want = f64::from(anim.frames()[t][column]);
            assert!(close(v.parse().unwrap(), want, 5e-7));
        }
        rows += 1;
    }
    assert_eq!(rows, attrs.len());
}

/// A frame with the named controls set, the rest 0.
fn frame_with(values: &[(&str, f32)]) -> Frame {
    let rig = Rig::metahuman();
    let mut f = [0.0; CONTROL_COUNT];
    for &(name, v) in values {
        f[rig.column(name)] = v;
    }
    f
}

fn weight(frame: &Frame, name: &str) -> f32 {
    arkit::weights(frame)[NAMES.iter().position(|n| *n == name).unwrap()]
}

#[test]
fn arkit_names_are_apples_52_in_order() {
    assert_eq!(NAMES.len(), 52);
    let unique: std::collections::HashSet<_> = NAMES.iter().collect();
    assert_eq!(unique.len(), 52);
    // Positions fixed by ARKit's face-tracking order, as Live Link Face sends them.
    for (i, name) in [
        (0, "EyeBlinkLeft"),
        (7, "EyeBlinkRight"),
        (14, "JawForward"),
        (17, "JawOpen"),
        (18, "MouthClose"),
        (23, "MouthSmileLeft"),
        (41, "BrowDownLeft"),
        (43, "BrowInnerUp"),
        (46, "CheekPuff"),
        (49, "NoseSneerLeft"),
        (51, "TongueOut"),
    ] {
        assert_eq!(NAMES[i], name);
    }
    assert_eq!(ROTATION_NAMES[0], "HeadYaw");
    assert_eq!(ROTATION_NAMES[8], "RightEyeRoll");
}

#[test]
fn arkit_weights_follow_the_documented_mapping() {
    let rest = [0.0; CONTROL_COUNT];
    assert!(arkit::weights(&rest).iter().all(|&w| w == 0.0));
    assert!(arkit::rotations(&rest).iter().all(|&w| w == 0.0));

    let jaw = frame_with(&[("CTRL_C_jaw-translateY", 0.4)]);
    assert_eq!(weight(&jaw, "JawOpen"), 0.4);
    assert_eq!(
        arkit::weights(&jaw).iter().filter(|&&w| w != 0.0).count(),
        1
    );

    let blink = frame_with(&[
        ("CTRL_L_eye_blink-translateY", 1.0),
        ("CTRL_R_eye_blink-translateY", -0.5),
    ]);
    assert_eq!(weight(&blink, "EyeBlinkLeft"), 1.0);
    assert_eq!(weight(&blink, "EyeBlinkRight"), 0.0);
    assert_eq!(weight(&blink, "EyeWideRight"), 0.5);

    let sideways = frame_with(&[("CTRL_C_jaw-translateX", -0.3)]);
    assert!(close(f64::from(weight(&sideways, "JawRight")), 0.3, 1e-7));
    assert_eq!(weight(&sideways, "JawLeft"), 0.0);

    // Both eyes to the character's left: the left eye looks out, the right eye in.
    let gaze = frame_with(&[
        ("CTRL_C_eye-translateX", 0.5),
        ("CTRL_C_eye-translateY", -0.2),
    ]);
    assert_eq!(weight(&gaze, "EyeLookOutLeft"), 0.5);
    assert_eq!(weight(&gaze, "EyeLookInRight"), 0.5);
    assert_eq!(weight(&gaze, "EyeLookInLeft"), 0.0);
    assert!(close(
        f64::from(weight(&gaze, "EyeLookDownLeft")),
        0.2,
        1e-7
    ));
    // Live Link Face's conventions: yaw positive toward the subject's right, pitch positive down.
    let (l, r) = arkit::eye_rotations(&gaze);
    assert!(close(
        f64::from(l.yaw),
        f64::from(-0.5 * EYE_YAW_RAD_PER_WEIGHT),
        1e-7
    ));
    assert!(close(f64::from(r.yaw), f64::from(l.yaw), 1e-7));
    assert!(close(
        f64::from(r.pitch),
        f64::from(0.2 * EYE_PITCH_RAD_PER_WEIGHT),
        1e-7
    ));
    assert_eq!(
        arkit::rotations(&gaze)[..3],
        [0.0, 0.0, 0.0],
        "the head does not move"
    );

    let smile = frame_with(&[
        ("CTRL_L_mouth_cornerPull-translateY", 0.8),
        ("CTRL_L_mouth_corner-translateY", 0.5),
    ]);
    assert_eq!(weight(&smile, "MouthSmileLeft"), 1.0, "clamped to 1");
    assert_eq!(weight(&smile, "MouthSmileRight"), 0.0);

    let inner = frame_with(&[
        ("CTRL_L_brow_raiseIn-translateY", 0.6),
        ("CTRL_R_brow_raiseIn-translateY", 0.2),
    ]);
    assert!(
        close(f64::from(weight(&inner, "BrowInnerUp")), 0.4, 1e-7),
        "the sides' mean"
    );

    for t in 0..50 {
        let f = varied(50, 60).frames()[t];
        assert!(arkit::weights(&f).iter().all(|w| (0.0..=1.0).contains(w)));
    }
    let rig = Rig::metahuman();
    for terms in arkit::MAPPING {
        assert!(!terms.is_empty());
        for t in terms {
            assert!(
                rig.index_of(t.control).is_some(),
                "{} is a control",
                t.control
            );
        }
    }
}

#[test]
fn arkit_json_carries_the_live_link_values_of_every_frame() {
    let anim = varied(17, 60);
    let json: serde_json::Value =
        serde_json::from_str(&exports::to_string(&anim, Export::ArkitJson).unwrap()).unwrap();
    assert_eq!(json["fps"], 60);
    assert_eq!(json["rotation_unit"], "radians");
    assert_eq!(json["blendshapes"].as_array().unwrap().len(), 52);
    assert_eq!(json["blendshapes"][17], "JawOpen");
    assert_eq!(json["rotations"][3], "LeftEyeYaw");
    let frames = json["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 17);
    for (t, frame) in frames.iter().enumerate() {
        let want = arkit::live_link_values(&anim.frames()[t]);
        let frame = frame.as_array().unwrap();
        assert_eq!(frame.len(), 61);
        for k in 0..61 {
            assert!(close(frame[k].as_f64().unwrap(), f64::from(want[k]), 5e-7));
        }
    }
}

/// The columns of a Live Link Face take, as the Blender add-on nmfisher/blender_livelinkface
/// (`bpylivelinkface.py`, `LIVE_LINK_FACE_HEADER`) lists them. Its `LiveLinkTarget.from_csv` reads a
/// take by position, `float(csvdata[i][idx])` for every `idx` from 2 to 62 of this list, whatever the
/// file's header says (a row shorter than 63 fields is an IndexError). The app's real takes have the
/// same names in the same order (dwskillman/BlendFiles `MySlate_1_iPhone.csv`, wolfi/NeuroSync_Trainer_Lite
/// `dataset/test_set/testset.csv`), with the second column spelled `BlendshapeCount`.
const LIVE_LINK_FACE_HEADER: &str = "Timecode,BlendShapeCount,EyeBlinkLeft,EyeLookDownLeft,\
EyeLookInLeft,EyeLookOutLeft,EyeLookUpLeft,EyeSquintLeft,EyeWideLeft,EyeBlinkRight,EyeLookDownRight,\
EyeLookInRight,EyeLookOutRight,EyeLookUpRight,EyeSquintRight,EyeWideRight,JawForward,JawRight,\
JawLeft,JawOpen,MouthClose,MouthFunnel,MouthPucker,MouthRight,MouthLeft,MouthSmileLeft,\
MouthSmileRight,MouthFrownLeft,MouthFrownRight,MouthDimpleLeft,MouthDimpleRight,MouthStretchLeft,\
MouthStretchRight,MouthRollLower,MouthRollUpper,MouthShrugLower,MouthShrugUpper,MouthPressLeft,\
MouthPressRight,MouthLowerDownLeft,MouthLowerDownRight,MouthUpperUpLeft,MouthUpperUpRight,\
BrowDownLeft,BrowDownRight,BrowInnerUp,BrowOuterUpLeft,BrowOuterUpRight,CheekPuff,CheekSquintLeft,\
CheekSquintRight,NoseSneerLeft,NoseSneerRight,TongueOut,HeadYaw,HeadPitch,HeadRoll,LeftEyeYaw,\
LeftEyePitch,LeftEyeRoll,RightEyeYaw,RightEyePitch,RightEyeRoll";

/// NeuroSync's take loader (wolfi/NeuroSync_Trainer_Lite `dataset/data_processing.py`):
/// `pd.read_csv(path).drop(columns=['Timecode', 'BlendshapeCount']).values`, then
/// `facial_data[:, :61]`. `drop` raises a KeyError unless both columns are named exactly so.
const NEUROSYNC_COLUMNS_TO_DROP: [&str; 2] = ["Timecode", "BlendshapeCount"];

/// A line of a take as Unreal keys it: its time in seconds and its property values.
type TimedValues = (f64, Vec<f64>);

/// What Unreal's Live Link Face take importer makes of a CSV (the LiveLinkFaceImporter plugin,
/// `LiveLinkFaceImporterFactory.cpp`): `LoadCSV` wants two lines or more, three header fields or more,
/// and the first two named `Timecode` and `BlendShapeCount` (an `FString` `!=`, which ignores case);
/// `InferFrameRate` takes 60 fps if any frame number of a timecode is above 30, else 30;
/// `ParseTimecode` splits on `:` into 4 tokens; each line must have as many values as the header; a
/// line's time is `h * 3600 + m * 60 + s + frames / rate`, and every column but the first two is a
/// property of the subject. Returns the rate, the property names and each line's (time, values).
fn unreal_take_import(text: &str) -> (f64, Vec<String>, Vec<TimedValues>) {
    let lines: Vec<&str> = text.lines().collect();
    assert!(lines.len() >= 2, "The input CSV file contained no data.");
    let keys: Vec<&str> = lines[0].split(',').collect();
    assert!(
        keys.len() >= 3,
        "The input CSV file didn't include more than 2 columns."
    );
    assert!(
        keys[0].eq_ignore_ascii_case("Timecode"),
        "the first column should be Timecode"
    );
    assert!(
        keys[1].eq_ignore_ascii_case("BlendShapeCount"),
        "the second column should be BlendShapeCount"
    );
    let rows: Vec<Vec<&str>> = lines[1..].iter().map(|l| l.split(',').collect()).collect();
    let parse_timecode = |tc: &str| -> (f64, f64) {
        let t: Vec<&str> = tc.split(':').collect();
        assert_eq!(t.len(), 4, "malformed timecode {tc}");
        let whole: f64 = t[..3]
            .iter()
            .zip([3600.0, 60.0, 1.0])
            .map(|(v, unit)| v.parse::<f64>().unwrap() * unit)
            .sum();
        (whole, t[3].parse().unwrap())
    };
    let rate = if rows.iter().any(|r| parse_timecode(r[0]).1 > 30.0) {
        60.0
    } else {
        30.0
    };
    let names = keys[2..].iter().map(|k| k.to_string()).collect();
    let frames = rows
        .iter()
        .enumerate()
        .map(|(line, r)| {
            assert_eq!(
                r.len(),
                keys.len(),
                "Line {line} did not contain the correct number of columns"
            );
            let (whole, frames) = parse_timecode(r[0]);
            (
                whole + frames / rate,
                r[2..].iter().map(|v| v.parse().unwrap()).collect(),
            )
        })
        .collect();
    (rate, names, frames)
}

/// A timecode `HH:MM:SS:FF.fff`, as the app writes it (`11:54:29:19.804` in `MySlate_1_iPhone.csv`),
/// as (whole seconds, frames).
fn timecode(field: &str) -> (u32, f64) {
    let parts: Vec<&str> = field.split(':').collect();
    assert_eq!(parts.len(), 4, "HH:MM:SS:FF.fff: {field}");
    for p in &parts[..3] {
        assert_eq!(p.len(), 2, "two digits: {field}");
    }
    let (whole, frames) = parts[3].split_once('.').expect("frames with a fraction");
    assert_eq!((whole.len(), frames.len()), (2, 3), "FF.fff: {field}");
    let h: u32 = parts[0].parse().unwrap();
    let m: u32 = parts[1].parse().unwrap();
    let s: u32 = parts[2].parse().unwrap();
    (h * 3600 + m * 60 + s, parts[3].parse().unwrap())
}

/// The value a take column holds for a frame: a blendshape weight or a rotation, by name.
fn arkit_value(frame: &Frame, name: &str) -> f32 {
    match NAMES.iter().position(|n| *n == name) {
        Some(k) => arkit::weights(frame)[k],
        None => arkit::rotations(frame)[ROTATION_NAMES.iter().position(|n| *n == name).unwrap()],
    }
}

#[test]
fn arkit_csv_is_a_take_that_public_take_readers_load() {
    // Over two seconds, so that the timecode's seconds and frames both roll over.
    let anim = varied(130, 60);
    let text = exports::to_string(&anim, Export::ArkitCsv).unwrap();
    let rows: Vec<Vec<&str>> = text.lines().map(|l| l.split(',').collect()).collect();
    assert_eq!(rows.len(), 131);

    // NeuroSync: both dropped columns exist, and 61 value columns remain.
    assert_eq!(rows[0][..2], NEUROSYNC_COLUMNS_TO_DROP);
    assert_eq!(rows[0].len() - NEUROSYNC_COLUMNS_TO_DROP.len(), 61);
    // The Blender add-on: every row has the 63 fields it indexes, and the columns are where it
    // looks for them (the app's order: JawRight before JawLeft, MouthRight before MouthLeft).
    let header: Vec<&str> = LIVE_LINK_FACE_HEADER.split(',').collect();
    assert_eq!(rows[0][2..], header[2..]);
    for (t, row) in rows[1..].iter().enumerate() {
        assert_eq!(row.len(), header.len(), "row {t}");
        let (seconds, frames) = timecode(row[0]);
        assert_eq!(
            f64::from(seconds) * 60.0 + frames,
            t as f64,
            "row {t}: {}",
            row[0]
        );
        assert_eq!(row[1], "61", "BlendShapeCount");
        let frame = &anim.frames()[t];
        for (idx, name) in header.iter().enumerate().skip(2) {
            let value: f64 = row[idx].parse().unwrap();
            let (_, decimals) = row[idx].split_once('.').unwrap();
            assert_eq!(decimals.len(), 10, "ten decimals as the app writes");
            let want = f64::from(arkit_value(frame, name));
            assert!(
                close(value, want, 1e-9),
                "row {t} {name}: {value} vs {want}"
            );
        }
    }
    assert_eq!(rows[61][0], "00:00:01:00.000");
    assert_eq!(rows[130][0], "00:00:02:09.000");

    // Unreal's importer: 60 fps, frame t at t / 60 s from the first, each property by its name.
    let (rate, names, frames) = unreal_take_import(&text);
    assert_eq!(rate, 60.0);
    assert_eq!(names.len(), 61);
    for (t, (time, values)) in frames.iter().enumerate() {
        assert!(
            close(time - frames[0].0, t as f64 / 60.0, 1e-9),
            "frame {t}"
        );
        for (name, v) in names.iter().zip(values) {
            let want = f64::from(arkit_value(&anim.frames()[t], name));
            assert!(close(*v, want, 1e-9), "frame {t} {name}");
        }
    }
}

/// A take in the app's own format (the header, the timecode with sub-frames and the ten decimals of
/// `MySlate_1_iPhone.csv`), with values made up here: the seconds roll over between rows 2 and 3.
fn app_take(rows: &[(&str, f32, f32)]) -> String {
    let header: Vec<&str> = LIVE_LINK_FACE_HEADER.split(',').collect();
    let mut text = String::from("Timecode,BlendshapeCount");
    for name in &header[2..] {
        text.push(',');
        text.push_str(name);
    }
    text.push('\n');
    for (tc, jaw, pucker) in rows {
        text.push_str(tc);
        text.push_str(",61");
        for name in &header[2..] {
            let v = match *name {
                "JawOpen" => *jaw,
                "MouthPucker" => *pucker,
                "LeftEyeYaw" => -0.0382,
                _ => 0.0,
            };
            text.push_str(&format!(",{v:.10}"));
        }
        text.push('\n');
    }
    text
}

#[test]
fn live_link_face_takes_read_as_seconds_rate_and_named_columns() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("MySlate_1_iPhone.csv");
    std::fs::write(
        &path,
        app_take(&[
            ("11:54:29:58.900", 0.0152, 0.0484),
            ("11:54:29:59.902", 0.0151, 0.0485),
            ("11:54:30:00.903", 0.0153, 0.0483),
            ("11:54:30:01.905", 0.3, 0.048),
        ]),
    )
    .unwrap();
    let take = LiveLinkFaceTake::read(&path).unwrap();
    assert_eq!(take.len(), 4);
    assert_eq!(
        take.frame_rate(),
        60.0,
        "frames up to 59.902: a 60 fps timecode"
    );
    // Frames 58.900, 59.902, 60.903, 61.905 of 11:54:29 at 60 fps, from the first.
    let want = [0.0, 1.002 / 60.0, 2.003 / 60.0, 3.005 / 60.0];
    for (t, w) in take.times().iter().zip(want) {
        assert!(close(*t, w, 1e-9), "{t} vs {w}");
    }
    assert_eq!(
        take.column("JawOpen").unwrap(),
        [0.0152, 0.0151, 0.0153, 0.3]
    );
    assert_eq!(take.column("mouthPucker").unwrap()[3], 0.048);
    assert_eq!(take.column("MouthFunnel").unwrap(), [0.0; 4]);
    assert_eq!(take.column("LeftEyeYaw").unwrap()[0], -0.0382);
    assert!(take.column("NotAShape").is_none());
    let names: Vec<&str> = take.names().collect();
    assert_eq!(names.len(), 61);
    assert_eq!(names[15], "JawRight");

    // emoface's own export reads back: 60 fps, times t / 60, the values it wrote.
    let anim = varied(75, 60);
    let ours = dir.path().join("ours.arkit.csv");
    exports::write_file(&anim, &ours, Export::ArkitCsv).unwrap();
    let take = LiveLinkFaceTake::read(&ours).unwrap();
    assert_eq!((take.len(), take.frame_rate()), (75, 60.0));
    for (t, time) in take.times().iter().enumerate() {
        assert!(close(*time, t as f64 / 60.0, 1e-9));
        for name in ["JawOpen", "MouthPucker", "MouthFunnel", "RightEyePitch"] {
            let v = f64::from(take.column(name).unwrap()[t]);
            let want = f64::from(arkit_value(&anim.frames()[t], name));
            assert!(close(v, want, 1e-7), "{name} frame {t}");
        }
    }
}

#[test]
fn take_timecodes_past_midnight_drop_frame_and_a_given_rate() {
    let read = |rows: &[&str], rate: Option<u32>| {
        let take: Vec<(&str, f32, f32)> = rows.iter().map(|r| (*r, 0.0, 0.0)).collect();
        LiveLinkFaceTake::parse(&app_take(&take), rate, "take.csv")
    };
    // Midnight: 23:59:59 frame 59 to 00:00:00 frame 0 is one frame on.
    let take = read(
        &["23:59:59:58.000", "23:59:59:59.000", "00:00:00:00.000"],
        None,
    )
    .unwrap();
    assert!(close(take.times()[2], 2.0 / 60.0, 1e-9));
    // A 30 fps timecode crossing a second: frames up to 29.
    let take = read(
        &["10:00:00:28.500", "10:00:00:29.500", "10:00:01:00.500"],
        None,
    )
    .unwrap();
    assert_eq!(take.frame_rate(), 30.0);
    assert!(close(take.times()[2], 2.0 / 30.0, 1e-9));
    // Drop-frame 29.97: after 00:00:59;29 (frame 1799) comes 00:01:00;02 (frame 1800), labels ;00
    // and ;01 being dropped at the minute (SMPTE 12M).
    let take = read(&["00:00:59;29.000", "00:01:00;02.000"], None).unwrap();
    assert!(close(take.frame_rate(), 30000.0 / 1001.0, 1e-9));
    assert!(close(take.times()[1], 1001.0 / 30000.0, 1e-9));
    // Within one second the rate cannot be told unless given.
    let err = read(&["10:00:00:01.000", "10:00:00:02.000"], None).unwrap_err();
    assert!(err.to_string().contains("frame rate"), "{err}");
    let take = read(&["10:00:00:01.000", "10:00:00:02.000"], Some(24)).unwrap();
    assert!(close(take.times()[1], 1.0 / 24.0, 1e-9));
    let err = read(&["10:00:00:30.000", "10:00:01:00.000"], Some(25)).unwrap_err();
    assert!(
        err.to_string().contains("line 2") && err.to_string().contains("25 fps"),
        "{err}"
    );
}

#[test]
fn malformed_takes_get_errors_that_name_the_problem() {
    let good = app_take(&[
        ("11:54:29:58.900", 0.5, 0.25),
        ("11:54:30:00.903", 0.5, 0.25),
    ]);
    let lines: Vec<String> = good.lines().map(String::from).collect();
    let with_line = |i: usize, text: &str| {
        let mut l = lines.clone();
        l[i] = text.to_string();
        l.join("\n")
    };
    let mut short = lines[1].clone();
    short.truncate(short.rfind(',').unwrap());
    let cases: Vec<(String, Vec<&str>)> = vec![
        (String::new(), vec!["empty"]),
        (
            "time,EyeBlinkLeft\n0,0.5\n".into(),
            vec!["line 1", "Timecode"],
        ),
        (lines[0].clone(), vec!["no frames"]),
        (
            with_line(1, &short),
            vec!["line 2", "expected 63 fields", "found 62"],
        ),
        (
            with_line(1, &lines[1].replacen("11:54:29:58.900", "11:54:29", 1)),
            vec!["line 2", "column 1", "timecode"],
        ),
        (
            with_line(
                1,
                &lines[1].replacen("11:54:29:58.900", "24:00:00:00.000", 1),
            ),
            vec!["line 2", "column 1", "timecode"],
        ),
        (
            with_line(
                1,
                &lines[1].replacen("11:54:29:58.900", "11:54:29:61.000", 1),
            ),
            vec!["frame 61 is past the common rates"],
        ),
        (
            with_line(1, &lines[1].replacen(",61,", ",x,", 1)),
            vec!["line 2", "column 2", "BlendshapeCount"],
        ),
        (
            with_line(2, &lines[2].replacen("0.5000000000", "nan", 1)),
            vec!["line 3", "not a finite number"],
        ),
        (
            with_line(
                2,
                &lines[2].replacen("11:54:30:00.903", "11:54:28:00.000", 1),
            ),
            vec!["line 3", "does not go forward"],
        ),
        (
            with_line(0, &lines[0].replacen("JawLeft", "JawRight", 1)),
            vec!["line 1", "JawRight", "twice"],
        ),
    ];
    for (text, needles) in cases {
        let err = LiveLinkFaceTake::parse(&text, None, "take.csv")
            .unwrap_err()
            .to_string();
        assert!(err.starts_with("take.csv"), "names the file: {err}");
        for n in needles {
            assert!(err.contains(n), "'{n}' not in: {err}");
        }
    }
    let missing = Path::new("no/such/take.csv");
    let err = LiveLinkFaceTake::read(missing).unwrap_err().to_string();
    assert!(err.contains("no/such/take.csv"), "{err}");
}

#[test]
fn an_empty_animation_or_a_failed_write_leaves_no_file() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("empty.anim");
    let err = exports::write_file(&Animation::zeros(0), &path, Export::MayaAnim).unwrap_err();
    assert!(matches!(err, ExportError::Empty));
    assert!(!path.exists());
    let missing = dir.path().join("no/such/dir/out.ue.csv");
    assert!(exports::write_file(&varied(3, 60), &missing, Export::UnrealCurveTable).is_err());
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
}
