"""Pictures: label maps in colour, image grids saved as PNG."""

from __future__ import annotations

from pathlib import Path

import numpy as np

PALETTE = np.array([[40, 40, 40], [160, 160, 170], [230, 40, 40], [40, 200, 60], [50, 90, 240], [240, 210, 40],
                    [220, 50, 220], [40, 210, 220], [250, 140, 30], [140, 80, 200], [120, 200, 120],
                    [200, 120, 120]], dtype=np.uint8)


def colour(labels: np.ndarray) -> np.ndarray:
    """Label map (..., H, W) -> RGB uint8 (..., H, W, 3)."""
    return PALETTE[np.asarray(labels) % len(PALETTE)]


def to_uint8(img) -> np.ndarray:
    """Float [0, 1] images (any leading dims, channels last) -> uint8."""
    return (np.clip(np.asarray(img, dtype=np.float32), 0, 1) * 255 + 0.5).astype(np.uint8)


def grid(rows: list[list[np.ndarray]], scale: int = 2, gap: int = 2) -> np.ndarray:
    """A grid of equally sized uint8 (H, W, 3) tiles, upscaled by `scale` (nearest), with white gaps."""
    h, w = rows[0][0].shape[:2]
    cols = max(len(r) for r in rows)
    H, W = h * scale, w * scale
    out = np.full((len(rows) * (H + gap) - gap, cols * (W + gap) - gap, 3), 255, dtype=np.uint8)
    for i, row in enumerate(rows):
        for j, tile in enumerate(row):
            big = np.repeat(np.repeat(tile, scale, 0), scale, 1)
            out[i * (H + gap): i * (H + gap) + H, j * (W + gap): j * (W + gap) + W] = big
    return out


def save_png(path: Path, image: np.ndarray) -> None:
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    Image.fromarray(image).save(tmp, format="PNG")
    tmp.replace(path)


def slot_panel(images, recon, masks, rgb, gt_masks=None, n: int = 4) -> np.ndarray:
    """Rows of: input, reconstruction, slot argmax, [ground truth], then each slot's masked reconstruction.

    images/recon (B, H, W, 3) float, masks (B, K, H, W) float, rgb (B, K, H, W, 3) float, gt_masks (B, H, W) int."""
    rows = []
    for b in range(min(n, len(images))):
        row = [to_uint8(images[b]), to_uint8(recon[b]), colour(masks[b].argmax(0))]
        if gt_masks is not None:
            row.append(colour(gt_masks[b]))
        row += [to_uint8(masks[b, k, ..., None] * rgb[b, k] + (1 - masks[b, k, ..., None])) for k in range(len(masks[b]))]
        rows.append(row)
    return grid(rows)
