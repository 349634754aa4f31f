"""Slot dynamics conditioned on a push: SlotGNN (f_edge, f_node over a fully connected slot graph) and SlotMLP."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from slotctl.models.config import DynamicsConfig


def mlp(i: int, h: int, o: int) -> nn.Sequential:
    """Linear-LayerNorm-ReLU, Linear-ReLU, Linear: the normalised MLP of graph-network dynamics models."""
    return nn.Sequential(nn.Linear(i, h), nn.LayerNorm(h), nn.ReLU(inplace=True), nn.Linear(h, h),
                         nn.ReLU(inplace=True), nn.Linear(h, o))


def _zero(layer: nn.Linear) -> nn.Linear:
    """Zero-initialised output layer: an untrained model predicts z^{t+1} = z^t (no change), the right prior."""
    nn.init.zeros_(layer.weight)
    nn.init.zeros_(layer.bias)
    return layer


class SlotGNN(nn.Module):
    """z^{t+1} = z^t + Delta z, Delta z_k = f_out(n_k') after rounds of
    e_ij' = f_edge(e_ij, n_i, n_j) and n_k' = f_node(n_k, sum_{i != k} e_ik', a_t); n_i = z_i, e_ij = f_e0(z_i, z_j).

    f_edge and f_node are plain MLPs (Linear-LayerNorm-ReLU, Linear-ReLU, Linear); `forward` evaluates them exactly,
    but in the cheap order: f_edge's first layer is linear in (e_ij, n_i, n_j), so its node terms are computed once
    per node and broadcast to the K(K-1) edges, and in the last round the sum over senders is taken before
    f_edge's (linear) last layer. Only the LayerNorm, one hidden matmul and the sum run per edge.
    """

    def __init__(self, cfg: DynamicsConfig):
        super().__init__()
        d, h, a, k = cfg.slot_dim, cfg.hidden, cfg.action_dim, cfg.num_slots
        self.cfg = cfg
        self.f_e0 = nn.Linear(2 * d, h)  # initial edge embedding from the two slots it joins
        self.f_edge = mlp(h + 2 * d, h, h)
        self.f_node = mlp(d + h + a * (1 + cfg.action_frame), h, d)
        self.f_out = _zero(nn.Linear(d, d))
        # f_gate: one gate for the appearance, one for the frame; opened by training from half open
        self.f_gate = nn.Linear(d, 2 if cfg.frame_dim else 1) if cfg.gate else None
        # edges receiver-major: row k holds the K - 1 edges i -> k, i != k
        send = torch.tensor([i for r in range(k) for i in range(k) if i != r])
        self.register_buffer("send", send, persistent=False)
        self.register_buffer("recv", torch.arange(k).repeat_interleave(k - 1), persistent=False)

    def forward(self, z: torch.Tensor, a: torch.Tensor, active: torch.Tensor | None = None) -> torch.Tensor:
        """z (B, K, d), a (B, 4) in [0, 1] -> z^{t+1} (B, K, d), with cfg.substeps M the push's segment cut into M
        equal sub-pushes a^m = (x0 + m/M (x1 - x0), x0 + (m+1)/M (x1 - x0)), one `step` each: a local rule applied
        along the pusher's path, as a physics integrator would. Equivariant to any permutation of the slots.
        active (B, K) bool: the slots in use (--slots gate); a slot off sends no message and stays as it is."""
        m = self.cfg.substeps
        if m == 1:
            return self.step(z, a, active)
        start, move = a[:, :2], (a[:, 2:] - a[:, :2]) / m
        for i in range(m):  # sequential by nature, as a rollout's steps
            z = self.step(z, torch.cat([start + i * move, start + (i + 1) * move], dim=-1), active)
        return z

    def step(self, z: torch.Tensor, a: torch.Tensor, active: torch.Tensor | None = None) -> torch.Tensor:
        """One graph step: z (B, K, d), a (B, 4) in [0, 1] -> (B, K, d); slots off (active False) neither send nor
        change."""
        b, k, d = z.shape
        h = self.cfg.hidden
        lin1, norm, lin2, lin3 = self.f_edge[0], self.f_edge[1], self.f_edge[3], self.f_edge[5]
        w_e, w_i, w_j = lin1.weight.split([h, d, d], dim=1)  # (h, h), (h, d), (h, d): f_edge's first layer per input
        e0_i, e0_j = self.f_e0.weight.split([d, d], dim=1)  # (h, d) each: f_e0 per slot of the pair
        act = self.push_features(z, a)  # (B, K, 4 or 8)
        on = None if active is None else active[:, self.send].reshape(b, k, k - 1, 1).to(z.dtype)  # senders in use
        n, e = z, None  # n (B, K, d); e (B, K(K-1), h) once built, receiver-major
        for r in range(self.cfg.rounds):
            if e is None:  # e_ij = f_e0(z_i, z_j) is linear too: fold it into the node terms
                pre_i = F.linear(n, w_e @ e0_i + w_i)  # (B, K, h): sender terms, per node
                pre_j = F.linear(n, w_e @ e0_j + w_j, w_e @ self.f_e0.bias + lin1.bias)  # (B, K, h): receiver terms
                pre = pre_i[:, self.send] + pre_j[:, self.recv]  # (B, K(K-1), h): f_edge's first layer, per edge
            else:
                pre = F.linear(e, w_e) + F.linear(n, w_i)[:, self.send] + F.linear(n, w_j, lin1.bias)[:, self.recv]
            hid = F.relu(lin2(F.relu(norm(pre)))).reshape(b, k, k - 1, h)  # (B, K receivers, K - 1 senders, h)
            if r == self.cfg.rounds - 1:  # sum_i f_edge(...) = W3 sum_i hidden + (K - 1) b3
                if on is None:
                    incoming = F.linear(hid.sum(2), lin3.weight, lin3.bias * (k - 1))  # (B, K, h)
                else:  # over the senders in use only
                    incoming = F.linear((hid * on).sum(2), lin3.weight) + on.sum(2) * lin3.bias
            else:
                e = lin3(hid).flatten(1, 2)  # (B, K(K-1), h)
                msg = e.reshape(b, k, k - 1, h)
                incoming = (msg if on is None else msg * on).sum(2)  # (B, K, h)
            n = self.f_node(torch.cat([n, incoming, act], dim=-1))  # (B, K, d + h + 4) -> (B, K, d)
        out = z + self.update(n, a)
        return out if active is None else torch.where(active[..., None], out, z)

    def update(self, n: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Delta z = f_out(n'), with cfg.gate g * f_out(n'), g = sigmoid(f_gate(n')) per slot: for the appearance
        entries and the frame's apart, so a slot the push does not reach can stay exactly itself (g -> 0). With
        cfg.push_frame the move of the centre p is predicted along and across the push: Delta p = o_1 u + o_2 v."""
        delta = self.f_out(n)
        if self.cfg.push_frame:
            u, v = push_axes(a)  # (B, 1, 2) each, [x, y]
            o = delta[..., -4:-2]
            move = (o[..., :1] * u + o[..., 1:] * v).flip(-1)  # [x, y] -> p's [y, x]
            delta = torch.cat([delta[..., :-4], move, delta[..., -2:]], dim=-1)
        if self.f_gate is None:
            return delta
        g = torch.sigmoid(self.f_gate(n))  # (B, K, 1 or 2)
        f = self.cfg.frame_dim
        if not f:
            return g * delta
        return torch.cat([g[..., :1] * delta[..., :-f], g[..., 1:] * delta[..., -f:]], dim=-1)

    def push_features(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """What each node k gets of the push a_t (B, 4) = (u0, v0, u1, v1): 2a - 1 in the image's (-1, 1) frame,
        and with cfg.action_frame also both ends relative to the slot's centre p_k = z_k[-4:-2] ([y, x]), so a
        node sees whether the push passes through its object: (B, K, 4 or 8)."""
        b, k, _ = z.shape
        act = (a * 2 - 1).unsqueeze(1).expand(b, k, -1)
        if not self.cfg.action_frame:
            return act
        centre = z[:, :, -4:-2].flip(-1).repeat(1, 1, 2)  # [x, y, x, y], the push's (u, v) order
        rel = act - centre
        if self.cfg.push_frame:  # both ends' offsets along u and across it (v): [r0.u, r0.v, r1.u, r1.v]
            u, v = push_axes(a)
            r = rel.unflatten(-1, (2, 2))  # (B, K, 2 ends, [x, y])
            rel = torch.stack([(r * u[:, :, None]).sum(-1), (r * v[:, :, None]).sum(-1)], dim=-1).flatten(2)
        return torch.cat([act, rel], dim=-1)

    def reference(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """`step` written as the paper states it, edge by edge (K x K, diagonal masked): for tests."""
        b, k, d = z.shape
        act = self.push_features(z, a)
        n_i = lambda n: n.unsqueeze(2).expand(b, k, k, n.shape[-1])  # noqa: E731  sender i on dim 1
        n_j = lambda n: n.unsqueeze(1).expand(b, k, k, n.shape[-1])  # noqa: E731  receiver j on dim 2
        off_diag = (1 - torch.eye(k, device=z.device)).reshape(1, k, k, 1)
        e, n = self.f_e0(torch.cat([n_i(z), n_j(z)], dim=-1)), z
        for _ in range(self.cfg.rounds):
            e = self.f_edge(torch.cat([e, n_i(n), n_j(n)], dim=-1))
            n = self.f_node(torch.cat([n, (e * off_diag).sum(dim=1), act], dim=-1))
        return z + self.update(n, a)


def push_axes(a: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The push's axes in the image's (-1, 1) frame, [x, y]: u = (a_1 - a_0) / |a_1 - a_0| along it, v = u turned a
    quarter; (B, 1, 2) each, 0 for a push of no length."""
    d = (a[:, 2:] - a[:, :2]) * 2
    u = d / d.norm(dim=-1, keepdim=True).clamp(min=1e-6)
    return u[:, None], torch.stack([-u[:, 1], u[:, 0]], dim=-1)[:, None]


class SlotMLP(nn.Module):
    """The ablation without a graph: [Delta z_1 .. Delta z_K] = MLP([z_1 .. z_K, a_t]), z^{t+1} = z^t + Delta z."""

    def __init__(self, cfg: DynamicsConfig):
        super().__init__()
        k, d = cfg.num_slots, cfg.slot_dim
        self.cfg = cfg
        self.net = mlp(k * d + cfg.action_dim, 4 * cfg.hidden, k * d)
        _zero(self.net[-1])

    def forward(self, z: torch.Tensor, a: torch.Tensor, active: torch.Tensor | None = None) -> torch.Tensor:
        """active (B, K) bool: slots off enter as zeros and stay as they are."""
        b, k, d = z.shape
        x = z if active is None else z * active[..., None].to(z.dtype)
        out = z + self.net(torch.cat([x.reshape(b, k * d), a * 2 - 1], dim=-1)).reshape(b, k, d)
        return out if active is None else torch.where(active[..., None], out, z)


def build(cfg: DynamicsConfig) -> nn.Module:
    cfg.validate()
    return SlotGNN(cfg) if cfg.model == "gnn" else SlotMLP(cfg)


class WorldModel(nn.Module):
    """A frozen SlotTransport (encode an image to slots, decode slots to an image) around a trainable dynamics model.

    Every dynamics checkpoint loads as a world with this interface (ForwGNN and KINet too): encode(img, gt) -> state
    z (B, K, d) whose last four entries are a frame [p, s]; context(img) -> what decode needs beside z (None here);
    decode(z, ctx) -> {"recon", "masks" where it has them}; in_use(z) the slots in use (--slots auto or gate);
    step(z, a) one push; forward(z, pushes) a rollout."""

    needs_gt = False  # encode reads the frame's ground truth (ForwGNN)
    has_masks = True  # decode returns per-node masks (mIoU is defined)

    def __init__(self, transport: nn.Module, cfg: DynamicsConfig):
        super().__init__()
        self.transport = transport.eval().requires_grad_(False)
        self.dynamics = build(cfg)
        self.cfg = cfg

    def train(self, mode: bool = True):
        super().train(mode)
        self.transport.eval()  # frozen, whatever the loop asks
        return self

    @property
    def image_size(self) -> int:
        return self.transport.cfg.image_size

    @property
    def appearance_dim(self) -> int:
        """Entries of z before the frame [p, s] (all of them for slots without frames)."""
        return self.transport.cfg.slot_dim

    @property
    def has_frames(self) -> bool:
        return self.transport.cfg.slot_frames

    def encode(self, img: torch.Tensor, gt: dict | None = None) -> torch.Tensor:
        return self.transport.slots(img)

    def context(self, img: torch.Tensor):
        return None

    def decode(self, z: torch.Tensor, ctx=None) -> dict[str, torch.Tensor]:
        return self.transport.decode(z)

    def background(self, z: torch.Tensor) -> int | None:
        """The slot spread widest over the image (its frame's mean s): the table and the wall, not an object."""
        return int(z[:, -2:].mean(-1).argmax()) if self.has_frames else None

    def in_use(self, z: torch.Tensor) -> torch.Tensor:
        """(..., K) bool: the slots the transport has in use (all of them with a fixed count)."""
        return self.transport.in_use(z.reshape(-1, *z.shape[-2:])).reshape(z.shape[:-1])

    def step(self, z: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """One push: z^{t+1} of z^t (B, K, d); the slots a gate (--slots gate) has off stay off (under --slots auto
        every slot is a node, as SlotGNN was trained)."""
        return self.dynamics(z, a, self.transport.in_use(z)) if self.transport.cfg.adaptive else self.dynamics(z, a)

    def forward(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return rollout(self.step, z, actions)


def rollout(step, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """z^0 (B, K, d), pushes (B, H, 4) -> predicted z^1..z^H (B, H, K, d), each step fed the last prediction."""
    out = []
    for t in range(actions.shape[1]):  # the horizon is sequential by nature; everything else is batched
        z = step(z, actions[:, t])
        out.append(z)
    return torch.stack(out, dim=1)
