"""What consistent mIoU does a mask that is nearly right score? The ground-truth masks of an episode file, perturbed
as a slot's mask could be (every mask a pixel or two off, or drawn on a coarser grid and upsampled), scored by
`metrics.miou_consistent` as `evaluate` scores a model: how close to exact a target like 0.90 asks the masks to be,
and whether one scene's objects are harder for their size than another's.

    python benchmarks/mask_tolerance.py DATA [DATA ...] [--json] [--save NAME]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from emit import emit

from slotctl import metrics
from slotctl.episodes import Dataset

SHIFTS = (1, 2)  # pixels
GRIDS = (32, 16)  # coarser label grids (f_dec's broadcast grid is 16 x 16 at 64 x 64)


def shifted(gt: torch.Tensor, d: int, both: bool, rng: np.random.Generator) -> torch.Tensor:
    """Each frame's label map moved by d pixels along x or y (a random axis and sign per frame), or along both."""
    n = len(gt)
    sx, sy = rng.choice([-d, d], n), rng.choice([-d, d], n)
    if not both:
        on_x = rng.integers(0, 2, n).astype(bool)
        sx, sy = np.where(on_x, sx, 0), np.where(on_x, 0, sy)
    return torch.stack([torch.roll(g, (int(a), int(b)), dims=(0, 1)) for g, a, b in zip(gt, sy, sx)])


def coarse(gt: torch.Tensor, grid: int, k: int) -> torch.Tensor:
    """Each entity's share of every cell of a grid x grid map, upsampled bilinearly; the largest share wins."""
    onehot = torch.nn.functional.one_hot(gt, k).permute(0, 3, 1, 2).float()
    shares = torch.nn.functional.avg_pool2d(onehot, gt.shape[-1] // grid)
    return torch.nn.functional.interpolate(shares, size=gt.shape[-2:], mode="bilinear", align_corners=False).argmax(1)


def score(pred: torch.Tensor, gt: torch.Tensor, episode: np.ndarray, legend: dict[int, str]) -> dict:
    """Consistent mIoU of label maps pred, and each entity's IoU against its own perturbed mask."""
    k = len(legend)
    iou = metrics.iou_matrix(pred, gt, k, k).numpy()
    present = metrics._present(gt, k)  # (N, K) bool: the entities in each frame, as evaluate counts them
    own = {legend[e]: round(float(iou[present[:, e], e, e].mean()), 3) for e in range(k) if present[:, e].any()}
    return {"miou_consistent": round(float(metrics.miou_consistent(pred, gt, episode, k, k).mean()), 3),
            "iou_by_entity": own}


def measure(path: Path, seed: int = 0) -> dict:
    ds = Dataset.open(path)
    eps = ds.split("all")
    masks = [ds.read(e, "masks") for e in eps]
    gt = torch.from_numpy(np.concatenate(masks)).long()
    episode = np.repeat([e.index for e in eps], [len(m) for m in masks])
    legend, rng = ds.legend, np.random.default_rng(seed)
    ds.close()
    out = {"data": str(path), "frames": len(gt), "size": int(gt.shape[-1]),
           "area_share_by_entity": {legend[e]: round(float((gt == e).float().mean()), 4) for e in legend}}
    for d in SHIFTS:
        out[f"shift_{d}px_one_axis"] = score(shifted(gt, d, False, rng), gt, episode, legend)
        out[f"shift_{d}px_both_axes"] = score(shifted(gt, d, True, rng), gt, episode, legend)
    for g in GRIDS:
        if gt.shape[-1] % g == 0 and g < gt.shape[-1]:
            out[f"grid_{g}"] = score(coarse(gt, g, len(legend)), gt, episode, legend)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("data", type=Path, nargs="+")
    p.add_argument("--json", action="store_true")
    p.add_argument("--save", help="also write results/bench/NAME.json")
    args = p.parse_args()
    emit({"files": [measure(d) for d in args.data]}, args.json, args.save, "Consistent mIoU of nearly right masks")


if __name__ == "__main__":
    main()
