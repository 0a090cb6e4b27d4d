"""Fixture for crates/emoface-neural's SpecAugment: transformers' own `_compute_mask_indices`.

    pip install torch transformers==4.52.4 numpy
    python scripts/make_regularisation_fixtures.py
    # writes crates/emoface-neural/tests/fixtures/spec_augment.json

Two parts, both from the installed transformers function itself (batch 1, no attention mask):
- `counts`: the number of spans it asks `np.random.choice` for, for given lengths, settings and
  rounding draws `epsilon` (`np.random.rand` and `np.random.choice` are replaced for the call:
  the deterministic part of the function, read off its own code path).
- `draws`: for each length, over many real draws (numpy seeded), how often each frame is masked
  and how often each number of masked frames occurs: the distribution the Rust sampler must match.
"""

import json
import os
from unittest import mock

import numpy as np
import transformers
from transformers.models.wav2vec2.modeling_wav2vec2 import _compute_mask_indices

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "emoface-neural", "tests", "fixtures")

# (prob, length, min_masks): the reference's, and settings that reach the caps of the count.
SETTINGS = [(0.05, 10, 2), (0.3, 4, 0), (0.65, 10, 2), (0.9, 3, 1)]
LENGTHS = [1, 3, 9, 10, 11, 19, 20, 25, 37, 60, 99, 150, 301, 600]
EPSILONS = [0.0, 0.25, 0.5, 0.74, 0.99]
DRAW_LENGTHS = [10, 12, 25, 60, 150, 300]
DRAWS = 20000


def span_count(length, prob, span, min_masks, epsilon):
    """The `size` the real function passes to np.random.choice (0 when it returns early)."""
    asked = []

    def choice(candidates, size, replace):
        asked.append(size)
        return np.arange(size)

    with mock.patch.object(np.random, "rand", return_value=np.array([epsilon])), \
            mock.patch.object(np.random, "choice", side_effect=choice):
        _compute_mask_indices((1, length), prob, span, min_masks=min_masks)
    return asked[0] if asked else 0


def main():
    counts = []
    for prob, span, min_masks in SETTINGS:
        for length in LENGTHS:
            if span > length:
                continue  # transformers refuses a span longer than the sequence
            for eps in EPSILONS:
                counts.append({"len": length, "prob": prob, "length": span,
                               "min_masks": min_masks, "epsilon": eps,
                               "spans": int(span_count(length, prob, span, min_masks, eps))})
    np.random.seed(0)
    draws = []
    for length in DRAW_LENGTHS:
        per_frame = np.zeros(length)
        masked = np.zeros(length + 1, dtype=np.int64)
        for _ in range(DRAWS):
            m = _compute_mask_indices((1, length), 0.05, 10, min_masks=2)[0]
            per_frame += m
            masked[m.sum()] += 1
        draws.append({"len": length, "frame_rate": (per_frame / DRAWS).tolist(),
                      "masked_frames": masked.tolist()})
    doc = {"transformers": transformers.__version__, "numpy": np.__version__,
           "draws_per_length": DRAWS, "prob": 0.05, "length": 10, "min_masks": 2,
           "counts": counts, "draws": draws}
    os.makedirs(OUT, exist_ok=True)
    with open(os.path.join(OUT, "spec_augment.json"), "w") as f:
        json.dump(doc, f, indent=0)


if __name__ == "__main__":
    main()
