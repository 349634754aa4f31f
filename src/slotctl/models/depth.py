"""Depth in the units the models use: the height above the image's median surface, clipped to [-1, 1]."""

from __future__ import annotations

import torch

DEPTH_SCALE = 250.0  # millimetres: depth_target maps [-25 cm, +25 cm] about the median onto [-1, 1]


def depth_target(depth: torch.Tensor, device) -> tuple[torch.Tensor, torch.Tensor]:
    """uint16 millimetres (B, H, W) -> (t, valid), each (B, 1, H, W): t = clip((median_x d - d) / DEPTH_SCALE, -1, 1),
    the height above the image's median surface (mostly the table), valid where the camera gave a reading (d > 0)."""
    d = depth.to(device).float()[:, None]
    valid = d > 0
    ref = torch.where(valid, d, torch.nan).flatten(1).nanmedian(dim=1).values.nan_to_num(0.0)
    return ((ref[:, None, None, None] - d) / DEPTH_SCALE).clamp(-1, 1), valid
