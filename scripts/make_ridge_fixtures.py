#!/usr/bin/env python3
"""Write the fixture that crates/emoface-train/src/acoustic/ridge.rs checks its fit against.

scikit-learn's Ridge on a seeded synthetic problem shaped like a readout fit: correlated inputs of
very different scales (levels in dB, a 0..1 voicing, log formant ratios), two outputs, and rows in
blocks of different weights (a clean recording and its down-weighted copies). The inputs are
standardised by their weighted mean and standard deviation (plus 1e-6), as the Rust does, and
Ridge(alpha = lambda * sum of weights) is fitted with those sample weights; its coefficients are
mapped back to the raw inputs.

- ridge.json: dims, lambda, blocks (inputs row-major, weight, targets per output) and, per output,
  sklearn's weights and intercept on the raw inputs.

Needs numpy and scikit-learn. Run from the repository root:
    python3 scripts/make_ridge_fixtures.py
"""
import json
import os

import numpy as np
import sklearn
from sklearn.linear_model import Ridge

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "emoface-train", "tests", "fixtures", "ridge.json")
DIMS = 6
LAMBDA = 0.03


def main():
    rng = np.random.default_rng(11)
    blocks = []
    for rows, weight in ((120, 1.0), (80, 0.25), (60, 3.0)):
        level = rng.normal(-20.0, 12.0, rows)
        voiced = np.clip(0.5 + 0.02 * (level + 20.0) + rng.normal(0.0, 0.2, rows), 0.0, 1.0)
        f1 = rng.normal(0.0, 0.15, rows) * voiced
        x = np.stack([level, np.roll(level, 1), voiced, f1, level * voiced / 50.0, rng.normal(0, 1e-3, rows)], 1)
        jaw = 0.03 * level + 0.8 * f1 + 0.2 * voiced + rng.normal(0.0, 0.1, rows)
        rounding = -0.5 * f1 + 0.01 * np.roll(level, 1) + rng.normal(0.0, 0.1, rows)
        # The fixture stores f32 inputs, as the engine's are; fit on exactly those values.
        x = x.astype(np.float32).astype(np.float64)
        blocks.append({"x": x, "w": weight, "y": [jaw, rounding]})
    X = np.concatenate([b["x"] for b in blocks])
    w = np.concatenate([np.full(len(b["x"]), b["w"]) for b in blocks])
    mean = np.average(X, axis=0, weights=w)
    sd = np.sqrt(np.average((X - mean) ** 2, axis=0, weights=w)) + 1e-6
    Z = (X - mean) / sd
    outputs = []
    for k in range(2):
        y = np.concatenate([b["y"][k] for b in blocks])
        model = Ridge(alpha=LAMBDA * w.sum(), fit_intercept=True, solver="cholesky").fit(Z, y, sample_weight=w)
        weights = model.coef_ / sd
        outputs.append({"weights": weights.tolist(), "intercept": float(model.intercept_ - weights @ mean)})
    doc = {
        "about": f"scikit-learn {sklearn.__version__} Ridge on weighted-standardised inputs; scripts/make_ridge_fixtures.py",
        "dims": DIMS,
        "lambda": LAMBDA,
        "blocks": [{"inputs": b["x"].ravel().tolist(), "weight": b["w"], "targets": [t.tolist() for t in b["y"]]} for b in blocks],
        "outputs": outputs,
    }
    with open(OUT, "w") as f:
        json.dump(doc, f)
        f.write("\n")


if __name__ == "__main__":
    main()
