"""Long-horizon prediction: from I_0 and pushes a_0..a_{h-1}, z^{t+1} = dynamics(z^t, a_t) recurrently, each decoded."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from slotctl import episodes, precision
from slotctl.eval.config import RolloutConfig
from slotctl.loaders import decode_images, encode_states, load_world, take


def read_actions(path: Path) -> np.ndarray:
    """A JSON list of pushes [[u0, v0, u1, v1], ...] in [0, 1]; a one-line ValueError when malformed."""
    try:
        raw = json.loads(Path(path).read_text())
    except FileNotFoundError:
        raise ValueError(f"{path}: no such actions file")
    except json.JSONDecodeError as exc:
        raise ValueError(f"{path}: not valid JSON ({exc.msg}, line {exc.lineno})")
    if isinstance(raw, dict):
        raw = raw.get("actions")
    if not isinstance(raw, list) or not raw:
        raise ValueError(f"{path}: expected a non-empty JSON list of pushes [u0, v0, u1, v1]")
    try:
        a = np.asarray(raw, dtype=np.float32)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: every push must be 4 numbers [u0, v0, u1, v1]")
    if a.ndim != 2 or a.shape[1] != 4:
        raise ValueError(f"{path}: every push must be 4 numbers [u0, v0, u1, v1], got shape {list(a.shape)}")
    if not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
        raise ValueError(f"{path}: push coordinates must be finite and in [0, 1] (normalised image coordinates)")
    return a


def rollout(ckpt: Path, cfg: RolloutConfig = RolloutConfig()) -> dict:
    """Predict, write frames, masks, a strip, a GIF and rollout.json; returns the summary."""
    from slotctl.viz import to_uint8

    cfg.validate()
    precision.use(cfg.precision)
    dev = torch.device(precision.pick_device(cfg.device))
    world, ck = load_world(ckpt)
    first, acts, truth, gt = _start(world, ck, cfg)
    world.to(dev)
    z0, ctx = encode_states(world, torch.from_numpy(first[None].copy()), dev, gt)
    with torch.no_grad(), precision.autocast(dev):
        zs = world(z0.to(dev), torch.from_numpy(acts)[None].to(dev)).float().cpu()[0]  # (h, K, d)
    steps = len(acts) + 1  # every frame is drawn with frame 0's features (KINet)
    pred, labels = decode_images(world, torch.cat([z0, zs]), dev, ctx=take(ctx, torch.zeros(steps, dtype=torch.long)))
    pred = to_uint8(pred.permute(0, 2, 3, 1).numpy())
    labels = labels.numpy() if labels is not None else None
    _pictures(cfg.out, first, acts, truth, pred, labels, torch.cat([z0, zs]))
    out = cfg.out
    summary = {"checkpoint": str(ck.path), "model": ck.meta["model"]["model"], "horizon": int(len(acts)),
               "actions": acts.round(5).tolist(), "out": str(out), "strip": str(out / "strip.png"),
               "gif": str(out / "rollout.gif"), "precision": precision.active(dev),
               "source": {"data": str(cfg.data), "episode": cfg.episode} if cfg.data is not None
               else {"image": str(cfg.image)}}
    if truth is not None:
        err = ((pred[1:].astype(np.float32) - truth.astype(np.float32)) / 255.0) ** 2
        summary["mse"] = [round(float(v), 6) for v in err.reshape(len(err), -1).mean(1)]
    (out / "rollout.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def _start(world, ck, cfg: RolloutConfig):
    """(I_0 uint8 (H, W, 3), pushes (h, 4), the true frames I_1..I_h or None, I_0's ground truth for ForwGNN)."""
    size, truth, gt = world.image_size, None, None
    if cfg.data is not None:
        ds = episodes.Dataset.open(cfg.data)
        eps = {e.index: e for e in ds.episodes}
        if cfg.episode not in eps:
            raise ValueError(f"{cfg.data}: no episode {cfg.episode} (it holds {len(eps)} episodes, "
                             f"indices {min(eps)}..{max(eps)})")
        if ds.size != size:
            raise ValueError(f"{cfg.data}: images are {ds.size}px but {ck.path} works on {size}px")
        ep = eps[cfg.episode]
        frames = ds.read(ep, "images")
        acts = ds.read(ep, "actions").astype(np.float32)[:cfg.horizon]
        first, truth = frames[0], frames[1:len(acts) + 1]
        if world.needs_gt:
            try:
                gt = {name: torch.from_numpy(ds.read(ep, name, slice(0, 1))) for name in episodes.GROUND_TRUTH}
            except KeyError:
                raise ValueError(f"{cfg.data}: has no ground truth (masks, poses), which {ck.path} (ForwGNN) encodes "
                                 "from")
        return first, acts, truth, gt
    from slotctl.viz import load_image

    if world.needs_gt:
        raise ValueError(f"{ck.path} is a ForwGNN: it encodes a frame from its ground truth (masks, poses), which "
                         "an image lacks; roll it out with --data DATA --episode I")
    if cfg.image is None or cfg.actions is None:
        raise ValueError("give --data DATA --episode I, or --image I0.png --actions actions.json")
    first = load_image(cfg.image)
    if first.shape[:2] != (size, size):
        raise ValueError(f"{cfg.image}: image is {first.shape[1]}x{first.shape[0]} but {ck.path} works on "
                         f"{size}x{size}; resize it first")
    return first, read_actions(cfg.actions)[:cfg.horizon], None, None


def _pictures(out: Path, first, acts, truth, pred, labels, zs) -> None:
    """Each predicted frame (and its masks), the strip (truth / prediction / masks or keypoints) and the GIF."""
    from slotctl.viz import colour, draw_points, draw_push, grid, save_gif, save_png

    out.mkdir(parents=True, exist_ok=True)
    for t in range(len(pred)):
        save_png(out / f"pred_{t:03d}.png", pred[t])
        if labels is not None:
            save_png(out / f"masks_{t:03d}.png", colour(labels[t]))
    top = [draw_push(first, acts[0])] + ([draw_push(truth[t], acts[t + 1]) if t + 1 < len(acts) else truth[t]
                                          for t in range(len(acts))] if truth is not None else [])
    mid = [draw_push(pred[t], acts[t]) if t < len(acts) else pred[t] for t in range(len(pred))]
    if labels is not None:
        last = [colour(x) for x in labels]
    else:  # keypoints (KINet): each one's predicted place on the predicted frame
        uv = ((zs[..., -4:-2].flip(-1) + 1) / 2).numpy()
        last = [draw_points(pred[t], uv[t]) for t in range(len(pred))]
    rows = ([top] if truth is not None else []) + [mid, last]
    save_png(out / "strip.png", grid(rows))
    frames_gif = [grid([[top[t], mid[t]]] if truth is not None else [[mid[t]]], scale=3) for t in range(len(pred))]
    save_gif(out / "rollout.gif", frames_gif)
