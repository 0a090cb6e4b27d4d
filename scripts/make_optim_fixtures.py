"""Fixture for crates/emoface-train's optimizer: torch.optim.Adam with StepLR on given gradients.

    pip install torch safetensors
    python scripts/make_optim_fixtures.py
    # writes crates/emoface-train/tests/fixtures/adam_steplr.safetensors

Three small parameters, Adam at torch's defaults (betas 0.9 / 0.999, eps 1e-8, no weight decay)
from lr 0.01, StepLR(step_size 2, gamma 0.7) stepped once per epoch of 2 optimizer steps, 12 steps.
Gradients are given (normal, with scales from 1e-7 to 10, so that eps matters somewhere);
parameter `b` gets no gradient (`grad = None`, as for a layer LayerDrop skipped) at steps 3 and 7,
which torch's Adam skips. Stored: `init.<p>`, `grad.<step>.<p>` (absent when None),
`after.<step>.<p>` (the parameter after the step) and `lr` (the rate of each step), in f32 / f64.
"""

import os

import torch
from safetensors.torch import save_file

OUT = os.path.join(os.path.dirname(__file__), "..", "crates", "emoface-train", "tests", "fixtures")
SHAPES = {"a": (3, 4), "b": (5,), "c": (2, 2, 2)}
STEPS, PER_EPOCH = 12, 2
NO_GRAD = {("b", 3), ("b", 7)}


def main():
    g = torch.Generator().manual_seed(0)
    params = {k: torch.nn.Parameter(torch.randn(s, generator=g)) for k, s in SHAPES.items()}
    out = {f"init.{k}": p.detach().clone() for k, p in params.items()}
    opt = torch.optim.Adam(params.values(), lr=0.01, betas=(0.9, 0.999), eps=1e-8,
                           weight_decay=0.0)
    sched = torch.optim.lr_scheduler.StepLR(opt, step_size=2, gamma=0.7)
    lrs = []
    for step in range(STEPS):
        opt.zero_grad(set_to_none=True)
        for i, (k, p) in enumerate(params.items()):
            if (k, step) in NO_GRAD:
                continue
            scale = 10.0 ** ((step + 3 * i) % 9 - 7)
            p.grad = torch.randn(p.shape, generator=g) * scale
            out[f"grad.{step}.{k}"] = p.grad.clone()
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        for k, p in params.items():
            out[f"after.{step}.{k}"] = p.detach().clone()
        if (step + 1) % PER_EPOCH == 0:
            sched.step()
    out["lr"] = torch.tensor(lrs, dtype=torch.float64)
    os.makedirs(OUT, exist_ok=True)
    save_file({k: v.contiguous() for k, v in out.items()},
              os.path.join(OUT, "adam_steplr.safetensors"),
              metadata={"torch": torch.__version__, "steps": str(STEPS),
                        "steps_per_epoch": str(PER_EPOCH), "lr0": "0.01", "step_size": "2",
                        "gamma": "0.7"})


if __name__ == "__main__":
    main()
