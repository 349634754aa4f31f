"""Whether a label-free score picks the fine-tune that splits no object (issue 53): each RUN's checkpoint (its latest,
or STEP) read on one split of DATA with the images and robot silhouettes alone, never masks: the reconstruction MSE,
the sparse mask term sum_i sqrt(mean_x M^i) (train/transport.py mask_sparsity, per frame), the training objective
MSE + w * that (w the run's own weight) and the mean slots in use, by the rule alone and recounted.

    python benchmarks/label_free_count.py DATA RUN [RUN ...] [--split valid] [--step N] [--json] [--save NAME]
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import torch
from emit import emit

from slotctl import checkpoint, episodes, metrics
from slotctl.data import Frames
from slotctl.loaders import load_transport
from slotctl.probes import forward_batches
from slotctl.train.transport import mask_sparsity


@torch.no_grad()
def scores(model, frames: Frames, batch: int = 64) -> dict:
    """Mean MSE, sparse term and slots in use over `frames` under the model's own config."""
    mse, sparse, in_use = [], 0.0, []
    extra = frames.encode_inputs(slice(None))
    for x, out in forward_batches(model, frames.images, torch.device("cpu"), batch, **extra):
        mse.append(metrics.mse(out["recon"].float().clamp(0, 1), x))
        sparse += float(mask_sparsity(out["masks"])) * len(x)  # the training term, a batch mean: weighed by frames
        in_use.append(out["keep"].float().sum(1).round())
    m, s = torch.cat(mse).mean().item(), sparse / len(frames.images)
    return {"mse": round(m, 6), "sparse": round(s, 4), "objective": round(m + model.cfg.mask_sparsity * s, 6),
            "slots_in_use": round(torch.cat(in_use).mean().item(), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data")
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--split", default="valid")
    ap.add_argument("--step", type=int, default=None, help="read RUN/step_000N.pt instead of the latest")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--save", default=None)
    args = ap.parse_args()
    ds = episodes.Dataset.open(args.data)
    frames = Frames(ds, args.split, "memory", with_masks=False,
                    extras=("robot_mask",) if ds.has("robot_mask") else ())
    rows = []
    for run in args.runs:
        path = Path(run) / f"step_{args.step:07d}.pt" if args.step is not None else Path(run)
        ck = checkpoint.load(path, kind="transport")
        model = load_transport(ck).eval()
        stored = model.cfg
        for name, setting in (("rule", dict(seed_error=0.0, merge_gain=0.0)), ("recount", {})):
            model.cfg = dataclasses.replace(stored, **setting)
            torch.manual_seed(0)
            rows.append({"run": run, "step": ck.meta["step"], "reading": name, "mask_sparsity": stored.mask_sparsity,
                         **scores(model, frames)})
        model.cfg = stored
    emit({"data": args.data, "split": args.split, "frames": len(frames.images), "runs": rows}, args.json, args.save,
         title="Label-free scores of --slots auto fine-tunes")


if __name__ == "__main__":
    main()
