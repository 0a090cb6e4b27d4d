"""Parity fixtures for crates/emoface-neural: tiny random EmoFace models with the reference structure and
tensor names, their checkpoints in both weight-norm layouts, and PyTorch's outputs.

    pip install torch transformers==4.52.4 safetensors numpy
    python scripts/make_neural_fixtures.py            # writes crates/emoface-neural/tests/fixtures/
    python scripts/make_neural_fixtures.py --base OUT_DIR   # base-size model + outputs, for a hand check

Tiny models follow the sizes rule of a checkpoint without metadata (heads = width / 64, base conv
kernels), so the Rust side infers their sizes as it would a reference checkpoint's.
"""

import argparse
import json
import os

import numpy as np
import torch
from safetensors.torch import save_file

from emoface_reference import EmoFace, normalise, randomize, tiny_w2v, weight_g_layout

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "emoface-neural", "tests", "fixtures")


def speech_like(n, seed):
    """A voiced, amplitude-modulated signal with noise and a DC offset: exercises normalisation."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) / 16000.0
    f0 = 120 + 30 * np.sin(2 * np.pi * 1.5 * t)
    phase = 2 * np.pi * np.cumsum(f0) / 16000.0
    voiced = sum(np.sin(k * phase) / k for k in range(1, 12))
    env = 0.5 + 0.5 * np.sin(2 * np.pi * 4 * t) ** 2
    return (0.3 * env * voiced + 0.05 * rng.standard_normal(n) + 0.02).astype("float32")


def one_hot(t, e, a=1.0):
    w = np.zeros((t, 7), dtype="float32")
    w[:, 4] = 1.0 - a
    w[:, e] += a
    return w


def timeline(t):
    """A smooth fade from neutral to happy to sad: exercises per-frame blending."""
    w = np.zeros((t, 7), dtype="float32")
    u = np.linspace(0, 1, t, dtype="float32")
    w[:, 4] = np.clip(1 - 2 * u, 0, 1)
    w[:, 3] = 1 - np.abs(2 * u - 1)
    w[:, 5] = np.clip(2 * u - 1, 0, 1)
    return w


CASES = [  # (samples, emotion weights)
    (401, lambda t: one_hot(t, 0)),  # the shortest clip the conv stack takes: L = 1, T = 1
    (4800, lambda t: one_hot(t, 5)),  # 0.3 s, sad
    (12000, lambda t: one_hot(t, 3, 0.6)),  # 0.75 s, happy:0.6
    (19207, timeline),  # 1.2 s and a few samples, timeline
]


def cases():
    """(raw audio, emotion weights) per case; the network input is normalise(raw), computed in f64
    as the Rust side does."""
    out = []
    for i, (n, weights) in enumerate(CASES):
        out.append((speech_like(n, seed=i), weights(n * 60 // 16000)))
    return out


def write_cases():
    tensors = {}
    for i, (raw, w) in enumerate(cases()):
        tensors[f"case{i}.raw"] = torch.from_numpy(raw)
        tensors[f"case{i}.weights"] = torch.from_numpy(w)
    save_file(tensors, os.path.join(OUT, "cases.safetensors"))


def run_cases(model, name, forms):
    tensors = {}
    for i, (raw, w) in enumerate(cases()):
        x = torch.from_numpy(normalise(raw))[None]
        with torch.no_grad():
            for form in forms:
                tensors[f"case{i}.{form}"] = model(x, torch.from_numpy(w), form).contiguous()
    save_file(tensors, os.path.join(OUT, f"{name}_outputs.safetensors"))


def tiny(seed, hidden, layers, inter, d_model, a2r_layers, ffn, emo_dim):
    torch.manual_seed(seed)
    w2v = tiny_w2v(hidden, layers, hidden // 64, inter, conv_dim=16, pos_kernel=8, pos_groups=4)
    model = EmoFace(w2v, d_model=d_model, nhead=d_model // 64, ffn=ffn, layers=a2r_layers,
                    emo_dim=emo_dim, max_len=64)
    return randomize(model, seed).eval()


def storage_layouts(state):
    """The same values in the layouts torch may store: every matrix column-major (the transpose of
    a transpose), every vector at an offset inside a larger storage, and one vector in f64."""
    out = {}
    for k, v in state.items():
        if v.dim() == 2:
            out[k] = v.t().contiguous().t()
        elif v.dim() == 1:
            out[k] = torch.cat([torch.zeros(3, dtype=v.dtype), v])[3:]
        else:
            out[k] = v
    out["in_fn.bias"] = state["in_fn.bias"].double()
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", help="write a base-size model and its outputs to this directory")
    args = ap.parse_args()
    torch.set_num_threads(2)
    if args.base:
        base(args.base)
        return
    os.makedirs(OUT, exist_ok=True)
    write_cases()
    # Model A: 2 heads in wav2vec 2.0 and in Audio2Rig, newer weight-norm layout, both forms.
    a = tiny(1, hidden=128, layers=1, inter=64, d_model=128, a2r_layers=1, ffn=64, emo_dim=16)
    torch.save(a.state_dict(), os.path.join(OUT, "tiny_a.pth"))
    torch.save(storage_layouts(a.state_dict()), os.path.join(OUT, "tiny_a_views.pth"))
    run_cases(a, "tiny_a", ["reference", "intended"])
    # Model B: 1 head, 2 layers in each encoder, older weight_g/weight_v layout, reference form.
    b = tiny(2, hidden=64, layers=2, inter=64, d_model=64, a2r_layers=2, ffn=32, emo_dim=8)
    torch.save(weight_g_layout(b.state_dict()), os.path.join(OUT, "tiny_b.pth"))
    run_cases(b, "tiny_b", ["reference"])
    # Training-script wrappers: a nested state_dict, and a dict with no tensors at all.
    torch.save({"model": {"in_fn.bias": torch.arange(3.0)}, "epoch": 3}, os.path.join(OUT, "nested.pth"))
    torch.save({"epoch": 3, "lr": 1e-5}, os.path.join(OUT, "no_tensors.pth"))
    with open(os.path.join(OUT, "versions.json"), "w") as f:
        json.dump({"torch": torch.__version__,
                   "transformers": __import__("transformers").__version__}, f)


def base(out):
    """Base sizes, random weights, saved in the older layout; outputs for 3 s of audio."""
    from transformers import Wav2Vec2Config
    os.makedirs(out, exist_ok=True)
    torch.manual_seed(0)
    model = randomize(EmoFace(Wav2Vec2Config(attn_implementation="eager")), 0).eval()
    torch.save(model.state_dict(), os.path.join(out, "base.pth"))
    torch.save(weight_g_layout(model.state_dict()), os.path.join(out, "base_weight_g.pth"))
    raw = speech_like(48000 + 123, seed=7)
    x = normalise(raw)
    t = len(raw) * 60 // 16000
    w = one_hot(t, 5)
    with torch.no_grad():
        y = model(torch.from_numpy(x)[None], torch.from_numpy(w), "reference")
    save_file({"raw": torch.from_numpy(raw), "input": torch.from_numpy(x),
               "weights": torch.from_numpy(w), "reference": y.contiguous()},
              os.path.join(out, "base_cases.safetensors"))


if __name__ == "__main__":
    main()
