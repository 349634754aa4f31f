"""What dynamics training adds to the loop: cached slots, k-step windows, L_slot + w L_rec, 1-step checks."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from slotctl import checkpoint, episodes, precision, slotcache
from slotctl.data import WindowBatches, to_float
from slotctl.models.config import DynamicsConfig
from slotctl.models.dynamics import WorldModel
from slotctl.probes import step_picture
from slotctl.plan.aim import calibrate_dataset
from slotctl.sim.workspace import image_to_table, workspace_uv
from slotctl.train.config import DynamicsRun


def translate(z: torch.Tensor, a: torch.Tensor, reach: float, keep: int, d: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The scene moved on the table, in slot space: each window of z (B, k + 1, K, D) and a (B, k, 4) from the
    `keep`-th on shifted by one offset delta = [dy, dx] ~ U(-reach, reach)^2, every slot's centre p = z[d:d + 2]
    ([y, x], frame (-1, 1)) by delta and both ends of the push ((u, v) in [0, 1]) by delta_xy / 2; the first `keep`
    windows (decoded against their real images) stay. Pushing is the same wherever on the table it happens."""
    delta = (torch.rand(z.shape[0], 2, device=z.device) * 2 - 1) * reach
    delta[:keep] = 0
    z = torch.cat([z[..., :d], z[..., d:d + 2] + delta[:, None, None].to(z.dtype), z[..., d + 2:]], dim=-1)
    return z, a + delta.flip(-1).repeat(1, 2)[:, None] / 2


@dataclass
class DynamicsTask:
    data: Path
    transport_ckpt: Path
    model_cfg: DynamicsConfig  # train_gnn builds it from the transport checkpoint and the flags
    batch: int
    seed: int
    rollout_steps: int = 1
    image_weight: float = 1.0
    frame_weight: float = 1.0  # weight of the slots' frames [p, s] in L_slot, beside 1 for the appearance part
    image_batch: int = 0  # L_rec on only the first N windows of each batch (the decoder is the cost); 0: all
    shift: float = 0.0  # translate's reach: the windows past image_batch moved on the table (0: none)
    cache_dir: Path | None = None
    kind: str = "dynamics"
    images_per_item: int = 1  # samples/s counts (I_t, a_t, I_t+1) windows

    def __post_init__(self):
        self.ds = episodes.Dataset.open(self.data)
        self.parent = checkpoint.load(self.transport_ckpt, kind="transport")
        from slotctl.loaders import load_transport

        transport = load_transport(self.parent)
        tcfg = transport.cfg
        if tcfg.gated:
            raise ValueError(f"{self.parent.path} was trained with --robot-cue gate, whose silhouettes the dynamics, "
                             "rollout and planner do not feed; give train-gnn one trained with --robot-cue target "
                             "(slot 0 learns the arm from RGB) or off")
        if tcfg.depth_input:
            raise ValueError(f"{self.parent.path} encodes RGB-D (--depth-input), whose depth the dynamics, rollout "
                             "and planner do not feed; give train-gnn one that encodes RGB alone")
        if self.ds.size != tcfg.image_size:
            raise ValueError(f"{self.data}: images are {self.ds.size}px but {self.parent.path} is for "
                             f"{tcfg.image_size}px")
        torch.manual_seed(self.seed)
        self.model = WorldModel(transport, self.model_cfg)
        self.fingerprint = self.ds.fingerprint()
        self.table = slotcache.slot_table(self.ds, transport, self.parent.fingerprint, torch.device("cpu"),
                                          self.cache_dir, data_fp=self.fingerprint)
        self.aim = self._calibrate_aim(tcfg.slot_frames)
        if self.shift and not tcfg.slot_frames:
            raise ValueError(f"--shift moves the slots' centres; {self.parent.path}'s slots carry none")
        self.centre = tcfg.slot_dim  # z[centre:centre + 2] is a slot's centre p ([y, x])
        self.slot_weights = torch.ones(tcfg.z_dim)  # per entry of z in L_slot
        self.slot_weights[tcfg.slot_dim:] = self.frame_weight
        self.train_windows = self._windows("train")
        self._valid = None

    def _calibrate_aim(self, framed: bool) -> dict | None:
        """plan.aim's offset and reach from this data's pushes and slots (where the camera and frames allow)."""
        if not framed or "camera" not in self.ds.meta:
            return None
        h = torch.tensor(image_to_table(workspace_uv(self.ds.meta["camera"])), dtype=torch.float32)
        return calibrate_dataset(self.ds, self.table, h)

    def _windows(self, split: str, k: int | None = None) -> WindowBatches:
        """Slots, pushes and frames of a split's episodes, back to back."""
        names = {e.key for e in self.ds.split(split)}
        sel = [i for i, key in enumerate(self.table.keys) if key in names]
        eps = [e for e in self.ds.split("all") if e.key in names]
        frames = np.concatenate([np.arange(self.table.offsets[i], self.table.offsets[i] + self.table.lengths[i])
                                 for i in sel])
        slots = self.table.slots[torch.from_numpy(frames)]
        actions = torch.from_numpy(np.concatenate([self.ds.read(e, "actions") for e in eps])).float()
        images = torch.from_numpy(np.concatenate([self.ds.read(e, "images") for e in eps]))
        self.ds.close()
        return WindowBatches(slots, actions, images, self.table.lengths[sel], self.batch,
                             k or self.rollout_steps, self.seed)

    def batches(self, rank: int) -> WindowBatches:
        w = self.train_windows
        w.rank = rank
        return w

    def loss(self, model, batch, device, step: int = 0):
        """L = L_slot(z^{t+1..t+k}, z_hat) + w L_rec(I_{t+1..t+k}, f_dec/f_rec(z_hat)), z_hat rolled from z^t;
        L_slot weighs the frame entries of z by frame_weight (1: the plain mean); L_rec decodes image_batch windows."""
        z, a, img = batch
        z, a = z.to(device), a.to(device)
        if self.shift:
            z, a = translate(z, a, self.shift, self.image_batch or len(z), self.centre)
        pred = model(z[:, 0], a)  # (B, k, K, d), through DDP's forward when distributed
        slot_loss = (((pred.float() - z[:, 1:]) ** 2) * self.slot_weights.to(device)).mean()
        logs = {"slot_loss": round(slot_loss.item(), 6)}
        if self.image_weight > 0:
            world = getattr(model, "module", model)
            n = self.image_batch or len(pred)
            recon = world.decode(pred[:n].flatten(0, 1))["recon"].float()
            image_loss = ((recon - to_float(img[:n].flatten(0, 1), device)) ** 2).mean()
            logs["image_loss"] = round(image_loss.item(), 6)
            return slot_loss + self.image_weight * image_loss, logs
        return slot_loss, logs

    @torch.no_grad()
    def evaluate(self, model, device) -> dict:
        """Quick held-out check during training: single-step image MSE on up to 256 valid tuples."""
        if self._valid is None:
            split = "valid" if self.ds.split("valid") else "train"
            self._valid = self._windows(split, k=1)
            self._valid.batch = 256
        model.eval()
        z, a, img = self._valid[0]
        with precision.autocast(device):
            recon = model.decode(model(z[:, 0].to(device), a.to(device))[:, 0])["recon"].float().clamp(0, 1)
        return {"mse_1step": float(((recon - to_float(img[:, 0], device)) ** 2).mean())}

    def picture(self, model, batch, device, path: Path) -> None:
        z, a, img = batch
        step_picture(model, z[:4, 0], a[:4, 0], img[:4, 0], device, path)

    def meta(self) -> dict:
        p = self.parent
        return {"model": self.model_cfg.to_dict(), "transport": p.meta["model"],
                "parent": {"path": str(p.path), "fingerprint": p.fingerprint, "step": p.meta["step"]},
                "loss": {name: getattr(self, name) for name in DynamicsRun.LOSS},
                "slot_cache": {"path": str(self.table.path), "hit": self.table.hit},
                "workspace_uv": workspace_uv(self.ds.meta["camera"]) if "camera" in self.ds.meta else None,
                "aim": self.aim,
                "dataset": {"path": str(self.data), "fingerprint": self.fingerprint, "scene": self.ds.meta["scene"],
                            "legend": self.ds.meta["legend"]}}
