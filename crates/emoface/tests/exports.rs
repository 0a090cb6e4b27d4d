//! The exports, each read back by a parser written here from its format's description, and the ARKit
//! mapping against values worked out by hand.

use std::collections::HashMap;
use std::path::Path;
use std::process::Command;

use emoface::arkit::{
    self, EYE_PITCH_RAD_PER_WEIGHT, EYE_YAW_RAD_PER_WEIGHT, NAMES, ROTATION_NAMES,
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

/// One `anim` block of a .anim file.
struct AnimCurve {
    full: String,
    leaf: String,
    node: String,
    row: String,
    child: String,
    attr_index: usize,
    fields: HashMap<String, String>,
    keys: Vec<(f64, f64)>,
}

/// A strict reader of the animImportExport ASCII format: header statements, then anim blocks.
fn parse_anim(text: &str) -> (HashMap<String, String>, Vec<AnimCurve>) {
    let mut header = HashMap::new();
    let mut curves: Vec<AnimCurve> = Vec::new();
    let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty());
    while let Some(line) = lines.next() {
        if let Some(rest) = line.strip_prefix("anim ") {
            let rest = rest.strip_suffix(';').expect("anim line ends with ;");
            let t: Vec<&str> = rest.split_whitespace().collect();
            assert_eq!(
                t.len(),
                6,
                "anim <full> <leaf> <node> <row> <child> <attr>: {line}"
            );
            assert_eq!(lines.next(), Some("animData {"));
            let mut fields = HashMap::new();
            let mut keys = Vec::new();
            loop {
                let l = lines.next().expect("animData closes");
                if l == "keys {" {
                    loop {
                        let k = lines.next().expect("keys close");
                        if k == "}" {
                            break;
                        }
                        let k = k.strip_suffix(';').expect("key ends with ;");
                        let f: Vec<&str> = k.split_whitespace().collect();
                        assert_eq!(
                            f.len(),
                            7,
                            "time value in out tanLock weightLock breakdown: {k}"
                        );
                        assert_eq!(&f[2..], ["linear", "linear", "1", "1", "0"]);
                        keys.push((f[0].parse().unwrap(), f[1].parse().unwrap()));
                    }
                } else if l == "}" {
                    break;
                } else {
                    let l = l.strip_suffix(';').expect("animData statement ends with ;");
                    let (k, v) = l.split_once(' ').expect("keyword value");
                    fields.insert(k.to_string(), v.to_string());
                }
            }
            curves.push(AnimCurve {
                full: t[0].into(),
                leaf: t[1].into(),
                node: t[2].into(),
                row: t[3].into(),
                child: t[4].into(),
                attr_index: t[5].parse().unwrap(),
                fields,
                keys,
            });
        } else {
            assert!(
                curves.is_empty(),
                "header statement after the curves: {line}"
            );
            let l = line
                .strip_suffix(';')
                .expect("header statement ends with ;");
            let (k, v) = l.split_once(' ').expect("keyword value");
            header.insert(k.to_string(), v.to_string());
        }
    }
    (header, curves)
}

#[test]
fn maya_anim_has_one_curve_per_attribute_with_every_frame_keyed_at_ntscf() {
    let anim = varied(37, 60);
    let text = exports::to_string(&anim, Export::MayaAnim).unwrap();
    let (header, curves) = parse_anim(&text);
    assert_eq!(header["animVersion"], "1.1");
    assert!(header.contains_key("mayaVersion"));
    assert_eq!(header["timeUnit"], "ntscf");
    assert_eq!(header["linearUnit"], "cm");
    assert_eq!(header["angularUnit"], "deg");
    assert_eq!(header["startTime"], "0");
    assert_eq!(header["endTime"], "36");

    let attrs = attribute_map();
    assert_eq!(curves.len(), attrs.len());
    assert_eq!(
        curves.len(),
        CONTROL_COUNT - 2,
        "174 columns, two duplicated"
    );
    let mut seen = HashMap::new();
    let mut per_node: HashMap<&str, usize> = HashMap::new();
    for c in &curves {
        assert_eq!(c.full, format!("translate.{}", c.leaf));
        assert!(c.leaf == "translateX" || c.leaf == "translateY");
        assert_eq!((c.row.as_str(), c.child.as_str()), ("0", "0"));
        let next = per_node.entry(&c.node).or_insert(0);
        assert_eq!(
            c.attr_index, *next,
            "{}: attributes numbered per node",
            c.node
        );
        *next += 1;
        for (k, v) in [
            ("input", "time"),
            ("output", "linear"),
            ("weighted", "0"),
            ("preInfinity", "constant"),
            ("postInfinity", "constant"),
        ] {
            assert_eq!(c.fields[k], v);
        }
        let name = format!("{}-{}", c.node, c.leaf);
        assert!(seen.insert(name.clone(), ()).is_none(), "{name} twice");
        let column = attrs[name.as_str()];
        assert_eq!(c.keys.len(), 37);
        for (t, &(time, value)) in c.keys.iter().enumerate() {
            assert_eq!(time, t as f64, "frame t keyed at Maya frame t");
            let want = f64::from(anim.frames()[t][column]);
            assert!(
                close(value, want, 5e-7),
                "{name} frame {t}: {value} vs {want}"
            );
        }
    }
    // The later tongue-tip column is the attribute's value.
    let tip: Vec<usize> = Rig::metahuman()
        .indices_of("CTRL_C_tongue_tip-translateX")
        .collect();
    let c = curves
        .iter()
        .find(|c| c.node == "CTRL_C_tongue_tip" && c.leaf == "translateX")
        .unwrap();
    assert_ne!(anim.frames()[3][tip[0]], anim.frames()[3][tip[1]]);
    assert!(close(
        c.keys[3].1,
        f64::from(anim.frames()[3][tip[1]]),
        5e-7
    ));
}

#[test]
fn maya_anim_of_a_30_fps_animation_keeps_its_times() {
    let anim = varied(5, 30);
    let (header, curves) = parse_anim(&exports::to_string(&anim, Export::MayaAnim).unwrap());
    assert_eq!(header["endTime"], "8");
    let times: Vec<f64> = curves[0].keys.iter().map(|k| k.0).collect();
    assert_eq!(times, [0.0, 2.0, 4.0, 6.0, 8.0]);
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
        eprintln!("skipped: python3 is not installed, so the Maya script is not run");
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
fn arkit_csv_and_json_carry_the_live_link_values_of_every_frame() {
    let anim = varied(17, 60);
    let csv = exports::to_string(&anim, Export::ArkitCsv).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let want_header: Vec<&str> = std::iter::once("time")
        .chain(NAMES.iter().copied())
        .chain(ROTATION_NAMES.iter().copied())
        .collect();
    assert_eq!(header, want_header);
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse().unwrap()).collect())
        .collect();
    assert_eq!(rows.len(), 17);

    let json: serde_json::Value =
        serde_json::from_str(&exports::to_string(&anim, Export::ArkitJson).unwrap()).unwrap();
    assert_eq!(json["fps"], 60);
    assert_eq!(json["rotation_unit"], "radians");
    assert_eq!(json["blendshapes"].as_array().unwrap().len(), 52);
    assert_eq!(json["blendshapes"][17], "JawOpen");
    assert_eq!(json["rotations"][3], "LeftEyeYaw");
    let frames = json["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 17);
    for (t, (row, frame)) in rows.iter().zip(frames).enumerate() {
        assert!(close(row[0], t as f64 / 60.0, 5e-7));
        let want = arkit::live_link_values(&anim.frames()[t]);
        let frame = frame.as_array().unwrap();
        assert_eq!(row.len(), 62);
        assert_eq!(frame.len(), 61);
        for k in 0..61 {
            assert!(close(row[k + 1], f64::from(want[k]), 5e-7));
            assert!(close(frame[k].as_f64().unwrap(), f64::from(want[k]), 5e-7));
        }
    }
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
