"""Model-predictive control in slot space: choose pushes a_{0:h} minimising L_slot(z_hat^{t+h}, z^G).

Sampling-based optimisers over push sequences in normalised image coordinates: the cross-entropy method (CEM) and
MPPI. Every sample of an iteration rolls through the dynamics in one batched call per step of the horizon.
"""

from __future__ import annotations

import time

import torch

from slotctl import precision
from slotctl.plan.config import PlanConfig


def inside(points: torch.Tensor, polygon: torch.Tensor) -> torch.Tensor:
    """Points (..., 2) inside a convex polygon (P, 2) given in order (either orientation): bool (...)."""
    a, b = polygon, polygon.roll(-1, dims=0)
    cross = (b[:, 0] - a[:, 0]) * (points[..., None, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (points[..., None, 0] - a[:, 0])
    return (cross >= 0).all(-1) | (cross <= 0).all(-1)


def feasible(actions: torch.Tensor, workspace: torch.Tensor | None, min_length: float) -> torch.Tensor:
    """Pushes (..., 4) whose both ends lie in the image and the workspace, and that are long enough: bool (...)."""
    ends = actions.reshape(*actions.shape[:-1], 2, 2)
    ok = ((actions >= 0) & (actions <= 1)).all(-1)
    ok &= (ends[..., 1, :] - ends[..., 0, :]).norm(dim=-1) >= min_length
    if workspace is not None:
        ok &= inside(ends, workspace).all(-1)
    return ok


def optimise(cost_fn, cfg: PlanConfig, workspace: torch.Tensor | None = None, init_mean: torch.Tensor | None = None,
             device="cpu") -> dict:
    """Minimise cost_fn(actions (N, h, 4)) -> (N,) over push sequences; returns the best sequence found and stats.

    Infeasible samples (outside the image or workspace, or too short) are never chosen: their cost is +inf."""
    g = torch.Generator(device="cpu").manual_seed(cfg.seed)
    h = cfg.horizon
    mean = torch.full((h, 4), 0.5) if init_mean is None else init_mean.clone().float()
    std = torch.full((h, 4), cfg.init_std)
    n_elite = max(1, int(round(cfg.elite_frac * cfg.samples)))
    best, best_cost, history = None, float("inf"), []
    ws = workspace.cpu() if workspace is not None else None
    for _ in range(cfg.iters):
        x = (mean + std * torch.randn(cfg.samples, h, 4, generator=g)).clamp(0, 1)
        x[0] = mean.clamp(0, 1)  # keep the current mean among the candidates
        ok = feasible(x, ws, cfg.min_length).all(-1)
        cost = torch.full((cfg.samples,), float("inf"))
        if ok.any():
            cost[ok] = cost_fn(x[ok].to(device)).float().cpu()
        i = int(cost.argmin())
        if cost[i] < best_cost:
            best, best_cost = x[i].clone(), float(cost[i])
        history.append(float(cost[i]))
        finite = torch.isfinite(cost)
        if not finite.any():
            std = std * 1.5
            continue
        if cfg.optimizer == "cem":
            elite = x[cost.topk(min(n_elite, int(finite.sum())), largest=False).indices]
            mean, std = elite.mean(0), elite.std(0, unbiased=False).clamp_min(cfg.min_std) if len(elite) > 1 else std
        else:
            c = cost[finite]
            w = torch.softmax(-(c - c.min()) / (cfg.temperature * (c.max() - c.min()).clamp_min(1e-12)), dim=0)
            xs = x[finite]
            mean = (w[:, None, None] * xs).sum(0)
            std = ((w[:, None, None] * (xs - mean) ** 2).sum(0)).sqrt().clamp_min(cfg.min_std)
    if best is None:
        raise ValueError("no feasible push found: the workspace is empty in this image, or --horizon is too long")
    return {"actions": best, "cost": best_cost, "history": history}


class SlotPlanner:
    """MPC with a dynamics WorldModel: encode the current and goal images, optimise, return the plan."""

    def __init__(self, world, cfg: PlanConfig, workspace_uv=None, device="cpu"):
        cfg.validate()
        self.world, self.cfg, self.device = world, cfg, torch.device(device)
        self.workspace = torch.tensor(workspace_uv, dtype=torch.float32) if workspace_uv else None

    @torch.no_grad()
    def encode(self, image_uint8: torch.Tensor) -> torch.Tensor:
        """uint8 (H, W, 3) -> slots (K, d)."""
        from slotctl.slotcache import encode_frames

        return encode_frames(self.world.transport, image_uint8[None], self.device)[0]

    @torch.no_grad()
    def arm_slot(self, z: torch.Tensor, cfg: PlanConfig | None = None) -> int | None:
        """The slot a push moves most, argmax_i mean_dims Var_a[f(z, a)_i] over random feasible pushes a: the robot's,
        which every push carries to the push's end whatever it touches (cfg.arm_slot auto; none: None)."""
        cfg = cfg or self.cfg
        choice = cfg.arm_slot
        if choice == "none":
            return None
        if choice != "auto":
            if int(choice) >= z.shape[0]:
                raise ValueError(f"--arm-slot {choice}: the model has {z.shape[0]} slots (0 to {z.shape[0] - 1})")
            return int(choice)
        g = torch.Generator(device="cpu").manual_seed(cfg.seed)
        a = torch.rand(cfg.arm_probes, 1, 4, generator=g)
        a = a[feasible(a, self.workspace, cfg.min_length).all(-1)]
        if len(a) < 2:
            return None
        return int(self.predict(z, a).var(dim=0).mean(dim=-1).argmax())

    def weights(self, k: int, arm: int | None) -> torch.Tensor:
        """Per-slot weights of the cost (K,): 1, and 0 for the arm's slot."""
        w = torch.ones(k, device=self.device)
        if arm is not None:
            w[arm] = 0
        return w

    @staticmethod
    def slot_cost(z: torch.Tensor, z_goal: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """L_slot = sum_i w_i mean_dims (z_i - z^G_i)^2 / sum_i w_i: (..., K, d) -> (...)."""
        return ((z.float() - z_goal) ** 2).mean(dim=-1) @ w / w.sum()

    @torch.no_grad()
    def predict(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """z_hat^{t+h} (N, K, d) from slots z (K, d) after each push sequence (N, h, 4): one batched rollout."""
        with precision.autocast(self.device):
            return self.world(z.to(self.device).expand(len(actions), *z.shape), actions.to(self.device))[:, -1].float()

    @torch.no_grad()
    def rollout_cost(self, z: torch.Tensor, z_goal: torch.Tensor, actions: torch.Tensor,
                     w: torch.Tensor | None = None) -> torch.Tensor:
        """L_slot(z_hat^{t+h}, z^G) for every sequence, weighted per slot (w; default all 1): (N, h, 4) -> (N,)."""
        w = self.weights(z.shape[0], None) if w is None else w
        return self.slot_cost(self.predict(z, actions), z_goal.to(self.device), w)

    @torch.no_grad()
    def plan(self, z: torch.Tensor, z_goal: torch.Tensor, seed: int | None = None,
             init_mean: torch.Tensor | None = None) -> dict:
        """The best push sequence from slots z toward z_goal; its cost and the current one leave out the arm's slot."""
        cfg = self.cfg if seed is None else PlanConfig(**{**self.cfg.to_dict(), "seed": seed})
        t0 = time.perf_counter()
        arm = self.arm_slot(z, cfg)
        w = self.weights(z.shape[0], arm)
        out = optimise(lambda a: self.rollout_cost(z, z_goal, a, w), cfg, self.workspace, init_mean, self.device)
        out["replan_ms"] = round(1000 * (time.perf_counter() - t0), 1)
        out["start_cost"] = float(self.slot_cost(z.to(self.device), z_goal.to(self.device), w))
        out["arm_slot"] = arm
        return out
