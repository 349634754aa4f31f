"""Evaluation of dynamics checkpoints: single-step MSE and mIoU at t+1, long-horizon rollout MSE, pictures."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from slotctl import checkpoint, episodes, precision
from slotctl.data import Frames, to_float
from slotctl import metrics
from slotctl.loaders import decode_images, encode_states, load_world, take
from slotctl.models.config import MODEL_NAMES

GT_ARRAYS = tuple(n for n in episodes.GROUND_TRUTH if n != "masks")  # the poses; with the masks, ForwGNN's input
MOVED_M = 0.005  # a push moved an object when one of them moved more than this in the table plane (metres)


def displacements(poses: list[np.ndarray]) -> np.ndarray:
    """(tuples, objects): how far each push moved each object in the table plane (metres), over every
    (I_t, a_t, I_t+1) of episodes with object positions (T + 1, objects, 3)."""
    return np.concatenate([np.linalg.norm(p[1:, :, :2] - p[:-1, :, :2], axis=-1) for p in poses])


def any_moved(disp: np.ndarray) -> np.ndarray:
    """Displacements (tuples, objects) -> (tuples,) bool: the push moved an object more than MOVED_M (a push can
    move the arm alone)."""
    return disp.max(-1) > MOVED_M


def moved_objects(poses: list[np.ndarray]) -> np.ndarray:
    """(tuples,) bool: whether each push of these episodes' object positions moved an object (any_moved)."""
    return any_moved(displacements(poses))


@torch.no_grad()
def evaluate_one(world, ck: checkpoint.Checkpoint, frames: Frames, actions: list[np.ndarray],
                 num_entities: int, device, horizon: int = 10, disp: np.ndarray | None = None,
                 legend: dict[int, str] | None = None, gt: dict | None = None) -> dict:
    """Metrics of one dynamics model on every (I_t, a_t, I_t+1) of the frames' episodes and H-step rollouts, beside
    two references on the same tuples: `no_change` (z^{t+1} = z^t, decoded alike: a model that learned nothing)
    and `ceiling` (I_t+1 decoded from its own state: the best any dynamics over this state can do; for KINet the
    keypoints of I_t+1 drawn with I_t's features). With the objects' displacements `disp` (tuples, objects): the
    1-step error of each split by whether the push moved an object, and `slot_error`, where in z the error is;
    `mse_by_entity`, each entity's pixels' share of the 1-step image MSE (the shares add up to it).
    `gt` (per frame: masks, object_pos, object_quat, eef_pos) is what ForwGNN encodes from. mIoU is None for a
    world without masks (KINet)."""
    dev = torch.device(device)
    z, ctx = encode_states(world, frames.images, dev, gt)
    n, off = frames.lengths, frames.offsets
    t_idx = np.concatenate([o + np.arange(k - 1) for o, k in zip(off, n)])  # every frame that has a next frame
    t_sel = torch.from_numpy(t_idx)
    ctx_t = take(ctx, t_sel)  # each prediction is drawn with its source frame's features (KINet)
    acts = torch.from_numpy(np.concatenate(actions)).float()
    with precision.autocast(dev):
        z1 = torch.cat([world.step(z[t_idx[i:i + 512]].to(dev), acts[i:i + 512].to(dev)).float().cpu()
                        for i in range(0, len(t_idx), 512)])
    img1, lab1 = decode_images(world, z1, dev, ctx=ctx_t)
    nxt = torch.from_numpy(t_idx + 1)
    truth = to_float(frames.images[nxt], "cpu", channels_last=False)
    ep_of = np.repeat(np.arange(len(n)), n - 1)
    k = z.shape[1]
    masks = world.has_masks and frames.masks is not None  # KINet has none; imported recordings have no truth
    gt1 = frames.masks[nxt] if masks else None  # the true masks of every I_t+1
    miou = (lambda lab: metrics.miou(lab, gt1, k, num_entities)) if masks else (lambda lab: None)
    mse1, miou1 = metrics.mse(img1, truth), miou(lab1)
    miou1c = metrics.miou_consistent(lab1, gt1, ep_of, k, num_entities) if masks else None
    refs, own_labels, by_entity = {}, None, {}
    share = lambda img: [round(float(v), 6) for v in metrics.mse_by_entity(img, truth, gt1, num_entities)]  # noqa: E731
    if masks:
        by_entity["model"] = share(img1)
    for name, zs in (("no_change", z[t_sel]), ("ceiling", z[nxt])):
        img, lab = decode_images(world, zs, dev, ctx=ctx_t)
        refs[name] = (metrics.mse(img, truth), miou(lab))
        own_labels = lab
        if masks:
            by_entity[name] = share(img)
    moved = None if disp is None else any_moved(disp)
    slot_error = _slot_error(z[t_sel], z1, z[nxt], own_labels, gt1, disp, world.appearance_dim,
                             num_entities, legend or {}) if masks else {}
    roll, h = _rollout_mse(world, z, ctx, frames, actions, horizon, dev)
    mean_iou = lambda v: None if v is None else round(float(v.mean()), 4)  # noqa: E731
    by_push = {}
    for name, sel in (("moved", moved), ("still", None if moved is None else ~moved)):
        if sel is not None and sel.any():
            s = torch.from_numpy(sel)
            by_push[name] = {"n": int(sel.sum()), "mse_1step": round(float(mse1[s].mean()), 6),
                             "miou_1step": mean_iou(None if miou1 is None else miou1[sel]),
                             **{f"{r}_mse": round(float(refs[r][0][s].mean()), 6) for r in refs}}
    model = ck.meta["model"]["model"]
    return {"kind": "dynamics", "checkpoint": str(ck.path), "model": model, "name": MODEL_NAMES[model],
            "step": ck.meta["step"], "mse_1step": round(float(mse1.mean()), 6), "miou_1step": mean_iou(miou1),
            "miou_1step_consistent": mean_iou(miou1c),
            "rollout_mse": [round(float(v), 6) for v in roll], "horizon": h,
            **{r: {"mse_1step": round(float(e.mean()), 6), "miou_1step": mean_iou(m)}
               for r, (e, m) in refs.items()},
            "by_push": by_push, "slot_error": slot_error,
            "mse_by_entity": {(legend or {}).get(e, str(e)): {who: v[e] for who, v in by_entity.items()}
                              for e in range(num_entities)} if by_entity else {},
            "n_tuples": int(len(t_idx)), "n_episodes": int(len(n))}


def _rollout_mse(world, z: torch.Tensor, ctx, frames: Frames, actions: list[np.ndarray], horizon: int,
                 dev: torch.device) -> tuple[torch.Tensor, int]:
    """(MSE at each step h = 1..H of rollouts from each episode's first state with its own pushes, fed their own
    predictions, H): H = horizon or the shortest episode. Rollouts are drawn with frame 0's features (KINet)."""
    n, off = frames.lengths, frames.offsets
    h = int(min(horizon, (n - 1).min()))
    a0 = torch.from_numpy(np.stack([a[:h] for a in actions])).float()
    start = torch.from_numpy(off)
    with precision.autocast(dev):
        zh = world(z[start].to(dev), a0.to(dev)).float().cpu()  # (E, h, K, d)
    ctx_h = take(take(ctx, start), torch.arange(len(n)).repeat_interleave(h))
    imgh, _ = decode_images(world, zh.flatten(0, 1), dev, ctx=ctx_h)
    truth_h = to_float(frames.images[torch.from_numpy(off[:, None] + np.arange(1, h + 1)).flatten()], "cpu",
                       channels_last=False)
    return metrics.mse(imgh, truth_h).reshape(len(n), h).mean(0), h


def ground_truth(ds: episodes.Dataset, frames: Frames) -> dict | None:
    """Per frame of `frames`: masks, object_pos, object_quat and eef_pos (ForwGNN's input), None if any is absent."""
    try:
        arrays = {name: torch.from_numpy(np.concatenate([ds.read(e, name) for e in frames.episodes]))
                  for name in GT_ARRAYS}
    except KeyError:
        return None
    return {**arrays, "masks": frames.masks}


def _slot_error(z0: torch.Tensor, z1: torch.Tensor, z_true: torch.Tensor, own_labels: torch.Tensor, gt: torch.Tensor,
                disp: np.ndarray | None, slot_dim: int, num_entities: int, legend: dict[int, str]) -> dict:
    """Where in z the 1-step error is: per entity (each slot labelled, per tuple, by the entity its own mask at t+1
    overlaps most), the mean squared error of the predicted z^{t+1} against the true one in the appearance part
    z[:d] and in the frame [p, s], beside no change's; over all tuples, and over those where the entity moved (an
    object: more than MOVED_M; the background never; the robot with every push)."""
    iou = metrics.iou_matrix(own_labels, gt, z1.shape[1], num_entities)  # (N, K, E)
    ent = torch.where(iou.amax(-1) > 0, iou.argmax(-1), torch.full_like(iou.argmax(-1), -1))  # (N, K)
    parts = {"appearance": slice(0, slot_dim), **({"frame": slice(slot_dim, None)} if z1.shape[-1] > slot_dim else {})}
    err = {"model": (z1 - z_true) ** 2, "no_change": (z0 - z_true) ** 2}  # (N, K, d + 4)
    out = {}
    for e in range(num_entities):
        row, sets = {}, {"all": torch.ones(len(z1), dtype=torch.bool)}
        if disp is not None and e >= 2:
            sets["moved"] = torch.from_numpy(disp[:, e - 2] > MOVED_M)
        for set_name, rows in sets.items():
            sel = (ent == e) & rows[:, None]
            if not sel.any():
                continue
            row[set_name] = {"n": int(sel.sum()), **{f"{part}{'' if who == 'model' else '_no_change'}":
                             round(float(err[who][sel][:, sl].mean()), 6) for part, sl in parts.items() for who in err}}
        if row:
            out[legend.get(e, str(e))] = row
    return out


def evaluate(ckpts: list[str | Path], data: str | Path, split: str = "valid", device: str = "cpu",
             horizon: int = 10, plot: Path | None = None) -> dict:
    """The first checkpoint's metrics at the top level; with several, every one under `compare` and one plot."""
    ds = episodes.Dataset.open(data)
    frames = Frames(ds, split, "memory", with_masks=True)
    actions = [ds.read(e, "actions") for e in frames.episodes]
    try:
        disp = displacements([ds.read(e, "object_pos") for e in frames.episodes])
    except KeyError:  # no object poses in this file: no moved / still split
        disp = None
    results, gt = [], None
    for c in ckpts:
        world, ck = load_world(c)
        if ds.size != world.image_size:
            raise ValueError(f"{data}: images are {ds.size}px but {ck.path} works on {world.image_size}px")
        if world.needs_gt:
            gt = gt or ground_truth(ds, frames)
            if gt is None:
                raise ValueError(f"{data}: has no ground truth (masks, poses), which {ck.path} (ForwGNN) encodes "
                                 "every frame from")
            if world.cfg.num_slots != len(ds.legend):
                raise ValueError(f"{data}: has {len(ds.legend)} entities but {ck.path} (ForwGNN) has a node for each "
                                 f"of {world.cfg.num_slots}")
        world.to(device)
        results.append(evaluate_one(world, ck, frames, actions, len(ds.legend), device, horizon, disp, ds.legend,
                                    gt if world.needs_gt else None))
    out = {**results[0], "data": str(data), "split": split, "plot": str(plot) if plot else None,
           "precision": precision.active(device)}
    if frames.masks is None:
        from slotctl.eval.transport import NO_MASKS

        out["miou_error"] = NO_MASKS.format(data=data)
    if len(results) > 1:
        out["compare"] = results
    if plot is not None:
        from slotctl.viz import line_plot, save_png

        save_png(plot, line_plot({f"{r['name']} ({Path(r['checkpoint']).parent.name})": r["rollout_mse"]
                                  for r in results}, xlabel="prediction step", ylabel="image MSE"))
    return out
