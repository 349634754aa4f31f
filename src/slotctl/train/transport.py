"""What SlotTransport training adds to the loop: pair batches, the reconstruction loss, pictures, mIoU checks."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from slotctl import episodes, precision
from slotctl.data import Frames, PairBatches, to_float
from slotctl.metrics import depth_mse
from slotctl.models.config import TransportConfig
from slotctl.models.transport import SlotTransport, slot_masks
from slotctl.probes import slot_metrics, slot_picture
from slotctl.train.config import SCHEDULES


def transport_mix(step: int, warmup: int | None) -> float:
    """Weight of the transport at a step: 0 for the first N = warmup steps, then linear to 1 at step 2N; 0 while the
    run's steps are not yet planned (None)."""
    if warmup is None:
        return 0.0
    return 1.0 if warmup <= 0 else min(max(step / warmup - 1.0, 0.0), 1.0)


def key_pos(step: int, fade: int | None) -> float:
    """Weight of the position embedding in slot attention's keys: 1 for the first N = fade steps, 0 from step 2N."""
    return 1.0 - transport_mix(step, fade)


def schedule_steps(fraction: float, planned: int) -> int:
    """A schedule's N in steps: its fraction of the run's planned steps (0 stays 0: the schedule is off)."""
    return max(1, round(fraction * planned)) if fraction > 0 else 0


SCHEDULED = tuple(SCHEDULES)  # the task's schedules, fractions of the planned steps (train/config.py)
ROBOT_WEIGHT = 0.1  # --robot-cue target: L = L_rec + w ROBOT_WEIGHT L_robot, w faded in after --cue-delay
DEPTH_WEIGHT = 1.0  # --depth-target: + DEPTH_WEIGHT L_depth, L_depth = metrics.depth_mse ([-1, 1] units, as RGB)
KEEP_WEIGHT = 0.002  # --slots gate: + w KEEP_WEIGHT mean_i softplus(l_i) = -log(1 - p_i), l_i the keep logits (w faded
# in after keep_delay); unlike mean p_i, its gradient stays at w KEEP_WEIGHT / (B K) on a gate saturated open


def silhouette_bce(masks: torch.Tensor, robot: torch.Tensor) -> torch.Tensor:
    """Per slot (K,): mean_x BCE(M^k(x), r(x)) over the batch, masks (B, K, H, W), the silhouettes r (B, H, W)."""
    m = masks.float().clamp(1e-6, 1 - 1e-6)
    bce = torch.nn.functional.binary_cross_entropy(m, robot[:, None].float().expand_as(m), reduction="none")
    return bce.mean((0, 2, 3))


def silhouette_loss(masks: torch.Tensor, robot: torch.Tensor) -> torch.Tensor:
    """L_robot = min_k silhouette_bce: the slot whose masks lie nearest the robot's silhouette learns it; no slot is
    made to give up what it has bound."""
    return silhouette_bce(masks, robot).min()


def mask_sparsity(masks: torch.Tensor) -> torch.Tensor:
    """L_sparse = mean_b sum_i sqrt(a_i + 1e-6), a_i = mean_x M^i: masks (B, K, 1, H, W) -> ()."""
    return torch.sqrt(masks.float().mean((2, 3, 4)) + 1e-6).sum(1).mean()


def check_batches(frames: Frames, device, depth: bool = False):
    """256 frames spread over `frames` (the same every time) in batches of 64: (images, silhouettes or None, depths
    or None: with depth)."""
    idx, ep = frames.spread(256)
    for i in range(0, len(idx), 64):
        e, t = ep[i:i + 64], idx[i:i + 64] - frames.offsets[ep[i:i + 64]]
        robot = frames.get(e, t, "robot_mask").to(device) if frames.with_robot else None
        yield to_float(frames.get(e, t), device), robot, frames.get(e, t, "depth") if depth else None


@torch.no_grad()
def found_arm_slot(model: SlotTransport, batches) -> int:
    """The slot the target cue taught the silhouette: argmin_k silhouette_bce over `batches` (check_batches, with
    silhouettes), every slot drawn: --slots auto's RobotCue slot where an encode is given r (cfg.arm_slot)."""
    was, bce = model.training, 0.0
    model.eval()
    for img, robot, depth in batches:
        with precision.autocast(img.device):
            z = model.attend(*model.f_enc(img, depth), None)
            bce = bce + silhouette_bce(slot_masks(model.alpha(z)[1])[:, :, 0], robot) * len(img)
    model.train(was)
    return int(bce.argmin())


STUCK_EXPLAINED = 0.08  # slots explaining less of the colour variance are stuck (docs/architecture.md, Restarts)


def colour_explained(img: torch.Tensor, masks: torch.Tensor, weight: torch.Tensor | None = None) -> torch.Tensor:
    """Per image, 1 - sum_i sum_x w M^i(x) |I(x) - mu_i|^2 / sum_x w |I(x) - mu|^2, mu_i the w M^i-weighted mean
    colour: how much of the colour variance the slot partition accounts for. img (B, 3, H, W), masks (B, K, 1, H, W),
    weight w (B, H, W) (default 1): with the robot cue, 1 - the silhouette, so the given arm proves nothing."""
    w = torch.ones_like(img[:, :1]) if weight is None else weight[:, None].to(img.dtype)
    x, wm = img[:, None], masks * w[:, None]
    mu = (wm * x).sum((3, 4), keepdim=True) / wm.sum((3, 4), keepdim=True).clamp(min=1e-6)
    within = (wm * (x - mu) ** 2).sum((1, 2, 3, 4))
    mean = (w * img).sum((2, 3), keepdim=True) / w.sum((2, 3), keepdim=True).clamp(min=1e-6)
    total = (w * (img - mean) ** 2).sum((1, 2, 3)).clamp(min=1e-6)
    return 1 - within / total


@dataclass
class TransportTask:
    data: Path
    model_cfg: TransportConfig
    batch: int
    seed: int
    max_gap: int | None = None
    flip: bool = False  # mirror a random half of the pairs left-right
    eval_data: Path | None = None  # held-out checks on this dataset (scenes of unseen seeds) instead of the valid split
    cache: str = "auto"
    transport_warmup: float = 0.0  # fraction of the run without transport, then as much to fade it in
    key_fade: float = 0.0  # fraction of the run with position in the keys, then as much to fade it out
    cue_delay: float = 0.0  # fraction of the run before the robot cue's target, then as much to fade it in
    keep_delay: float = 0.0  # --slots gate: fraction of the run with every slot in use, then f_keep's cost fades in
    sparse_delay: float = 0.0  # --slots auto: fraction of the run without L_sparse, then as much to fade it in
    kind: str = "transport"
    images_per_item: int = 2  # each pair is two images, both encoded and reconstructed

    def __post_init__(self):
        self.ds = episodes.Dataset.open(self.data)
        if self.ds.size != self.model_cfg.image_size:
            raise ValueError(f"{self.data}: images are {self.ds.size}px but the model is for {self.model_cfg.image_size}px")
        torch.manual_seed(self.seed)
        self.model = SlotTransport(self.model_cfg)
        c = self.model_cfg
        extras = ("robot_mask",) * (c.robot_cue != "off") + ("depth",) * (c.depth_target or c.depth_input)
        self.frames = Frames(self.ds, "train", self.cache, extras=extras)
        self._valid = self._scored = None  # the held-out checks' frames; --candidates' (the valid split's)
        self.fingerprint = self.ds.fingerprint()
        # N of each schedule, once the run is planned; a schedule that is off (0) is off from the first step
        self.steps = {name: 0 if getattr(self, name) == 0 else None for name in SCHEDULED}

    def plan(self, planned: int) -> None:
        """Place the schedules (SCHEDULED: the transport warm-up, the key fade, the cue, keep and sparse delays) on the
        planned steps."""
        self.steps = {name: schedule_steps(getattr(self, name), planned) for name in self.steps}

    def batches(self, rank: int) -> PairBatches:
        return PairBatches(self.frames, self.batch, self.seed, rank, self.max_gap, self.flip)

    def loss(self, model, batch, device, step: int = 0):
        """L_rec = MSE(I_T, I_hat_T), averaged over both directions of the pair (T <- S and S <- T); with
        --robot-cue target, + ROBOT_WEIGHT L_robot on both images (faded in after --cue-delay); with --depth-target,
        + DEPTH_WEIGHT L_depth; with --slots auto, + cfg.mask_sparsity L_sparse on both images' masks (faded in after
        sparse_delay)."""
        src, tgt = (to_float(b, device) for b in batch[:2])
        extra = batch[2] if len(batch) > 2 else {}
        robot = extra["robot_mask"].to(device) if "robot_mask" in extra else None  # the silhouettes (--robot-cue)
        mix = transport_mix(step, self.steps["transport_warmup"])  # the model ignores it under --no-transport
        if self.model_cfg.adaptive:  # every slot in use until keep_delay, then f_keep's draws
            self.model.f_keep.drawing = self.steps["keep_delay"] is not None and step >= self.steps["keep_delay"]
        kp = key_pos(step, self.steps["key_fade"])
        self.model.f_enc.key_pos.fill_(kp)  # a buffer: checkpoints keep it, DDP broadcasts it
        # through DDP's forward when distributed, so gradients are all-reduced; the gate takes the silhouettes
        out = model(src, tgt, mix=mix, robot=robot if self.model_cfg.gated else None,
                    depth=extra.get("depth") if self.model_cfg.depth_input else None)
        loss = 0.5 * (((out["recon_t"].float() - tgt) ** 2).mean() + ((out["recon_s"].float() - src) ** 2).mean())
        logs = {"transport_mix": round(mix, 4)} if self.model_cfg.transport else {}
        if self.model_cfg.robot_cue == "target":
            robot_loss = silhouette_loss(out["masks"][:, :, 0], robot)
            loss = loss + ROBOT_WEIGHT * transport_mix(step, self.steps["cue_delay"]) * robot_loss
            logs["robot_bce"] = round(float(robot_loss.detach()), 4)
        if self.model_cfg.adaptive:  # fewer slots in use, faded in after keep_delay (the slots bind first)
            logit = out["keep_logit"]
            keep_cost = torch.nn.functional.softplus(logit).mean()
            loss = loss + KEEP_WEIGHT * transport_mix(step, self.steps["keep_delay"]) * keep_cost
            logs["slots_in_use"] = round(float(out["keep"].detach().sum(1).mean()), 3)
            logs["keep_prob"] = round(float(torch.sigmoid(logit.detach()).mean()), 4)
        if self.model_cfg.mask_sparsity > 0:  # fewer, whole slots: a textured object not split over two
            sparse = mask_sparsity(out["masks"])
            loss = loss + self.model_cfg.mask_sparsity * transport_mix(step, self.steps["sparse_delay"]) * sparse
            logs["mask_sparsity"] = round(float(sparse.detach()), 4)
        if self.model_cfg.depth_target:  # the depths of src then tgt, as the images are encoded
            d = depth_mse(torch.cat([out["depth_s"], out["depth_t"]]), extra["depth"])
            loss = loss + DEPTH_WEIGHT * d
            logs["depth_mse"] = round(float(d.detach()), 5)
        return loss, ({**logs, "key_pos": round(kp, 4)} if self.key_fade and not self.model_cfg.key_position else logs)

    @torch.no_grad()
    def explained(self, model, device) -> float:
        """The stuck check's statistic: the share of the images' colour variance the slot masks explain
        (colour_explained), off the robot's silhouette where the data has one, on the same 256 training frames
        every time; no labels."""
        model.eval()
        parts = []
        for img, robot, depth in check_batches(self.frames, device, self.model_cfg.depth_input):
            with precision.autocast(device):
                masks = model(img, robot=robot if self.model_cfg.gated else None, depth=depth)["masks"]
            off_robot = None if robot is None else 1 - robot.float()
            parts.append(colour_explained(img.float(), masks.float(), off_robot))
        return float(torch.cat(parts).mean())

    def arm_slot(self) -> int:
        """The model's arm_slot (found_arm_slot on the stuck check's frames) where it has --slots auto and the target
        cue, else -1."""
        c = self.model_cfg
        if c.robot_cue != "target" or c.in_use_tau <= 0 or not self.frames.with_robot:
            return -1
        return found_arm_slot(self.model, check_batches(self.frames, next(self.model.parameters()).device,
                                                        c.depth_input))

    def stuck(self, model, device) -> str | None:
        """Why the slots are stuck, or None: stuck when the masks explain under STUCK_EXPLAINED of the images'
        colour variance (one slot owns everything, or each slot a fixed region whatever the image shows)."""
        explained = self.explained(model, device)
        if explained >= STUCK_EXPLAINED:
            return None
        return f"the slot masks explain {explained:.2%} of the images' colour variance (< {STUCK_EXPLAINED:.0%})"

    @torch.no_grad()
    def score(self, model, device) -> float:
        """--candidates' score: the reconstruction MSE on up to 256 frames of the training file's valid split (its
        images alone: never --eval-data's, never masks)."""
        if self._scored is None and self.eval_data is None:
            self._scored = self.valid_frames()
        elif self._scored is None:
            self._scored = self._check_frames(self.ds, with_masks=False)
        v = self._scored
        idx, ep = v.spread(256)
        model.eval()
        return slot_metrics(model, v.images[torch.from_numpy(idx)], None, ep, len(self.ds.legend), device, batch=64,
                            **v.encode_inputs(idx))["mse"]

    def reinit(self, model, seed: int) -> None:
        """Fresh weights in place, as a new run with this seed would start (the optimizer is the loop's)."""
        torch.manual_seed(seed)
        model.load_state_dict(SlotTransport(self.model_cfg).state_dict())

    def _check_frames(self, ds: episodes.Dataset, split: str | None = None, with_masks: bool = True) -> Frames:
        """A split of `ds` in memory (default: the training file's valid split, its training split where it has
        none), with what every encode needs (the gate's silhouettes, an RGB-D encoder's depth): the checks encode as
        inference does."""
        split = split or ("valid" if self.ds.split("valid") else "train")
        return Frames(ds, split, "memory", with_masks=with_masks, extras=self.model_cfg.encode_needs)

    def valid_frames(self) -> Frames | None:
        """The held-out check's frames: every frame of --eval-data, else the training file's valid split."""
        if self._valid is None and self.eval_data is None:
            self._valid = self._check_frames(self.ds)
        elif self._valid is None:
            ds = episodes.Dataset.open(self.eval_data)
            if ds.size != self.ds.size or ds.legend != self.ds.legend:
                raise ValueError(f"--eval-data {self.eval_data}: another scene than {self.data} ({ds.size}px, "
                                 f"{len(ds.legend)} entities against {self.ds.size}px, {len(self.ds.legend)})")
            self._valid = self._check_frames(ds, "all")
        return self._valid

    @torch.no_grad()
    def evaluate(self, model, device) -> dict:
        """Quick held-out check during training: MSE and per-image mIoU (with masks) on up to 256 valid frames;
        with --eval-data also each entity's IoU and the IoU on partly hidden frames (a learning curve); and the
        stuck check's statistic on its training frames (explained)."""
        v = self.valid_frames()
        idx, ep = v.spread(256)
        idx = torch.from_numpy(idx)
        model.eval()
        gt = None if v.masks is None else v.masks[idx]  # imported recordings: the MSE alone
        m = slot_metrics(model, v.images[idx], gt, ep, len(self.ds.legend), device, batch=64, **v.encode_inputs(idx))
        out = {k: m[k] for k in ("mse", "miou", "miou_consistent") if m[k] is not None}
        out["explained"] = round(self.explained(model, device), 4)  # the stuck check's statistic, over the run
        if self.eval_data is not None and gt is not None:
            hidden = m["visibility"]["hidden"]["all"]  # nan where no entity is partly hidden
            out["iou_hidden"] = None if hidden != hidden else round(hidden, 4)
            out.update({f"iou_{name}": round(float(m["entity_iou"][e]), 4) for e, name in self.ds.legend.items()})
        return out

    def picture(self, model, batch, device, path: Path) -> None:
        b, extra = len(batch[1]), batch[2] if len(batch) > 2 else {}
        slot_picture(model, batch[1][:4], device, path, **{"robot" if k == "robot_mask" else k: extra[k][b:b + 4]
                                                             for k in self.model_cfg.encode_needs})

    def meta(self) -> dict:
        return {"model": {**self.model_cfg.to_dict(), "arm_slot": self.arm_slot()},
                "schedules": {name: getattr(self, name) for name in SCHEDULED},
                "schedule_steps": self.steps, "max_gap": self.max_gap, "flip": self.flip,
                "eval_data": None if self.eval_data is None else str(self.eval_data),
                "dataset": {"path": str(self.data), "fingerprint": self.fingerprint, "scene": self.ds.meta["scene"],
                            "legend": self.ds.meta["legend"]}}
