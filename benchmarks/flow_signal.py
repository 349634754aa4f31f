"""Is optical flow between the frames of a push a usable training target (issue 49's motion signal)? Computes
OpenCV's DIS flow (preset medium) between consecutive frames of an episode file and measures it against the
ground-truth masks, which training never sees: the mean flow magnitude (pixels) on each entity, the share of
pixels that are table in both frames yet read more than 1 px of flow (the table never moves: every such pixel is an
error), and the flow on objects whose mask moved against those whose mask stayed.

    python benchmarks/flow_signal.py DATA [DATA ...] [--episodes 40] [--json] [--save NAME]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from emit import emit

from slotctl.episodes import Dataset

MOVED_IOU = 0.95  # an object whose mask overlaps its next frame's by less than this moved


def pair_flows(images: np.ndarray) -> np.ndarray:
    """uint8 (n, H, W, 3) frames -> (n - 1, H, W) DIS flow magnitudes from each frame to the next."""
    import cv2

    dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    grey = [cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in images]
    return np.stack([np.linalg.norm(dis.calc(a, b, None), axis=-1) for a, b in zip(grey[:-1], grey[1:])])


def measure(path: Path, n_episodes: int) -> dict:
    ds = Dataset.open(path)
    k = len(ds.legend)
    sums, counts = np.zeros(k), np.zeros(k)
    table_wrong, table_px, still, moved = 0, 0, [], []
    for e in ds.split("all")[:n_episodes]:
        mag, masks = pair_flows(ds.read(e, "images")), ds.read(e, "masks")
        m0, m1 = masks[:-1], masks[1:]
        onehot = m0[..., None] == np.arange(k)  # (n - 1, H, W, K)
        sums += (onehot * mag[..., None]).sum((0, 1, 2))
        counts += onehot.sum((0, 1, 2))
        table = (m0 == 0) & (m1 == 0)
        table_wrong, table_px = table_wrong + int((table & (mag > 1)).sum()), table_px + int(table.sum())
        for j in range(2, k):  # the objects (0 is the table, 1 the robot)
            a, b = m0 == j, m1 == j
            both, either = (a & b).sum((1, 2)), (a | b).sum((1, 2))
            seen = (a.sum((1, 2)) >= 4) & (b.sum((1, 2)) >= 4) & (both > 0)
            flow_on = (mag * (a & b)).sum((1, 2)) / np.maximum(both, 1)
            iou = both / np.maximum(either, 1)
            still += list(flow_on[seen & (iou >= MOVED_IOU)])
            moved += list(flow_on[seen & (iou < MOVED_IOU)])
    ds.close()
    return {"data": str(path), "episodes": min(n_episodes, len(ds.split("all"))),
            "flow_px_by_entity": {ds.legend[j]: round(float(sums[j] / counts[j]), 2) for j in range(k) if counts[j]},
            "table_px_over_1px": round(table_wrong / max(table_px, 1), 3),
            "flow_px_unmoved_objects": round(float(np.mean(still)), 2), "n_unmoved": len(still),
            "flow_px_moved_objects": round(float(np.mean(moved)), 2), "n_moved": len(moved)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("data", type=Path, nargs="+")
    p.add_argument("--episodes", type=int, default=40)
    p.add_argument("--json", action="store_true")
    p.add_argument("--save", help="also write results/bench/NAME.json")
    args = p.parse_args()
    emit({"files": [measure(d, args.episodes) for d in args.data]}, args.json, args.save, "Optical flow between a push's frames as a target")


if __name__ == "__main__":
    main()
