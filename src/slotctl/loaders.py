"""Checkpoints into ready models, and slots back into images: what eval/, train/, plan/ and rollout.py load through."""

from __future__ import annotations

from pathlib import Path

import torch

from slotctl import checkpoint, precision
from slotctl.models.config import DynamicsConfig, TransportConfig
from slotctl.models.dynamics import WorldModel
from slotctl.models.transport import SlotTransport


def load_transport(ck: checkpoint.Checkpoint) -> SlotTransport:
    """A transport checkpoint's SlotTransport, in eval mode."""
    model = SlotTransport(checkpoint.model_config(TransportConfig, ck))
    model.load_state_dict(ck.model)
    return model.eval()


def load_world(ckpt: str | Path, transport: str | Path | None = None) -> tuple[WorldModel, checkpoint.Checkpoint]:
    """A dynamics checkpoint with its SlotTransport (stored inside it). With `transport`, that checkpoint must be the
    parent it was trained on: another one is refused."""
    ck = checkpoint.load(ckpt, kind="dynamics")
    if transport is not None:
        other = checkpoint.load(transport, kind="transport")
        if other.fingerprint != ck.meta["parent"]["fingerprint"]:
            raise checkpoint.CheckpointError(
                f"{ck.path} was trained on transport {ck.meta['parent']['fingerprint']} "
                f"({ck.meta['parent']['path']}), not on {other.path} ({other.fingerprint}); retrain it with train-gnn")
    world = WorldModel(SlotTransport(checkpoint.model_config(TransportConfig, ck, "transport")),
                       checkpoint.model_config(DynamicsConfig, ck))
    world.load_state_dict(ck.model)
    return world.eval(), ck


@torch.no_grad()
def decode_images(world: WorldModel, z: torch.Tensor, device, batch: int = 128) -> tuple[torch.Tensor, torch.Tensor]:
    """Slots (N, K, d) -> images (N, 3, H, W) float in [0, 1] and slot label maps (N, H, W), on the CPU."""
    imgs, labels = [], []
    for i in range(0, len(z), batch):
        with precision.autocast(device):
            out = world.decode(z[i:i + batch].to(device))
        imgs.append(out["recon"].float().clamp(0, 1).cpu())
        labels.append(out["masks"][:, :, 0].float().argmax(1).cpu())
    return torch.cat(imgs), torch.cat(labels)
