#!/usr/bin/env python3
"""Write the lip-sync fixtures that crates/emoface-train/tests/lipsync.rs checks the Rust measure against.

Everything here is this project's own synthetic data, seeded, so that a rerun writes the same files:
no audio or curve of anyone else's is copied in (the real-speech dev set stays in ../shared/realdata).
Into crates/emoface-train/tests/fixtures/lipsync/, a performance manifest in the dev set's layout
(MANIFEST.csv) with two sets of one clip each:

- artist/sentence_de: the project's espeak-ng German sentence (crates/emoface/tests/fixtures/speech/
  speech_de_16k.wav, 16 kHz, samples unchanged) with synthetic curves in the layout of an artist's
  rig export at 30 fps: frame, time, 27 channels of neutral names, most of them still (written 0 or
  -0, as such exports write them); the jaw (`jaw_open`) follows the speech's 150-1200 Hz level, 20 ms
  ahead of it, with slow noise of its own; the rounding is six columns (`lip_pucker_l` ...
  `lip_funnel_dr`) of a few seeded rounding gestures;
- tracked/syllables_44k: a synthetic voiced signal at 44.1 kHz (a 110-130 Hz glottal pulse train
  through three formant resonators: five syllables, each a lip closure then a vowel, between
  silences) with synthetic curves in the layout of a video tracker at 25 fps: frame, time, the 51
  ARKit blendshape names (no TongueOut) and the landmark measures lip_gap, mouth_width and
  lip_gap_norm (which makes score.py count lip closures); the jaw (`JawOpen`) opens with each vowel
  as far as the vowel is open, the rounding (`MouthPucker;MouthFunnel`) with the rounded vowels, and
  the lip gap shuts at each closure;
- pred/<stem>.txt: fixed predictions in the reference text format (60 fps, 174 values a line), seeded
  and not any engine's output: the jaw and the purse and funnel controls follow the synthetic curves
  moved in time (artist 70 ms early, tracked 40 ms late) with noise of their own, every other control
  is 0 (written `0`, which keeps the files small); the tracked prediction holds the rounding controls
  still (a zero-variance signal, which the measure scores 0) and stops 12 frames before the audio
  (the interpolation holds its last value);
- expected.json: what `score.py --pred pred --json expected.json` gives on them (score.py, in
  ../shared/realdata, is the definition of the measure);
- filter.json: scipy's 300-4000 Hz Butterworth band-pass as second-order sections at several rates with
  sosfiltfilt outputs on a seeded test signal, and score.py's envelope (dB level) of both clips at
  their curve times.

Needs numpy, scipy, soundfile and ../shared/realdata/score.py (with ../shared/rig beside it). Run from
anywhere:
    python3 scripts/make_lipsync_fixtures.py [--realdata ../shared/realdata]
"""
import argparse
import csv
import importlib.util
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import soundfile as sf
from scipy.signal import butter, lfilter, sosfiltfilt

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
OUT = os.path.join(ROOT, "crates", "emoface-train", "tests", "fixtures", "lipsync")
SPEECH = os.path.join(ROOT, "crates", "emoface", "tests", "fixtures", "speech", "speech_de_16k.wav")

# Seconds the synthetic prediction's jaw runs ahead of the curves (negative: behind).
LEAD_S = {"artist": 0.07, "tracked": -0.04}
TRACKED_SHORT_FRAMES = 12

# An artist's rig export: the channels in the rig's order (not alphabetical), most of them still.
ARTIST_COLUMNS = [
    "brow_down_l", "brow_down_r", "brow_up_l", "brow_up_r", "lid_close_l", "lid_close_r",
    "cheek_raise_l", "cheek_raise_r", "nose_flare_l", "nose_flare_r", "jaw_open", "jaw_side_l",
    "jaw_side_r", "jaw_forward", "lips_open_sum", "lip_corner_pull_l", "lip_corner_pull_r",
    "lip_stretch_l", "lip_stretch_r", "lip_press", "lip_pucker_l", "lip_pucker_r", "lip_funnel_ul",
    "lip_funnel_ur", "lip_funnel_dl", "lip_funnel_dr", "chin_raise",
]
ARTIST_ROUNDING = ["lip_pucker_l", "lip_pucker_r", "lip_funnel_ul", "lip_funnel_ur", "lip_funnel_dl",
                   "lip_funnel_dr"]
# Apple ARKit's blendshape names as Live Link Face writes them, without TongueOut (which a video
# tracker does not give), then three landmark measures.
ARKIT = [
    "EyeBlinkLeft", "EyeLookDownLeft", "EyeLookInLeft", "EyeLookOutLeft", "EyeLookUpLeft",
    "EyeSquintLeft", "EyeWideLeft", "EyeBlinkRight", "EyeLookDownRight", "EyeLookInRight",
    "EyeLookOutRight", "EyeLookUpRight", "EyeSquintRight", "EyeWideRight", "JawForward", "JawRight",
    "JawLeft", "JawOpen", "MouthClose", "MouthFunnel", "MouthPucker", "MouthRight", "MouthLeft",
    "MouthSmileLeft", "MouthSmileRight", "MouthFrownLeft", "MouthFrownRight", "MouthDimpleLeft",
    "MouthDimpleRight", "MouthStretchLeft", "MouthStretchRight", "MouthRollLower", "MouthRollUpper",
    "MouthShrugLower", "MouthShrugUpper", "MouthPressLeft", "MouthPressRight", "MouthLowerDownLeft",
    "MouthLowerDownRight", "MouthUpperUpLeft", "MouthUpperUpRight", "BrowDownLeft", "BrowDownRight",
    "BrowInnerUp", "BrowOuterUpLeft", "BrowOuterUpRight", "CheekPuff", "CheekSquintLeft",
    "CheekSquintRight", "NoseSneerLeft", "NoseSneerRight",
]
TRACKED_COLUMNS = ARKIT + ["lip_gap", "mouth_width", "lip_gap_norm"]

# The tracked clip's syllables: (lip closure s, vowel s, F1, F2, F3 Hz, jaw opening, rounding).
SYLLABLES = [
    (0.07, 0.17, 700, 1220, 2600, 0.60, 0.05),  # "ba"
    (0.06, 0.15, 300, 870, 2240, 0.18, 0.70),   # "mu"
    (0.08, 0.18, 530, 1840, 2480, 0.40, 0.00),  # "pe"
    (0.06, 0.16, 570, 840, 2410, 0.45, 0.55),   # "bo"
    (0.07, 0.19, 660, 1700, 2400, 0.52, 0.05),  # "ma"
]
TRACKED_RATE = 44100
TRACKED_LEAD_IN_S = 0.2
TRACKED_S = 1.6


def smooth_noise(rng, n, scale, width):
    """Seeded noise with a Gaussian smoothing of `width` samples, RMS about `scale`."""
    k = np.exp(-0.5 * (np.arange(-3 * width, 3 * width + 1) / width) ** 2)
    x = np.convolve(rng.normal(0.0, 1.0, n + len(k)), k / np.sqrt((k ** 2).sum()), "same")
    return scale * x[len(k) // 2:len(k) // 2 + n]


def frame_level(x, sr, times, band):
    """Linear RMS level of `band` (Hz) over +-1/30 s around each time."""
    b = sosfiltfilt(butter(2, band, btype="band", fs=sr, output="sos"), x)
    w = int(sr / 30)
    return np.array([np.sqrt((b[max(0, int(t * sr) - w):int(t * sr) + w] ** 2).mean()) for t in times])


def write_curves(path, columns, times, values):
    """A curve CSV: frame, time (6 significant digits, as the dev set's) and `values[column]` (text)."""
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["frame", "time"] + columns)
        for k, t in enumerate(times):
            w.writerow([k, f"{t:.6g}"] + [values[c][k] for c in columns])


def still(n, text="0"):
    return [text] * n


def artist_clip(rng):
    """The espeak-ng German sentence with curves in an artist's layout at 30 fps."""
    os.makedirs(os.path.join(OUT, "artist"), exist_ok=True)
    audio, sr = sf.read(SPEECH, dtype="int16")
    wav = os.path.join(OUT, "artist", "sentence_de.wav")
    sf.write(wav, audio, sr, subtype="PCM_16")
    x = audio / 32768.0
    n = int(len(x) * 30 // sr)
    times = np.arange(n) / 30.0
    # The jaw opens with the voice's low band, 20 ms before the sound, and rests a little open.
    level = frame_level(x, sr, times + 0.02, [150, 1200])
    jaw = 0.7 * (level / level.max()) ** 0.7 + smooth_noise(rng, n, 0.03, 3)
    jaw = np.clip(jaw, 0.0, 1.0)
    speaking = (level > 0.05 * level.max()).astype(float)
    # A few rounding gestures while speaking, each of them a Gaussian bump.
    gesture = np.zeros(n)
    for at in rng.choice(np.flatnonzero(speaking), 4, replace=False):
        gesture += rng.uniform(0.25, 0.6) * np.exp(-0.5 * ((np.arange(n) - at) / rng.uniform(2.0, 4.0)) ** 2)
    # Still channels are 0, the right side's -0 (as the rig's mirrored channels export them).
    values = {c: still(n, "-0" if c.endswith("_r") else "0") for c in ARTIST_COLUMNS}
    fmt = lambda v: [f"{max(0.0, x):.4f}" for x in v]
    values["jaw_open"] = fmt(jaw)
    values["lips_open_sum"] = fmt(0.8 * jaw + 0.2 * smooth_noise(rng, n, 0.1, 2) + 0.1 * gesture)
    for c, gain in zip(ARTIST_ROUNDING, (1.0, 0.95, 0.6, 0.62, 0.5, 0.52)):
        values[c] = fmt(gain * gesture + smooth_noise(rng, n, 0.02, 2))
    values["lip_press"] = fmt(0.3 * (1.0 - speaking) * smooth_noise(rng, n, 1.0, 4) ** 2)
    values["brow_up_l"] = values["brow_up_r"] = fmt(0.1 + smooth_noise(rng, n, 0.05, 6))
    write_curves(os.path.join(OUT, "artist", "sentence_de.csv"), ARTIST_COLUMNS, times, values)
    return {"audio": "artist/sentence_de.wav", "curves": "artist/sentence_de.csv", "set": "artist",
            "fps": "30.0", "seconds": f"{len(x) / sr:.3f}", "speaker": "espeak-ng de (synthetic, 16 kHz)",
            "language": "de", "kind": "synthetic curves in an artist's layout", "jaw": "jaw_open",
            "rounding": ";".join(ARTIST_ROUNDING),
            "source": "this project: scripts/make_lipsync_fixtures.py from speech_de_16k.wav",
            "license": "this project's", "text": "Guten Morgen, wie geht es dir heute?"}


def resonator(x, f, bw, sr):
    """A two-pole resonator at `f` Hz of bandwidth `bw` Hz, unit gain at 0 Hz."""
    r = np.exp(-np.pi * bw / sr)
    a = [1.0, -2.0 * r * np.cos(2 * np.pi * f / sr), r * r]
    return lfilter([sum(a)], a, x)


def tracked_clip(rng):
    """A synthetic voiced signal at 44.1 kHz with curves in a video tracker's layout at 25 fps."""
    os.makedirs(os.path.join(OUT, "tracked"), exist_ok=True)
    sr, total = TRACKED_RATE, int(TRACKED_S * TRACKED_RATE)
    # Where each syllable's closure and vowel are, and the vowel's amplitude (a raised cosine).
    spans, t = [], TRACKED_LEAD_IN_S
    for closure, vowel, *rest in SYLLABLES:
        spans.append((t, t + closure, t + closure + vowel, *rest))
        t += closure + vowel
    x = np.zeros(total)
    f0 = 130.0 - 20.0 * np.arange(total) / total
    phase = np.cumsum(f0 * (1.0 + 0.01 * rng.normal(0.0, 1.0, total)) / sr)
    pulses = np.diff(np.floor(phase), prepend=0.0)
    source = lfilter([1.0], [1.0, -1.9, 0.9025], pulses)  # a glottal pulse, rolled off
    for start, onset, end, f1, f2, f3, *_ in spans:
        i0, i1, i2 = (int(v * sr) for v in (start, onset, end))
        seg = source[i0:i2].copy()
        for f, bw in ((f1, 80), (f2, 100), (f3, 150)):
            seg = resonator(seg, f, bw, sr) + 0.3 * seg
        amp = np.zeros(i2 - i0)
        amp[:i1 - i0] = 0.03  # a voice bar through the closure
        amp[i1 - i0:] = 0.5 - 0.5 * np.cos(2 * np.pi * np.arange(i2 - i1) / (i2 - i1))
        x[i0:i2] += amp * seg
    x = 0.5 * x / np.abs(x).max() + rng.normal(0.0, 3e-4, total)  # and a quiet room
    wav = os.path.join(OUT, "tracked", "syllables_44k.wav")
    sf.write(wav, np.round(x * 32767).astype(np.int16), sr, subtype="PCM_16")

    n = int(TRACKED_S * 25)
    times = np.arange(n) / 25.0
    fine = np.arange(total) / sr
    jaw_target = np.zeros(total)
    round_target = np.zeros(total)
    shut = np.zeros(total)
    for start, onset, end, _, _, _, opening, rounding in spans:
        # The jaw opens through the vowel and is closing by the next closure; the lips meet in it.
        vowel = (fine >= onset - 0.03) & (fine < end)
        jaw_target[vowel] = opening * np.sin(np.pi * (fine[vowel] - onset + 0.03) / (end - onset + 0.03))
        round_target[(fine >= start) & (fine < end)] = rounding
        shut[(fine >= start + 0.01) & (fine < onset)] = 1.0
    k = np.exp(-0.5 * (np.arange(-3000, 3001) / 900.0) ** 2)
    at_frames = lambda v: np.interp(times, fine, np.convolve(v, k / k.sum(), "same"))
    jaw = np.clip(at_frames(jaw_target) + 0.02 * rng.normal(0.0, 1.0, n), 0.0, 1.0)
    rounding = np.clip(at_frames(round_target), 0.0, 1.0)
    closed = at_frames(shut)
    lip_gap = np.clip(24.0 * jaw * (1.0 - closed) + 0.4 * rng.normal(0.0, 1.0, n), 0.1, None)
    eyes = 88.0 + 0.3 * rng.normal(0.0, 1.0, n)  # the distance between the outer eye corners, px
    values = {}
    for c in ARKIT:
        if c.startswith(("EyeLook", "Brow", "Cheek", "Nose", "EyeSquint")):
            values[c] = np.clip(0.05 + 0.02 * rng.normal(0.0, 1.0, n), 0.0, 1.0)
        else:
            values[c] = np.clip(0.004 * rng.normal(0.0, 1.0, n) + 0.004, 0.0, 1.0)
    values["EyeBlinkLeft"] = values["EyeBlinkRight"] = np.clip(0.1 + 0.03 * rng.normal(0.0, 1.0, n), 0, 1)
    values["JawOpen"] = jaw
    values["MouthClose"] = np.clip(0.3 * closed + 0.01 * rng.normal(0.0, 1.0, n), 0.0, 1.0)
    values["MouthPucker"] = np.clip(0.8 * rounding + 0.03 * rng.normal(0.0, 1.0, n), 0.0, 1.0)
    values["MouthFunnel"] = np.clip(0.4 * rounding * jaw / 0.5 + 0.03 * rng.normal(0.0, 1.0, n), 0.0, 1.0)
    values["MouthPressLeft"] = values["MouthPressRight"] = np.clip(0.4 * closed, 0.0, 1.0)
    values["lip_gap"] = lip_gap
    values["mouth_width"] = 52.0 - 10.0 * rounding + 0.3 * rng.normal(0.0, 1.0, n)
    values["lip_gap_norm"] = lip_gap / eyes
    values = {c: [f"{v:.6f}" for v in vs] for c, vs in values.items()}
    write_curves(os.path.join(OUT, "tracked", "syllables_44k.csv"), TRACKED_COLUMNS, times, values)
    return {"audio": "tracked/syllables_44k.wav", "curves": "tracked/syllables_44k.csv", "set": "tracked",
            "fps": "25.0", "seconds": f"{total / sr:.3f}", "speaker": "synthetic voice (110-130 Hz)",
            "language": "", "kind": "synthetic curves in a video tracker's layout (ARKit names)",
            "jaw": "JawOpen", "rounding": "MouthPucker;MouthFunnel",
            "source": "this project: scripts/make_lipsync_fixtures.py", "license": "this project's",
            "text": ""}


def write_manifest(rows):
    with open(os.path.join(OUT, "MANIFEST.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0].keys()), lineterminator="\n")
        w.writeheader()
        w.writerows(rows)


def write_predictions(rows, names, rng):
    """Seeded synthetic animations at 60 fps, one per clip, in the reference text format."""
    jaw = names.index("CTRL_C_jaw-translateY")
    rounding = [i for i, n in enumerate(names) if "mouth_purse" in n or "mouth_funnel" in n]
    os.makedirs(os.path.join(OUT, "pred"), exist_ok=True)
    for r in rows:
        stem = os.path.splitext(os.path.basename(r["audio"]))[0]
        info = sf.info(os.path.join(OUT, r["audio"]))
        frames = int(info.frames * 60 // info.samplerate)
        curves = list(csv.DictReader(open(os.path.join(OUT, r["curves"]))))
        times = np.array([float(x["time"]) for x in curves])
        gt_jaw = np.array([float(x[r["jaw"]]) for x in curves])
        gt_round = np.array([[float(x[c]) for c in r["rounding"].split(";")] for x in curves]).mean(1)
        grid = np.arange(frames) / 60.0 + LEAD_S[r["set"]]
        pred = np.zeros((frames, len(names)))
        follow = lambda gt: np.interp(grid, times, gt) / max(gt.max(), 1e-9)
        pred[:, jaw] = np.clip(0.8 * follow(gt_jaw) + rng.normal(0.0, 0.08, frames), 0.0, 1.0)
        if r["set"] == "tracked":
            pred[:, rounding] = 0.25
            pred = pred[:frames - TRACKED_SHORT_FRAMES]
        else:
            for c in rounding:
                pred[:, c] = np.clip(0.6 * follow(gt_round) + rng.normal(0.0, 0.1, frames), 0.0, 1.0)
        with open(os.path.join(OUT, "pred", stem + ".txt"), "w") as f:
            for frame in pred:
                f.write(",".join("0" if v == 0 else f"{v:.6f}" for v in frame) + "\n")


def write_filter_fixture(rows, score):
    """scipy's band-pass at several rates, its zero-phase output on a test signal, and the envelopes."""
    rng = np.random.default_rng(3)
    cases = []
    for sr, n in ((16000, 1000), (44100, 1000), (48000, 1000), (22050, 28)):
        sos = butter(4, [300, 4000], btype="band", fs=sr, output="sos")
        t = np.arange(n) / sr
        x = 0.3 * np.sin(2 * np.pi * 440 * t) + 0.2 * np.sin(2 * np.pi * 90 * t) + rng.normal(0.0, 0.1, n)
        cases.append({"rate": sr, "sos": sos.tolist(), "x": x.tolist(), "y": sosfiltfilt(sos, x).tolist()})
    envelopes = {}
    for r in rows:
        stem = os.path.splitext(os.path.basename(r["audio"]))[0]
        times = np.array([float(x["time"]) for x in csv.DictReader(open(os.path.join(OUT, r["curves"])))])
        envelopes[stem] = {"times": times.tolist(), "db": score.envelope(os.path.join(OUT, r["audio"]), times).tolist()}
    with open(os.path.join(OUT, "filter.json"), "w") as f:
        json.dump({"band_hz": [300, 4000], "order": 4, "cases": cases, "envelopes": envelopes}, f)
        f.write("\n")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--realdata", default=os.environ.get("EMOFACE_REALDATA")
                   or os.path.join(ROOT, "..", "shared", "realdata"),
                   help="the folder of score.py (default $EMOFACE_REALDATA or ../shared/realdata)")
    o = p.parse_args()
    score_py = os.path.join(o.realdata, "score.py")
    if not os.path.isfile(score_py):
        sys.exit(f"{score_py} is not here: it defines the measure; give --realdata")
    spec = importlib.util.spec_from_file_location("score", score_py)
    score = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(score)

    for sub in ("artist", "tracked", "pred"):
        shutil.rmtree(os.path.join(OUT, sub), ignore_errors=True)
    rows = [artist_clip(np.random.default_rng(11)), tracked_clip(np.random.default_rng(12))]
    write_manifest(rows)
    write_predictions(rows, score.NAMES, np.random.default_rng(17))
    write_filter_fixture(rows, score)
    subprocess.run([sys.executable, score_py, OUT, "--pred", os.path.join(OUT, "pred"),
                    "--json", os.path.join(OUT, "expected.json")], check=True)


if __name__ == "__main__":
    main()
