"""Fixture for crates/emoface-train/tests/train_step.rs: one training step of the tiny network in
PyTorch autograd, the loss and the gradient of every trained tensor.

    pip install torch transformers==4.52.4 safetensors numpy
    cargo build -p emoface-train --example keep_mask_draws
    python scripts/make_train_step_fixtures.py   # writes crates/emoface-train/tests/fixtures/train_step.safetensors

The network is the `--tiny` preset (emoface_train::init::tiny_config) in the reference form, its
values randomised (norm affines too, so every tensor matters). Two clips, the second with fewer
labelled rows than frames (only those are compared), make one `--accumulate 2` step: the loss is
the mean of the clips' MSEs over the 174 values, the gradient the mean of their gradients.

Then one case per dropout option (each alone, the others 0), on clip 0: the masks are the stream
the Rust pass draws from the case's seed (the keep_mask_draws example writes it), and torch's
dropout calls take them in the order the torch forward makes them, so a Rust site out of place or
out of order gives other gradients. Attention dropout in the reference form's Audio2Rig runs over
one key (see emoface_reference.py), so torch's scaled_dot_product_attention is replaced by the
explicit softmax, mask and product whenever its dropout is on.

The conv feature extractor is frozen (as in training) and pos_encoder.pe is a buffer: they get no
gradient and are left out; masked_spec_embed is trained but unread without SpecAugment, so its
gradient is zero.
"""

import os
import subprocess

import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import save_file
from transformers import Wav2Vec2Config

from emoface_reference import EmoFace, normalise, randomize
from make_neural_fixtures import one_hot, speech_like

ROOT = os.path.join(os.path.dirname(__file__), "..")
OUT = os.path.join(ROOT, "crates", "emoface-train", "tests", "fixtures", "train_step.safetensors")
DRAWS = os.path.join(ROOT, "target", "debug", "examples", "keep_mask_draws")

# (frames, labelled rows, emotion id, audio seed) per clip: 16 kHz samples = frames * 800 / 3.
CLIPS = [(24, 24, 1, 5), (30, 27, 6, 6)]
P = 0.25
# The dropout options, each a case of its own, with the seed its Rust pass draws from.
CASES = ["feat_proj_dropout", "hidden_dropout", "activation_dropout", "attention_dropout",
         "pos_encoder_dropout", "audio2rig_dropout"]
FROZEN = "audio_encoder.feature_extractor."
BUFFER = "pos_encoder.pe"


def model_for(case):
    on = {name: P if case == name else 0.0 for name in
          ("feat_proj_dropout", "hidden_dropout", "activation_dropout", "attention_dropout")}
    # The `--tiny` preset (as make_train_fixtures.py builds it), without LayerDrop or SpecAugment.
    cfg = Wav2Vec2Config(hidden_size=32, num_hidden_layers=2, num_attention_heads=2,
                         intermediate_size=64, conv_dim=[16, 24, 24, 32, 32, 32, 24],
                         num_conv_pos_embeddings=16, num_conv_pos_embedding_groups=4,
                         feat_extract_norm="group", do_stable_layer_norm=False, conv_bias=False,
                         attn_implementation="eager", layerdrop=0.0, mask_time_prob=0.0, **on)
    torch.manual_seed(0)
    model = EmoFace(cfg, d_model=32, nhead=2, ffn=64, layers=2, emo_dim=16, max_len=64)
    randomize(model, 1)
    model.pos_encoder.dropout.p = P if case == "pos_encoder_dropout" else 0.0
    a2r = P if case == "audio2rig_dropout" else 0.0
    for layer in model.encoder.layers:
        layer.dropout.p = layer.dropout1.p = layer.dropout2.p = a2r
        layer.self_attn.dropout = a2r
    model.train()
    return model


class Masks:
    """torch's dropout, its masks read in order from one stream."""

    def __init__(self, stream):
        self.stream = stream
        self.used = 0

    def take(self, shape):
        n = int(np.prod(shape))
        if self.used + n > len(self.stream):
            raise RuntimeError("the mask stream is too short")
        m = torch.from_numpy(self.stream[self.used:self.used + n].copy()).reshape(shape)
        self.used += n
        return m

    def dropout(self, x, p=0.5, training=True, inplace=False):
        if not training or p == 0.0:
            return x
        return x * self.take(x.shape)

    def sdpa(self, q, k, v, attn_mask=None, dropout_p=0.0, is_causal=False, scale=None, **kw):
        if dropout_p == 0.0:
            return ORIGINAL_SDPA(q, k, v, attn_mask, dropout_p, is_causal, scale=scale, **kw)
        assert attn_mask is None and not is_causal
        s = scale if scale is not None else q.shape[-1] ** -0.5
        w = torch.softmax(q @ k.transpose(-2, -1) * s, dim=-1)
        return (w * self.take(w.shape)) @ v


ORIGINAL_DROPOUT = F.dropout
ORIGINAL_SDPA = F.scaled_dot_product_attention


def clip_data(frames, rows, emotion, seed):
    audio = normalise(speech_like(frames * 800 // 3, seed))
    weights = one_hot(frames, emotion)
    g = np.random.default_rng(100 + seed)
    labels = g.uniform(0.0, 1.0, size=(rows, 174)).astype("float32")
    return audio, weights, labels


def loss_of(model, clip):
    audio, weights, labels = clip
    y = model(torch.from_numpy(audio)[None], torch.from_numpy(weights), "reference")
    return ((y[: labels.shape[0]] - torch.from_numpy(labels)) ** 2).mean()


def trained(model):
    return {k: p for k, p in model.named_parameters() if not k.startswith(FROZEN)}


def grads(model):
    return {k: (p.grad if p.grad is not None else torch.zeros_like(p)).detach().clone()
            for k, p in trained(model).items()}


def draws(seed, n):
    out = subprocess.run([DRAWS, str(seed), str(P), str(n)], check=True, capture_output=True)
    return np.frombuffer(out.stdout, dtype="<f4")


def main():
    torch.set_num_threads(1)
    clips = [clip_data(*c) for c in CLIPS]
    out = {}
    model = model_for(None)
    for k, v in model.state_dict().items():
        out[f"param.{k}"] = v.detach().clone().contiguous()
    for i, (audio, weights, labels) in enumerate(clips):
        out[f"clip{i}.audio"] = torch.from_numpy(audio)
        out[f"clip{i}.weights"] = torch.from_numpy(weights)
        out[f"clip{i}.labels"] = torch.from_numpy(labels)
    loss = (loss_of(model, clips[0]) + loss_of(model, clips[1])) / 2
    loss.backward()
    out["none.loss"] = loss.detach().double().reshape(1)
    for k, g in grads(model).items():
        out[f"none.grad.{k}"] = g
    for i, case in enumerate(CASES):
        seed = 11 + i
        masks = Masks(draws(seed, 1 << 16))
        F.dropout, F.scaled_dot_product_attention = masks.dropout, masks.sdpa
        try:
            model = model_for(case)
            loss = loss_of(model, clips[0])
            loss.backward()
        finally:
            F.dropout, F.scaled_dot_product_attention = ORIGINAL_DROPOUT, ORIGINAL_SDPA
        assert masks.used > 0, f"{case}: torch made no dropout call"
        out[f"{case}.seed"] = torch.tensor([seed], dtype=torch.int64)
        out[f"{case}.p"] = torch.tensor([P], dtype=torch.float64)
        out[f"{case}.masks"] = torch.from_numpy(masks.stream[: masks.used].copy())
        out[f"{case}.loss"] = loss.detach().double().reshape(1)
        for k, g in grads(model).items():
            out[f"{case}.grad.{k}"] = g
        print(f"{case}: {masks.used} mask values, loss {loss.item():.6f}")
    save_file({k: v.contiguous() for k, v in out.items()}, OUT,
              metadata={"torch": torch.__version__,
                        "transformers": __import__("transformers").__version__})


if __name__ == "__main__":
    main()
