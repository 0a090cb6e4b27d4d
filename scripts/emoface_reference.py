"""The reference EmoFace network in PyTorch, as the spec describes it (module names = checkpoint keys).

Shared by make_neural_fixtures.py (parity fixtures) and bench_neural_torch.py (speed baseline).
`forward` reproduces the reference code's two quirks in the reference form: the positional encoding
indexes its buffer by the batch dimension (every frame gets pe[0]), and the batch-first tensor goes
into the sequence-first TransformerEncoder (attention over one token). The intended form uses real
positions and attention across time.

The paper's ablations (its sizes are not published; these are this project's choices):
`decoder="lstm"`: `encoder` = nn.LSTM(d_model, d_model, decoder_layers) (sequence-first, as the
transformer; unidirectional), `decoder="fc"`: `encoder` = decoder_layers x (Linear(d_model, d_model),
ReLU) as an nn.Sequential; `positional_encoding=False` leaves `pos_encoder` out of the forward. In the
reference form the LSTM gets the same batch-first tensor, so each frame is a sequence of one step.
"""

import math

import torch
import torch.nn.functional as F
from torch import nn
from transformers import Wav2Vec2Config, Wav2Vec2Model


class PositionalEncoding(nn.Module):
    def __init__(self, d_model, max_len, dropout=0.1):
        super().__init__()
        self.dropout = nn.Dropout(dropout)
        position = torch.arange(max_len).unsqueeze(1)
        div_term = torch.exp(torch.arange(0, d_model, 2) * (-math.log(10000.0) / d_model))
        pe = torch.zeros(max_len, 1, d_model)
        pe[:, 0, 0::2] = torch.sin(position * div_term)
        pe[:, 0, 1::2] = torch.cos(position * div_term)
        self.register_buffer("pe", pe)

    def forward(self, x):
        # The reference quirk: x is batch-first (1, T, d), so x.size(0) == 1 and every frame gets pe[0].
        return self.dropout(x + self.pe[: x.size(0)])


def sinusoid(n, d):
    position = torch.arange(n).unsqueeze(1)
    div_term = torch.exp(torch.arange(0, d, 2) * (-math.log(10000.0) / d))
    pe = torch.zeros(n, d)
    pe[:, 0::2] = torch.sin(position * div_term)
    pe[:, 1::2] = torch.cos(position * div_term)
    return pe


class EmoFace(nn.Module):
    def __init__(self, w2v: Wav2Vec2Config, d_model=512, nhead=8, ffn=2048, layers=10, emo_dim=256,
                 max_len=5000, decoder="transformer", decoder_layers=2, positional_encoding=True):
        super().__init__()
        self.audio_encoder = Wav2Vec2Model(w2v)
        self.in_fn = nn.Linear(w2v.hidden_size, d_model)
        self.pos_encoder = PositionalEncoding(d_model, max_len)
        self.embed = nn.Embedding(7, emo_dim)
        self.emotion = nn.Sequential(nn.Linear(emo_dim, d_model), nn.LeakyReLU(0.2),
                                     nn.Linear(d_model, d_model))
        self.decoder = decoder
        self.positional_encoding = positional_encoding
        if decoder == "transformer":
            layer = nn.TransformerEncoderLayer(d_model, nhead, ffn, dropout=0.1)
            self.encoder = nn.TransformerEncoder(layer, layers, enable_nested_tensor=False)
        elif decoder == "lstm":
            self.encoder = nn.LSTM(d_model, d_model, decoder_layers)
        elif decoder == "fc":
            self.encoder = nn.Sequential(*[m for _ in range(decoder_layers)
                                           for m in (nn.Linear(d_model, d_model), nn.ReLU())])
        else:
            raise ValueError(f"decoder {decoder!r}")
        self.out_fn = nn.Linear(d_model, 174)

    def decode(self, x):
        """The decoder on a sequence-first tensor."""
        return self.encoder(x)[0] if self.decoder == "lstm" else self.encoder(x)

    def forward(self, audio, weights, form="reference"):
        """audio: (1, N) normalised 16 kHz; weights: (T, 7) emotion blend per frame."""
        t = weights.shape[0]
        ae = self.audio_encoder
        feats = ae.feature_extractor(audio)  # (1, C, L)
        feats = F.interpolate(feats, size=t, mode="linear", align_corners=True).transpose(1, 2)
        hidden, _ = ae.feature_projection(feats)
        hidden = ae.encoder(hidden).last_hidden_state
        x = self.in_fn(hidden)  # (1, T, d)
        emo = weights @ self.emotion(self.embed.weight)  # one-hot rows give emotion(embed(id))
        if form == "reference":
            x = (self.pos_encoder(x) if self.positional_encoding else x) + emo
            x = self.decode(x)  # sequence-first module on batch-first data: attention over 1 token
        else:
            if self.positional_encoding:
                x = x + sinusoid(t, x.shape[-1])
            x = self.decode((x + emo).transpose(0, 1)).transpose(0, 1)
        return self.out_fn(x)[0]


def tiny_w2v(hidden, layers, heads, inter, conv_dim, pos_kernel, pos_groups):
    return Wav2Vec2Config(
        hidden_size=hidden, num_hidden_layers=layers, num_attention_heads=heads,
        intermediate_size=inter, conv_dim=[conv_dim] * 7, num_conv_pos_embeddings=pos_kernel,
        num_conv_pos_embedding_groups=pos_groups, feat_extract_norm="group",
        do_stable_layer_norm=False, conv_bias=False, attn_implementation="eager")


def randomize(model, seed):
    """Non-trivial values everywhere (norm affines too), so that every tensor matters."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, p in model.named_parameters():
            if "norm" in name and name.endswith("weight") and p.dim() == 1:
                p.copy_(1.0 + 0.2 * torch.randn(p.shape, generator=g))
            elif p.dim() == 1:
                p.copy_(0.1 * torch.randn(p.shape, generator=g))
    return model


def weight_g_layout(state):
    """transformers' newer parametrization names -> the older weight_norm names."""
    out = {}
    for k, v in state.items():
        k = k.replace("parametrizations.weight.original0", "weight_g")
        k = k.replace("parametrizations.weight.original1", "weight_v")
        out[k] = v
    return out


def normalise(x):
    x = x.astype("float64")
    return ((x - x.mean()) / math.sqrt(x.var() + 1e-7)).astype("float32")
