"""One replanning step from image files: what a robot driver or a shell loop calls before every push."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from slotctl import precision
from slotctl.plan.config import PlanConfig
from slotctl.plan.mpc import SlotPlanner


def plan_images(ckpt: Path, image: Path, goal: Path, cfg: PlanConfig, device: str = "cpu", out: Path | None = None,
                warn=None) -> dict:
    """`plan --image --goal`: one push from the Planner a robot loop keeps (plan/api.py), as one JSON object."""
    from slotctl.plan.api import Planner, as_rgb, load_planner

    mpc, ck = load_planner(ckpt, cfg, device)
    planner = Planner(mpc, ck.path, warn)
    cur, tgt = as_rgb(image, planner.size, warn), as_rgb(goal, planner.size, warn)
    planner.set_goal(tgt)
    z = planner.encode(cur)
    push = planner.push_from(z)
    result = {"checkpoint": str(ck.path), **push.to_dict(), "cost": cfg.cost, "optimizer": cfg.optimizer,
              "horizon": cfg.horizon, "samples": cfg.samples, "iters": cfg.iters, "image_size": planner.size,
              "precision": precision.active(device)}
    if out is not None:
        result["picture"] = str(plan_picture(mpc, cur, tgt, z, torch.tensor(push.plan, dtype=torch.float32), out))
    return result


@torch.no_grad()
def plan_picture(planner: SlotPlanner, cur: np.ndarray, goal: np.ndarray, z: torch.Tensor, actions: torch.Tensor,
                 path: Path) -> Path:
    """current (with the first push drawn), goal, and the predicted image after each planned push."""
    from slotctl.loaders import decode_images, take
    from slotctl.viz import draw_push, grid, save_png, to_uint8

    world = planner.world
    zs = world(z[None].to(planner.device), actions[None].to(planner.device))[0]
    ctx = take(planner.context(torch.from_numpy(cur.copy())), torch.zeros(len(zs), dtype=torch.long))
    pred, _ = decode_images(world, zs, planner.device, ctx=ctx)
    pred = to_uint8(pred.permute(0, 2, 3, 1).numpy())
    row = [draw_push(cur, actions[0].tolist()), goal] + [
        draw_push(pred[t], actions[t + 1].tolist()) if t + 1 < len(actions) else pred[t] for t in range(len(pred))]
    save_png(path, grid([row], scale=3))
    return path
