"""A route screen for issue 53's splits (one object drawn by two slots), not part of slotctl: `slotctl
train-transport ARGS` with L + LAMBDA mean_b sum_i sqrt(a_i) added to its loss, a_i = mean_x M^i the share of the
image slot i's mask covers (a group-sparse term: one slot on an object costs less than two halves of it, an unused
slot nothing). Logged as `mask_sparsity` in metrics.jsonl; the checkpoint reads as any.

    SLOTCTL_MASK_SPARSITY=0.002 python benchmarks/mask_sparsity_screen.py real.h5 --out RUN --init PARENT \
        --slots auto --time-limit 10
"""

from __future__ import annotations

import os
import sys

import torch

from slotctl.train import transport as task_module

WEIGHT = float(os.environ.get("SLOTCTL_MASK_SPARSITY", "0.002"))
_loss = task_module.TransportTask.loss


def mask_sparsity(masks: torch.Tensor) -> torch.Tensor:
    """mean_b sum_i sqrt(a_i), a_i = mean_x M^i: masks (B, K, 1, H, W) -> ()."""
    return torch.sqrt(masks.float().mean((2, 3, 4)) + 1e-6).sum(1).mean()


def loss(self, model, batch, device, step):
    """TransportTask.loss + WEIGHT mask_sparsity of the pair's masks (read off the model's forward)."""
    seen = {}
    forward = model.forward

    def keep(*args, **kwargs):
        seen["out"] = forward(*args, **kwargs)
        return seen["out"]

    model.forward = keep
    try:
        total, logs = _loss(self, model, batch, device, step)
    finally:
        del model.forward
    term = mask_sparsity(seen["out"]["masks"])
    return total + WEIGHT * term, {**logs, "mask_sparsity": round(float(term.detach()), 4)}


if __name__ == "__main__":
    task_module.TransportTask.loss = loss
    from slotctl.cli import app

    sys.argv = ["slotctl", "train-transport", *sys.argv[1:]]
    app()
