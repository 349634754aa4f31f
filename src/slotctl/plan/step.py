"""One replanning step from image files: what a robot driver or a shell loop calls before every push."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from slotctl import precision
from slotctl.plan.config import PlanConfig
from slotctl.plan.mpc import SlotPlanner


def load_planner(ckpt: str | Path, cfg: PlanConfig, device: str = "cpu", truth: bool = False):
    """The planner of a dynamics checkpoint on `device`, its models run at the process's precision.
    A ForwGNN needs each view's ground truth: only where the caller has it (`truth`: the simulator)."""
    from slotctl.loaders import load_world

    world, ck = load_world(ckpt)
    if world.needs_gt and not truth:
        raise ValueError(f"{ck.path} is a ForwGNN: it encodes every frame from its ground truth (masks, poses), which "
                         "images lack; plan it with --sim, or plan with a SlotGNN, SlotMLP or KINet checkpoint")
    return SlotPlanner(world.to(device), cfg, ck.meta.get("workspace_uv"), device), ck


def read_image(path: Path, size: int, warn=None) -> np.ndarray:
    """An RGB image at the checkpoint's size; another size is resized, with a warning."""
    from slotctl.viz import load_image, resize

    img = load_image(path)
    if img.shape[:2] != (size, size):
        if warn:
            warn(f"{path}: image is {img.shape[1]}x{img.shape[0]}, resized to the checkpoint's {size}x{size}")
        img = resize(img, size)
    return img


def px(actions: np.ndarray, size: int) -> list:
    """Normalised pushes (..., 4) -> pixel coordinates (column, row) of the image the robot sees."""
    return (np.asarray(actions, dtype=np.float64) * size).round(2).tolist()


def plan_images(ckpt: Path, image: Path, goal: Path, cfg: PlanConfig, device: str = "cpu", out: Path | None = None,
                warn=None) -> dict:
    planner, ck = load_planner(ckpt, cfg, device)
    size = planner.world.image_size
    cur, tgt = read_image(image, size, warn), read_image(goal, size, warn)
    z, zg = planner.encode(torch.from_numpy(cur.copy())), planner.encode(torch.from_numpy(tgt.copy()))
    res = planner.plan(z, zg)
    seq = res["actions"].double().numpy().round(5)
    result = {"checkpoint": str(ck.path), "action": seq[0].tolist(), "action_px": px(seq[0], size),
              "plan": seq.tolist(), "plan_px": px(seq, size), "predicted_cost": round(res["cost"], 6),
              "current_cost": round(res["start_cost"], 6), "arm_slot": res["arm_slot"], "replan_ms": res["replan_ms"],
              "cost": cfg.cost, "optimizer": cfg.optimizer, "horizon": cfg.horizon, "samples": cfg.samples,
              "iters": cfg.iters, "image_size": size, "precision": precision.active(device)}
    if out is not None:
        result["picture"] = str(plan_picture(planner, cur, tgt, z, res["actions"], out))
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
