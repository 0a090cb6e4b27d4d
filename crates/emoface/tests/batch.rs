//! Batch manifests, shards, plans, seeds, and the clean-up of killed runs' temporary files.

use std::path::{Path, PathBuf};

use emoface::batch::{
    self, BatchError, EmotionSpec, Manifest, Outcome, RunOptions, STATE_DIR, Shard,
};
use emoface::engine::{AcousticEngine, AcousticSettings, Engine};
use emoface::exports::Export;
use emoface::formats::Format;
use emoface::output::Output;
use emoface::post::PostSettings;
use emoface::preview::PreviewOptions;

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

const TXT: Output = Output::Animation(Format::Reference);

#[test]
fn csv_and_jsonl_manifests_read_the_same_items() {
    let dir = tempfile::tempdir().unwrap();
    let csv = write(
        dir.path(),
        "m.csv",
        "audio, emotion, timeline, output, formats, seed\n\
         a.wav, happy:0.5, , , , \n\
         sub/b.flac,,\"0:neutral,1.5:sad\", speaker1/b, txt;ue.csv, 7\n",
    );
    let jsonl = write(
        dir.path(),
        "m.jsonl",
        "{\"audio\": \"a.wav\", \"emotion\": \"happy:0.5\"}\n\n# comment\n\
         {\"audio\": \"sub/b.flac\", \"timeline\": \"0:neutral,1.5:sad\", \"output\": \"speaker1/b\", \"formats\": [\"txt\", \"ue.csv\"], \"seed\": 7}\n",
    );
    for path in [&csv, &jsonl] {
        let m = Manifest::read(path, &[TXT]).unwrap();
        assert_eq!(m.items.len(), 2);
        let (a, b) = (&m.items[0], &m.items[1]);
        assert_eq!(
            a.audio,
            dir.path().join("a.wav"),
            "relative to the manifest"
        );
        assert_eq!(a.output, "a", "the audio's stem by default");
        assert_eq!(a.emotion, EmotionSpec::Constant("happy:0.5".into()));
        assert_eq!(a.formats, [TXT], "the run's default formats");
        assert_eq!(a.seed, None);
        assert_eq!(b.emotion, EmotionSpec::Timeline("0:neutral,1.5:sad".into()));
        assert_eq!(b.output, "speaker1/b");
        assert_eq!(b.formats, [TXT, Output::Export(Export::UnrealCurveTable)]);
        assert_eq!(b.seed, Some(7));
        assert_eq!((a.index, b.index), (0, 1));
    }
    assert_eq!(Manifest::read(&csv, &[TXT]).unwrap().items[1].line, 3);
    assert_eq!(Manifest::read(&jsonl, &[TXT]).unwrap().items[1].line, 4);
}

#[test]
fn manifest_problems_name_their_line() {
    let dir = tempfile::tempdir().unwrap();
    let cases = [
        (
            "a.csv",
            "audio,output\nx.wav,../escape\n",
            "line 2: output \"../escape\"",
        ),
        (
            "b.csv",
            "audio,emotion,timeline\nx.wav,happy,0:sad\n",
            "line 2: give an emotion or a timeline",
        ),
        (
            "c.csv",
            "audio,colour\nx.wav,red\n",
            "line 2: unknown column",
        ),
        ("d.csv", "output\nfoo\n", "line 2: no audio"),
        (
            "e.jsonl",
            "{\"audio\": \"x.wav\"}\n{\"audio\": 3}\n",
            "line 2:",
        ),
        (
            "f.csv",
            "audio,formats\nx.wav,txt;docx\n",
            "unknown format \"docx\"",
        ),
        ("g.csv", "audio,seed\nx.wav,-1\n", "seed \"-1\""),
    ];
    for (name, text, message) in cases {
        let err = Manifest::read(&write(dir.path(), name, text), &[TXT]).unwrap_err();
        assert!(err.to_string().contains(message), "{name}: {err}");
    }
    let empty = write(dir.path(), "h.csv", "audio\n");
    assert!(matches!(
        Manifest::read(&empty, &[TXT]),
        Err(BatchError::NoItems(_))
    ));
    let kind = write(dir.path(), "i.txt", "audio\n");
    assert!(matches!(
        Manifest::read(&kind, &[TXT]),
        Err(BatchError::ManifestKind(_))
    ));
}

#[test]
fn shards_split_a_manifest_exactly_once() {
    assert_eq!(
        "1/3".parse::<Shard>().unwrap(),
        Shard { index: 1, count: 3 }
    );
    for bad in ["3/3", "1/0", "a/2", "1", "-1/2"] {
        assert!(bad.parse::<Shard>().is_err(), "{bad}");
    }
    let dir = tempfile::tempdir().unwrap();
    let text: String = std::iter::once("audio,output\n".to_string())
        .chain((0..11).map(|i| format!("x.wav,item{i}\n")))
        .collect();
    let m = Manifest::read(&write(dir.path(), "m.csv", &text), &[TXT]).unwrap();
    let mut seen = vec![0; 11];
    for i in 0..3 {
        let plan = batch::plan(&m, dir.path(), Shard { index: i, count: 3 }).unwrap();
        for p in &plan.items {
            assert_eq!(p.item.index % 3, i);
            seen[p.item.index] += 1;
        }
        assert_eq!(plan.manifest_items, 11);
    }
    assert_eq!(seen, vec![1; 11]);
}

#[test]
fn item_seeds_are_stable_hashes_of_the_output_name() {
    // FNV-1a-64 test vectors.
    assert_eq!(batch::fnv1a64(""), 0xcbf2_9ce4_8422_2325);
    assert_eq!(batch::fnv1a64("a"), 0xaf63_dc4c_8601_ec8c);
    let dir = tempfile::tempdir().unwrap();
    let m = Manifest::read(
        &write(
            dir.path(),
            "m.csv",
            "audio,output,seed\nx.wav,one,\nx.wav,two,5\n",
        ),
        &[TXT],
    )
    .unwrap();
    assert_eq!(batch::item_seed(&m.items[0], 0), batch::fnv1a64("one"));
    assert_eq!(batch::item_seed(&m.items[0], 3), 3 ^ batch::fnv1a64("one"));
    assert_eq!(batch::item_seed(&m.items[1], 3), 5, "an explicit seed wins");
}

fn engines(model: Option<&Path>) -> Result<Box<dyn Engine>, String> {
    match model {
        None => Ok(Box::new(
            AcousticEngine::new(AcousticSettings::default()).unwrap(),
        )),
        Some(_) => Err("no neural engine in this test".into()),
    }
}

#[test]
fn a_run_removes_dead_runs_temporary_files_and_keeps_live_ones() {
    let dir = tempfile::tempdir().unwrap();
    let audio = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/speech/speech_16k.wav");
    let m = write(
        dir.path(),
        "m.csv",
        &format!("audio,output\n{a},one\n{a},sub/two\n", a = audio.display()),
    );
    let out = dir.path().join("out");
    let state = out.join(STATE_DIR);
    std::fs::create_dir_all(out.join("sub")).unwrap();
    std::fs::create_dir_all(&state).unwrap();
    // A dead run: its lock file is not locked; its temporary files are left in two folders.
    std::fs::write(state.join("run-11-22.lock"), "").unwrap();
    std::fs::write(out.join(".emoface-batch-11-22-aaaa.tmp"), "partial").unwrap();
    std::fs::write(out.join("sub/.emoface-batch-11-22-bbbb.tmp"), "partial").unwrap();
    // A live run (this test holds its lock): its temporary file must stay.
    let live = std::fs::File::create(state.join("run-33-44.lock")).unwrap();
    fs4::FileExt::try_lock(&live).unwrap();
    std::fs::write(
        out.join("sub/.emoface-batch-33-44-cccc.tmp"),
        "being written",
    )
    .unwrap();

    let manifest = Manifest::read(&m, &[TXT]).unwrap();
    let plan = batch::plan(&manifest, &out, Shard::ALL).unwrap();
    let options = RunOptions {
        jobs: 2,
        post: PostSettings::default(),
        preview: PreviewOptions::default(),
    };
    let (summary, outcomes) = batch::run(&plan, &options, &engines, &|_| {}).unwrap();
    assert_eq!(summary.stale_files_removed, 2);
    assert_eq!(summary.done, 2);
    assert!(outcomes.iter().all(|o| matches!(o, Outcome::Done { .. })));
    assert!(!out.join(".emoface-batch-11-22-aaaa.tmp").exists());
    assert!(!out.join("sub/.emoface-batch-11-22-bbbb.tmp").exists());
    assert!(!state.join("run-11-22.lock").exists());
    assert!(out.join("sub/.emoface-batch-33-44-cccc.tmp").exists());
    assert!(
        state.join("run-33-44.lock").exists(),
        "the live run's lock stays"
    );
    assert!(out.join("one.txt").is_file() && out.join("sub/two.txt").is_file());
    assert!(out.join("batch-summary.json").is_file());
    drop(live);
}
