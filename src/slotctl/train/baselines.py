"""What training Table II's baselines adds to the loop: ForwGNN (ground-truth nodes) and KINet (keypoints, then
their dynamics), both end to end from the episode file's frames, no SlotTransport."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from slotctl import episodes, precision
from slotctl.data import WindowBatches, to_float
from slotctl.loaders import build_world, take, to
from slotctl.probes import step_picture
from slotctl.sim.workspace import workspace_uv


def _mse(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return ((a.float() - b.float()) ** 2).mean()


def forwgnn_loss(world, img, gt, a, frame_weight=10.0, image_weight=1.0, image_batch=0):
    """Frames img (B, k + 1, 3, H, W), their truth, pushes a (B, k, 4): L = w MSE(true parts of z_hat: pose, frame)
    + MSE(appearance of z_hat, f_app's of the frame) + w_rec L_rec(I_t and I_t+1..t+k, decoded)."""
    b, k1 = img.shape[:2]
    z = world.encode(img.flatten(0, 1), gt).reshape(b, k1, world.cfg.num_slots, -1)
    pred = world(z[:, 0], a)  # (B, k, E, d)
    app = world.cfg.app_dim
    true_part = _mse(pred[..., app:], z[:, 1:, ..., app:])
    app_part = _mse(pred[..., :app], z[:, 1:, ..., :app].detach())
    n = image_batch or b
    recon = world.decode(torch.cat([z[:n, 0], pred[:n].flatten(0, 1)]))["recon"]
    image = _mse(recon, torch.cat([img[:n, 0], img[:n, 1:].flatten(0, 1)]))
    logs = {"state_loss": round(true_part.item(), 6), "image_loss": round(image.item(), 6)}
    return frame_weight * true_part + app_part + image_weight * image, logs


def keypoint_loss(world, img):
    """KINet's keypoint stage on frames (B, >= 2, 3, H, W): L = MSE(I_t+1, render(transported(Phi_t, p_t, p_t+1)))."""
    phi, p_s = world.context(img[:, 0])
    loss = _mse(world.render(phi, p_s, world.keypoints(img[:, 1])), img[:, 1])
    return loss, {"stage": 0, "image_loss": round(loss.item(), 6)}


def kinet_loss(world, img, a, frame_weight=10.0, image_weight=1.0, image_batch=0):
    """KINet's dynamics stage, perception fixed: L = w MSE(p_hat, p) over the k steps + w_rec MSE(I_t+1..t+k,
    render(Phi_t, p_t, p_hat))."""
    for part in world.perception():
        part.requires_grad_(False)
    b, k1 = img.shape[:2]
    with torch.no_grad():
        z = world.encode(img.flatten(0, 1)).reshape(b, k1, world.cfg.num_slots, -1)
        phi, p_s = world.context(img[:, 0])
    pred = world(z[:, 0], a)  # (B, k, K, d)
    kp = _mse(pred[..., -4:-2], z[:, 1:, ..., -4:-2])
    n, k = image_batch or b, k1 - 1
    recon = world.render(phi[:n].repeat_interleave(k, 0), p_s[:n].repeat_interleave(k, 0),
                         pred[:n, ..., -4:-2].flatten(0, 1))
    image = _mse(recon, img[:n, 1:].flatten(0, 1))
    return frame_weight * kp + image_weight * image, {"stage": 1, "keypoint_loss": round(kp.item(), 6),
                                                      "image_loss": round(image.item(), 6)}


@dataclass
class BaselineTask:
    """Windows of k pushes over a split's frames held in memory; the model is built from `model_cfg` (a dict)."""

    data: Path
    model_cfg: dict
    batch: int
    seed: int
    rollout_steps: int = 1
    image_weight: float = 1.0
    frame_weight: float = 10.0  # the state entries with a true target (ForwGNN's pose and frame, KINet's p)
    image_batch: int = 8  # L_rec decodes only the first N windows of a batch; 0: all
    shift: float = 0.0  # always 0 (DynamicsRun.validate: --shift is for gnn and mlp); kept in the meta's loss
    keypoint_fraction: float = 0.5  # KINet: this first fraction of the planned steps trains the keypoints
    kind: str = "dynamics"
    images_per_item: int = 1

    def __post_init__(self):
        self.ds = episodes.Dataset.open(self.data)
        torch.manual_seed(self.seed)
        self.model = build_world(self.model_cfg)
        self.needs_gt = self.model.needs_gt
        if self.needs_gt:
            self._require_truth()
        self.fingerprint = self.ds.fingerprint()
        self.images, self.gt, self.train_windows = self._split("train")
        self.switch = float("inf")
        self._valid = None

    def _require_truth(self) -> None:
        try:
            for name in episodes.GROUND_TRUTH:
                self.ds.read(self.ds.episodes[0], name, slice(0, 1))
        except KeyError:
            raise ValueError(f"{self.data}: has no ground truth (masks, object poses, eef_pos); ForwGNN trains "
                             "and evaluates on it (collect's files have it)")

    def _split(self, split: str, k: int | None = None):
        """Frames (N, H, W, 3), their ground truth (ForwGNN) and windows of frame indices over a split's episodes."""
        eps = self.ds.split(split)
        read = lambda name: np.concatenate([self.ds.read(e, name) for e in eps])  # noqa: E731
        images = torch.from_numpy(read("images"))
        gt = {name: torch.from_numpy(read(name)) for name in episodes.GROUND_TRUTH} if self.needs_gt else None
        lengths = np.array([self.ds.length(e) + 1 for e in eps])
        actions = torch.from_numpy(read("actions")).float()
        self.ds.close()
        index = torch.arange(len(images))  # windows of frame indices: the task reads frames and truth by them
        return images, gt, WindowBatches(index, actions, images, lengths, self.batch, k or self.rollout_steps,
                                         self.seed)

    def plan(self, planned: int) -> None:
        self.switch = self.keypoint_fraction * planned

    def batches(self, rank: int) -> WindowBatches:
        w = self.train_windows
        w.rank = rank
        return w

    def frames(self, idx: torch.Tensor, device, images=None, gt=None):
        """Frames idx (B, k + 1) -> float images (B (k + 1), 3, H, W) and their ground truth, on device."""
        images = self.images if images is None else images
        flat = idx.flatten()
        return to_float(images[flat], device), to(take(self.gt if gt is None else gt, flat), device)

    def loss(self, model, batch, device, step: int = 0):
        idx, a, _ = batch
        world = getattr(model, "module", model)
        img, gt = self.frames(idx, device)
        b, k1 = idx.shape
        img = img.reshape(b, k1, *img.shape[1:])
        weights = (self.frame_weight, self.image_weight, self.image_batch)
        if world.cfg.model == "kinet":
            if step < self.switch:
                return keypoint_loss(world, img)
            return kinet_loss(world, img, a.to(device), *weights)
        return forwgnn_loss(world, img, gt, a.to(device), *weights)

    @torch.no_grad()
    def evaluate(self, model, device) -> dict:
        """Quick held-out check during training: single-step image MSE on up to 256 valid tuples."""
        if self._valid is None:
            split = "valid" if self.ds.split("valid") else "train"
            self._valid = self._split(split, k=1)
            self._valid[2].batch = 256
        images, gt, windows = self._valid
        idx, a, _ = windows[0]
        model.eval()
        img, g = self.frames(idx[:, :1], device, images, gt)
        with precision.autocast(device):
            z = model.encode(img, g)
            ctx = model.context(img)
            recon = model.decode(model.step(z, a[:, 0].to(device)), ctx)["recon"].float().clamp(0, 1)
        nxt = to_float(images[idx[:, 1]], device)
        return {"mse_1step": float(((recon - nxt) ** 2).mean())}

    def picture(self, model, batch, device, path: Path) -> None:
        idx, a, _ = batch
        idx = idx[:4]
        img, gt = self.frames(idx[:, :1], device)
        with torch.no_grad(), precision.autocast(device):
            z, ctx = model.encode(img, gt).float(), model.context(img)
        step_picture(model, z, a[:4, 0], self.images[idx[:, 1]], device, path, ctx)

    def meta(self) -> dict:
        from slotctl.train.config import DynamicsRun

        return {"model": self.model_cfg, "transport": None, "parent": None,
                "loss": {name: getattr(self, name) for name in (*DynamicsRun.LOSS, "keypoint_fraction")},
                "workspace_uv": workspace_uv(self.ds.meta["camera"]) if "camera" in self.ds.meta else None,
                "dataset": {"path": str(self.data), "fingerprint": self.fingerprint, "scene": self.ds.meta["scene"],
                            "legend": self.ds.meta["legend"]}}
