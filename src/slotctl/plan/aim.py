"""Pushes aimed on the table: where a slot's object stands, and how far short of its goal a push ends, calibrated
from the robot's own pushes (no labels).

A slot's centre p is the middle of what the camera sees of its object (its top and its near face), which on the
table plane H(p) lies some centimetres beyond the object's footprint; pushes go along the table. After a push that
carried an object, the object rests one reach R past the push's end e along its direction u, so
H(p^{t+1}) - e = delta + R u over many pushes: a least-squares fit of the offset delta and the reach R.
"""

from __future__ import annotations

import torch

MIN_MOVE_CM = 2.0  # a slot carried by a push moved at least this far on the table ...
MIN_ALIGN = 0.8  # ... and along the push (cosine), which tells it from the arm and from knocked neighbours
MIN_PUSHES = 20  # fewer carried objects than this calibrate nothing
OUTLIER_CM = 3.0  # the fit is done again without the observations it misses by more than this
MARGIN_CM = 2.0  # an aimed push starts this far behind the object's back, reach included


def centre_uv(z: torch.Tensor) -> torch.Tensor:
    """The slots' centres p = z[..., -4:-2] ([y, x] in (-1, 1)) as (u, v) in (0, 1), the pushes' coordinates:
    (..., K, d) -> (..., K, 2)."""
    return (z[..., -4:-2].flip(-1) + 1) / 2


def on_plane(z: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """The slots' centres (..., K, d) taken onto the table by the homography h (3, 3): (x, y) in cm, (..., K, 2)."""
    return to_table(centre_uv(z), h)


def to_table(uv: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Image points (..., 2) in normalised (u, v) onto the table by h (3, 3): (x, y) in cm."""
    q = uv.float() @ h[:, :2].T + h[:, 2]
    return 100 * q[..., :2] / q[..., 2:]


def to_image(xy: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """Table points (..., 2) in cm into the image by the inverse of h: normalised (u, v)."""
    hi = torch.linalg.inv(h)
    q = (xy / 100) @ hi[:, :2].T + hi[:, 2]
    return q[..., :2] / q[..., 2:]


def calibrate(z: torch.Tensor, actions: torch.Tensor, h: torch.Tensor, objects: torch.Tensor) -> dict | None:
    """delta (cm) and R (cm) from pushes: z (N, 2, K, d) the slots before and after each push a (N, 4), h the
    image-to-table homography, objects (K,) bool the slots that may be objects. None when too few carried."""
    before, after = on_plane(z[:, 0], h), on_plane(z[:, 1], h)  # (N, K, 2)
    ends = to_table(actions.reshape(-1, 2, 2), h)  # (N, 2, 2): start, end
    u = ends[:, 1] - ends[:, 0]
    u = u / u.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    move = after - before
    dist = move.norm(dim=-1)
    carried = (dist > MIN_MOVE_CM) & ((move * u[:, None]).sum(-1) > MIN_ALIGN * dist) & objects[None]
    n, k = carried.nonzero(as_tuple=True)
    if len(n) < MIN_PUSHES:
        return None
    y = (after[n, k] - ends[n, 1]).reshape(-1)  # (2M,): x then y of each carried object
    x = torch.zeros(len(n), 2, 3)
    x[:, 0, 0], x[:, 1, 1], x[:, :, 2] = 1, 1, u[n]
    x = x.reshape(-1, 3)
    keep = torch.ones(len(n), dtype=torch.bool)
    for _ in range(2):
        rows = keep.repeat_interleave(2)
        sol = torch.linalg.lstsq(x[rows].double(), y[rows, None].double()).solution[:, 0].float()
        keep = ((x @ sol - y).reshape(-1, 2).norm(dim=-1) < OUTLIER_CM)
        if int(keep.sum()) < MIN_PUSHES:
            return None
    return {"offset_cm": [round(float(sol[0]), 3), round(float(sol[1]), 3)], "reach_cm": round(float(sol[2]), 3),
            "pushes": int(keep.sum())}


def aimed_on_table(z: torch.Tensor, z_goal: torch.Tensor, w: torch.Tensor, h: torch.Tensor, aim: dict) -> torch.Tensor:
    """Pushes (M, 4) that carry each slot i with w_i > 0 to its goal, aimed on the table: its object stands at
    b_i = H(p_i) - delta, and a push from R + MARGIN_CM behind b_i toward b^G_i ends R short of b^G_i. (u, v)."""
    delta = torch.tensor(aim["offset_cm"])
    b, bg = on_plane(z, h) - delta, on_plane(z_goal, h) - delta
    d = bg - b
    u = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    r = aim["reach_cm"]
    pushes = to_image(torch.stack([b - (r + MARGIN_CM) * u, bg - r * u], dim=1), h).reshape(-1, 4)
    return pushes[(w > 0) & (d.norm(dim=-1) > 1.0)]


def calibrate_episodes(slots: torch.Tensor, lengths, actions: torch.Tensor, h: torch.Tensor) -> dict | None:
    """calibrate over a dataset's pushes: slots (F, K, d) of episodes back to back with lengths (E,) frames each
    (pushes + 1) and their pushes (F - E, 4). The arm's slot is the one most often carried > MIN_MOVE_CM (every push
    moves it), the background's the widest; neither is an object."""
    last = torch.cumsum(torch.as_tensor(lengths), 0) - 1
    first = torch.ones(len(slots), dtype=torch.bool)
    first[last] = False  # frames with a push after them
    idx = first.nonzero()[:, 0]
    z = torch.stack([slots[idx], slots[idx + 1]], dim=1)
    moved = (on_plane(z[:, 1], h) - on_plane(z[:, 0], h)).norm(dim=-1) > MIN_MOVE_CM
    objects = torch.ones(slots.shape[1], dtype=torch.bool)
    objects[int(moved.float().mean(0).argmax())] = False
    objects[int(slots[..., -2:].mean((0, 2)).argmax())] = False
    return calibrate(z, actions, h, objects)


def calibrate_dataset(ds, table, h: torch.Tensor) -> dict | None:
    """calibrate_episodes over an episodes.Dataset's pushes and its slotcache.SlotTable (both in ds.split("all")'s
    order)."""
    actions = torch.cat([torch.from_numpy(ds.read(e, "actions")) for e in ds.split("all")]).float()
    return calibrate_episodes(table.slots, table.lengths, actions, h)
