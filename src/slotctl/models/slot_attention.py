"""Slot attention (Locatello et al. 2020) with learned per-slot initial vectors, and the grid position embedding."""

from __future__ import annotations

import torch
from torch import nn


def grid(h: int, w: int, device=None) -> torch.Tensor:
    """(h, w, 4) coordinates [y, x, 1 - y, 1 - x] in [0, 1]: the four ramps of a soft position embedding."""
    ys = torch.linspace(0.0, 1.0, h, device=device)
    xs = torch.linspace(0.0, 1.0, w, device=device)
    y, x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([y, x, 1 - y, 1 - x], dim=-1)


def centres(h: int, w: int, device=None) -> torch.Tensor:
    """(h, w, 2) cell-centre coordinates [y, x] in (-1, 1): grids of any size share one frame (a slot's position)."""
    ys = (torch.arange(h, device=device) + 0.5) / h * 2 - 1
    xs = (torch.arange(w, device=device) + 0.5) / w * 2 - 1
    y, x = torch.meshgrid(ys, xs, indexing="ij")
    return torch.stack([y, x], dim=-1)


FLOOR = -30.0  # log r where r = 0: a slot's logit bias where it may not attend (e^-30 of its share)


def log_share(r: torch.Tensor) -> torch.Tensor:
    """log r, FLOOR where r = 0: a share r in [0, 1] of a token as a bias on a slot's attention logits."""
    return r.clamp_min(1e-13).log().clamp_min(FLOOR)


MIN_SCALE = 0.02  # a slot's spread, in the (-1, 1) frame of the image: under a pixel is treated as a pixel


def frames(attn: torch.Tensor, coords: torch.Tensor, min_scale: float = MIN_SCALE) -> torch.Tensor:
    """Slot-centric frames from attention (B, K, N) over tokens at coords (N, 2): (B, K, 4) = [p, s], p = sum_n a_n x_n
    the attention-weighted mean position and s = sqrt(sum_n a_n (x_n - p)^2) the spread, a normalised over tokens."""
    a = (attn / attn.sum(dim=-1, keepdim=True)).float()[..., None]  # fp32 sums: a spread is a small difference
    p = (a * coords).sum(dim=2)
    s = (a * (coords - p[:, :, None]).square()).sum(dim=2).clamp(min=min_scale ** 2).sqrt()
    return torch.cat([p, s], dim=-1)


class SoftPositionEmbed(nn.Module):
    """x + Linear(grid): adds a learned projection of the 4 coordinate ramps to channels-last features (B, h, w, c)."""

    def __init__(self, channels: int, h: int, w: int):
        super().__init__()
        self.proj = nn.Linear(4, channels)
        self.register_buffer("grid", grid(h, w), persistent=False)

    def embedding(self) -> torch.Tensor:
        """Linear(grid) (h, w, c)."""
        return self.proj(self.grid)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.embedding()


class SlotAttention(nn.Module):
    """z_{1:K} from inputs x (B, N, c): attn = softmax over slots of q(z) k(x)^T / sqrt(d); z <- GRU(attn-mean of v(x), z) + MLP.

    Slots start from K learned vectors (one per slot, not one shared Gaussian sample), so an image always yields
    the same slots in the same order and slot i tends to bind the same entity in every frame. sampled=True is the
    original recipe: z_i ~ N(mu, diag(sigma^2)) drawn per image from torch's generator, one learned mu and sigma.
    """

    def __init__(self, num_slots: int, dim: int, in_dim: int, iters: int = 3, hidden: int = 128, eps: float = 1e-8,
                 bilevel: bool = False, sampled: bool = False):
        super().__init__()
        self.num_slots, self.dim, self.iters, self.eps, self.bilevel = num_slots, dim, iters, eps, bilevel
        self.sampled = sampled
        if sampled:
            self.mu = nn.Parameter(nn.init.xavier_uniform_(torch.empty(1, 1, dim)))
            self.log_sigma = nn.Parameter(nn.init.xavier_uniform_(torch.empty(1, 1, dim)))
        else:
            self.init = nn.Parameter(nn.init.xavier_uniform_(torch.empty(1, num_slots, dim)))
        self.norm_in = nn.LayerNorm(in_dim)
        self.norm_slots = nn.LayerNorm(dim)
        self.norm_mlp = nn.LayerNorm(dim)
        self.to_q = nn.Linear(dim, dim, bias=False)
        self.to_k = nn.Linear(in_dim, dim, bias=False)
        self.to_v = nn.Linear(in_dim, dim, bias=False)
        self.gru = nn.GRUCell(dim, dim)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, dim))

    def forward(self, x: torch.Tensor, keys: torch.Tensor | None = None,
                bias: torch.Tensor | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """x (B, N, in_dim) -> slots (B, K, dim), attention (B, K, N) of the last iteration. k = to_k(keys), v = to_v(x);
        keys (same shape as x) defaults to x; bias (B, K, N), where given, is added to every iteration's logits."""
        b = x.shape[0]
        x = self.norm_in(x)
        k, v = self.to_k(x if keys is None else self.norm_in(keys)), self.to_v(x)
        if self.sampled:
            noise = torch.randn(b, self.num_slots, self.dim, device=x.device, dtype=self.mu.dtype)
            init = self.mu + self.log_sigma.exp() * noise
        else:
            init = self.init.expand(b, -1, -1)
        slots = init
        for i in range(self.iters):
            if self.bilevel and i == self.iters - 1:  # z <- sg(z) + init - sg(init): BO-QSA's straight-through step
                slots = slots.detach() + init - init.detach()
            prev = slots
            q = self.to_q(self.norm_slots(slots)) * self.dim ** -0.5
            logits = torch.einsum("bkd,bnd->bkn", q, k)
            attn = torch.softmax(logits if bias is None else logits + bias.to(logits.dtype), dim=1) + self.eps
            weights = attn / attn.sum(dim=-1, keepdim=True)
            updates = torch.einsum("bkn,bnd->bkd", weights, v)
            slots = self.gru(updates.reshape(-1, self.dim), prev.reshape(-1, self.dim)).reshape(b, -1, self.dim)
            slots = slots + self.mlp(self.norm_mlp(slots))
        return slots, attn
