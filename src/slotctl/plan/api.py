"""The planner a robot loop keeps: load once, set the goal once (its slots cached), then one push per camera frame.

    from slotctl import Planner
    planner = Planner.load("checkpoints/dynamics")          # a SlotGNN run directory or checkpoint file
    planner.set_goal("goal.png")                             # a path, PNG bytes or an (H, W, 3) uint8 array
    push = planner.next_push(frame)                          # frame: (H, W, 3) uint8 RGB from the camera
    robot.push(push.action_px)                               # [col0, row0, col1, row1] in the image's pixels
"""

from __future__ import annotations

import io
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Union

import numpy as np
import torch

from slotctl.plan.config import PlanConfig
from slotctl.plan.mpc import SlotPlanner, warm_start
from slotctl.sim.workspace import image_to_table, reach_uv

Image = Union[np.ndarray, bytes, str, Path]  # an RGB uint8 array, PNG (or any image file's) bytes, or a file path


@dataclass(frozen=True)
class Push:
    """One replanning step's answer. action: [u0, v0, u1, v1], the push from (u0, v0) to (u1, v1) in [0, 1] image
    coordinates (u the column); action_px: the same in the pixels of the model's image; plan: the whole optimised
    sequence (horizon pushes); predicted_cost / current_cost: the cost after the plan and now (the arm's slot left
    out); improves: whether the plan is predicted to bring the scene nearer the goal (a robot may stop when not)."""

    action: list
    action_px: list
    plan: list
    plan_px: list
    predicted_cost: float
    current_cost: float
    improves: bool
    arm_slot: int | None
    replan_ms: float

    def to_dict(self) -> dict:
        return asdict(self)


def px(actions: np.ndarray, size: int) -> list:
    """Normalised pushes (..., 4) -> pixel coordinates (column, row) of the image the robot sees."""
    return (np.asarray(actions, dtype=np.float64) * size).round(2).tolist()


def as_rgb(image: Image, size: int, warn=None) -> np.ndarray:
    """A (size, size, 3) uint8 RGB array from an array, image bytes or a path; another size is resized to it (with
    a warning); anything else is a ValueError of one line."""
    from slotctl.viz import load_image, resize

    name = "image"
    if isinstance(image, (str, Path)):
        name, img = str(image), load_image(Path(image))
    elif isinstance(image, (bytes, bytearray)):
        img = load_image(io.BytesIO(image), name="image bytes")
    elif isinstance(image, np.ndarray):
        img = image
    else:
        raise ValueError(f"an image is an (H, W, 3) uint8 array, image bytes or a path, not {type(image).__name__}")
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"{name}: an RGB uint8 image (H, W, 3) is needed, got {img.dtype} {tuple(img.shape)}")
    if img.shape[:2] != (size, size):
        if warn:
            warn(f"{name}: image is {img.shape[1]}x{img.shape[0]}, resized to the checkpoint's {size}x{size}")
        img = resize(img, size)
    return np.array(img, order="C")  # a writable copy: torch takes it as it is


def load_planner(ckpt: str | Path, cfg: PlanConfig, device: str = "cpu", truth: bool = False):
    """The planner of a dynamics checkpoint on `device`, its models run at the process's precision.
    A ForwGNN needs each view's ground truth: only where the caller has it (`truth`: the simulator)."""
    from slotctl.loaders import load_world

    world, ck = load_world(ckpt)
    if world.needs_gt and not truth:
        raise ValueError(f"{ck.path} is a ForwGNN: it encodes every frame from its ground truth (masks, poses), which "
                         "images lack; plan it with --sim, or plan with a SlotGNN, SlotMLP or KINet checkpoint")
    ws = ck.meta.get("workspace_uv")
    reach = reach_uv(ws) if ws and cfg.reach else None
    plane = image_to_table(ws).tolist() if ws else None
    aim = push_calibration(ck, world, plane)
    return SlotPlanner(world.to(device), cfg, ws, device, reach, plane, aim), ck


def push_calibration(ck, world, plane) -> dict | None:
    """The checkpoint's plan.aim calibration (train-gnn stores it); for one trained before it, fitted now from the
    pushes of its training data where that file is still there (slots from the slot cache). None: aimed in the image."""
    if "aim" in ck.meta or plane is None or not getattr(world, "has_frames", False):
        return ck.meta.get("aim")
    data, parent = Path((ck.meta.get("dataset") or {}).get("path", "")), ck.meta.get("parent") or {}
    if not data.is_file() or "fingerprint" not in parent or not hasattr(world, "transport"):
        return None  # no data to fit it from, or a model without a SlotTransport (KINet, ForwGNN)
    from slotctl import episodes, slotcache
    from slotctl.plan.aim import calibrate_dataset

    ds = episodes.Dataset.open(data)
    try:
        table = slotcache.slot_table(ds, world.transport, parent["fingerprint"], torch.device("cpu"),
                                     data_fp=ck.meta["dataset"].get("fingerprint"))
        return calibrate_dataset(ds, table, torch.tensor(plane, dtype=torch.float32))
    finally:
        ds.close()


class Planner:
    """Model-predictive control toward a goal image with a dynamics checkpoint, kept in memory between pushes.

    Every next_push after the first warm-starts from the rest of the previous plan (as `plan --sim` does) with its
    own seed, and takes the push it gave to have been made: one after which nothing but the arm moved is left out
    until something moves (avoid_futile). reset() forgets both, so the next call plans from scratch with the
    configured seed, exactly as `slotctl plan --image --goal` does."""

    def __init__(self, planner: SlotPlanner, checkpoint: Path, warn=None):
        self.mpc, self.checkpoint, self.cfg, self.warn = planner, checkpoint, planner.cfg, warn
        self.size: int = planner.world.image_size
        self.goal_slots: torch.Tensor | None = None
        self.reset()

    @classmethod
    def load(cls, checkpoint: str | Path, device: str = "auto", precision: str = "auto", warn=None,
             **options) -> "Planner":
        """Load a dynamics checkpoint (run directory or file) once. device: auto, cpu or cuda; precision: auto,
        fp32 or bf16 (the process's, as every command sets it); options: PlanConfig fields (horizon, samples,
        iters, optimizer, cost, ...), the defaults otherwise."""
        from slotctl import precision as prec

        prec.use(precision)
        cfg = replace(PlanConfig(), **options)
        cfg.validate()
        mpc, ck = load_planner(checkpoint, cfg, prec.pick_device(device))
        return cls(mpc, ck.path, warn)

    def set_goal(self, image: Image) -> None:
        """Encode the goal image once; every next_push plans toward it until the next set_goal. Resets the warm start."""
        self.goal_slots = self.encode(image)
        self.reset()

    def reset(self) -> None:
        """Forget the warm start and the futile pushes: the next push is planned from scratch with the configured
        seed."""
        self._last, self._calls = None, 0
        self._futile = self.mpc.futile()

    def encode(self, image: Image) -> torch.Tensor:
        """The slots (K, d) of an image."""
        return self.mpc.encode(torch.from_numpy(as_rgb(image, self.size, self.warn)))

    def next_push(self, image: Image) -> Push:
        """The next push from the current camera frame toward the goal."""
        return self.push_from(self.encode(image))

    def push_from(self, z: torch.Tensor) -> Push:
        """The next push from the current frame's slots z (K, d), as next_push gives it."""
        if self.goal_slots is None:
            raise ValueError("no goal yet: set_goal(image) first")
        seed = self.cfg.seed if self._calls == 0 else self.cfg.seed * 1000 + self._calls
        banned = self._futile.observe(z)  # each call's push is taken to be made
        res = self.mpc.plan(z, self.goal_slots, seed=seed, init_mean=warm_start(self._last), banned=banned)
        self._last, self._calls = res["actions"], self._calls + 1
        self._futile.made(res["actions"][0])
        seq = res["actions"].double().numpy().round(5)
        return Push(action=seq[0].tolist(), action_px=px(seq[0], self.size), plan=seq.tolist(),
                    plan_px=px(seq, self.size), predicted_cost=round(res["cost"], 6),
                    current_cost=round(res["start_cost"], 6), improves=bool(res["cost"] < res["start_cost"]),
                    arm_slot=res["arm_slot"], replan_ms=res["replan_ms"])
