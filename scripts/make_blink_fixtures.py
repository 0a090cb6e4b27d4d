#!/usr/bin/env python3
"""Write the blink-statistics fixtures that crates/emoface/tests/blink_stats.rs checks against.

Synthetic data only (seeded): 7-frame EAR windows of open and closed eyes, and intervals between blinks,
with what scikit-learn and numpy compute from them:

- svm_<case>_open.txt / svm_<case>_closed.txt: one bracketed list of 7 EARs a line (the format of
  `emoface blink train`), written with repr() so they parse back to the same float64;
- svm_expected.json: per case, SVC(kernel="linear", C) trained with open as class 0 and closed as
  class 1: coef_, intercept_, training accuracy, n_iter_ and n_support_;
- intervals_lognormal.txt: frames between blinks at 30 fps, rates from a known log-normal plus a few
  above 100 per minute; intervals_expected.json: numpy's mu and sigma of the log rates at or below 100.

CI has no Python: the outputs are committed. Run from the repository root:
    python3 scripts/make_blink_fixtures.py
"""
import json
import os

import numpy as np
import sklearn
from sklearn.svm import SVC

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "emoface", "tests", "fixtures", "blink")
# EAR of an open eye and of a shut one.
OPEN, SHUT = 0.3, 0.1


def open_windows(rng, n, noise):
    return OPEN + noise * rng.standard_normal((n, 7))


def closed_windows(rng, n, noise, depth):
    """Windows centred on a closed frame: the dip covers the centre and a random stretch around it."""
    rows = []
    for _ in range(n):
        first = rng.integers(0, 4)          # dip starts at one of frames 0..3 (the centre is 3)
        last = rng.integers(3, 7)           # and ends at one of frames 3..6
        shape = np.zeros(7)
        shape[first:last + 1] = 1.0
        ear = OPEN - depth * (OPEN - SHUT) * shape
        rows.append(ear + noise * rng.standard_normal(7))
    return np.array(rows)


# name: (seed, open count, closed count, noise, dip depth, C values); each C is fitted with libsvm's
# shrinking on (scikit-learn's default) and, for the "shrinking" case, off as well.
CASES = {
    # Clean dips: linearly separable; C = 10 separates them, the paper's 0.8 leaves one window wrong.
    "separable": (1, 80, 30, 0.01, 1.0, [0.8, 10.0]),
    # Noisy, shallow dips: the classes overlap, many bounded support vectors.
    "overlap": (2, 150, 50, 0.04, 0.6, [0.8, 5.0]),
    # Hard with a huge C: needs many more iterations than there are windows, so libsvm's shrinking
    # runs, and changes the answer (by about 3e-3 here) against shrinking off.
    "shrinking": (3, 150, 50, 0.05, 0.3, [1000.0]),
}


def write_windows(path, rows):
    with open(path, "w") as f:
        for r in rows:
            f.write("[" + ", ".join(repr(float(v)) for v in r) + "]\n")


def svm_fixtures():
    expected = {"sklearn": sklearn.__version__, "cases": []}
    for name, (seed, n_open, n_closed, noise, depth, cs) in CASES.items():
        rng = np.random.default_rng(seed)
        o = open_windows(rng, n_open, noise)
        c = closed_windows(rng, n_closed, noise, depth)
        open_file, closed_file = f"svm_{name}_open.txt", f"svm_{name}_closed.txt"
        write_windows(os.path.join(OUT, open_file), o)
        write_windows(os.path.join(OUT, closed_file), c)
        # Re-read what was written, so sklearn sees exactly the numbers the Rust test parses.
        o = np.array([json.loads(line) for line in open(os.path.join(OUT, open_file))])
        c = np.array([json.loads(line) for line in open(os.path.join(OUT, closed_file))])
        x = np.vstack([o, c])
        y = np.array([0] * len(o) + [1] * len(c))
        for C, shrinking in [(C, True) for C in cs] + ([(cs[0], False)] if name == "shrinking" else []):
            m = SVC(kernel="linear", C=C, shrinking=shrinking).fit(x, y)
            expected["cases"].append({
                "name": name,
                "open": open_file,
                "closed": closed_file,
                "c": C,
                "shrinking": shrinking,
                "coef": [float(v) for v in m.coef_[0]],
                "intercept": float(m.intercept_[0]),
                "accuracy": float(m.score(x, y)),
                "n_iter": int(m.n_iter_[0]),
                "n_support": [int(v) for v in m.n_support_],
            })
            print(f"{name} C={C} shrinking={shrinking}: n={len(y)} n_iter={m.n_iter_[0]} "
                  f"accuracy={m.score(x, y):.4f}")
    with open(os.path.join(OUT, "svm_expected.json"), "w") as f:
        json.dump(expected, f, indent=1)
        f.write("\n")


def interval_fixtures():
    fps, max_rate, mu, sigma = 30.0, 100.0, 3.3, 0.45
    rng = np.random.default_rng(7)
    rates = rng.lognormal(mu, sigma, 300)
    # Whole frames, as a detector counts them; at least 1 frame.
    intervals = np.maximum(1, np.round(60 * fps / rates)).astype(int)
    # A few double detections, far above 100 per minute, that the fit must drop.
    intervals = np.concatenate([intervals, [3, 5, 8, 12]])
    rng.shuffle(intervals)
    with open(os.path.join(OUT, "intervals_lognormal.txt"), "w") as f:
        f.write("# frames between blinks at 30 fps (synthetic, seeded)\n")
        f.write("".join(f"{n}\n" for n in intervals))
    r = 60 * fps / intervals
    kept = np.log(r[r <= max_rate])
    with open(os.path.join(OUT, "intervals_expected.json"), "w") as f:
        json.dump({
            "fps": fps,
            "max_rate": max_rate,
            "mu": float(kept.mean()),
            "sigma": float(kept.std()),
            "used": int(kept.size),
            "dropped": int((r > max_rate).sum()),
        }, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    os.makedirs(OUT, exist_ok=True)
    svm_fixtures()
    interval_fixtures()
