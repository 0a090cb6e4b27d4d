#!/usr/bin/env python3
"""Fit the weights-free engine's articulation model on real performances.

    scripts/train_acoustic_model.py DATA_DIR [--inputs-bin EXAMPLE] [--out MODEL.json] [--grid-weight W]

DATA_DIR holds MANIFEST.csv in the layout of ../shared/realdata (audio, curves, set, fps, jaw,
rounding). The inputs of every 60 fps frame come from the engine itself: the example
`articulation_inputs` (cargo build --release -p emoface --example articulation_inputs) writes them
for the layout below, through the same code the engine runs, so fitting and inference cannot
disagree on a feature.

Targets: each clip's jaw column and the mean of its rounding columns, interpolated to the 60 fps
frames and standardised per set (so that an artist's rig and a video tracker's blendshapes weigh
alike); the readout maps back to the first set's scale, 1 = its 99th percentile. Ridge regression
on standardised inputs, frames of the smaller set weighted up (--grid-weight) so that both kinds of
performance count.

Held-out figures (written into the model file): each facegood clip predicted by a model fitted on
the other clips (and all of grid), each grid speaker by a model fitted without that speaker, and,
across corpora, grid predicted by a model fitted on facegood alone. They are measured on the raw
readout smoothed like the engine's output (Savitzky-Golay 15/3), with score.py's correlation and
lag search; the engine's own figures come from score.py on the built binary.
Needs numpy and scipy.
"""
import argparse, csv, json, os, subprocess, sys, tempfile

import numpy as np
from scipy.signal import savgol_filter

# Cues of the frames from 150 ms before to 100 ms after, and whether speech was heard in the 100 ms
# after and in four spans reaching 500 ms back. Reaching 250 ms ahead instead gave the same held-out
# figures for 150 ms more latency; 50 ms ahead lost 0.006 (facegood) and 0.02 (grid) of jaw r.
LAYOUT = {"offsets": list(range(-9, 7)), "activity_spans": [[1, 6], [-6, -1], [-15, -7], [-30, -16]]}
LAMBDA = 0.01  # ridge penalty per unit of weighted frames, on standardised inputs
MAX_GAIN = 1.5  # most a readout is scaled up to undo least squares' shrinkage


def read_clips(data):
    clips = []
    for r in csv.DictReader(open(os.path.join(data, "MANIFEST.csv"))):
        rows = list(csv.DictReader(open(os.path.join(data, r["curves"]))))
        clips.append({
            "name": os.path.splitext(os.path.basename(r["audio"]))[0],
            "audio": os.path.join(data, r["audio"]),
            "set": r["set"],
            "speaker": r["speaker"],
            "times": np.array([float(x["time"]) for x in rows]),
            "jaw": np.array([float(x[r["jaw"]]) for x in rows]),
            "round": np.array([[float(x[c]) for c in r["rounding"].split(";")] for x in rows]).mean(1),
        })
    return clips


def load_inputs(clips, example):
    tmp = tempfile.mkdtemp()
    layout = os.path.join(tmp, "layout.json")
    json.dump(LAYOUT, open(layout, "w"))
    subprocess.run([example, layout, tmp] + [c["audio"] for c in clips], check=True)
    silence = np.load(os.path.join(tmp, "_silence.npy")).astype(np.float64)
    for c in clips:
        c["x"] = np.load(os.path.join(tmp, c["name"] + ".npy")).astype(np.float64)
        grid = np.arange(len(c["x"])) / 60.0
        c["y_jaw"] = np.interp(grid, c["times"], c["jaw"])
        c["y_round"] = np.interp(grid, c["times"], c["round"])
    return silence[len(silence) // 2]


def standardise_targets(clips):
    scale = {}
    for s in dict.fromkeys(c["set"] for c in clips):
        for k in ("jaw", "round"):
            v = np.concatenate([c["y_" + k] for c in clips if c["set"] == s])
            scale[s, k] = (v.mean(), v.std(), np.percentile(v, 99))
    for c in clips:
        for k in ("jaw", "round"):
            mu, sd, _ = scale[c["set"], k]
            c["z_" + k] = (c["y_" + k] - mu) / sd
    return scale


def fit(train, grid_weight):
    X = np.concatenate([c["x"] for c in train])
    w = np.concatenate([np.full(len(c["x"]), grid_weight if c["set"] == "grid" else 1.0) for c in train])
    m, s = X.mean(0), X.std(0) + 1e-6
    Z = np.concatenate([(X - m) / s, np.ones((len(X), 1))], 1)
    A = (Z * w[:, None]).T @ Z + LAMBDA * w.sum() * np.eye(Z.shape[1])
    A[-1, -1] -= LAMBDA * w.sum()  # the intercept is not penalised
    out = {}
    for k in ("jaw", "round"):
        y = np.concatenate([c["z_" + k] for c in train])
        beta = np.linalg.solve(A, (Z * w[:, None]).T @ y)
        out[k] = (beta[:-1] / s, beta[-1] - (beta[:-1] / s) @ m)
    return out


def corr(a, b):
    return float(np.corrcoef(a, b)[0, 1]) if a.std() > 1e-9 and b.std() > 1e-9 else 0.0


def score(c, model):
    """score.py's figures on the readout, smoothed as the engine's output is."""
    pred = {k: savgol_filter(c["x"] @ w + b, 15, 3, mode="nearest") for k, (w, b) in model.items()}
    grid = np.arange(len(c["x"])) / 60.0
    at = lambda v, shift=0.0: np.interp(c["times"] - shift, grid, v)
    lags = list(range(-200, 201, 10))
    lag_r = [corr(at(pred["jaw"], l / 1000), c["jaw"]) for l in lags]
    return {"clip": c["name"], "set": c["set"], "frames": len(c["times"]),
            "jaw_r": corr(at(pred["jaw"]), c["jaw"]), "rounding_r": corr(at(pred["round"]), c["round"]),
            "lag_ms": lags[int(np.argmax(lag_r))]}


def set_means(scores):
    out = {}
    for s in dict.fromkeys(x["set"] for x in scores):
        cs = [x for x in scores if x["set"] == s]
        w = np.array([x["frames"] for x in cs], float)
        out[s] = {k: round(float(np.average([x[k] for x in cs], weights=w)), 3)
                  for k in ("jaw_r", "rounding_r", "lag_ms")}
    return out


def held_out(clips, grid_weight):
    """Each clip scored by a model that never saw it, nor its speaker when the set has several."""
    scores = []
    for c in clips:
        same_speaker = lambda x: x["set"] == c["set"] and (x is c or (c["set"] == "grid" and x["speaker"] == c["speaker"]))
        scores.append(score(c, fit([x for x in clips if not same_speaker(x)], grid_weight)))
    return scores


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("data")
    p.add_argument("--inputs-bin", default="target/release/examples/articulation_inputs")
    p.add_argument("--out", default="crates/emoface/src/engine/acoustic/articulation_model.json")
    p.add_argument("--grid-weight", type=float, default=10.0)
    p.add_argument("--layout", type=json.loads, help="input layout as JSON (default: the one above)")
    o = p.parse_args()
    if o.layout:
        LAYOUT.clear()
        LAYOUT.update(o.layout)
    clips = read_clips(o.data)
    silence = load_inputs(clips, o.inputs_bin)
    scale = standardise_targets(clips)
    first = clips[0]["set"]

    loo = held_out(clips, o.grid_weight)
    fg_only = [score(c, fit([x for x in clips if x["set"] == first], o.grid_weight)) for c in clips if c["set"] != first]
    for x in loo:
        print(f"held out  {x['set']:9s} {x['clip']:12s} jaw r {x['jaw_r']:.3f}  rounding r {x['rounding_r']:.3f}  lag {x['lag_ms']:+d} ms")
    print("held out, per set:", set_means(loo))
    print(f"fitted on {first} alone, per set:", set_means(fg_only))

    model = fit(clips, o.grid_weight)
    readouts = {}
    gains = {}
    for k, name in (("jaw", "open"), ("round", "round")):
        mu, sd, p99 = scale[first, k]
        w, b = model[k]
        # Least squares shrinks the predictions toward the mean (by r); a face that only ever opens
        # 80% as wide as a real one reads as mumbling. Scale so that the readout's 99th percentile on
        # the first set matches the performances' (a gain, so a closed mouth stays closed), but at most
        # MAX_GAIN: a weak readout (rounding) would otherwise purse the lips through every syllable.
        pred = np.concatenate([mu + sd * (c["x"] @ w + b) for c in clips if c["set"] == first])
        gains[name] = gain = min(MAX_GAIN, p99 / np.percentile(pred, 99))
        weights = gain * w * sd / p99
        bias = gain * (mu + sd * b) / p99
        # Digital silence is a shut mouth, exactly: the performances' rest is 0 (a hair below, so that
        # the engine's f32 sums cannot round it up).
        bias = -(weights @ silence) - 1e-4
        readouts[name] = {"weights": [float(v) for v in weights], "bias": float(bias)}
    doc = {
        "about": "Linear readout of the weights-free engine (jaw opening, lip rounding) from its cues; "
                 "written by scripts/train_acoustic_model.py, do not edit by hand.",
        "trained_on": sorted({f"{c['set']}: {c['speaker']}" for c in clips}),
        "frames": int(sum(len(c["x"]) for c in clips)),
        "grid_weight": o.grid_weight,
        "ridge_lambda": LAMBDA,
        "readout_gains": {k: round(float(v), 3) for k, v in gains.items()},
        "held_out": {"per_set": set_means(loo), "fitted_on_" + first + "_alone": set_means(fg_only)},
        "layout": LAYOUT,
        "readouts": readouts,
    }
    with open(o.out, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    print("wrote", o.out)


if __name__ == "__main__":
    sys.exit(main())
