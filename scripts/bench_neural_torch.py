"""PyTorch eager side of the neural-engine benchmark (crates/emoface-neural/benches/neural.rs runs it).

    python scripts/bench_neural_torch.py MODEL.pth SECONDS [--threads 2] [--peak] [--device cuda]

Loads the base-size model (scripts/make_neural_fixtures.py --base writes one), runs the reference
forward (without the reference's output_attentions, which only costs memory) on SECONDS of
speech-like audio, and prints one JSON line: best time of the runs, peak RSS, and with --peak the
measured f32 matmul GFLOP/s of this machine.
"""

import argparse
import json
import resource
import time

import torch
from transformers import Wav2Vec2Config

from emoface_reference import EmoFace, normalise
from make_neural_fixtures import speech_like


def matmul_peak():
    a = torch.randn(2048, 2048)
    b = torch.randn(2048, 2048)
    a @ b
    best = float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2 * 2048**3 / best / 1e9


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("model")
    ap.add_argument("seconds", type=float)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--peak", action="store_true")
    ap.add_argument("--device", default="cpu", help="cpu, or cuda: time it on the GPU, in f32")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    # Exact f32 on the GPU too, as the Rust engine's candle ops (no TF32 products).
    torch.backends.cuda.matmul.allow_tf32 = False
    torch.backends.cudnn.allow_tf32 = False
    model = EmoFace(Wav2Vec2Config(attn_implementation="eager"))
    model.load_state_dict(torch.load(args.model, map_location="cpu", weights_only=True))
    model.eval().to(args.device)
    n = int(args.seconds * 16000)
    x = torch.from_numpy(normalise(speech_like(n, seed=7)))[None].to(args.device)
    t = n * 60 // 16000
    w = torch.zeros(t, 7)
    w[:, 5] = 1.0
    w = w.to(args.device)
    best = float("inf")
    with torch.inference_mode():
        for _ in range(args.runs):
            t0 = time.perf_counter()
            # Until the output is on the host, as the Rust side times it.
            model(x, w, "reference").cpu()
            best = min(best, time.perf_counter() - t0)
    out = {"seconds": args.seconds, "time_s": best,
           "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if args.peak:
        out["matmul_gflops"] = matmul_peak()
    print(json.dumps(out))


if __name__ == "__main__":
    main()
