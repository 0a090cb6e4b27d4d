"""Fixture for crates/emoface-train: the reference model's key tree and the statistics of PyTorch's
fresh initialisation, so that emoface_train::init is checked against torch and transformers.

    pip install torch transformers==4.52.4
    python scripts/make_train_fixtures.py     # writes crates/emoface-train/tests/fixtures/init_stats.json

For the base sizes (wav2vec2-base + the paper's Audio2Rig) and the `--tiny` preset: every tensor of
the state_dict with its shape, mean and standard deviation after `EmoFace(...)` is constructed
(seed 0). The reference zeroes out_fn before training; this script's model does not, so the test
leaves out_fn's statistics out.

`tiny_pooled`: the same statistics of the tiny preset over the values of SEEDS models (seeds
0..SEEDS-1) pooled per tensor, so that small tensors (biases, norms, the emotion embedding) are
compared to a few percent rather than to their one draw's sampling noise.
"""

import json
import os

import torch
from transformers import Wav2Vec2Config

from emoface_reference import EmoFace

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "emoface-train", "tests", "fixtures")


def stats(model):
    out = {}
    for k, v in model.state_dict().items():
        v = v.double()
        out[k] = {"shape": list(v.shape), "mean": v.mean().item(),
                  "std": v.std(unbiased=False).item()}
    return out


SEEDS = 256


def pooled(make):
    values = {}
    for seed in range(SEEDS):
        torch.manual_seed(seed)
        for k, v in make().state_dict().items():
            values.setdefault(k, []).append(v.double().flatten())
    out = {}
    for k, vs in values.items():
        v = torch.cat(vs)
        out[k] = {"shape": list(vs[0].shape), "values": v.numel(), "mean": v.mean().item(),
                  "std": v.std(unbiased=False).item()}
    return out


def main():
    torch.manual_seed(0)
    base = EmoFace(Wav2Vec2Config(attn_implementation="eager"))
    tiny_w2v = Wav2Vec2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2,
                              intermediate_size=64, conv_dim=[16, 24, 24, 32, 32, 32, 24],
                              num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=4,
                              feat_extract_norm="group", do_stable_layer_norm=False,
                              conv_bias=False, attn_implementation="eager")
    def make_tiny():
        return EmoFace(tiny_w2v, d_model=32, nhead=2, ffn=64, layers=2, emo_dim=16)
    tiny = make_tiny()
    os.makedirs(OUT, exist_ok=True)
    doc = {"torch": torch.__version__, "transformers": __import__("transformers").__version__,
           "base": stats(base), "tiny": stats(tiny), "seeds": SEEDS,
           "tiny_pooled": pooled(make_tiny),
           "clones_equal": bool(torch.equal(base.state_dict()["encoder.layers.0.linear1.weight"],
                                            base.state_dict()["encoder.layers.9.linear1.weight"]))}
    with open(os.path.join(OUT, "init_stats.json"), "w") as f:
        json.dump(doc, f, indent=1, sort_keys=True)


if __name__ == "__main__":
    main()
