"""The metrics the project is judged by (definitions: docs/architecture.md, "Metrics").

- mse: mean over pixels and channels of squared error on [0, 1] images.
- depth_mse (with --depth-target): mean over pixels with a reading of squared error on the depth target,
  clip((median d - d) / 25 cm, -1, 1).
- miou: per image, slots (argmax of the masks) matched one-to-one to the ground-truth entities present in that
  image so that the summed IoU is maximal; IoU = |A n B| / |A u B|; an unmatched entity scores 0; mean over
  entities, then over images.
- miou_consistent: one slot -> entity assignment per episode (maximal IoU summed over the episode's frames),
  held fixed for every frame; then as miou.
- per entity (diagnostics, not a target): each entity's IoU under the consistent assignment, averaged over the
  images it is in, and the share of its wrong pixels (its slot's pixels outside it, or its pixels outside its slot)
  that lie within one pixel of its ground-truth boundary: near 1 means its slot has the entity but not its outline.
- wilson_interval: a rate's 95 % Wilson score interval, the planner's success rates (k successes of n trials).
- visibility (diagnostics, the transport's claim is about it): each entity in each frame is in view (its mask at least
  HIDDEN of its largest in the episode), partly hidden (fewer pixels) or out of view (none, though in view elsewhere
  in the episode); the IoU under the consistent assignment split by the first two, and for the third the share of
  the image its slot still claims (0 is right: the slot waits for its object).
"""

from __future__ import annotations

from itertools import permutations

import numpy as np
import torch

from slotctl.models.depth import DEPTH_SCALE, depth_target  # noqa: F401 (depth_mse's target, re-exported)

HIDDEN = 0.8  # partly hidden: the entity's mask has under this share of its largest area in the episode
MAX_PERMUTATIONS = 50_000  # above this many slot->entity maps, fall back to per-image Hungarian


def depth_mse(pred: torch.Tensor, depth: torch.Tensor) -> torch.Tensor:
    """Mean over valid pixels of (D_hat - t)^2, t = depth_target(d): pred (B, 1, H, W), depth (B, H, W) mm."""
    t, valid = depth_target(depth, pred.device)
    return ((pred.float() - t) ** 2 * valid).sum() / valid.sum().clamp(min=1)


def wilson_interval(k: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """(p + z^2/2n -+ z sqrt(p(1 - p)/n + z^2/4n^2)) / (1 + z^2/n), p = k/n: the rate's 95 % interval; (0, 1) at
    n = 0."""
    if n <= 0:
        return 0.0, 1.0
    p, z2 = k / n, z * z
    mid, half = p + z2 / (2 * n), z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n))
    return max(0.0, (mid - half) / (1 + z2 / n)), min(1.0, (mid + half) / (1 + z2 / n))


def mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-image MSE (B,) of images in [0, 1], any layout."""
    return ((pred.float() - target.float()) ** 2).flatten(1).mean(1)


def mse_by_entity(pred: torch.Tensor, target: torch.Tensor, gt: torch.Tensor, num_entities: int) -> torch.Tensor:
    """Each entity's share of the MSE (E,): sum over its pixels (gt (N, H, W) labels) of the squared error (mean
    over channels) / all pixels; images (N, 3, H, W) in [0, 1]. The shares add up to the MSE."""
    err = ((pred.float() - target.float()) ** 2).mean(1).flatten()  # (N H W)
    return torch.bincount(gt.long().flatten(), weights=err, minlength=num_entities)[:num_entities] / err.numel()


def iou_matrix(pred: torch.Tensor, gt: torch.Tensor, num_slots: int, num_entities: int) -> torch.Tensor:
    """IoU (N, K, E) of every slot k against every entity e, from label maps pred (N, H, W) and gt (N, H, W)."""
    p = torch.nn.functional.one_hot(pred.long().flatten(1), num_slots).float()  # (N, P, K)
    g = torch.nn.functional.one_hot(gt.long().flatten(1), num_entities).float()  # (N, P, E)
    inter = torch.einsum("npk,npe->nke", p, g)
    union = p.sum(1)[:, :, None] + g.sum(1)[:, None, :] - inter
    return torch.where(union > 0, inter / union.clamp(min=1), torch.zeros_like(inter))


def _maps(k: int, e: int) -> np.ndarray | None:
    """All injective entity -> slot maps (P, min(E, K)) when there are few enough."""
    n = 1
    for i in range(min(e, k)):
        n *= k - i
    if n > MAX_PERMUTATIONS:
        return None
    return np.array(list(permutations(range(k), min(e, k))), dtype=np.int64)


def best_assignment(score: np.ndarray, present: np.ndarray) -> np.ndarray:
    """For each problem n, the slot given to each entity (N, E) maximising the summed score over present entities;
    -1 for entities left unmatched (more present entities than slots). score (N, K, E), present (N, E) bool."""
    n, k, e = score.shape
    out = np.full((n, e), -1, dtype=np.int64)
    maps = _maps(k, e)
    if maps is not None and e <= k:
        s = np.where(present[:, None, :], score, 0.0)  # absent entities do not pull the assignment
        total = s[:, maps, np.arange(e)].sum(-1)  # (N, P)
        out[:] = maps[total.argmax(1)]
        return out
    from scipy.optimize import linear_sum_assignment  # here: scipy's import is a second of every command's start

    for i in range(n):  # many slots and entities, or fewer slots than entities: Hungarian per problem
        s = np.where(present[i][None, :], score[i], 0.0)
        rows, cols = linear_sum_assignment(-s)
        out[i, cols] = rows
    return out


def assigned_iou(iou: np.ndarray, assign: np.ndarray, present: np.ndarray) -> np.ndarray:
    """Per-image mean over present entities of the IoU of the slot assigned to each (unmatched -> 0). (N,)"""
    return (_assigned_values(iou, assign) * present).sum(1) / np.maximum(present.sum(1), 1)


def _assigned_values(iou: np.ndarray, assign: np.ndarray) -> np.ndarray:
    """The IoU (N, E) of the slot assigned to each entity, 0 where it has none (assign -1)."""
    vals = np.take_along_axis(iou, np.clip(assign, 0, iou.shape[1] - 1)[:, None, :], axis=1)[:, 0, :]
    return np.where(assign >= 0, vals, 0.0)


def miou(pred: torch.Tensor, gt: torch.Tensor, num_slots: int, num_entities: int) -> np.ndarray:
    """Per-image Hungarian mIoU (N,) of slot label maps pred against entity maps gt."""
    iou = iou_matrix(pred, gt, num_slots, num_entities).numpy()
    present = _present(gt, num_entities)
    return assigned_iou(iou, best_assignment(iou, present), present)


def miou_consistent(pred: torch.Tensor, gt: torch.Tensor, episode: np.ndarray, num_slots: int,
                    num_entities: int) -> np.ndarray:
    """Per-image mIoU (N,) under one slot -> entity assignment per episode (IoU summed over its frames)."""
    iou = iou_matrix(pred, gt, num_slots, num_entities).numpy()
    present = _present(gt, num_entities)
    return assigned_iou(iou, consistent_assignment(iou, present, episode), present)


def consistent_assignment(iou: np.ndarray, present: np.ndarray, episode: np.ndarray) -> np.ndarray:
    """The slot of each entity (N, E), one per episode: maximal IoU (N, K, E) summed over the episode's frames."""
    eps, inverse = np.unique(episode, return_inverse=True)
    summed = np.zeros((len(eps), *iou.shape[1:]))
    np.add.at(summed, inverse, iou * present[:, None, :])
    ever = np.zeros((len(eps), iou.shape[2]), dtype=bool)
    np.logical_or.at(ever, inverse, present)
    return best_assignment(summed, ever)[inverse]


IN_VIEW, PART_HIDDEN, OUT_OF_VIEW, NEVER = 0, 1, 2, -1


def visibility(gt: torch.Tensor, episode: np.ndarray, num_entities: int, hidden: float = HIDDEN) -> np.ndarray:
    """(N, E) per frame and entity: IN_VIEW (mask area >= hidden x its largest in the episode), PART_HIDDEN (fewer
    pixels), OUT_OF_VIEW (none, though in view elsewhere in the episode) or NEVER (in no frame of the episode)."""
    area = torch.nn.functional.one_hot(gt.long().flatten(1), num_entities).sum(1).numpy()  # (N, E)
    _, inverse = np.unique(episode, return_inverse=True)
    peak = np.zeros((inverse.max() + 1, num_entities), dtype=area.dtype)
    np.maximum.at(peak, inverse, area)
    peak = peak[inverse]
    vis = np.where(area >= hidden * peak, IN_VIEW, PART_HIDDEN)
    vis = np.where(area == 0, OUT_OF_VIEW, vis)
    return np.where(peak == 0, NEVER, vis)


def by_visibility(pred: torch.Tensor, iou: np.ndarray, assign: np.ndarray, vis: np.ndarray, num_slots: int) -> dict:
    """Per entity (E,) and over all (entity, frame) pairs: the consistent assignment's IoU where the entity is in
    view and where it is partly hidden, and where it is out of view the share of the image its slot claims; the
    counts of each. NaN where a set is empty."""
    vals = _assigned_values(iou, assign)  # (N, E)
    share = torch.nn.functional.one_hot(pred.long().flatten(1), num_slots).float().mean(1).numpy()  # (N, K)
    claim = np.where(assign >= 0, np.take_along_axis(share, np.clip(assign, 0, num_slots - 1), axis=1), 0.0)
    out = {}
    for name, code, x in (("in_view", IN_VIEW, vals), ("hidden", PART_HIDDEN, vals), ("out_of_view", OUT_OF_VIEW, claim)):
        sel = vis == code
        n = sel.sum(0)
        out[name] = {"n": n, "value": np.where(n > 0, (x * sel).sum(0) / np.maximum(n, 1), np.nan),
                     "n_all": int(sel.sum()), "all": float((x * sel).sum() / sel.sum()) if sel.any() else float("nan")}
    return out


def slot_scores(pred: torch.Tensor, gt: torch.Tensor, episode: np.ndarray, num_slots: int,
                num_entities: int) -> dict[str, np.ndarray]:
    """miou and miou_consistent per image (N,), per entity (E,) entity_iou and edge_share, and the split by
    visibility (module docstring), from one IoU matrix and one per-episode assignment."""
    iou = iou_matrix(pred, gt, num_slots, num_entities).numpy()
    present = _present(gt, num_entities)
    assign = consistent_assignment(iou, present, episode)
    entity_iou, edge_share = _entity_breakdown(pred, gt, iou, present, assign)
    vis = visibility(gt, episode, num_entities)
    return {"miou": assigned_iou(iou, best_assignment(iou, present), present),
            "miou_consistent": assigned_iou(iou, assign, present), "entity_iou": entity_iou, "edge_share": edge_share,
            "visibility": by_visibility(pred, iou, assign, vis, num_slots)}


def _entity_breakdown(pred: torch.Tensor, gt: torch.Tensor, iou: np.ndarray, present: np.ndarray,
                      assign: np.ndarray, chunk: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Per entity (E,): IoU under assign averaged over the images it is in, and the share of its wrong pixels within
    1 px of its boundary (dilation minus erosion of its ground truth, 3x3). NaN for an entity in no image."""
    num_entities = iou.shape[2]
    n_in = present.sum(0)
    entity = np.where(n_in > 0, (_assigned_values(iou, assign) * present).sum(0) / np.maximum(n_in, 1), np.nan)
    wrong, near = np.zeros(num_entities), np.zeros(num_entities)
    pool = torch.nn.functional.max_pool2d
    for i in range(0, len(pred), chunk):  # (n, E, H, W) at a time
        g = torch.nn.functional.one_hot(gt[i:i + chunk].long(), num_entities).permute(0, 3, 1, 2).float()
        band = (pool(g, 3, 1, 1) - (-pool(-g, 3, 1, 1))) > 0
        slot = torch.from_numpy(assign[i:i + chunk])[:, :, None, None]
        err = ((pred[i:i + chunk, None] == slot) & (slot >= 0)) != (g > 0)
        err &= torch.from_numpy(present[i:i + chunk])[:, :, None, None]
        wrong += err.sum((0, 2, 3)).numpy()
        near += (err & band).sum((0, 2, 3)).numpy()
    return entity, np.where(wrong > 0, near / np.maximum(wrong, 1), np.nan)


def slot_count_accuracy(in_use: np.ndarray, gt: torch.Tensor, num_entities: int) -> float:
    """The share of frames whose slots in use (N,) equal the entities present (any pixel) in their masks (N, H, W)."""
    return float((slot_count_diff(in_use, gt, num_entities) == 0).mean())


def slot_count_error(in_use: np.ndarray, gt: torch.Tensor, num_entities: int) -> dict[str, float]:
    """The share of frames by slots in use minus entities present, {"-1": share, "0": share, "+2": ...}; its "0" is
    slot_count_accuracy."""
    values, counts = np.unique(slot_count_diff(in_use, gt, num_entities), return_counts=True)
    return {f"{v:+d}" if v else "0": float(c) / counts.sum() for v, c in zip(values, counts)}


def slot_count_diff(in_use: np.ndarray, gt: torch.Tensor, num_entities: int) -> np.ndarray:
    """Per frame (N,): slots in use minus the entities present (any pixel) in its mask; below 0, slots short."""
    return np.asarray(in_use) - _present(gt, num_entities).sum(1)


def _present(gt: torch.Tensor, num_entities: int) -> np.ndarray:
    counts = torch.nn.functional.one_hot(gt.long().flatten(1), num_entities).sum(1)
    return (counts > 0).numpy()
