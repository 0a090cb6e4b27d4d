"""Hugging Face wav2vec 2.0 fixtures for crates/emoface-neural: a tiny random `Wav2Vec2Model` with
the BASE architecture options (group-norm feature extractor, post-LN layers, convs without bias),
saved as transformers saves it, and PyTorch's outputs.

    pip install torch transformers==4.52.4 safetensors numpy
    python scripts/make_hf_fixtures.py        # writes crates/emoface-neural/tests/fixtures/hf/

Writes, under fixtures/hf/:
    safetensors/   save_pretrained(safe_serialization=True): config.json + model.safetensors
    bin/           save_pretrained(safe_serialization=False): config.json + pytorch_model.bin
    ctc/           a Wav2Vec2ForCTC with the same encoder (keys under `wav2vec2.`, plus lm_head)
    outputs.safetensors   per clip: `caseN.raw` (samples), `caseN.features` (conv features,
                   feature_extractor(x).transpose(1, 2)) and `caseN.hidden` (last_hidden_state),
                   x = normalise(raw) as the spec says, eval mode
"""

import json
import os
import shutil

import torch
from safetensors.torch import save_file
from transformers import Wav2Vec2Config, Wav2Vec2ForCTC, Wav2Vec2Model

from emoface_reference import normalise
from make_neural_fixtures import speech_like

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "emoface-neural", "tests", "fixtures",
                   "hf")

CLIPS = [401, 4800, 12345]  # the shortest clip the conv stack takes (L = 1), 0.3 s, 0.77 s


def config():
    return Wav2Vec2Config(
        hidden_size=32, num_hidden_layers=2, num_attention_heads=2, intermediate_size=64,
        conv_dim=[16, 24, 24, 32, 32, 32, 24], conv_kernel=[10, 3, 3, 3, 3, 2, 2],
        conv_stride=[5, 2, 2, 2, 2, 2, 2], num_conv_pos_embeddings=16,
        num_conv_pos_embedding_groups=4, feat_extract_norm="group", do_stable_layer_norm=False,
        conv_bias=False, layer_norm_eps=1e-5, vocab_size=8,
        # Larger than the default 0.02, so that attention is far from uniform.
        initializer_range=0.2, attn_implementation="eager")


def randomize(model, seed):
    """Non-trivial values everywhere: norm affines, biases and the weight norm's magnitude too."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name and name.endswith("weight") and p.dim() == 1:
                p.copy_(1.0 + 0.2 * torch.randn(p.shape, generator=g))
            elif p.dim() == 1:
                p.copy_(0.1 * torch.randn(p.shape, generator=g))
            elif name.endswith("original0") or name.endswith("weight_g"):
                p.mul_(1.0 + 0.2 * torch.randn(p.shape, generator=g))
    return model


def main():
    torch.set_num_threads(2)
    torch.manual_seed(3)
    model = randomize(Wav2Vec2Model(config()), 3).eval()
    for d in ["safetensors", "bin", "ctc"]:
        shutil.rmtree(os.path.join(OUT, d), ignore_errors=True)
    model.save_pretrained(os.path.join(OUT, "safetensors"), safe_serialization=True)
    model.save_pretrained(os.path.join(OUT, "bin"), safe_serialization=False)

    ctc = Wav2Vec2ForCTC(config())
    ctc.wav2vec2.load_state_dict(model.state_dict())
    with torch.no_grad():
        ctc.lm_head.bias.copy_(0.1 * torch.randn(ctc.lm_head.bias.shape))
    ctc.eval().save_pretrained(os.path.join(OUT, "ctc"), safe_serialization=True)

    tensors = {}
    for i, n in enumerate(CLIPS):
        raw = speech_like(n, seed=10 + i)
        x = torch.from_numpy(normalise(raw))[None]
        with torch.no_grad():
            features = model.feature_extractor(x).transpose(1, 2)[0]
            hidden = model(x).last_hidden_state[0]
            # The CTC model's encoder is the same network.
            assert torch.equal(ctc.wav2vec2(x).last_hidden_state[0], hidden)
        tensors[f"case{i}.raw"] = torch.from_numpy(raw)
        tensors[f"case{i}.features"] = features.contiguous()
        tensors[f"case{i}.hidden"] = hidden.contiguous()
    save_file(tensors, os.path.join(OUT, "outputs.safetensors"))
    with open(os.path.join(OUT, "versions.json"), "w") as f:
        json.dump({"torch": torch.__version__,
                   "transformers": __import__("transformers").__version__}, f)
    total = sum(os.path.getsize(os.path.join(r, f)) for r, _, fs in os.walk(OUT) for f in fs)
    print(f"wrote {OUT} ({total} bytes)")


if __name__ == "__main__":
    main()
