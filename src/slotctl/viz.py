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


def draw_push(img: np.ndarray, action, colour_rgb=(255, 200, 0)) -> np.ndarray:
    """A copy of uint8 (H, W, 3) with the push a = (u0, v0, u1, v1) drawn as an arrow (normalised coordinates)."""
    import cv2

    h, w = img.shape[:2]
    u0, v0, u1, v1 = (float(x) for x in action)
    out = np.ascontiguousarray(img).copy()
    p0, p1 = (int(u0 * w), int(v0 * h)), (int(u1 * w), int(v1 * h))
    cv2.arrowedLine(out, p0, p1, colour_rgb, 1, cv2.LINE_AA, tipLength=0.3)
    return out


def draw_points(img: np.ndarray, points) -> np.ndarray:
    """A copy of uint8 (H, W, 3) with points (K, 2) (normalised (u, v)) drawn as dots in the palette's colours."""
    import cv2

    h, w = img.shape[:2]
    out = np.ascontiguousarray(img).copy()
    for k, (u, v) in enumerate(np.asarray(points, dtype=np.float64)):
        cv2.circle(out, (int(u * w), int(v * h)), 2, PALETTE[(k + 2) % len(PALETTE)].tolist(), -1, cv2.LINE_AA)
    return out


def line_plot(series: dict[str, list[float]], xlabel: str = "", ylabel: str = "", size=(640, 400),
              xs: dict[str, list[float]] | None = None,
              bands: dict[str, tuple[list[float], list[float]]] | None = None) -> np.ndarray:
    """A plain line chart (uint8 RGB) of named series against 1..n, or against their own x values (xs), axes with
    tick labels, a legend; bands: a series' (low, high) drawn as a pale area behind its line."""
    import cv2

    w, h = size
    img = np.full((h, w, 3), 255, np.uint8)
    left, right, top, bottom = 70, 20, 30, 50
    xs = xs or {name: list(range(1, len(v) + 1)) for name, v in series.items()}
    xlo = min(min(xs[n]) for n in series)
    xhi = max(max(xs[n]) for n in series)
    bands = bands or {}
    highest = max(max([*v, *bands.get(n, ((), ()))[1]]) for n, v in series.items())  # a band's high end counts too
    ymax = highest * (1.15 + 0.1 * len(series)) or 1.0  # headroom for the legend
    x = lambda u: int(left + (u - xlo) / max(xhi - xlo, 1e-9) * (w - left - right))  # noqa: E731
    y = lambda v: int(h - bottom - v / ymax * (h - top - bottom))  # noqa: E731
    font, grey = cv2.FONT_HERSHEY_SIMPLEX, (90, 90, 90)
    cv2.line(img, (left, h - bottom), (w - right, h - bottom), grey, 1)
    cv2.line(img, (left, top), (left, h - bottom), grey, 1)
    ticks = sorted({u for n in series for u in xs[n]})
    if len(ticks) > 10:  # many x values: five evenly spaced ticks
        ticks = np.linspace(xlo, xhi, 5).tolist()
    for u in ticks:
        label = f"{u:g}" if abs(u) < 1e5 else f"{u:.2e}"
        cv2.putText(img, label, (min(x(u) - 4 * len(label) // 2, w - 8 * len(label)), h - bottom + 16), font, 0.4, grey, 1, cv2.LINE_AA)
    for f in np.linspace(0, 1, 5):
        cv2.putText(img, f"{f * ymax:.4g}", (4, y(f * ymax) + 4), font, 0.35, grey, 1, cv2.LINE_AA)
    cv2.putText(img, xlabel, (w // 2 - 50, h - 12), font, 0.45, grey, 1, cv2.LINE_AA)
    cv2.putText(img, ylabel, (4, 12), font, 0.45, grey, 1, cv2.LINE_AA)
    colour = {name: tuple(int(v) for v in PALETTE[2 + s % (len(PALETTE) - 2)]) for s, name in enumerate(series)}
    for name, (lo, hi) in bands.items():  # every band first, so no band pales another series' line
        area = [[x(u), y(v)] for u, v in [*zip(xs[name], hi), *reversed(list(zip(xs[name], lo)))]]
        shade = img.copy()
        cv2.fillPoly(shade, [np.array(area, np.int32)], colour[name], cv2.LINE_AA)
        img[:] = cv2.addWeighted(shade, 0.15, img, 0.85, 0)
    for s, (name, vals) in enumerate(series.items()):
        c = colour[name]
        pts = np.array([[x(u), y(v)] for u, v in zip(xs[name], vals)], np.int32)
        cv2.polylines(img, [pts], False, c, 2, cv2.LINE_AA)
        for p in pts:
            cv2.circle(img, tuple(int(q) for q in p), 3, c, -1, cv2.LINE_AA)
        cv2.putText(img, name, (left + 10, top + 16 + 18 * s), font, 0.45, c, 1, cv2.LINE_AA)
    return img


def save_gif(path: Path, frames: list[np.ndarray], ms: int = 400) -> None:
    """An animated GIF of uint8 (H, W, 3) frames, looping, written atomically."""
    from PIL import Image

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    imgs = [Image.fromarray(f) for f in frames]
    imgs[0].save(tmp, format="GIF", save_all=True, append_images=imgs[1:], duration=ms, loop=0)
    tmp.replace(path)


def load_image(path, name: str | None = None) -> np.ndarray:
    """uint8 RGB (H, W, 3) of an image file (a path, or a binary file object called `name`); a ValueError naming
    it if it cannot be read."""
    from PIL import Image, UnidentifiedImageError

    name = name or str(path)
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"))
    except FileNotFoundError:
        raise ValueError(f"{name}: no such image file")
    except (UnidentifiedImageError, OSError) as exc:
        raise ValueError(f"{name}: not a readable image ({type(exc).__name__})")


def resize(img: np.ndarray, size: int) -> np.ndarray:
    """Square uint8 image resized to size x size (area interpolation when shrinking)."""
    import cv2

    interp = cv2.INTER_AREA if img.shape[0] > size else cv2.INTER_LINEAR
    return cv2.resize(img, (size, size), interpolation=interp)
