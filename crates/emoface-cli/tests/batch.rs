//! `emoface batch`: a killed run resumes without losing or redoing work, shards split a manifest
//! exactly, failures are reported with reasons.

mod common;

use common::{emoface, speech};

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::OnceLock;
use std::time::{Duration, Instant};

const ITEMS: usize = 20;
/// Formats of every item: cheap text formats and the HTML player, which takes long enough per item
/// for a run to be caught half-way.
const FORMATS: &str = "txt;anim;html";

/// A manifest of `ITEMS` clips (two recordings, many emotions and a timeline), in `dir`.
fn manifest(dir: &Path) -> PathBuf {
    let mut text = String::from("audio,emotion,timeline,output,formats\n");
    for i in 0..ITEMS {
        let audio = if i % 2 == 0 {
            "speech_16k.wav"
        } else {
            "speech_de_16k.wav"
        };
        let audio = speech(audio);
        if i % 5 == 3 {
            text.push_str(&format!(
                "{},,\"0:neutral,1:happy:0.8\",clips/item{i:02},{FORMATS}\n",
                audio.display()
            ));
        } else {
            let emotion = ["happy", "sad:0.5", "angry", "surprise:0.7"][i % 4];
            text.push_str(&format!(
                "{},{emotion},,clips/item{i:02},{FORMATS}\n",
                audio.display()
            ));
        }
    }
    let path = dir.join("manifest.csv");
    std::fs::write(&path, text).unwrap();
    path
}

/// Every file under `dir` (relative path -> bytes), leaving out the summaries.
fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, dir: &Path, out: &mut BTreeMap<String, Vec<u8>>) {
        for e in std::fs::read_dir(dir).unwrap() {
            let e = e.unwrap();
            let p = e.path();
            if p.is_dir() {
                walk(root, &p, out);
            } else {
                let rel = p.strip_prefix(root).unwrap().to_string_lossy().into_owned();
                if !rel.starts_with("batch-summary") {
                    out.insert(rel, std::fs::read(&p).unwrap());
                }
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(dir, dir, &mut out);
    out
}

fn expected_names() -> Vec<String> {
    let mut names: Vec<String> = (0..ITEMS)
        .flat_map(|i| {
            FORMATS
                .split(';')
                .map(move |ext| format!("clips/item{i:02}.{ext}"))
        })
        .collect();
    names.sort();
    names
}

/// The outputs of one uninterrupted run, made once for all tests.
fn reference() -> &'static BTreeMap<String, Vec<u8>> {
    static REFERENCE: OnceLock<BTreeMap<String, Vec<u8>>> = OnceLock::new();
    REFERENCE.get_or_init(|| {
        let dir = tempfile::tempdir().unwrap();
        let m = manifest(dir.path());
        let out = dir.path().join("out");
        let run = emoface(&[
            "batch",
            m.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "-j",
            "2",
        ]);
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        let files = files(&out);
        assert_eq!(files.keys().cloned().collect::<Vec<_>>(), expected_names());
        files
    })
}

fn summary(dir: &Path, name: &str) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join(name)).unwrap()).unwrap()
}

#[test]
fn a_killed_run_resumes_and_ends_with_the_files_of_an_uninterrupted_run() {
    let reference = reference();
    let dir = tempfile::tempdir().unwrap();
    let m = manifest(dir.path());
    // One item's audio is a named pipe that nothing writes: its worker blocks opening it, so the run
    // cannot end before the kill, however fast the other items go.
    let held = dir.path().join("held.wav");
    let made = Command::new("mkfifo").arg(&held).status().unwrap();
    assert!(made.success(), "mkfifo failed");
    let held_audio = speech("speech_de_16k.wav");
    let text = std::fs::read_to_string(&m).unwrap();
    let text: Vec<String> = text
        .lines()
        .map(|l| {
            if l.contains("clips/item07,") {
                l.replacen(
                    &held_audio.display().to_string(),
                    &held.display().to_string(),
                    1,
                )
            } else {
                l.to_string()
            }
        })
        .collect();
    assert!(
        text.iter()
            .any(|l| l.starts_with(&held.display().to_string()))
    );
    std::fs::write(&m, text.join("\n") + "\n").unwrap();
    let out = dir.path().join("out");
    let mut child = Command::new(env!("CARGO_BIN_EXE_emoface"))
        .args([
            "batch",
            m.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "-j",
            "2",
        ])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Kill it (SIGKILL) once every other item is complete.
    let clips = out.join("clips");
    let started = Instant::now();
    loop {
        let done = std::fs::read_dir(&clips)
            .map(|d| {
                d.flatten()
                    .filter(|e| e.file_name().to_string_lossy().ends_with(".html"))
                    .count()
            })
            .unwrap_or(0);
        if done == ITEMS - 1 {
            break;
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "the run made nothing"
        );
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    let status = child.wait().unwrap();
    assert!(!status.success(), "the run was still going when killed");

    // What it left: complete outputs, each equal to the uninterrupted run's, and at most some hidden
    // temporary files of its own that no one can take for an output.
    let left = files(&out);
    let mut complete = 0;
    for (name, bytes) in &left {
        let file_name = Path::new(name)
            .file_name()
            .unwrap()
            .to_string_lossy()
            .into_owned();
        if file_name.starts_with('.') || name.starts_with(".emoface-batch/") {
            assert!(
                file_name.ends_with(".tmp") || file_name.ends_with(".lock"),
                "unexpected file {name}"
            );
            continue;
        }
        assert_eq!(Some(bytes), reference.get(name), "{name} is complete");
        complete += 1;
    }
    // Every item but the held one: its three outputs are missing.
    assert_eq!(complete, reference.len() - 3, "outputs at the kill");

    // The held item's audio arrives; the rerun makes it.
    std::fs::remove_file(&held).unwrap();
    std::fs::copy(&held_audio, &held).unwrap();

    // The rerun skips the items that are complete and makes the others.
    let rerun = emoface(&[
        "batch",
        m.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "-j",
        "2",
    ]);
    assert!(
        rerun.status.success(),
        "{}",
        String::from_utf8_lossy(&rerun.stderr)
    );
    let s = summary(&out, "batch-summary.json");
    let (skipped, done) = (s["skipped"].as_u64().unwrap(), s["done"].as_u64().unwrap());
    assert_eq!((skipped, done), (ITEMS as u64 - 1, 1), "{s}");
    assert_eq!(s["failed"].as_array().unwrap().len(), 0);
    // Nothing else is left: no temporary files, no lock.
    assert_eq!(
        &files(&out),
        reference,
        "every output once, equal to the uninterrupted run's"
    );
    assert!(!out.join(".emoface-batch").exists());

    // A third run has nothing to do.
    let again = emoface(&["batch", m.to_str().unwrap(), "-o", out.to_str().unwrap()]);
    assert!(again.status.success());
    let s = summary(&out, "batch-summary.json");
    assert_eq!(s["skipped"], ITEMS);
    assert_eq!(s["done"], 0);
}

#[test]
fn two_shards_running_together_cover_the_manifest_exactly_once() {
    let reference = reference();
    let dir = tempfile::tempdir().unwrap();
    let m = manifest(dir.path());
    let out = dir.path().join("out");
    let shards: Vec<_> = ["0/2", "1/2"]
        .iter()
        .map(|shard| {
            Command::new(env!("CARGO_BIN_EXE_emoface"))
                .args(["batch", m.to_str().unwrap(), "-o", out.to_str().unwrap()])
                .args(["--shard", shard, "-j", "1"])
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .spawn()
                .unwrap()
        })
        .collect();
    for child in shards {
        let o = child.wait_with_output().unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    }
    let s0 = summary(&out, "batch-summary-0-of-2.json");
    let s1 = summary(&out, "batch-summary-1-of-2.json");
    assert_eq!(s0["items"], 10);
    assert_eq!(s1["items"], 10);
    assert_eq!(
        s0["done"].as_u64().unwrap() + s1["done"].as_u64().unwrap(),
        ITEMS as u64
    );
    assert_eq!(&files(&out), reference);
    // Shard 0 made the even items: its outputs are the ones a shard-0 run alone makes.
    let alone = dir.path().join("alone");
    let run = emoface(&[
        "batch",
        m.to_str().unwrap(),
        "-o",
        alone.to_str().unwrap(),
        "--shard",
        "0/2",
    ]);
    assert!(run.status.success());
    let even: Vec<String> = files(&alone).into_keys().collect();
    assert_eq!(even.len(), 10 * 3);
    assert!(even.iter().all(|n| {
        let i: usize = n["clips/item".len()..][..2].parse().unwrap();
        i.is_multiple_of(2)
    }));
}

#[test]
fn failed_items_are_reported_with_reasons_and_the_others_are_made() {
    let dir = tempfile::tempdir().unwrap();
    let audio = speech("speech_16k.wav");
    let manifest = dir.path().join("m.jsonl");
    std::fs::write(
        &manifest,
        format!(
            "{{\"audio\": \"{a}\", \"emotion\": \"happy\", \"output\": \"good\"}}\n\
             # a comment\n\
             {{\"audio\": \"missing.wav\", \"output\": \"gone\"}}\n\
             {{\"audio\": \"{a}\", \"emotion\": \"elated\", \"output\": \"odd\"}}\n\
             {{\"audio\": \"{a}\", \"output\": \"neural\", \"model\": \"emoface.pth\", \"formats\": [\"txt\", \"arkit.json\"]}}\n",
            a = audio.display()
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let run = emoface(&[
        "batch",
        manifest.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
    ]);
    assert!(!run.status.success());
    let stderr = String::from_utf8_lossy(&run.stderr);
    let last = stderr.lines().last().unwrap();
    assert!(last.starts_with("error: 3 of 4 items failed"), "{stderr}");
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(stdout.contains("line 3 (gone)"), "{stdout}");
    let s = summary(&out, "batch-summary.json");
    assert_eq!(s["done"], 1);
    let failed = s["failed"].as_array().unwrap();
    let reasons: Vec<&str> = failed
        .iter()
        .map(|f| f["reason"].as_str().unwrap())
        .collect();
    assert!(reasons[0].contains("missing.wav"), "{reasons:?}");
    assert!(reasons[1].contains("elated"), "{reasons:?}");
    assert!(
        reasons[2].contains("emoface.pth") && reasons[2].contains("neural"),
        "{reasons:?}"
    );
    assert_eq!(failed[2]["line"], 5);
    assert!(out.join("good.txt").is_file());
    assert!(!out.join("gone.txt").exists() && !out.join("neural.txt").exists());
    assert!(s["audio_hours"].as_f64().unwrap() > 0.0);
    assert!(s["audio_hours_per_hour"].as_f64().unwrap() > 1.0);
}

#[test]
fn bad_manifests_and_shards_fail_before_any_work() {
    let dir = tempfile::tempdir().unwrap();
    let audio = speech("speech_16k.wav");
    let m = dir.path().join("dup.csv");
    std::fs::write(
        &m,
        format!(
            "audio,output\n{a},same\n{a},other\n{a},same\n",
            a = audio.display()
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let cases: [(&[&str], &str); 5] = [
        (&[m.to_str().unwrap()], "line 4: output"),
        (
            &[m.to_str().unwrap(), "--device", "gpu"],
            "expected cpu, cuda or cuda:N",
        ),
        (
            &[m.to_str().unwrap(), "--shard", "2/2"],
            "invalid shard \"2/2\"",
        ),
        (
            &[m.to_str().unwrap(), "--formats", "txt,doc"],
            "unknown format \"doc\"",
        ),
        (&["nothing.csv"], "cannot read manifest nothing.csv"),
    ];
    for (args, message) in cases {
        let mut all = vec!["batch"];
        all.extend_from_slice(args);
        all.extend_from_slice(&["-o", out.to_str().unwrap()]);
        let run = emoface(&all);
        assert!(!run.status.success());
        let stderr = String::from_utf8_lossy(&run.stderr);
        assert_eq!(stderr.lines().count(), 1, "{stderr}");
        assert!(
            stderr.starts_with("error: ") && stderr.contains(message),
            "{stderr}"
        );
    }
    assert!(!out.exists(), "nothing was started");
}

/// 64-bit FNV-1a, written out here from its definition.
fn fnv1a(s: &str) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in s.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

#[test]
fn items_equal_animate_with_the_documented_seed_and_engine() {
    let dir = tempfile::tempdir().unwrap();
    let audio = speech("speech_16k.wav");
    let model =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../emoface-neural/tests/fixtures/tiny_a.pth");
    let m = dir.path().join("m.csv");
    std::fs::write(
        &m,
        format!(
            "audio,emotion,output,model\n{a},sad,acoustic,\n{a},happy,neural,{model}\n",
            a = audio.display(),
            model = model.display()
        ),
    )
    .unwrap();
    let out = dir.path().join("out");
    let run = emoface(&[
        "batch",
        m.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--seed",
        "9",
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    for (name, emotion, extra) in [
        ("acoustic", "sad", vec![]),
        ("neural", "happy", vec!["--model", model.to_str().unwrap()]),
    ] {
        let seed = (9 ^ fnv1a(name)).to_string();
        let mut args = vec![
            "animate",
            audio.to_str().unwrap(),
            "--emotion",
            emotion,
            "--seed",
            &seed,
            "-o",
            "-",
        ];
        args.extend(extra);
        let single = emoface(&args);
        assert!(
            single.status.success(),
            "{}",
            String::from_utf8_lossy(&single.stderr)
        );
        let batch = std::fs::read(out.join(format!("{name}.txt"))).unwrap();
        assert!(batch == single.stdout, "{name}: batch and animate differ");
    }
    let a = std::fs::read(out.join("acoustic.txt")).unwrap();
    let n = std::fs::read(out.join("neural.txt")).unwrap();
    assert_ne!(a, n, "the model column picks the neural engine");
}
