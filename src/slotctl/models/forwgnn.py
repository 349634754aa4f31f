"""ForwGNN (Ye et al. 2020), Table II's ground-truth baseline: nodes from each entity's true mask and pose, SlotGNN's
graph over them, and an image rendered from the predicted nodes."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from slotctl.models.config import DynamicsConfig, ForwGNNConfig, TransportConfig
from slotctl.models.dynamics import SlotGNN, rollout
from slotctl.models.slot_attention import centres, frames
from slotctl.models.transport import Decoder, Reconstructor, _glorot, compose, slot_masks

POS_SCALE = 3.0  # positions in metres (the table spans ~0.6 m) times this: unit scale like the rest of z


def gt_pose(gt: dict, num_nodes: int) -> torch.Tensor:
    """Pose part of each node (B, E, 7) = [POS_SCALE x position, quaternion]: the background zeros, the robot its
    end effector (no orientation), objects their object_pos and object_quat (legend order 2.., as stored)."""
    pos, quat, eef = gt["object_pos"], gt["object_quat"], gt["eef_pos"]
    b = eef.shape[0]
    pose = torch.zeros(b, num_nodes, 7, device=eef.device)
    pose[:, 1, :3] = POS_SCALE * eef
    pose[:, 2:, :3] = POS_SCALE * pos[:, :num_nodes - 2]
    pose[:, 2:, 3:] = quat[:, :num_nodes - 2]
    return pose


class ForwGNN(nn.Module):
    """z_i = [f_app(f_feat(I) pooled in M_i), pose_i, p_i, s_i]; z^{t+1} = SlotGNN(z^t, a_t);
    I_hat = sum_i M_i f_rec(Phi_i) with (Phi_i, M_i) = f_dec(z_i) drawn in node i's frame. Node i is entity i of the legend (0 background, 1 robot)."""

    needs_gt = True
    has_masks = True
    has_frames = True

    def __init__(self, cfg: ForwGNNConfig):
        super().__init__()
        self.cfg = cfg
        c = cfg.enc_channels
        self.f_feat = nn.Sequential(  # the image's features at half resolution, pooled per entity by f_app
            nn.Conv2d(3, c, 5, stride=2, padding=2), nn.ReLU(inplace=True),
            nn.Conv2d(c, c, 3, padding=1), nn.ReLU(inplace=True), nn.Conv2d(c, c, 3, padding=1))
        self.f_app = nn.Linear(c, cfg.app_dim)
        dec = TransportConfig(image_size=cfg.image_size, num_slots=cfg.num_slots, slot_dim=cfg.app_dim + 7,
                              dec_channels=cfg.dec_channels, feat_dim=cfg.feat_dim)
        self.f_dec, self.f_rec = Decoder(dec), Reconstructor(dec)
        self.apply(_glorot)
        self.dynamics = SlotGNN(DynamicsConfig(num_slots=cfg.num_slots, slot_dim=cfg.z_dim, hidden=cfg.hidden,
                                               rounds=cfg.rounds, action_frame=True))
        self.register_buffer("coords", centres(cfg.image_size, cfg.image_size).flatten(0, 1), persistent=False)

    @property
    def image_size(self) -> int:
        return self.cfg.image_size

    @property
    def appearance_dim(self) -> int:
        return self.cfg.app_dim + 7

    def encode(self, img: torch.Tensor, gt: dict) -> torch.Tensor:
        """Images (B, 3, H, W) in [0, 1] and their ground truth (masks (B, H, W) entity ids, poses) -> z (B, E, d);
        the appearance f_app(mean of f_feat(I) over M_i), features pooled in each entity's true mask."""
        e = self.cfg.num_slots
        onehot = (gt["masks"].long()[:, None] == torch.arange(e, device=img.device)[None, :, None, None]).float()
        feat = self.f_feat(img * 2 - 1)  # (B, c, H/2, W/2)
        m = F.avg_pool2d(onehot, 2).to(feat.dtype)  # (B, E, H/2, W/2)
        pooled = torch.einsum("bchw,behw->bec", feat, m) / m.sum((-2, -1))[..., None].clamp_min(1e-6)
        app = self.f_app(pooled)
        frame = frames(onehot.flatten(2) + 1e-6, self.coords)  # an absent entity: the image's centre, full spread
        return torch.cat([app, gt_pose(gt, e), frame], dim=-1)

    def context(self, img: torch.Tensor):
        return None

    def decode(self, z: torch.Tensor, ctx=None) -> dict[str, torch.Tensor]:
        phi, logits = self.f_dec(z)
        masks = slot_masks(logits)
        return {"masks": masks, "recon": compose(self.f_rec(phi), masks)}

    def background(self, z: torch.Tensor) -> int:
        return 0

    def in_use(self, z: torch.Tensor) -> torch.Tensor:
        """(..., K) bool: every node is in use."""
        return torch.ones(z.shape[:-1], dtype=torch.bool, device=z.device)

    def step(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """One push: z^{t+1} of z^t (B, K, d)."""
        return self.dynamics(z, a)

    def forward(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return rollout(self.dynamics, z, actions)
