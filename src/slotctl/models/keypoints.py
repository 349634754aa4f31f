"""KINet (Rezazadeh et al. 2023), Table II's unsupervised keypoint baseline: Transporter-style keypoints, a graph
network over them conditioned on the push, and the next image rendered by transporting source features."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from slotctl.models.config import DynamicsConfig, KINetConfig
from slotctl.models.dynamics import SlotGNN, rollout
from slotctl.models.slot_attention import centres


def _cnn(i: int, c: int, o: int) -> nn.Sequential:
    """I (B, i, H, W) -> (B, o, H/4, W/4): two stride-2 5x5 convs and a 3x3, ReLU between."""
    return nn.Sequential(nn.Conv2d(i, c, 5, stride=2, padding=2), nn.ReLU(inplace=True),
                         nn.Conv2d(c, c, 5, stride=2, padding=2), nn.ReLU(inplace=True), nn.Conv2d(c, o, 3, padding=1))


def heatmaps(p: torch.Tensor, coords: torch.Tensor, sigma: float) -> torch.Tensor:
    """H^k(x) = exp(-|x - p_k|^2 / 2 sigma^2): keypoints (B, K, 2) on a grid (h, w, 2) -> (B, K, h, w)."""
    return torch.exp(-((coords[None, None] - p[:, :, None, None]) ** 2).sum(-1) / (2 * sigma ** 2))


def transported(phi_s: torch.Tensor, p_s: torch.Tensor, p_t: torch.Tensor, coords: torch.Tensor,
                sigma: float) -> torch.Tensor:
    """Phi_hat = prod_k (1 - H_s^k)(1 - H_t^k) Phi_s + sum_k H_t^k Phi_s(x + p_s^k - p_t^k): the source's features
    where no keypoint was or is, and around each target keypoint the source's features from around its source
    keypoint, moved there. (B, C, h, w), (B, K, 2), (B, K, 2) -> (B, C, h, w)."""
    b, c, h, w = phi_s.shape
    k = p_s.shape[1]
    h_s, h_t = heatmaps(p_s, coords, sigma), heatmaps(p_t, coords, sigma)  # (B, K, h, w)
    keep = ((1 - h_s) * (1 - h_t)).prod(1, keepdim=True)  # (B, 1, h, w)
    grid = (coords[None, None] + (p_s - p_t)[:, :, None, None]).flip(-1)  # (B, K, h, w, 2) as grid_sample's [x, y]
    moved = F.grid_sample(phi_s.repeat_interleave(k, 0), grid.flatten(0, 1), align_corners=False,
                          padding_mode="border").reshape(b, k, c, h, w)
    return keep * phi_s + (h_t[:, :, None] * moved).sum(1)


class KINet(nn.Module):
    """z_k = [f_k, p_k, sigma, sigma], p_k = sum_x softmax(f_key(I))_k(x) x and f_k = the mean of Phi = f_feat(I)
    under H^k, normalised; p^{t+1} = p^t + Delta p from SlotGNN over the keypoints (f_k and the width unchanged);
    I_hat = f_render(transported(Phi_s, p_s, p_hat))."""

    needs_gt = False
    has_masks = False  # keypoints have no masks: mIoU is not defined (n/a, as in the paper)
    has_frames = True

    def __init__(self, cfg: KINetConfig):
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        c, m = cfg.channels, cfg.feat_dim
        self.f_feat = _cnn(3, c, m)
        self.f_key = _cnn(3, c, cfg.num_slots)
        self.f_render = nn.Sequential(
            nn.Conv2d(m, c, 3, padding=1), nn.ReLU(inplace=True),
            nn.ConvTranspose2d(c, c, 4, stride=2, padding=1), nn.ReLU(inplace=True),
            nn.ConvTranspose2d(c, c, 4, stride=2, padding=1), nn.ReLU(inplace=True), nn.Conv2d(c, 3, 3, padding=1))
        self.dynamics_net = SlotGNN(DynamicsConfig(num_slots=cfg.num_slots, slot_dim=cfg.z_dim, hidden=cfg.hidden,
                                                   rounds=cfg.rounds, action_frame=True))
        g = cfg.image_size // 4
        self.register_buffer("coords", centres(g, g), persistent=False)

    @property
    def image_size(self) -> int:
        return self.cfg.image_size

    @property
    def appearance_dim(self) -> int:
        return self.cfg.feat_dim

    def perception(self) -> list[nn.Module]:
        """The parts the keypoint stage trains (and the dynamics stage keeps fixed)."""
        return [self.f_feat, self.f_key, self.f_render]

    def keypoints(self, img: torch.Tensor) -> torch.Tensor:
        """Images (B, 3, H, W) in [0, 1] -> keypoints p (B, K, 2) [y, x] in (-1, 1), a spatial soft-argmax."""
        logits = self.f_key(img * 2 - 1).float()
        att = torch.softmax(logits.flatten(2), dim=-1)  # (B, K, h w)
        return att @ self.coords.flatten(0, 1)

    def context(self, img: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """What rendering from this frame needs: its feature map Phi (B, C, h, w) and keypoints (B, K, 2)."""
        return self.f_feat(img * 2 - 1), self.keypoints(img)

    def encode(self, img: torch.Tensor, gt: dict | None = None) -> torch.Tensor:
        phi, p = self.context(img)
        h = heatmaps(p, self.coords, self.cfg.sigma)  # (B, K, h, w)
        f = torch.einsum("bkhw,bchw->bkc", h, phi.float()) / h.sum((-2, -1))[..., None].clamp_min(1e-6)
        f = F.layer_norm(f, f.shape[-1:])  # unit scale beside p: Phi's own (~30 once trained) would drown the push
        return torch.cat([f, p, torch.full_like(p, self.cfg.sigma)], dim=-1)

    def render(self, phi_s: torch.Tensor, p_s: torch.Tensor, p_t: torch.Tensor) -> torch.Tensor:
        return torch.sigmoid(self.f_render(transported(phi_s, p_s, p_t, self.coords, self.cfg.sigma)))

    def decode(self, z: torch.Tensor, ctx) -> dict[str, torch.Tensor]:
        """Keypoints z (B, K, d) drawn with the features of the context frame ctx = (Phi_s, p_s): {"recon"}."""
        phi_s, p_s = ctx
        return {"recon": self.render(phi_s, p_s, z[..., -4:-2].float())}

    def dynamics(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """z^{t+1}: only each keypoint's position moves (its features and width are kept)."""
        p = self.dynamics_net(z, a)[..., -4:-2]
        return torch.cat([z[..., :-4], p, z[..., -2:]], dim=-1)

    def background(self, z: torch.Tensor) -> None:
        return None  # every keypoint may sit on an object or the arm

    def in_use(self, z: torch.Tensor) -> torch.Tensor:
        """(..., K) bool: every node is in use."""
        return torch.ones(z.shape[:-1], dtype=torch.bool, device=z.device)

    def step(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """One push: z^{t+1} of z^t (B, K, d)."""
        return self.dynamics(z, a)

    def forward(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return rollout(self.dynamics, z, actions)
