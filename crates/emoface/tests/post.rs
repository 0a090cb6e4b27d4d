//! Post-processing: Savitzky-Golay against scipy fixtures, blink and gaze controllers, settings files.

use std::path::PathBuf;

use emoface::post::{
    self, BlinkSettings, GazeSettings, PostError, PostSettings, SavgolSettings, blink, gaze,
};
use emoface::{Animation, CONTROL_COUNT, Rig};
use serde::Deserialize;

// ---------------------------------------------------------------------------------------------------
// Savitzky-Golay vs scipy (fixtures from scripts/make_savgol_fixtures.py)

#[derive(Deserialize)]
struct Fixture {
    frames: usize,
    channels: usize,
    input: Vec<f32>,
    outputs: Vec<FixtureOutput>,
}

#[derive(Deserialize)]
struct FixtureOutput {
    window: usize,
    order: usize,
    output: Vec<f64>,
}

#[derive(Deserialize)]
struct CoefficientFile {
    coefficients: Vec<Coefficients>,
}

#[derive(Deserialize)]
struct Coefficients {
    window: usize,
    order: usize,
    /// `scipy.signal.savgol_coeffs`.
    scipy: Vec<f64>,
    /// The same weights in exact rational arithmetic, rounded to f64.
    exact: Vec<f64>,
}

const TOLERANCE: f64 = 1e-6;

fn fixture_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/savgol")
        .join(name)
}

fn read_fixture<T: serde::de::DeserializeOwned>(name: &str) -> T {
    let path = fixture_path(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("reading {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("parsing {}: {e}", path.display()))
}

fn max_abs_error(got: &[f32], want: &[f64]) -> f64 {
    assert_eq!(got.len(), want.len(), "length");
    got.iter()
        .zip(want)
        .map(|(&g, &w)| (f64::from(g) - w).abs())
        .fold(0.0, f64::max)
}

#[test]
fn coefficients_match_scipy_and_the_exact_weights() {
    let file: CoefficientFile = read_fixture("coefficients.json");
    assert!(file.coefficients.len() >= 4);
    let max_diff = |a: &[f64], b: &[f64]| {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max)
    };
    for c in &file.coefficients {
        let got = post::savgol_coefficients(c.window, c.order);
        let exact = max_diff(&got, &c.exact);
        let scipy = max_diff(&got, &c.scipy);
        eprintln!(
            "coefficients {}/{}: max error {exact:.3e} vs exact, {scipy:.3e} vs scipy",
            c.window, c.order
        );
        assert!(exact < 1e-14, "{}/{}: {exact}", c.window, c.order);
        // scipy's own rounding grows with the window (2e-9 at 61/6).
        assert!(scipy < 1e-8, "{}/{}: {scipy}", c.window, c.order);
        let sum: f64 = got.iter().sum();
        assert!((sum - 1.0).abs() < 1e-13, "weights sum to 1, got {sum}");
    }
}

#[test]
fn one_dimensional_signals_match_scipy() {
    let names = [
        "random_walk",
        "step",
        "impulse",
        "noisy_sine",
        "short",
        "single",
    ];
    let mut overall: f64 = 0.0;
    for name in names {
        let f: Fixture = read_fixture(&format!("{name}.json"));
        assert_eq!(f.channels, 1);
        assert_eq!(f.input.len(), f.frames);
        assert_eq!(f.outputs.len(), 3, "{name}: three settings");
        for out in &f.outputs {
            let got = post::savgol_filter(&f.input, out.window, out.order);
            let err = max_abs_error(&got, &out.output);
            eprintln!(
                "{name} ({} frames) {}/{}: max error {err:.3e}",
                f.frames, out.window, out.order
            );
            assert!(
                err < TOLERANCE,
                "{name} {}/{}: {err}",
                out.window,
                out.order
            );
            overall = overall.max(err);
        }
    }
    eprintln!("1-D max error over all fixtures: {overall:.3e}");
}

#[test]
fn windows_longer_than_the_clip_are_filtered_like_scipy() {
    // The fixtures cover 10 and 1 frames against windows 15 and 31; check they really are shorter.
    for name in ["short", "single"] {
        let f: Fixture = read_fixture(&format!("{name}.json"));
        assert!(f.outputs.iter().any(|o| o.window > f.frames));
    }
    // An empty signal has nothing to filter.
    assert!(post::savgol_filter(&[], 15, 3).is_empty());
    // A constant stays constant whatever the length.
    for len in [1, 2, 7, 14, 15, 16, 40] {
        let x = vec![0.25f32; len];
        for v in post::savgol_filter(&x, 15, 3) {
            assert!((v - 0.25).abs() < 1e-7);
        }
    }
}

#[test]
fn window_one_is_the_identity() {
    let x = [0.1f32, -0.7, 0.3, 0.9];
    assert_eq!(post::savgol_filter(&x, 1, 0), x);
}

#[test]
fn whole_animation_is_smoothed_per_channel_like_scipy() {
    let f: Fixture = read_fixture("clip_174.json");
    assert_eq!(f.channels, CONTROL_COUNT);
    assert_eq!(f.input.len(), f.frames * f.channels);
    let frames = f
        .input
        .chunks_exact(CONTROL_COUNT)
        .map(|row| <[f32; CONTROL_COUNT]>::try_from(row).expect("174 values a row"))
        .collect();
    let mut anim = Animation::new(60, frames);
    // The smoothing step alone: `apply` also clamps to the rig's ranges, which random data exceeds.
    post::smooth(&mut anim, &SavgolSettings::default()).expect("valid settings");
    let out = &f.outputs[0];
    assert_eq!((out.window, out.order), (15, 3));
    let got: Vec<f32> = anim.frames().iter().flatten().copied().collect();
    let err = max_abs_error(&got, &out.output);
    eprintln!(
        "{} x {} clip 15/3: max error {err:.3e}",
        f.frames, f.channels
    );
    assert!(err < TOLERANCE, "{err}");
}

// ---------------------------------------------------------------------------------------------------
// Helpers for blink and gaze

fn only_blink(blink: BlinkSettings, seed: u64) -> PostSettings {
    PostSettings {
        smooth: None,
        blink: Some(blink),
        gaze: None,
        seed,
    }
}

fn only_gaze(gaze: GazeSettings, seed: u64) -> PostSettings {
    PostSettings {
        smooth: None,
        blink: None,
        gaze: Some(gaze),
        seed,
    }
}

fn blink_columns() -> [usize; 2] {
    let rig = Rig::metahuman();
    [
        rig.column(blink::LEFT_BLINK),
        rig.column(blink::RIGHT_BLINK),
    ]
}

fn gaze_columns() -> [usize; 2] {
    let rig = Rig::metahuman();
    [rig.column(gaze::GAZE_X), rig.column(gaze::GAZE_Y)]
}

fn constant(len: usize, value: f32) -> Animation {
    Animation::new(60, vec![[value; CONTROL_COUNT]; len])
}

/// A blink rate that does not vary: sigma far too small to move exp(mu).
fn fixed_rate(mu: f64) -> BlinkSettings {
    BlinkSettings {
        mu,
        sigma: 1e-12,
        ..BlinkSettings::default()
    }
}

#[test]
fn controls_are_the_ones_the_spec_names() {
    assert_eq!(blink_columns(), [36, 105]);
    assert_eq!(gaze_columns(), [0, 1]);
}

// ---------------------------------------------------------------------------------------------------
// Blink

#[test]
fn blink_profile_is_applied_exactly_at_the_drawn_frames() {
    let settings = BlinkSettings::default();
    let len = 3000;
    let value = 0.2f32;
    let schedule = post::blink_schedule(len, 60, &settings, 11).expect("valid");
    assert!(schedule.len() > 10, "a 50 s clip has many blinks");

    let mut anim = constant(len, value);
    post::apply(&mut anim, &only_blink(settings.clone(), 11)).expect("valid");

    let mut expected = vec![value; len];
    for b in &schedule {
        for (j, &k) in settings.profile.iter().enumerate() {
            if b.start + j < len {
                expected[b.start + j] = 1.0 - (1.0 - value) * k;
            }
        }
    }
    let [left, right] = blink_columns();
    for (t, frame) in anim.frames().iter().enumerate() {
        assert_eq!(frame[left], expected[t], "left blink at frame {t}");
        assert_eq!(frame[right], expected[t], "right blink at frame {t}");
        for (c, &v) in frame.iter().enumerate() {
            if c != left && c != right {
                assert_eq!(v, value, "column {c} untouched at frame {t}");
            }
        }
    }
    // Shut on the profile's 0.
    let shut = schedule[0].start + 4;
    assert_eq!(anim.frames()[shut][left], 1.0);
}

#[test]
fn first_blink_comes_after_one_full_gap_and_gaps_are_untouched_frames() {
    let settings = fixed_rate(3.518);
    // Independently: r = exp(3.518) = 33.7 blinks/min, inside [15, 100].
    let gap = (3600.0f64 / 3.518f64.exp()).floor() as usize;
    assert_eq!(gap, 106);
    let schedule = post::blink_schedule(20_000, 60, &settings, 3).expect("valid");
    assert_eq!(schedule[0].start, gap);
    for pair in schedule.windows(2) {
        assert_eq!(pair[1].start - pair[0].start, 13 + gap);
    }
    for b in &schedule {
        assert_eq!(b.gap, gap);
    }
    let expected_count = (20_000 - gap).div_ceil(gap + 13);
    assert_eq!(schedule.len(), expected_count);
}

#[test]
fn blink_rate_is_clamped() {
    // exp(mu) = 5 and 1000 blinks/min: clamped to 15 and 100.
    let slow = post::blink_schedule(10_000, 60, &fixed_rate(5f64.ln()), 0).expect("valid");
    assert!(slow.iter().all(|b| b.gap == 240), "3600 / 15");
    let fast = post::blink_schedule(10_000, 60, &fixed_rate(1000f64.ln()), 0).expect("valid");
    assert!(fast.iter().all(|b| b.gap == 36), "3600 / 100");
    // User clamp.
    let custom = BlinkSettings {
        min_rate: 40.0,
        max_rate: 50.0,
        ..fixed_rate(3.518)
    };
    let s = post::blink_schedule(10_000, 60, &custom, 0).expect("valid");
    assert!(s.iter().all(|b| b.gap == 90), "3600 / 40");
}

#[test]
fn blink_gap_follows_the_frame_rate() {
    let gap_30 = (1800.0f64 / 3.518f64.exp()).floor() as usize;
    let s = post::blink_schedule(5_000, 30, &fixed_rate(3.518), 0).expect("valid");
    assert_eq!(s[0].start, gap_30);
    assert!(s.iter().all(|b| b.gap == gap_30));
}

#[test]
fn gaps_are_floor_of_the_clamped_drawn_rate() {
    let settings = BlinkSettings::default();
    let s = post::blink_schedule(200_000, 60, &settings, 5).expect("valid");
    for b in &s {
        let r = b.drawn_rate.clamp(15.0, 100.0);
        assert_eq!(b.gap, (3600.0 / r).floor() as usize);
    }
}

#[test]
fn drawn_rates_follow_the_log_normal() {
    let settings = BlinkSettings::default();
    // The schedule keeps each rate as drawn, before the clamp; enough frames for thousands of blinks.
    let s = post::blink_schedule(2_000_000, 60, &settings, 2024).expect("valid");
    let n = s.len() as f64;
    assert!(n > 5000.0, "{n} blinks");
    let logs: Vec<f64> = s.iter().map(|b| b.drawn_rate.ln()).collect();
    let mean = logs.iter().sum::<f64>() / n;
    let sd = (logs.iter().map(|l| (l - mean).powi(2)).sum::<f64>() / n).sqrt();
    eprintln!("{n} rates: log mean {mean:.4}, log sd {sd:.4}");
    // Five standard errors.
    assert!((mean - 3.518).abs() < 5.0 * 0.532 / n.sqrt(), "mean {mean}");
    assert!(
        (sd - 0.532).abs() < 5.0 * 0.532 / (2.0 * n).sqrt(),
        "sd {sd}"
    );
}

#[test]
fn blink_past_the_end_is_cut() {
    let settings = fixed_rate(3.518);
    // The first blink starts at 106: a 110-frame clip holds its first 4 frames only.
    let mut anim = constant(110, 0.0);
    post::add_blinks(&mut anim, &settings, 0).expect("valid");
    let [left, _] = blink_columns();
    let col = anim.channel(left);
    assert!(col[..106].iter().all(|&v| v == 0.0));
    for (j, &k) in settings.profile[..4].iter().enumerate() {
        assert_eq!(col[106 + j], 1.0 - k);
    }
    // A clip that ends before the first gap gets no blink.
    assert!(
        post::blink_schedule(106, 60, &settings, 0)
            .expect("valid")
            .is_empty()
    );
}

#[test]
fn blink_schedule_of_a_shorter_clip_is_a_prefix() {
    let s = BlinkSettings::default();
    let long = post::blink_schedule(50_000, 60, &s, 9).expect("valid");
    let short = post::blink_schedule(10_000, 60, &s, 9).expect("valid");
    assert_eq!(&long[..short.len()], &short[..]);
}

#[test]
fn blink_same_seed_same_output_different_seed_different_output() {
    let s = only_blink(BlinkSettings::default(), 42);
    let (mut a, mut b) = (constant(5000, 0.1), constant(5000, 0.1));
    post::apply(&mut a, &s).expect("valid");
    post::apply(&mut b, &s).expect("valid");
    assert_eq!(a, b);
    let mut c = constant(5000, 0.1);
    post::apply(&mut c, &PostSettings { seed: 43, ..s }).expect("valid");
    assert_ne!(a, c);
}

// ---------------------------------------------------------------------------------------------------
// Gaze

fn gaze_track(anim: &Animation) -> Vec<[f32; 2]> {
    let [x, y] = gaze_columns();
    anim.frames().iter().map(|f| [f[x], f[y]]).collect()
}

#[test]
fn gaze_moves_linearly_then_holds_the_new_point() {
    let settings = GazeSettings::default();
    let len = 6000;
    let moves = post::gaze_schedule(len, &settings, 5).expect("valid");
    assert!(moves.len() > 50);

    // The engine's values are replaced, not added to.
    let mut anim = constant(len, 0.7);
    post::apply(&mut anim, &only_gaze(settings.clone(), 5)).expect("valid");
    let track = gaze_track(&anim);

    let mf = settings.move_frames;
    assert!(track[..moves[0].start].iter().all(|p| *p == [0.0, 0.0]));
    for (i, m) in moves.iter().enumerate() {
        let end = moves.get(i + 1).map_or(len, |n| n.start);
        for step in 1..=mf {
            let t = m.start + step - 1;
            if t >= end {
                break;
            }
            let f = step as f64 / mf as f64;
            for (axis, &got) in track[t].iter().enumerate() {
                let want = m.from[axis] + (m.to[axis] - m.from[axis]) * f;
                assert!(
                    (f64::from(got) - want).abs() < 1e-6,
                    "move {i} step {step} axis {axis}"
                );
            }
        }
        // Held exactly until the next move: no snap back to the centre.
        let held = [m.to[0] as f32, m.to[1] as f32];
        for (t, p) in track.iter().enumerate().take(end).skip(m.start + mf - 1) {
            assert_eq!(*p, held, "move {i} held at frame {t}");
        }
        if let Some(next) = moves.get(i + 1) {
            assert_eq!(next.from, m.to, "each move leaves from the held point");
        }
    }
    // Other columns are not touched.
    let [x, y] = gaze_columns();
    for frame in anim.frames() {
        for (c, &v) in frame.iter().enumerate() {
            if c != x && c != y {
                assert_eq!(v, 0.7);
            }
        }
    }
}

#[test]
fn gaze_intervals_and_radii_stay_in_range() {
    let settings = GazeSettings::default();
    let moves = post::gaze_schedule(400_000, &settings, 77).expect("valid");
    assert!(moves.len() > 5000);
    assert_eq!(moves[0].start, moves[0].interval);
    assert_eq!(moves[0].from, [0.0, 0.0]);
    let (mut seen_min, mut seen_max) = (usize::MAX, 0);
    let mut centre = 0usize;
    for pair in moves.windows(2) {
        let (a, b) = (&pair[0], &pair[1]);
        assert_eq!(b.start - a.start, settings.move_frames + b.interval);
    }
    for m in &moves {
        assert!((25..=45).contains(&m.interval), "interval {}", m.interval);
        seen_min = seen_min.min(m.interval);
        seen_max = seen_max.max(m.interval);
        if m.to == [0.0, 0.0] {
            centre += 1;
        } else {
            let r = m.to[0].hypot(m.to[1]);
            assert!((0.1 - 1e-12..=0.2 + 1e-12).contains(&r), "radius {r}");
        }
    }
    assert_eq!(
        (seen_min, seen_max),
        (25, 45),
        "both ends of U{{25..45}} occur"
    );
    let share = centre as f64 / moves.len() as f64;
    eprintln!("{} moves, {:.4} to the centre", moves.len(), share);
    let se = (0.4f64 * 0.6 / moves.len() as f64).sqrt();
    assert!((share - 0.4).abs() < 5.0 * se, "centre share {share}");
}

#[test]
fn gaze_settings_change_the_timing() {
    let settings = GazeSettings {
        min_interval: 10,
        max_interval: 10,
        move_frames: 3,
        centre_probability: 0.0,
        min_radius: 0.3,
        max_radius: 0.3,
    };
    let moves = post::gaze_schedule(1000, &settings, 0).expect("valid");
    for (i, m) in moves.iter().enumerate() {
        assert_eq!(m.start, 10 + i * 13);
        assert!((m.to[0].hypot(m.to[1]) - 0.3).abs() < 1e-12);
    }
    let all_centre = GazeSettings {
        centre_probability: 1.0,
        ..GazeSettings::default()
    };
    let mut anim = constant(2000, 0.5);
    post::add_gaze(&mut anim, &all_centre, 0).expect("valid");
    assert!(gaze_track(&anim).iter().all(|p| *p == [0.0, 0.0]));
}

#[test]
fn gaze_same_seed_same_output_different_seed_different_output() {
    let s = only_gaze(GazeSettings::default(), 42);
    let (mut a, mut b) = (constant(3000, 0.0), constant(3000, 0.0));
    post::apply(&mut a, &s).expect("valid");
    post::apply(&mut b, &s).expect("valid");
    assert_eq!(a, b);
    let mut c = constant(3000, 0.0);
    post::apply(&mut c, &PostSettings { seed: 43, ..s }).expect("valid");
    assert_ne!(a, c);
}

// ---------------------------------------------------------------------------------------------------
// The whole stage

fn noisy_clip(len: usize) -> Animation {
    // Deterministic, varied values without a random generator.
    let frames = (0..len)
        .map(|t| std::array::from_fn(|c| ((t * 31 + c * 17) % 97) as f32 / 97.0 - 0.5))
        .collect();
    Animation::new(60, frames)
}

#[test]
fn blink_and_gaze_streams_are_independent() {
    let len = 4000;
    let all = PostSettings {
        smooth: None,
        seed: 8,
        ..PostSettings::default()
    };
    let mut both = noisy_clip(len);
    post::apply(&mut both, &all).expect("valid");
    let mut blink_only = noisy_clip(len);
    post::apply(
        &mut blink_only,
        &PostSettings {
            gaze: None,
            ..all.clone()
        },
    )
    .expect("valid");
    let mut gaze_only = noisy_clip(len);
    post::apply(
        &mut gaze_only,
        &PostSettings {
            blink: None,
            ..all.clone()
        },
    )
    .expect("valid");
    for c in blink_columns() {
        assert_eq!(both.channel(c), blink_only.channel(c));
    }
    for c in gaze_columns() {
        assert_eq!(both.channel(c), gaze_only.channel(c));
    }
    // Retuning blink leaves gaze alone too.
    let mut retuned = noisy_clip(len);
    let blink = BlinkSettings {
        mu: 4.0,
        ..BlinkSettings::default()
    };
    post::apply(
        &mut retuned,
        &PostSettings {
            blink: Some(blink),
            ..all
        },
    )
    .expect("valid");
    for c in gaze_columns() {
        assert_eq!(both.channel(c), retuned.channel(c));
    }
}

#[test]
fn smoothing_overshoot_is_clamped_to_the_rig() {
    // A step from 0 to the jaw's maximum: the cubic fit overshoots above 1 and below 0 near the edge.
    let rig = emoface::Rig::metahuman();
    let jaw = rig.column("CTRL_C_jaw-translateY");
    let mut frames = vec![[0.0f32; CONTROL_COUNT]; 60];
    for f in &mut frames[30..] {
        f[jaw] = 1.0;
    }
    let mut raw = Animation::new(60, frames.clone());
    post::smooth(&mut raw, &SavgolSettings::default()).expect("valid");
    let curve = raw.channel(jaw);
    assert!(
        curve.iter().any(|&v| v > 1.0) && curve.iter().any(|&v| v < 0.0),
        "the filter overshoots"
    );
    let mut anim = Animation::new(60, frames);
    let settings = PostSettings {
        blink: None,
        gaze: None,
        ..PostSettings::default()
    };
    post::apply(&mut anim, &settings).expect("valid");
    assert!(anim.channel(jaw).iter().all(|&v| (0.0..=1.0).contains(&v)));
}

#[test]
fn apply_runs_smooth_then_blink_then_gaze() {
    let len = 2000;
    let settings = PostSettings {
        seed: 3,
        ..PostSettings::default()
    };
    let mut got = noisy_clip(len);
    post::apply(&mut got, &settings).expect("valid");

    let mut want = noisy_clip(len);
    post::smooth(&mut want, &SavgolSettings::default()).expect("valid");
    want.clamp_to_rig();
    post::add_blinks(&mut want, &BlinkSettings::default(), 3).expect("valid");
    post::add_gaze(&mut want, &GazeSettings::default(), 3).expect("valid");
    assert_eq!(got, want);

    // Smoothing after blinking would have softened the blinks: the order matters.
    let mut wrong = noisy_clip(len);
    post::add_blinks(&mut wrong, &BlinkSettings::default(), 3).expect("valid");
    post::smooth(&mut wrong, &SavgolSettings::default()).expect("valid");
    let [left, _] = blink_columns();
    assert_ne!(got.channel(left), wrong.channel(left));
}

#[test]
fn empty_animation_is_fine() {
    let mut anim = Animation::zeros(0);
    post::apply(&mut anim, &PostSettings::default()).expect("valid");
    assert!(anim.is_empty());
}

// ---------------------------------------------------------------------------------------------------
// Settings

fn write_settings(text: &str) -> tempfile::NamedTempFile {
    let file = tempfile::NamedTempFile::new().expect("temp file");
    std::fs::write(file.path(), text).expect("write settings");
    file
}

#[test]
fn default_settings_are_the_papers() {
    let s = PostSettings::default();
    assert_eq!(
        s.smooth,
        Some(SavgolSettings {
            window: 15,
            order: 3
        })
    );
    let b = s.blink.as_ref().expect("blink on");
    assert_eq!(
        (b.mu, b.sigma, b.min_rate, b.max_rate),
        (3.518, 0.532, 15.0, 100.0)
    );
    assert_eq!(
        b.profile,
        [
            0.95, 0.75, 0.55, 0.3, 0.0, 0.05, 0.15, 0.25, 0.35, 0.45, 0.6, 0.75, 0.9
        ]
    );
    let g = s.gaze.as_ref().expect("gaze on");
    assert_eq!((g.min_interval, g.max_interval, g.move_frames), (25, 45, 5));
    assert_eq!(
        (g.centre_probability, g.min_radius, g.max_radius),
        (0.4, 0.1, 0.2)
    );
    assert_eq!(s.seed, 0);
    s.validate().expect("defaults are valid");
}

#[test]
fn partial_settings_file_keeps_the_other_defaults() {
    let file = write_settings(r#"{"blink": {"mu": 3.2, "sigma": 0.4}}"#);
    let s = PostSettings::from_json_file(file.path()).expect("valid file");
    let want = PostSettings {
        blink: Some(BlinkSettings {
            mu: 3.2,
            sigma: 0.4,
            ..BlinkSettings::default()
        }),
        ..PostSettings::default()
    };
    assert_eq!(s, want);

    let file = write_settings(r#"{"smooth": null, "gaze": {"max_radius": 0.3}, "seed": 9}"#);
    let s = PostSettings::from_json_file(file.path()).expect("valid file");
    assert_eq!(s.smooth, None);
    assert_eq!(s.blink, Some(BlinkSettings::default()));
    assert_eq!(
        s.gaze,
        Some(GazeSettings {
            max_radius: 0.3,
            ..GazeSettings::default()
        })
    );
    assert_eq!(s.seed, 9);

    let file = write_settings("{}");
    assert_eq!(
        PostSettings::from_json_file(file.path()).expect("valid file"),
        PostSettings::default()
    );
}

#[test]
fn settings_round_trip_through_json() {
    let s = PostSettings {
        smooth: Some(SavgolSettings {
            window: 9,
            order: 2,
        }),
        blink: None,
        gaze: Some(GazeSettings {
            centre_probability: 0.25,
            ..GazeSettings::default()
        }),
        seed: u64::MAX,
    };
    let file = write_settings(&s.to_json());
    assert_eq!(PostSettings::from_json_file(file.path()).expect("valid"), s);
    let d = PostSettings::default();
    let file = write_settings(&d.to_json());
    assert_eq!(PostSettings::from_json_file(file.path()).expect("valid"), d);
}

#[test]
fn unreadable_or_malformed_settings_files_name_the_file() {
    let missing = std::env::temp_dir().join("emoface-no-such-settings.json");
    let err = PostSettings::from_json_file(&missing).expect_err("missing file");
    assert!(matches!(err, PostError::ReadSettings { .. }), "{err:?}");
    assert!(
        err.to_string().contains("emoface-no-such-settings.json"),
        "{err}"
    );

    for text in [
        r#"{"blink": {"mu": 3.2,}}"#,
        r#"{"blink": {"mean": 3.2}}"#,
        r#"{"smoth": {"window": 9}}"#,
        r#"{"smooth": {"window": -1}}"#,
        r#"{"gaze": {"min_interval": "soon"}}"#,
    ] {
        let file = write_settings(text);
        let err = PostSettings::from_json_file(file.path()).expect_err(text);
        assert!(
            matches!(err, PostError::ParseSettings { .. }),
            "{text}: {err:?}"
        );
        let msg = err.to_string();
        let name = file
            .path()
            .file_name()
            .and_then(|n| n.to_str())
            .expect("name");
        assert!(msg.contains(name), "{msg}");
        assert!(msg.contains("line 1"), "carries serde's message: {msg}");
    }
}

#[test]
fn invalid_settings_file_is_rejected_on_reading() {
    let file = write_settings(r#"{"smooth": {"window": 14}}"#);
    let err = PostSettings::from_json_file(file.path()).expect_err("even window");
    assert!(
        matches!(err, PostError::EvenWindow { window: 14 }),
        "{err:?}"
    );
}

fn smooth_err(window: usize, order: usize) -> PostError {
    let s = PostSettings {
        smooth: Some(SavgolSettings { window, order }),
        ..PostSettings::default()
    };
    let mut anim = noisy_clip(50);
    let before = anim.clone();
    let err = post::apply(&mut anim, &s).expect_err("invalid");
    assert_eq!(anim, before, "bad settings leave the animation untouched");
    err
}

fn blink_err(b: BlinkSettings) -> PostError {
    only_blink(b, 0).validate().expect_err("invalid")
}

fn gaze_err(g: GazeSettings) -> PostError {
    only_gaze(g, 0).validate().expect_err("invalid")
}

#[test]
fn invalid_settings_are_rejected_with_the_right_error() {
    assert!(matches!(
        smooth_err(14, 3),
        PostError::EvenWindow { window: 14 }
    ));
    assert!(matches!(
        smooth_err(0, 0),
        PostError::EvenWindow { window: 0 }
    ));
    assert!(matches!(
        smooth_err(3, 3),
        PostError::WindowTooSmall {
            window: 3,
            order: 3
        }
    ));
    assert!(matches!(smooth_err(5, 7), PostError::WindowTooSmall { .. }));

    let d = BlinkSettings::default;
    assert!(matches!(
        blink_err(BlinkSettings {
            mu: f64::NAN,
            ..d()
        }),
        PostError::NotFinite {
            name: "blink.mu",
            ..
        }
    ));
    assert!(matches!(
        blink_err(BlinkSettings {
            sigma: f64::INFINITY,
            ..d()
        }),
        PostError::NotFinite {
            name: "blink.sigma",
            ..
        }
    ));
    assert!(matches!(
        blink_err(BlinkSettings { sigma: 0.0, ..d() }),
        PostError::BlinkSigma { .. }
    ));
    assert!(matches!(
        blink_err(BlinkSettings { sigma: -0.5, ..d() }),
        PostError::BlinkSigma { .. }
    ));
    assert!(matches!(
        blink_err(BlinkSettings {
            min_rate: 50.0,
            max_rate: 40.0,
            ..d()
        }),
        PostError::BlinkRates { .. }
    ));
    assert!(matches!(
        blink_err(BlinkSettings {
            min_rate: 0.0,
            ..d()
        }),
        PostError::BlinkRates { .. }
    ));
    assert!(matches!(
        blink_err(BlinkSettings {
            min_rate: -5.0,
            max_rate: -1.0,
            ..d()
        }),
        PostError::BlinkRates { .. }
    ));
    assert!(matches!(
        blink_err(BlinkSettings {
            profile: vec![],
            ..d()
        }),
        PostError::EmptyBlinkProfile
    ));
    assert!(matches!(
        blink_err(BlinkSettings {
            profile: vec![0.5, f32::NAN],
            ..d()
        }),
        PostError::BlinkProfileValue { index: 1, .. }
    ));

    let g = GazeSettings::default;
    assert!(matches!(
        gaze_err(GazeSettings {
            min_interval: 50,
            max_interval: 40,
            ..g()
        }),
        PostError::GazeInterval {
            min_interval: 50,
            max_interval: 40
        }
    ));
    assert!(matches!(
        gaze_err(GazeSettings {
            move_frames: 0,
            ..g()
        }),
        PostError::GazeMoveFrames
    ));
    for p in [-0.1, 1.5, f64::NAN] {
        assert!(matches!(
            gaze_err(GazeSettings {
                centre_probability: p,
                ..g()
            }),
            PostError::Probability {
                name: "gaze.centre_probability",
                ..
            }
        ));
    }
    assert!(matches!(
        gaze_err(GazeSettings {
            min_radius: 0.3,
            max_radius: 0.2,
            ..g()
        }),
        PostError::GazeRadius { .. }
    ));
    assert!(matches!(
        gaze_err(GazeSettings {
            min_radius: -0.1,
            ..g()
        }),
        PostError::GazeRadius { .. }
    ));
    assert!(matches!(
        gaze_err(GazeSettings {
            max_radius: f64::INFINITY,
            ..g()
        }),
        PostError::NotFinite {
            name: "gaze.max_radius",
            ..
        }
    ));

    // The stage functions check their own settings too.
    let mut anim = noisy_clip(10);
    assert!(post::add_blinks(&mut anim, &BlinkSettings { sigma: 0.0, ..d() }, 0).is_err());
    assert!(
        post::add_gaze(
            &mut anim,
            &GazeSettings {
                move_frames: 0,
                ..g()
            },
            0
        )
        .is_err()
    );
    assert!(
        post::smooth(
            &mut anim,
            &SavgolSettings {
                window: 4,
                order: 1
            }
        )
        .is_err()
    );
    assert!(
        post::blink_schedule(
            10,
            60,
            &BlinkSettings {
                profile: vec![],
                ..d()
            },
            0
        )
        .is_err()
    );
    assert!(
        post::gaze_schedule(
            10,
            &GazeSettings {
                min_interval: 9,
                max_interval: 1,
                ..g()
            },
            0
        )
        .is_err()
    );
}

#[test]
fn error_messages_say_what_is_wrong() {
    let msg = smooth_err(14, 3).to_string();
    assert!(msg.contains("odd") && msg.contains("14"), "{msg}");
    let msg = blink_err(BlinkSettings {
        sigma: -1.0,
        ..BlinkSettings::default()
    })
    .to_string();
    assert!(msg.contains("sigma") && msg.contains("-1"), "{msg}");
    let msg = gaze_err(GazeSettings {
        centre_probability: 2.0,
        ..GazeSettings::default()
    })
    .to_string();
    assert!(
        msg.contains("centre_probability") && msg.contains("[0, 1]"),
        "{msg}"
    );
}
