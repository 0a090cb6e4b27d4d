#!/usr/bin/env python3
"""Write the lip-sync fixtures that crates/emoface-train/tests/lipsync.rs checks the Rust measure against.

Into crates/emoface-train/tests/fixtures/lipsync/:
- an excerpt of the dev data in its MANIFEST layout: 20 s cut from one facegood clip (WAV and its curve
  rows, times re-based to the cut) and one grid clip whole, with the facegood licence and a NOTICE;
- pred/<stem>.txt: fixed predictions in the reference text format (60 fps, 174 values a line), a seeded
  synthetic animation that does not depend on any engine: the jaw and the purse and funnel controls
  follow the real curves moved in time (facegood 70 ms early, grid 40 ms late) with noise of their own,
  every other control is 0 (written `0`, which keeps the files small); the grid prediction holds the rounding controls still (a zero-variance signal, which the
  measure scores 0) and stops 12 frames before the audio (the interpolation holds its last value);
- expected.json: what `score.py --pred pred --json expected.json` gives on them (the definition);
- filter.json: scipy's 300-4000 Hz Butterworth band-pass as second-order sections at several rates with
  sosfiltfilt outputs, and score.py's envelope (dB level) of both clips at their curve times.

Needs numpy, scipy, soundfile and the dev data. Run from the repository root:
    python3 scripts/make_lipsync_fixtures.py [--data ../shared/realdata]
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
from scipy.signal import butter, sosfiltfilt

ROOT = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..")
OUT = os.path.join(ROOT, "crates", "emoface-train", "tests", "fixtures", "lipsync")

FACEGOOD = "1114_2_01"
CUT_S = (30.0, 50.0)
GRID = "bbaf2n"
# Seconds the synthetic jaw runs ahead of the real one (negative: behind).
LEAD_S = {"facegood": 0.07, "grid": -0.04}
GRID_SHORT_FRAMES = 12


def manifest_rows(data):
    return {os.path.splitext(os.path.basename(r["audio"]))[0]: r
            for r in csv.DictReader(open(os.path.join(data, "MANIFEST.csv")))}


def write_excerpt(data, rows):
    """The cut facegood clip and the whole grid clip, with a MANIFEST.csv row each."""
    os.makedirs(os.path.join(OUT, "facegood"), exist_ok=True)
    os.makedirs(os.path.join(OUT, "grid"), exist_ok=True)
    out_rows = []

    r = dict(rows[FACEGOOD])
    audio, sr = sf.read(os.path.join(data, r["audio"]), dtype="int16")
    start, end = (int(round(t * sr)) for t in CUT_S)
    stem = f"{FACEGOOD}_{int(CUT_S[0])}s"
    sf.write(os.path.join(OUT, "facegood", stem + ".wav"), audio[start:end], sr, subtype="PCM_16")
    with open(os.path.join(data, r["curves"])) as f:
        reader = csv.reader(f)
        header = next(reader)
        frame_col, time_col = header.index("frame"), header.index("time")
        cut = [row for row in reader if CUT_S[0] <= float(row[time_col]) < CUT_S[1]]
    first = int(cut[0][frame_col])
    with open(os.path.join(OUT, "facegood", stem + ".csv"), "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(header)
        for row in cut:
            row = list(row)
            row[frame_col] = str(int(row[frame_col]) - first)
            row[time_col] = f"{float(row[time_col]) - CUT_S[0]:.6g}"
            w.writerow(row)
    r.update(audio=f"facegood/{stem}.wav", curves=f"facegood/{stem}.csv", seconds=f"{(end - start) / sr:.3f}",
             source=f"{r['source']}, {FACEGOOD} from {CUT_S[0]:g} s to {CUT_S[1]:g} s")
    out_rows.append(r)

    r = dict(rows[GRID])
    for key in ("audio", "curves"):
        shutil.copyfile(os.path.join(data, r[key]), os.path.join(OUT, r[key]))
    out_rows.append(r)

    shutil.copyfile(os.path.join(data, "facegood", "LICENSE"), os.path.join(OUT, "facegood", "LICENSE"))
    with open(os.path.join(OUT, "MANIFEST.csv"), "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[GRID].keys()), lineterminator="\n")
        w.writeheader()
        w.writerows(out_rows)
    return out_rows


def write_predictions(rows, names):
    """Seeded synthetic animations at 60 fps, one per clip, in the reference text format."""
    jaw = names.index("CTRL_C_jaw-translateY")
    rounding = [i for i, n in enumerate(names) if "mouth_purse" in n or "mouth_funnel" in n]
    rng = np.random.default_rng(17)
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
        if r["set"] == "grid":
            pred[:, rounding] = 0.25
            pred = pred[:frames - GRID_SHORT_FRAMES]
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
    for sr, n in ((16000, 2000), (44100, 2000), (48000, 2000), (22050, 28)):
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
    p.add_argument("--data", default=os.path.join(ROOT, "..", "shared", "realdata"))
    o = p.parse_args()
    score_py = os.path.join(o.data, "score.py")
    spec = importlib.util.spec_from_file_location("score", score_py)
    score = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(score)

    rows = write_excerpt(o.data, manifest_rows(o.data))
    write_predictions(rows, score.NAMES)
    write_filter_fixture(rows, score)
    subprocess.run([sys.executable, score_py, OUT, "--pred", os.path.join(OUT, "pred"),
                    "--json", os.path.join(OUT, "expected.json")], check=True)


if __name__ == "__main__":
    main()
