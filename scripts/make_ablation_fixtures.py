"""Parity fixtures for the paper's ablations: tiny random EmoFace models with an LSTM decoder, an FC
decoder and no positional encoding (emoface_reference.EmoFace's variants), and PyTorch's outputs.

    pip install torch transformers==4.52.4 safetensors numpy
    python scripts/make_ablation_fixtures.py     # writes crates/emoface-neural/tests/fixtures/ablation_*

Each model is a safetensors file with its config in the metadata (`emoface.config`, the JSON of the
Rust `EmoFaceConfig`), since a checkpoint without metadata means the reference transformer; its
outputs on two cases of cases.safetensors (make_neural_fixtures.py) in both forms are
`ablation_<name>_outputs.safetensors`. The stored positional table has 16 rows, so the intended
form also uses rows computed past it.
"""

import json
import os

import torch
from safetensors.torch import save_file

from emoface_reference import EmoFace, normalise, randomize, tiny_w2v
from make_neural_fixtures import OUT, cases

HIDDEN, D_MODEL, FFN, EMO, CONV = 32, 32, 32, 8, 8
# Of cases.safetensors: the shortest clip (1 frame) and 0.75 s at happy:0.6 (45 frames).
CASES = [0, 2]
# name -> (decoder, decoder layers, positional encoding)
VARIANTS = {"lstm": ("lstm", 2, True), "fc": ("fc", 2, True), "no_pe": ("transformer", 2, False)}


def config(decoder, layers, pe):
    """The Rust EmoFaceConfig of the model, as JSON."""
    audio = {"conv_dim": [CONV] * 7, "conv_kernel": [10, 3, 3, 3, 3, 2, 2],
             "conv_stride": [5, 2, 2, 2, 2, 2, 2], "hidden_size": HIDDEN, "num_hidden_layers": 1,
             "num_attention_heads": 1, "intermediate_size": 32, "num_conv_pos_embeddings": 8,
             "num_conv_pos_embedding_groups": 4, "layer_norm_eps": 1e-5}
    dec = {"kind": decoder} if decoder == "transformer" else {"kind": decoder, "layers": layers}
    return {"form": "reference", "audio": audio, "emotion_dim": EMO, "d_model": D_MODEL,
            "heads": 1, "ffn_dim": FFN, "layers": layers, "layer_norm_eps": 1e-5,
            "decoder": dec, "positional_encoding": pe}


def main():
    torch.set_num_threads(2)
    for seed, (name, (decoder, layers, pe)) in enumerate(VARIANTS.items(), start=10):
        torch.manual_seed(seed)
        w2v = tiny_w2v(HIDDEN, 1, 1, 32, conv_dim=CONV, pos_kernel=8, pos_groups=4)
        model = EmoFace(w2v, d_model=D_MODEL, nhead=1, ffn=FFN, layers=layers, emo_dim=EMO,
                        max_len=16, decoder=decoder, decoder_layers=layers,
                        positional_encoding=pe)
        model = randomize(model, seed).eval()
        state = {k: v.contiguous() for k, v in model.state_dict().items()}
        save_file(state, os.path.join(OUT, f"ablation_{name}.safetensors"),
                  metadata={"emoface.config": json.dumps(config(decoder, layers, pe))})
        outputs = {}
        for i, (raw, w) in enumerate(cases()):
            if i not in CASES:
                continue
            x = torch.from_numpy(normalise(raw))[None]
            with torch.no_grad():
                for form in ["reference", "intended"]:
                    outputs[f"case{i}.{form}"] = model(x, torch.from_numpy(w), form).contiguous()
        save_file(outputs, os.path.join(OUT, f"ablation_{name}_outputs.safetensors"))


if __name__ == "__main__":
    main()
