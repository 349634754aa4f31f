"""Checkpoints into ready models, and slots back into images: what eval/, train/, plan/ and rollout.py load through."""

from __future__ import annotations

from pathlib import Path

import torch

from slotctl import checkpoint, precision
from slotctl.models.config import BASELINES, DynamicsConfig, ForwGNNConfig, KINetConfig, TransportConfig
from slotctl.models.dynamics import WorldModel
from slotctl.models.transport import SlotTransport


def load_transport(ck: checkpoint.Checkpoint) -> SlotTransport:
    """A transport checkpoint's SlotTransport, in eval mode."""
    model = SlotTransport(checkpoint.model_config(TransportConfig, ck))
    model.load_state_dict(ck.model)
    return model.eval()


def build_world(cfg: dict, transport_cfg: dict | None = None):
    """An untrained world of a dynamics checkpoint's model config (SlotGNN and SlotMLP wrap a SlotTransport)."""
    model = cfg["model"]
    if model == "forwgnn":
        from slotctl.models.forwgnn import ForwGNN

        return ForwGNN(ForwGNNConfig(**cfg))
    if model == "kinet":
        from slotctl.models.keypoints import KINet

        return KINet(KINetConfig(**cfg))
    return WorldModel(SlotTransport(TransportConfig(**{**TransportConfig.LEGACY, **transport_cfg})),
                      DynamicsConfig(**cfg))


def load_world(ckpt: str | Path, transport: str | Path | None = None):
    """A dynamics checkpoint as a world (models.dynamics.WorldModel's interface), with its SlotTransport (stored
    inside it) for SlotGNN and SlotMLP. With `transport`, that checkpoint must be the parent it was trained on."""
    ck = checkpoint.load(ckpt, kind="dynamics")
    if transport is not None and ck.meta["model"]["model"] not in BASELINES:
        other = checkpoint.load(transport, kind="transport")
        if other.fingerprint != ck.meta["parent"]["fingerprint"]:
            raise checkpoint.CheckpointError(
                f"{ck.path} was trained on transport {ck.meta['parent']['fingerprint']} "
                f"({ck.meta['parent']['path']}), not on {other.path} ({other.fingerprint}); retrain it with train-gnn")
    try:
        world = build_world(ck.meta["model"], ck.meta.get("transport"))
    except (TypeError, KeyError) as exc:
        raise checkpoint.CheckpointError(f"{ck.path}: its model config does not fit this slotctl ({exc})")
    try:
        world.load_state_dict(ck.model)
    except RuntimeError as exc:  # weights of another shape: a checkpoint from another version of the model
        raise checkpoint.CheckpointError(f"{ck.path}: its weights do not fit this slotctl's {ck.meta['model']['model']} "
                                         f"({str(exc).splitlines()[0]})")
    return world.eval(), ck


def _each(fn, x):
    """fn over a tensor, or over each tensor of a dict or tuple of them (ground truth, a KINet context); None stays."""
    if x is None:
        return None
    if isinstance(x, dict):
        return {k: fn(v) for k, v in x.items()}
    if isinstance(x, (tuple, list)):
        return tuple(fn(v) for v in x)
    return fn(x)


def take(x, idx):
    """x[idx] for a tensor, a dict or tuple of them, or None."""
    return _each(lambda v: v[idx], x)


def to(x, device):
    return _each(lambda v: v.to(device), x)


@torch.no_grad()
def encode_states(world, images: torch.Tensor, device, gt: dict | None = None, batch: int = 128):
    """uint8 frames (N, H, W, 3) -> states z (N, K, d) float32 and the context to decode each frame's features
    with (None but for KINet), on the CPU, in batches under the process's precision. ForwGNN needs `gt` (per frame:
    masks, object_pos, object_quat, eef_pos)."""
    from slotctl.data import to_float

    if world.needs_gt and gt is None:
        raise ValueError("ForwGNN encodes each frame from its ground truth (masks and poses), which this input "
                         "lacks; use a SlotGNN, SlotMLP or KINet checkpoint here")
    zs, ctxs = [], []
    for i in range(0, len(images), batch):
        x = to_float(images[i:i + batch], device)
        with precision.autocast(device):
            zs.append(world.encode(x, to(take(gt, slice(i, i + batch)), device)).float().cpu())
            c = world.context(x)
        if c is not None:
            ctxs.append(tuple(v.float().cpu() for v in c))
    ctx = tuple(torch.cat(parts) for parts in zip(*ctxs)) if ctxs else None
    return (torch.cat(zs) if zs else torch.zeros(0)), ctx


@torch.no_grad()
def decode_images(world, z: torch.Tensor, device, batch: int = 128,
                  ctx=None) -> tuple[torch.Tensor, torch.Tensor | None]:
    """States (N, K, d) -> images (N, 3, H, W) float in [0, 1] and label maps (N, H, W) (None for a world without
    masks), on the CPU; ctx: the context frame of each state (KINet)."""
    imgs, labels = [], []
    for i in range(0, len(z), batch):
        with precision.autocast(device):
            out = world.decode(z[i:i + batch].to(device), to(take(ctx, slice(i, i + batch)), device))
        imgs.append(out["recon"].float().clamp(0, 1).cpu())
        if "masks" in out:
            labels.append(out["masks"][:, :, 0].float().argmax(1).cpu())
    return torch.cat(imgs), (torch.cat(labels) if labels else None)
