//! Animation files: round trips, the reference layout, and the validation errors users see.

use emoface::formats::{self, Format, FormatError};
use emoface::{Animation, CONTROL_COUNT, FPS, Rig};

fn sample_animation(frames: usize) -> Animation {
    let frames = (0..frames)
        .map(|t| std::array::from_fn(|c| ((t * 7 + c * 13) % 1000) as f32 / 1000.0 - 0.25))
        .collect();
    Animation::new(FPS, frames)
}

#[test]
fn reference_layout_is_174_values_with_6_decimals_and_no_header() {
    let anim = sample_animation(3);
    let text = formats::to_string(&anim, Format::Reference);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 3);
    for line in &lines {
        let fields: Vec<&str> = line.split(',').collect();
        assert_eq!(fields.len(), CONTROL_COUNT);
        for f in fields {
            let decimals = f.split('.').nth(1).map(str::len);
            assert_eq!(decimals, Some(6), "{f}");
        }
    }
    assert!(
        lines[0].starts_with("-0.250000,-0.237000,"),
        "{}",
        &lines[0][..40]
    );
}

#[test]
fn every_format_round_trips() {
    let anim = sample_animation(25);
    for format in Format::ALL {
        let text = formats::to_string(&anim, format);
        let back = formats::from_str(&text, format, "test").unwrap();
        assert_eq!(back.len(), anim.len(), "{format:?}");
        assert_eq!(back.fps(), FPS, "{format:?}");
        for (a, b) in anim.frames().iter().zip(back.frames()) {
            for (x, y) in a.iter().zip(b) {
                assert!((x - y).abs() <= 5e-7, "{format:?}: {x} vs {y}");
            }
        }
    }
}

#[test]
fn csv_header_names_controls_and_marks_the_duplicate_columns() {
    let text = formats::to_string(&sample_animation(2), Format::Csv);
    let header: Vec<&str> = text.lines().next().unwrap().split(',').collect();
    assert_eq!(header.len(), CONTROL_COUNT + 1);
    assert_eq!(header[0], "time");
    assert_eq!(header[1], "CTRL_C_eye-translateX");
    // Columns 25..28 of the reference order: tip X, tip Y, tip X again, tip Y again.
    assert_eq!(
        &header[26..30],
        &[
            "CTRL_C_tongue_tip-translateX",
            "CTRL_C_tongue_tip-translateY",
            "CTRL_C_tongue_tip-translateX#2",
            "CTRL_C_tongue_tip-translateY#2"
        ]
    );
    let second: Vec<&str> = text.lines().nth(2).unwrap().split(',').collect();
    assert_eq!(second[0], "0.016667");
}

#[test]
fn csv_columns_may_come_in_any_order() {
    let anim = sample_animation(4);
    let text = formats::to_string(&anim, Format::Csv);
    // Swap two value columns (with their headers) in every line.
    let swapped: String = text
        .lines()
        .map(|l| {
            let mut f: Vec<&str> = l.split(',').collect();
            f.swap(1, 100);
            f.join(",") + "\n"
        })
        .collect();
    let back = formats::from_str(&swapped, Format::Csv, "swapped").unwrap();
    assert_eq!(back.frames()[3][0], anim.frames()[3][0]);
    assert_eq!(back.frames()[3][99], anim.frames()[3][99]);
}

#[test]
fn json_holds_fps_control_names_and_frames() {
    let text = formats::to_string(&sample_animation(2), Format::Json);
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    assert_eq!(v["fps"], 60);
    assert_eq!(v["controls"].as_array().unwrap().len(), CONTROL_COUNT);
    assert_eq!(v["controls"][4], "CTRL_C_jaw-translateY");
    assert_eq!(v["frames"].as_array().unwrap().len(), 2);
    assert_eq!(v["frames"][1].as_array().unwrap().len(), CONTROL_COUNT);
}

fn parse_err(text: &str, format: Format) -> (usize, usize, String) {
    match formats::from_str(text, format, "bad") {
        Err(FormatError::Parse {
            line,
            column,
            problem,
            ..
        }) => (line, column, problem),
        other => panic!("expected a parse error, got {other:?}"),
    }
}

fn reference_line(values: &[&str]) -> String {
    values.join(",") + "\n"
}

#[test]
fn reference_reader_names_line_and_column_of_the_first_problem() {
    let good = vec!["0.5"; CONTROL_COUNT];
    let mut short = good.clone();
    short.pop();
    let text = reference_line(&good) + &reference_line(&short);
    let (line, column, problem) = parse_err(&text, Format::Reference);
    assert_eq!((line, column), (2, 174));
    assert!(
        problem.contains("expected 174 values, found 173"),
        "{problem}"
    );

    let mut word = good.clone();
    word[9] = "abc";
    let (line, column, problem) = parse_err(
        &(reference_line(&good).repeat(2) + &reference_line(&word)),
        Format::Reference,
    );
    assert_eq!((line, column), (3, 10));
    assert!(problem.contains("not a number"), "{problem}");

    for bad in ["nan", "NaN", "inf", "-inf", "1e40"] {
        let mut v = good.clone();
        v[0] = bad;
        let (line, column, problem) = parse_err(&reference_line(&v), Format::Reference);
        assert_eq!((line, column), (1, 1), "{bad}");
        assert!(problem.contains("not a finite number"), "{bad}: {problem}");
    }

    let mut long = good.clone();
    long.push("0");
    let (_, column, problem) = parse_err(&reference_line(&long), Format::Reference);
    assert_eq!(column, 175, "the first extra value");
    assert!(problem.contains("found 175"), "{problem}");
}

#[test]
fn reference_reader_accepts_crlf_and_a_missing_final_newline() {
    let line = vec!["0.25"; CONTROL_COUNT].join(",");
    let anim = formats::from_str(&format!("{line}\r\n{line}"), Format::Reference, "crlf").unwrap();
    assert_eq!(anim.len(), 2);
}

#[test]
fn empty_files_are_rejected() {
    for format in Format::ALL {
        assert!(
            formats::from_str("", format, "empty").is_err(),
            "{format:?}"
        );
        assert!(
            formats::from_str("\n\n", format, "blank").is_err(),
            "{format:?}"
        );
    }
}

#[test]
fn csv_reader_checks_the_header() {
    let text = formats::to_string(&sample_animation(1), Format::Csv);
    let renamed = text.replacen("CTRL_C_jaw-translateY", "CTRL_C_jaw-translateZ", 1);
    let (line, column, problem) = parse_err(&renamed, Format::Csv);
    assert_eq!((line, column), (1, 6));
    assert!(problem.contains("CTRL_C_jaw-translateZ"), "{problem}");

    let twice = text.replacen("CTRL_C_jaw-translateY", "CTRL_C_eye-translateX", 1);
    let (_, column, problem) = parse_err(&twice, Format::Csv);
    assert_eq!(column, 6);
    assert!(problem.contains("twice"), "{problem}");

    let no_time = text.replacen("time,", "", 1);
    let (line, column, _) = parse_err(&no_time, Format::Csv);
    assert_eq!((line, column), (1, 1));
}

#[test]
fn json_reader_rejects_wrong_shapes() {
    let text = formats::to_string(&sample_animation(2), Format::Json);
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["frames"][1].as_array_mut().unwrap().pop();
    match formats::from_str(&v.to_string(), Format::Json, "short") {
        Err(FormatError::Frame {
            frame: 1, problem, ..
        }) => assert!(problem.contains("173 values"), "{problem}"),
        other => panic!("{other:?}"),
    }
    let (line, column, _) = parse_err("{\"fps\": 60,\n \"controls\": [1,", Format::Json);
    assert_eq!(line, 2);
    assert!(column > 1);
    assert!(
        formats::from_str(
            "{\"fps\":60,\"controls\":[],\"frames\":[]}",
            Format::Json,
            "x"
        )
        .is_err()
    );
}

#[test]
fn files_are_written_whole_or_not_at_all() {
    let dir = tempfile::tempdir().unwrap();
    let anim = sample_animation(10);
    let path = dir.path().join("out.csv");
    formats::write_file(&anim, &path, Format::Csv).unwrap();
    assert_eq!(formats::read_file(&path).unwrap().len(), 10);
    // Nothing but the output itself is left in the directory.
    assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);

    let missing_dir = dir.path().join("no/such/dir/out.txt");
    let err = formats::write_file(&anim, &missing_dir, Format::Reference).unwrap_err();
    assert!(err.to_string().contains("cannot write"), "{err}");
    assert!(!missing_dir.exists());
}

#[test]
fn format_follows_the_extension() {
    use std::path::Path;
    assert_eq!(
        Format::from_path(Path::new("a.TXT")).unwrap(),
        Format::Reference
    );
    assert_eq!(Format::from_path(Path::new("a.csv")).unwrap(), Format::Csv);
    assert_eq!(
        Format::from_path(Path::new("dir.x/a.json")).unwrap(),
        Format::Json
    );
    assert!(Format::from_path(Path::new("a.wav")).is_err());
    assert!(Format::from_path(Path::new("noext")).is_err());
}

#[test]
fn rig_regions_follow_the_papers_rule() {
    use emoface::Region;
    let rig = Rig::metahuman();
    assert_eq!(rig.len(), 174);
    assert_eq!(rig.region_indices(Region::Mouth).len(), 117);
    assert_eq!(rig.region_indices(Region::Eye).len(), 35);
    assert_eq!(rig.region_indices(Region::Other).len(), 22);
    assert_eq!(rig.control(4).unwrap().name, "CTRL_C_jaw-translateY");
    assert_eq!(rig.index_of("CTRL_L_eye_blink-translateY"), Some(36));
    assert_eq!(rig.index_of("CTRL_R_eye_blink-translateY"), Some(105));
    assert_eq!(
        rig.indices_of("CTRL_C_tongue_tip-translateX")
            .collect::<Vec<_>>(),
        vec![25, 27]
    );
    assert_eq!(
        rig.column_of_key("CTRL_C_tongue_tip-translateY#2"),
        Some(28)
    );
    assert_eq!(rig.column_of_key("CTRL_C_tongue_tip-translateY"), Some(26));
    assert_eq!(rig.attribute_columns().len(), 172);
    assert!(
        rig.attribute_columns()
            .contains(&("CTRL_C_tongue_tip-translateX", 27))
    );
    // Signed controls: blink goes from wide (-1) to shut (1); the jaw only opens one way.
    assert_eq!(rig.control(36).unwrap().min, -1.0);
    assert_eq!(rig.control(4).unwrap().min, 0.0);
    assert_eq!(rig.control(3).unwrap().min, -1.0);
    assert_eq!(rig.controls().iter().filter(|c| c.min < 0.0).count(), 63);
}
