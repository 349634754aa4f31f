"""A collected dataset as a robot's recordings would be: per episode, frame_NNNN.png and actions.csv and, where the
dataset has them, robot_NNNN.png (the robot's own silhouette, which a real robot draws from its joints and camera
calibration) and depth_NNNN.png (16-bit millimetres, as an RGB-D camera writes them); no masks, poses or camera. `slotctl import` reads it back like a real robot's.
Usage: as_recordings.py DATA OUT [--no-silhouettes]"""

from __future__ import annotations

import sys
from pathlib import Path

import cv2
import numpy as np

from slotctl import episodes


def main(data: str, out: str, *flags: str) -> None:
    ds = episodes.Dataset.open(data)
    silhouettes = ds.has("robot_mask") and "--no-silhouettes" not in flags
    for e in ds.episodes:
        d = Path(out) / f"episode_{e.index:04d}"
        d.mkdir(parents=True, exist_ok=True)
        for t, im in enumerate(ds.read(e, "images")):
            cv2.imwrite(str(d / f"frame_{t:04d}.png"), np.ascontiguousarray(im[:, :, ::-1]))
        for t, m in enumerate(ds.read(e, "robot_mask") if silhouettes else []):
            cv2.imwrite(str(d / f"robot_{t:04d}.png"), m * 255)
        for t, z in enumerate(ds.read(e, "depth") if ds.has("depth") else []):
            cv2.imwrite(str(d / f"depth_{t:04d}.png"), z)
        rows = (",".join(repr(float(x)) for x in a) for a in ds.read(e, "actions"))
        (d / "actions.csv").write_text("u0,v0,u1,v1\n" + "\n".join(rows) + "\n")
    print(f"{len(ds.episodes)} episodes -> {out}")


if __name__ == "__main__":
    main(*sys.argv[1:])
