"""PyTorch eager side of the training-step benchmark (crates/emoface-train/benches/train_step.rs runs it).

    python scripts/bench_train_torch.py SECONDS [--threads 2] [--form reference|intended]

The base-size reference network (scripts/emoface_reference.py), initialised by torch, trained as the
paper trains it: the conv feature extractor frozen (`_freeze_parameters`), out_fn zeroed, Adam lr
1e-5, MSE over the 174 values, batch 1. Dropout and SpecAugment are switched off so that the step
computes what the Rust step computes. One warm-up step, then the median of three; prints one JSON
line with the step time and its parts (forward includes the frozen feature extractor, also timed on
its own), and the peak RSS.
"""

import argparse
import json
import resource
import statistics
import time

import torch
import torch.nn.functional as F
from torch import nn
from transformers import Wav2Vec2Config

from emoface_reference import EmoFace, normalise
from make_neural_fixtures import speech_like


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("seconds", type=float)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--form", default="reference")
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    model = EmoFace(Wav2Vec2Config(attn_implementation="eager", mask_time_prob=0.0, layerdrop=0.0))
    for m in model.modules():
        if isinstance(m, nn.Dropout):
            m.p = 0.0
    model.audio_encoder.feature_extractor._freeze_parameters()
    nn.init.zeros_(model.out_fn.weight)
    nn.init.zeros_(model.out_fn.bias)
    model.train()
    opt = torch.optim.Adam([p for p in model.parameters() if p.requires_grad], lr=1e-5)
    n = int(args.seconds * 16000)
    x = torch.from_numpy(normalise(speech_like(n, seed=7)))[None]
    t = n * 60 // 16000
    w = torch.zeros(t, 7)
    w[:, 3] = 1.0
    labels = torch.rand(t, 174) * 0.2
    parts = {"step_s": [], "forward_s": [], "backward_s": [], "adam_s": [], "features_s": []}
    for i in range(args.runs + 1):
        t0 = time.perf_counter()
        opt.zero_grad(set_to_none=True)
        y = model(x, w, args.form)
        loss = F.mse_loss(y, labels)
        t1 = time.perf_counter()
        loss.backward()
        t2 = time.perf_counter()
        opt.step()
        t3 = time.perf_counter()
        with torch.no_grad():
            f0 = time.perf_counter()
            model.audio_encoder.feature_extractor(x)
            f1 = time.perf_counter()
        if i > 0:
            parts["step_s"].append(t3 - t0)
            parts["forward_s"].append(t1 - t0)
            parts["backward_s"].append(t2 - t1)
            parts["adam_s"].append(t3 - t2)
            parts["features_s"].append(f1 - f0)
    out = {k: statistics.median(v) for k, v in parts.items()}
    out["seconds"] = args.seconds
    out["peak_rss_mb"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(out))


if __name__ == "__main__":
    main()
