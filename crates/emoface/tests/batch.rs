//! Batch manifests, shards, plans, seeds, and the clean-up of killed runs' temporary files.

use std::path::{Path, PathBuf};

use emoface::batch::{
    self, BatchError, EmotionSpec, Manifest, Outcome, RunOptions, Shard, Summary,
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
            "line 2: give either an emotion or a timeline, not both",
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

fn options() -> RunOptions {
    RunOptions {
        jobs: 2,
        max_clip_s: 60.0,
        post: PostSettings::default(),
        preview: PreviewOptions::default(),
    }
}

fn speech_fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/speech/speech_16k.wav")
}

#[test]
fn a_run_removes_dead_runs_temporary_files_and_keeps_live_ones() {
    let dir = tempfile::tempdir().unwrap();
    let m = write(
        dir.path(),
        "m.csv",
        &format!(
            "audio,output\n{a},one\n{a},sub/two\n",
            a = speech_fixture().display()
        ),
    );
    let out = dir.path().join("out");
    std::fs::create_dir_all(out.join("sub")).unwrap();
    // A dead writer's temporary files (nothing holds their lock), in two folders of the manifest.
    std::fs::write(out.join(".emoface-aaaa.tmp"), "partial").unwrap();
    std::fs::write(out.join("sub/.emoface-batch-11-22-bbbb.tmp"), "partial").unwrap();
    // A live writer (this test holds its lock): its temporary file must stay.
    let live_path = out.join("sub/.emoface-cccc.tmp");
    std::fs::write(&live_path, "being written").unwrap();
    let live = std::fs::File::open(&live_path).unwrap();
    fs4::FileExt::try_lock(&live).unwrap();
    // Not ours: other names, and a link with our name.
    std::fs::write(out.join(".emoface-notes.txt"), "keep").unwrap();
    std::os::unix::fs::symlink("/nonexistent", out.join(".emoface-link.tmp")).unwrap();

    let manifest = Manifest::read(&m, &[TXT]).unwrap();
    let plan = batch::plan(&manifest, &out, Shard::ALL).unwrap();
    let (summary, outcomes) = batch::run(&plan, &options(), &engines, &|_| {}).unwrap();
    assert_eq!(summary.stale_files_removed, 2);
    assert_eq!(summary.done, 2);
    assert!(outcomes.iter().all(|o| matches!(o, Outcome::Done { .. })));
    assert!(!out.join(".emoface-aaaa.tmp").exists());
    assert!(!out.join("sub/.emoface-batch-11-22-bbbb.tmp").exists());
    assert!(live_path.exists(), "the live writer's file stays");
    assert!(out.join(".emoface-notes.txt").exists());
    assert!(out.join(".emoface-link.tmp").symlink_metadata().is_ok());
    assert!(out.join("one.txt").is_file() && out.join("sub/two.txt").is_file());
    assert!(out.join("batch-summary.json").is_file());
    drop(live);
}

#[test]
fn outputs_stay_in_the_folder_and_off_the_summary() {
    let dir = tempfile::tempdir().unwrap();
    let a = speech_fixture();
    // An item named after the summary would be overwritten by it: refused for every shard's name.
    for name in ["batch-summary", "batch-summary-0-of-4"] {
        let m = write(
            dir.path(),
            "s.csv",
            &format!("audio,output,formats\n{},{name},json\n", a.display()),
        );
        let manifest = Manifest::read(&m, &[TXT]).unwrap();
        let e = batch::plan(&manifest, &dir.path().join("o"), Shard::ALL).unwrap_err();
        assert!(e.to_string().contains("summary"), "{e}");
    }
    // Its text output is no summary, and other names only look alike.
    assert!(!Summary::is_file_name("batch-summary.txt"));
    assert!(!Summary::is_file_name("batch-summary-1-of-.json"));
    assert!(Summary::is_file_name("batch-summary.json"));
    assert!(Summary::is_file_name("batch-summary-3-of-12.json"));
    assert!(!Summary::is_file_name("batch-summary-x.json"));
    assert!(!Summary::is_file_name("sub/batch-summary.json"));

    // A folder inside the output folder that is a link to elsewhere: the item fails, nothing is
    // written there.
    let out = dir.path().join("out");
    let elsewhere = dir.path().join("elsewhere");
    std::fs::create_dir_all(&out).unwrap();
    std::fs::create_dir_all(&elsewhere).unwrap();
    std::os::unix::fs::symlink(&elsewhere, out.join("sub")).unwrap();
    // An output that is a link counts as not done, and is replaced by a file, not written through.
    let target = dir.path().join("target.txt");
    std::fs::write(&target, "not an animation").unwrap();
    std::os::unix::fs::symlink(&target, out.join("linked.txt")).unwrap();
    let m = write(
        dir.path(),
        "m.csv",
        &format!(
            "audio,output\n{a},sub/escape\n{a},linked\n",
            a = a.display()
        ),
    );
    let manifest = Manifest::read(&m, &[TXT]).unwrap();
    let plan = batch::plan(&manifest, &out, Shard::ALL).unwrap();
    assert!(!plan.items[1].is_done(), "a link is not a finished output");
    let (summary, outcomes) = batch::run(&plan, &options(), &engines, &|_| {}).unwrap();
    match &outcomes[0] {
        Outcome::Failed { reason } => {
            assert!(reason.contains("outside the output folder"), "{reason}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(std::fs::read_dir(&elsewhere).unwrap().count(), 0);
    assert!(matches!(outcomes[1], Outcome::Done { .. }));
    assert_eq!(
        std::fs::read_to_string(&target).unwrap(),
        "not an animation"
    );
    let linked = out.join("linked.txt");
    assert!(linked.symlink_metadata().unwrap().is_file());
    assert_eq!(summary.failed.len(), 1);
}

#[test]
fn a_clip_cut_short_is_made_with_a_warning() {
    let dir = tempfile::tempdir().unwrap();
    let cut = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/audio/truncated.wav");
    let m = write(
        dir.path(),
        "m.csv",
        &format!("audio,output\n{},cut\n", cut.display()),
    );
    let manifest = Manifest::read(&m, &[TXT]).unwrap();
    let plan = batch::plan(&manifest, &dir.path().join("out"), Shard::ALL).unwrap();
    let (summary, _) = batch::run(&plan, &options(), &engines, &|_| {}).unwrap();
    assert_eq!(summary.done, 1);
    assert_eq!(summary.warnings.len(), 1);
    assert!(
        summary.warnings[0].reason.contains("cut short"),
        "{:?}",
        summary.warnings
    );
    // A clip over the run's limit fails, and says which limit.
    let short = RunOptions {
        max_clip_s: 1.0,
        ..options()
    };
    let m = write(
        dir.path(),
        "long.csv",
        &format!("audio,output\n{},long\n", speech_fixture().display()),
    );
    let manifest = Manifest::read(&m, &[TXT]).unwrap();
    let plan = batch::plan(&manifest, &dir.path().join("out2"), Shard::ALL).unwrap();
    let (summary, _) = batch::run(&plan, &short, &engines, &|_| {}).unwrap();
    assert!(
        summary.failed[0].reason.contains("limit of 1 s"),
        "{:?}",
        summary.failed
    );
}

/// A shard's summary as `batch --shard I/N` writes it, with the given counts.
fn shard_summary(index: usize, count: usize, done: usize) -> Summary {
    Summary {
        manifest: "m.csv".into(),
        out_dir: "out".into(),
        shard: Shard { index, count },
        manifest_items: 10,
        items: done,
        skipped: 0,
        done,
        failed: Vec::new(),
        audio_hours: 0.5,
        wall_s: 10.0 + index as f64,
        jobs: 2,
        audio_hours_per_hour: 0.0,
        items_per_s: 0.0,
        stale_files_removed: 0,
        warnings: Vec::new(),
    }
}

fn write_summary(dir: &Path, name: &str, s: &Summary) {
    std::fs::write(dir.join(name), serde_json::to_string(s).unwrap()).unwrap();
}

#[test]
fn shard_summaries_join_only_when_they_are_one_whole_run() {
    let dir = tempfile::tempdir().unwrap();
    write_summary(
        dir.path(),
        "batch-summary-0-of-2.json",
        &shard_summary(0, 2, 6),
    );
    write_summary(
        dir.path(),
        "batch-summary-1-of-2.json",
        &shard_summary(1, 2, 4),
    );
    let all = Summary::merge_shards(dir.path()).unwrap();
    assert_eq!((all.items, all.done, all.jobs), (10, 10, 4));
    assert_eq!(all.shard, Shard::ALL);
    // Shards run side by side: the run took as long as its longest shard; 1 h of speech in 11 s.
    assert_eq!(all.wall_s, 11.0);
    assert!((all.audio_hours_per_hour - 3600.0 / 11.0).abs() < 1e-9);
    assert!((all.items_per_s - 10.0 / 11.0).abs() < 1e-12);

    // A summary of another split of the manifest in the same folder.
    write_summary(
        dir.path(),
        "batch-summary-0-of-3.json",
        &shard_summary(0, 3, 4),
    );
    let mixed = Summary::merge_shards(dir.path()).unwrap_err();
    assert!(mixed.to_string().contains("split 2 and 3 ways"), "{mixed}");
    std::fs::remove_file(dir.path().join("batch-summary-0-of-3.json")).unwrap();

    // A file whose name and content disagree is refused, not counted as the shard it names.
    write_summary(
        dir.path(),
        "batch-summary-1-of-2.json",
        &shard_summary(0, 2, 4),
    );
    let lying = Summary::merge_shards(dir.path()).unwrap_err();
    assert!(
        lying.to_string().contains("holds the summary of shard 0/2"),
        "{lying}"
    );

    let empty = tempfile::tempdir().unwrap();
    let none = Summary::merge_shards(empty.path()).unwrap_err();
    assert!(none.to_string().contains("no shard summaries"), "{none}");
}
