#!/usr/bin/env python3
"""Fit the weights-free engine's articulation model on real performances.

    scripts/train_acoustic_model.py DATA_DIR [--inputs-bin EXAMPLE] [--out MODEL.json] [--grid-weight W]
                                    [--noise-db 30,20] [--reverb-s 0.3,0.7] [--copy-weight 0.25]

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

Degraded copies: each clip is also fitted with white noise added at each --noise-db below its
speech level (the RMS of its louder half of samples), and in a room of each reverberation time
--reverb-s (a synthetic diffuse tail, see room_response), each copy's frames weighted --copy-weight.
Fitted on clean speech alone, the readout leaned on the formants so much that noise 20 dB down took
its rounding r on the Mandarin performances from 0.41 to 0.15 (held out); with the noisy copies it
stays near 0.38, for 0.005 of rounding r on clean speech. In a 0.7 s room, jaw r on those
performances was 0.638 (held out) without the reverberant copies and 0.709 with them, at no cost
on clean speech (0.831 -> 0.833).

Held-out figures (written into the model file): each facegood clip predicted by a model fitted on
the other clips (and all of grid), each grid speaker by a model fitted without that speaker (and
without any copy of them), on clean speech, with the loudest noise and in the longest reverberation;
and, across corpora,
grid predicted by a model fitted on facegood alone. They are measured on the raw
readout smoothed like the engine's output (Savitzky-Golay 15/3), with score.py's correlation and
lag search; the engine's own figures come from score.py on the built binary.
Needs numpy and scipy.
"""
import argparse, csv, json, os, subprocess, sys, tempfile

import numpy as np
from scipy.io import wavfile
from scipy.signal import fftconvolve, savgol_filter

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


def speech_level(a):
    """The RMS of the louder half of the samples."""
    return np.sqrt(np.mean(a[loud_half(a)] ** 2))


def loud_half(a):
    return np.abs(a) > np.median(np.abs(a))


def white_noise(a, db, rng):
    """`a` with white noise `db` below its speech level."""
    return a + rng.standard_normal(len(a)) * speech_level(a) * 10 ** (-db / 20)


def reverberant(a, rate, rt60, rng):
    """`a` in a room of reverberation time rt60 (see room_response), at `a`'s speech level (over the
    same samples)."""
    wet = fftconvolve(a, room_response(rate, rt60, rng))[: len(a)]
    return wet * speech_level(a) / np.sqrt(np.mean(wet[loud_half(a)] ** 2))


def room_response(rate, rt60, rng):
    """A room's impulse response: the direct sound, then from 5 ms on Gaussian noise decaying 60 dB
    in rt60 seconds (the statistical model of a diffuse reverberant tail), at a direct-to-reverberant
    ratio of 0 dB."""
    n = int(rate * rt60)
    t = np.arange(n) / rate
    tail = rng.standard_normal(n) * 10 ** (-3 * t / rt60)
    tail[: int(0.005 * rate)] = 0.0
    h = tail / np.sqrt((tail ** 2).sum())
    h[0] = 1.0
    return h


def degraded_copies(clips, noise_db, reverb_s, tmp):
    """Each clip with white noise at each level below its speech level, and in a room of each
    reverberation time, as 16-bit WAVs in tmp: {clip name: {copy: path}}."""
    copies = {}
    for i, c in enumerate(clips):
        rate, a = wavfile.read(c["audio"])
        scale = -float(np.iinfo(a.dtype).min) if np.issubdtype(a.dtype, np.integer) else 1.0
        a = a.astype(np.float64) / scale
        if a.ndim == 2:
            a = a.mean(1)
        out = {}
        for db in noise_db:
            out[noise_name(db)] = white_noise(a, db, np.random.default_rng([i, int(db)]))
        for rt60 in reverb_s:
            out[reverb_name(rt60)] = reverberant(a, rate, rt60, np.random.default_rng([i, int(rt60 * 1000), 1]))
        copies[c["name"]] = {}
        for j, (name, x) in enumerate(out.items()):
            path = os.path.join(tmp, f"{c['name']}_copy{j}.wav")
            wavfile.write(path, rate, np.round(np.clip(x, -1, 1) * 32767).astype(np.int16))
            copies[c["name"]][name] = path
    return copies


def noise_name(db):
    return f"noise {db:g} dB"


def reverb_name(rt60):
    return f"reverb {rt60:g} s"


def load_inputs(clips, example, noise_db, reverb_s):
    tmp = tempfile.mkdtemp()
    layout = os.path.join(tmp, "layout.json")
    json.dump(LAYOUT, open(layout, "w"))
    copies = degraded_copies(clips, noise_db, reverb_s, tmp)
    audio = [c["audio"] for c in clips] + [p for c in clips for p in copies[c["name"]].values()]
    subprocess.run([example, layout, tmp] + audio, check=True)
    silence = np.load(os.path.join(tmp, "_silence.npy")).astype(np.float64)
    read = lambda stem: np.load(os.path.join(tmp, stem + ".npy")).astype(np.float64)
    for c in clips:
        c["x"] = read(c["name"])
        c["x_copies"] = {k: read(os.path.splitext(os.path.basename(p))[0]) for k, p in copies[c["name"]].items()}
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


def fit(train, grid_weight, copy_weight):
    """Ridge readouts on the clips in train and their degraded copies."""
    copies = [(c, c["x"], 1.0) for c in train] + [(c, x, copy_weight) for c in train for x in c["x_copies"].values()]
    X = np.concatenate([x for _, x, _ in copies])
    w = np.concatenate([np.full(len(x), cw * (grid_weight if c["set"] == "grid" else 1.0)) for c, x, cw in copies])
    m, s = X.mean(0), X.std(0) + 1e-6
    Z = np.concatenate([(X - m) / s, np.ones((len(X), 1))], 1)
    A = (Z * w[:, None]).T @ Z + LAMBDA * w.sum() * np.eye(Z.shape[1])
    A[-1, -1] -= LAMBDA * w.sum()  # the intercept is not penalised
    out = {}
    for k in ("jaw", "round"):
        y = np.concatenate([c["z_" + k] for c, _, _ in copies])
        beta = np.linalg.solve(A, (Z * w[:, None]).T @ y)
        out[k] = (beta[:-1] / s, beta[-1] - (beta[:-1] / s) @ m)
    return out


def corr(a, b):
    return float(np.corrcoef(a, b)[0, 1]) if a.std() > 1e-9 and b.std() > 1e-9 else 0.0


def score(c, model, x=None):
    """score.py's figures on the readout (of inputs x, by default the clip's own), smoothed as the
    engine's output is."""
    x = c["x"] if x is None else x
    pred = {k: savgol_filter(x @ w + b, 15, 3, mode="nearest") for k, (w, b) in model.items()}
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


def held_out(clips, grid_weight, copy_weight, shown):
    """Each clip scored by a model that never saw it, nor its speaker when the set has several: on
    the clean clip, and on each of its copies named in shown ({copy: [scores]})."""
    clean, degraded = [], {k: [] for k in shown}
    for c in clips:
        same_speaker = lambda x: x["set"] == c["set"] and (x is c or (c["set"] == "grid" and x["speaker"] == c["speaker"]))
        model = fit([x for x in clips if not same_speaker(x)], grid_weight, copy_weight)
        clean.append(score(c, model))
        for k in shown:
            degraded[k].append(score(c, model, c["x_copies"][k]))
    return clean, degraded


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("data")
    p.add_argument("--inputs-bin", default="target/release/examples/articulation_inputs")
    p.add_argument("--out", default="crates/emoface/src/engine/acoustic/articulation_model.json")
    p.add_argument("--grid-weight", type=float, default=10.0)
    p.add_argument("--noise-db", type=lambda v: [float(x) for x in v.split(",") if x], default=[30.0, 20.0],
                   help="levels below the speech of the noisy copies, dB, comma-separated ('' for none)")
    p.add_argument("--reverb-s", type=lambda v: [float(x) for x in v.split(",") if x], default=[0.3, 0.7],
                   help="reverberation times (RT60, s) of the reverberant copies, comma-separated ('' for none)")
    p.add_argument("--copy-weight", type=float, default=0.25, help="weight of each copy's frames")
    p.add_argument("--layout", type=json.loads, help="input layout as JSON (default: the one above)")
    o = p.parse_args()
    if o.layout:
        LAYOUT.clear()
        LAYOUT.update(o.layout)
    clips = read_clips(o.data)
    silence = load_inputs(clips, o.inputs_bin, o.noise_db, o.reverb_s)
    scale = standardise_targets(clips)
    first = clips[0]["set"]

    # The held-out figures in the loudest noise and the longest reverberation.
    shown = ([noise_name(min(o.noise_db))] if o.noise_db else []) + ([reverb_name(max(o.reverb_s))] if o.reverb_s else [])
    loo, loo_degraded = held_out(clips, o.grid_weight, o.copy_weight, shown)
    fg_model = fit([x for x in clips if x["set"] == first], o.grid_weight, o.copy_weight)
    fg_only = [score(c, fg_model) for c in clips if c["set"] != first]
    for x in loo:
        print(f"held out  {x['set']:9s} {x['clip']:12s} jaw r {x['jaw_r']:.3f}  rounding r {x['rounding_r']:.3f}  lag {x['lag_ms']:+d} ms")
    print("held out, per set:", set_means(loo))
    for k, scores in loo_degraded.items():
        print(f"held out, {k}, per set:", set_means(scores))
    print(f"fitted on {first} alone, per set:", set_means(fg_only))

    model = fit(clips, o.grid_weight, o.copy_weight)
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
        "noise_db": o.noise_db,
        "reverb_s": o.reverb_s,
        "copy_weight": o.copy_weight,
        "ridge_lambda": LAMBDA,
        "readout_gains": {k: round(float(v), 3) for k, v in gains.items()},
        "held_out": {"per_set": set_means(loo), "fitted_on_" + first + "_alone": set_means(fg_only),
                     **{k.replace(" ", "_"): set_means(v) for k, v in loo_degraded.items()}},
        "layout": LAYOUT,
        "readouts": readouts,
    }
    with open(o.out, "w") as f:
        json.dump(doc, f, indent=1)
        f.write("\n")
    print("wrote", o.out)


if __name__ == "__main__":
    sys.exit(main())
