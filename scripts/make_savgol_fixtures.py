#!/usr/bin/env python3
"""Write the Savitzky-Golay fixtures that crates/emoface/tests/post.rs compares the Rust filter against.

Each input is float32 (what an Animation holds), written so that it parses back to the same float32.
scipy filters float32 in float32, so it is given the inputs as float64: the outputs are the exact filter
of the stored inputs, which the Rust filter (f64 inside) must match to 1e-6.

Run from the repository root: python3 scripts/make_savgol_fixtures.py
"""
import json
import os
from fractions import Fraction

import numpy as np
import scipy
from scipy.signal import savgol_coeffs, savgol_filter

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "emoface", "tests", "fixtures", "savgol")
# The spec's setting plus one narrower and one wider filter.
SETTINGS = [(15, 3), (9, 2), (31, 4)]


def f32_text(v):
    # Shortest text that reads back as this float32.
    return np.format_float_positional(np.float32(v), unique=True, trim="-")


def exact_coefficients(window, order):
    """Savitzky-Golay weights in exact rational arithmetic, rounded once to float64.

    scipy's least squares on raw powers loses digits on wide windows (about 2e-9 at 61/6); these are the
    values a filter should reach. The weights are e0^T (A A^T)^-1 A for the Vandermonde matrix A.
    """
    half = window // 2
    xs = range(-half, half + 1)
    n = order + 1
    # Augmented normal equations (A A^T | e0), solved by Gauss-Jordan elimination on fractions.
    rows = [[Fraction(sum(x ** (i + j) for x in xs)) for j in range(n)] + [Fraction(int(i == 0))]
            for i in range(n)]
    for c in range(n):
        pivot = next(r for r in range(c, n) if rows[r][c] != 0)
        rows[c], rows[pivot] = rows[pivot], rows[c]
        for r in range(n):
            if r != c and rows[r][c] != 0:
                f = rows[r][c] / rows[c][c]
                rows[r] = [a - f * b for a, b in zip(rows[r], rows[c])]
    z = [rows[i][n] / rows[i][i] for i in range(n)]
    return [float(sum(z[k] * Fraction(x) ** k for k in range(n))) for x in xs]


def write(name, description, signal, settings, output_digits=None):
    signal = np.asarray(signal, dtype=np.float32)
    if signal.ndim == 1:
        signal = signal[:, None]
    frames, channels = signal.shape
    outputs = []
    for window, order in settings:
        y = savgol_filter(signal.astype(np.float64), window, order, axis=0, mode="nearest")
        values = [float(v) for v in y.ravel()]
        if output_digits is not None:
            # Rounding far below the 1e-6 tolerance keeps the large fixture small.
            values = [round(v, output_digits) for v in values]
        outputs.append({"window": window, "order": order, "output": values})
    doc = {
        "description": description,
        "generator": f"scipy {scipy.__version__}, numpy {np.__version__}",
        "frames": frames,
        "channels": channels,
        "input": "INPUT",
        "outputs": outputs,
    }
    text = json.dumps(doc, separators=(",", ":"))
    # json.dumps would write float32 values at float64 length; splice in the short form.
    inputs = "[" + ",".join(f32_text(v) for v in signal.ravel()) + "]"
    text = text.replace('"INPUT"', inputs)
    with open(os.path.join(OUT, name + ".json"), "w") as f:
        f.write(text + "\n")


def main():
    os.makedirs(OUT, exist_ok=True)
    rng = np.random.default_rng(20241214)

    write("random_walk", "random walk, 240 frames, steps N(0, 0.05)",
          np.cumsum(rng.normal(0.0, 0.05, 240)), SETTINGS)
    step = np.zeros(80)
    step[40:] = 1.0
    write("step", "step from 0 to 1 at frame 40 of 80", step, SETTINGS)
    impulse = np.zeros(61)
    impulse[30] = 1.0
    impulse[58] = -0.5  # near the end, so the edge padding shows
    write("impulse", "impulses at frames 30 (1.0) and 58 (-0.5) of 61", impulse, SETTINGS)
    t = np.arange(200)
    write("noisy_sine", "sin(2 pi t / 50) + N(0, 0.1), 200 frames",
          np.sin(2 * np.pi * t / 50) + rng.normal(0.0, 0.1, 200), SETTINGS)
    write("short", "10 frames, shorter than the window", rng.uniform(-1.0, 1.0, 10), SETTINGS)
    write("single", "one frame", [0.375], SETTINGS)

    # A face-board-like clip: every channel a smooth random curve plus noise, values mostly in [-1, 1].
    frames, channels = 72, 174
    base = np.cumsum(rng.normal(0.0, 0.04, (frames, channels)), axis=0) + rng.uniform(-0.5, 0.5, channels)
    noisy = np.round(base + rng.normal(0.0, 0.02, (frames, channels)), 3)
    write("clip_174", f"{frames} x {channels} animation-like clip, values rounded to 3 decimals",
          noisy, [(15, 3)], output_digits=8)

    coefficients = [
        {
            "window": w,
            "order": o,
            "scipy": [float(c) for c in savgol_coeffs(w, o)],
            "exact": exact_coefficients(w, o),
        }
        for w, o in SETTINGS + [(1, 0), (5, 4), (61, 6)]
    ]
    with open(os.path.join(OUT, "coefficients.json"), "w") as f:
        json.dump({"generator": f"scipy {scipy.__version__}", "coefficients": coefficients}, f)
        f.write("\n")

    total = sum(os.path.getsize(os.path.join(OUT, n)) for n in os.listdir(OUT))
    print(f"wrote {len(os.listdir(OUT))} files, {total} bytes")


if __name__ == "__main__":
    main()
