"""Model-predictive control in slot space: choose pushes a_{0:h} minimising L_slot(z_hat^{t+h}, z^G).

Optimisers over push sequences in normalised image coordinates: the cross-entropy method (CEM), iCEM and MPPI,
which sample, and gradient descent through the dynamics (grad). Every sample of an iteration rolls through the dynamics
in one batched call per step of the horizon.
"""

from __future__ import annotations

import time
from dataclasses import replace

import torch

from slotctl import precision
from slotctl.plan.aim import aimed_on_table, centre_uv
from slotctl.plan.config import PlanConfig


def inside(points: torch.Tensor, polygon: torch.Tensor) -> torch.Tensor:
    """Points (..., 2) inside a convex polygon (P, 2) given in order (either orientation): bool (...)."""
    a, b = polygon, polygon.roll(-1, dims=0)
    cross = (b[:, 0] - a[:, 0]) * (points[..., None, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (points[..., None, 0] - a[:, 0])
    return (cross >= 0).all(-1) | (cross <= 0).all(-1)


def feasible(actions: torch.Tensor, workspace: torch.Tensor | None, min_length: float,
             max_length: float = float("inf")) -> torch.Tensor:
    """Pushes (..., 4) whose both ends lie in the image and the workspace, min_length <= length <= max_length: bool
    (...). workspace (P, 2) holds both ends; (2, P, 2) the start in the first polygon, the end in the second."""
    ends = actions.reshape(*actions.shape[:-1], 2, 2)
    ok = ((actions >= 0) & (actions <= 1)).all(-1)
    length = (ends[..., 1, :] - ends[..., 0, :]).norm(dim=-1)
    ok &= (length >= min_length) & (length <= max_length)
    if workspace is not None and workspace.dim() == 3:
        ok &= inside(ends[..., 0, :], workspace[0]) & inside(ends[..., 1, :], workspace[1])
    elif workspace is not None:
        ok &= inside(ends, workspace).all(-1)
    return ok


OVERSAMPLE = 8  # each iteration draws this many times its samples and keeps the feasible ones first
RETRIES = 5  # iterations past --iters, each wider, while no sample has been feasible (aimed ones all out of reach)
# iCEM (Pinneri et al. 2020): noise coloured as 1/f^2 along the horizon, the samples shrinking by 1.25 an iteration,
# and 30 % of the last iteration's elites kept
ICEM_BETA, ICEM_DECAY, ICEM_KEEP = 2.0, 1.25, 0.3


def coloured_noise(n: int, h: int, beta: float, g: torch.Generator) -> torch.Tensor:
    """(n, h, 4) unit-variance noise whose power along the horizon falls as 1/f^beta (iCEM's coloured noise: beta 0
    is white, 2 drifts like a walk), drawn in the frequency domain."""
    if h == 1 or beta == 0:
        return torch.randn(n, h, 4, generator=g)
    f = torch.fft.rfftfreq(h)
    f[0] = f[1]  # the constant term weighted as the lowest frequency
    spec = torch.complex(torch.randn(n, 4, len(f), generator=g), torch.randn(n, 4, len(f), generator=g))
    x = torch.fft.irfft(spec * f ** (-beta / 2), n=h)  # (n, 4, h)
    return (x / x.std(0, keepdim=True).clamp_min(1e-6)).transpose(1, 2)  # unit variance over the samples


def draw(mean: torch.Tensor, std: torch.Tensor, n: int, g: torch.Generator, workspace: torch.Tensor | None,
         min_length: float, max_length: float = float("inf"), beta: float = 0.0) -> tuple[torch.Tensor, torch.Tensor]:
    """n sequences (n, h, 4) from N(mean, std) (coloured along the horizon with beta) clamped to the image, feasible
    ones first (drawn OVERSAMPLE x n and the first feasible n kept, in draw order), and which are feasible (n,);
    the current mean is the first one."""
    x = (mean + std * coloured_noise(OVERSAMPLE * n, mean.shape[0], beta, g)).clamp(0, 1)
    x[0] = mean.clamp(0, 1)  # keep the current mean among the candidates
    ok = feasible(x, workspace, min_length, max_length).all(-1)
    keep = torch.cat([torch.zeros(1, dtype=torch.long), 1 + torch.argsort((~ok[1:]).to(torch.int8), stable=True)])[:n]
    return x[keep], ok[keep]


def aimed_pushes(z: torch.Tensor, z_goal: torch.Tensor, w: torch.Tensor, margin: float = 0.02) -> torch.Tensor:
    """Pushes (M, 4) that carry each slot i with w_i > 0 from its centre p_i to its goal centre p^G_i, from the slot
    frames (p in [y, x] of (-1, 1), spread s): start r_i + margin behind p_i on that line, end r_i short of p^G_i, with
    the object's radius r_i (object_radius). Normalised (u, v)."""
    p, pg, r = centre_uv(z), centre_uv(z_goal), object_radius(z)[:, None]
    d = pg - p
    u = d / d.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    pushes = torch.cat([p - (r + margin) * u, pg - r * u], dim=-1)  # (K, 4)
    return pushes[(w > 0).cpu() & (d.norm(dim=-1) > 0.02).cpu()]


def object_radius(z: torch.Tensor) -> torch.Tensor:
    """r_i = 1.5 mean(s_i) (K,), in (0, 1) image units: measured, an object's half-width is ~1.4x its slot's spread
    s; a slot wider than an object (r > 0.12: the table, a slot spread over nothing) is not one."""
    return 1.5 * z[:, -2:].mean(-1)


FUTILE_MOVE = 0.03  # slot centres, in the image's (-1, 1) frame (1 px at 64 x 64): a push moving none more is futile
FUTILE_NEAR = 0.04  # a first push within this of a futile one, in each normalised coordinate, is not tried again


def moved(z_prev: torch.Tensor, z: torch.Tensor) -> float:
    """How far a push moved the scene, from the slots (K, d) of the views before and after, whatever their order:
    each slot's distance from its centre p before to the nearest centre after, the second largest (the largest is
    the arm's, which every push carries to its end)."""
    d = torch.cdist(z_prev[:, -4:-2].float(), z[:, -4:-2].float()).min(1).values
    return float(d.topk(min(2, len(d))).values[-1])


class Futile:
    """The pushes after which nothing but the arm moved, remembered until something moves: a robot loop's next plans
    leave them out (SlotPlanner.plan's `banned`), so a push the model wrongly trusts is not made again and again."""

    def __init__(self, on: bool = True):
        """on False (PlanConfig.avoid_futile off, or slots without frames): nothing is left out."""
        self.on, self.pushes, self.last = on, [], None

    def observe(self, z: torch.Tensor) -> torch.Tensor | None:
        """The slots (K, d) of the view after the last push made -> the pushes to leave out now (M, 4), or None."""
        if not self.on:
            return None
        if self.last is not None:
            z_prev, push = self.last
            self.pushes = self.pushes + [push] if moved(z_prev, z) < FUTILE_MOVE else []
        self.last = (z, None)
        return torch.stack(self.pushes) if self.pushes else None

    def made(self, push: torch.Tensor) -> None:
        """The push (4,) made from the view last observed."""
        if self.on:
            self.last = (self.last[0], push.detach().cpu().float())


def near(first: torch.Tensor, banned: torch.Tensor | None) -> torch.Tensor:
    """First pushes (N, 4) within FUTILE_NEAR of a banned one (M, 4) in every coordinate: bool (N,)."""
    if banned is None or not len(banned):
        return torch.zeros(len(first), dtype=torch.bool)
    return ((first[:, None] - banned[None]).abs().amax(-1) < FUTILE_NEAR).any(1)


def optimise(cost_fn, cfg: PlanConfig, workspace: torch.Tensor | None = None, init_mean: torch.Tensor | None = None,
             device="cpu", proposals: torch.Tensor | None = None, banned: torch.Tensor | None = None) -> dict:
    """Minimise cost_fn(actions (N, h, 4)) -> (N,) over push sequences; returns the best sequence found and stats.

    Samples are drawn feasible where the distribution allows (see draw); infeasible ones (outside the image or
    workspace, or too short, or starting with a `banned` push) are never chosen: their cost is +inf. With `proposals`
    (M, 4), cfg.proposals of the first iteration's samples start with one of them, jittered (std 0.02)."""
    if cfg.optimizer == "grad":
        return optimise_grad(cost_fn, cfg, workspace, init_mean, device, proposals, banned)
    g = torch.Generator(device="cpu").manual_seed(cfg.seed)
    h = cfg.horizon
    mean = torch.full((h, 4), 0.5) if init_mean is None else init_mean.clone().float()
    std = torch.full((h, 4), cfg.init_std)
    n_elite = max(1, int(round(cfg.elite_frac * cfg.samples)))
    best, best_cost, history, elite = None, float("inf"), [], None
    ws = workspace.cpu() if workspace is not None else None
    icem = cfg.optimizer == "icem"
    for it in range(cfg.iters + RETRIES):
        if it >= cfg.iters and best is not None:
            break  # the iterations asked for found a feasible sequence; past them only until one is found
        n = max(2 * n_elite, int(cfg.samples * ICEM_DECAY ** -min(it, cfg.iters - 1))) if icem else cfg.samples
        x, ok = draw(mean, std, n, g, ws, cfg.min_length, cfg.max_length, ICEM_BETA if icem else 0.0)
        m = int(cfg.proposals * cfg.samples) if proposals is not None and len(proposals) else 0
        if it == 0 and m:
            pick = proposals[torch.randint(len(proposals), (m,), generator=g)]
            x[-m:, 0] = (pick + 0.02 * torch.randn(m, 4, generator=g)).clamp(0, 1)
            ok = feasible(x, ws, cfg.min_length, cfg.max_length).all(-1)
        if icem and elite is not None:  # iCEM keeps the best of the last iteration's elites
            keep = elite[:max(1, int(ICEM_KEEP * len(elite)))]
            x[-len(keep):] = keep
            ok = feasible(x, ws, cfg.min_length, cfg.max_length).all(-1)
        ok &= ~near(x[:, 0], banned)
        cost = torch.full((n,), float("inf"))
        if ok.any():  # every sample through the model, so each call has the same shapes (a long-running loop's
            # kernels and caches then stop growing); the infeasible ones' costs are dropped
            cost = torch.where(ok, cost_fn(x.to(device)).float().cpu(), cost)
        i = int(cost.argmin())
        if cost[i] < best_cost:
            best, best_cost = x[i].clone(), float(cost[i])
        history.append(float(cost[i]))
        finite = torch.isfinite(cost)
        if not finite.any():  # nothing feasible near this mean (a warm start on an object): start over, wider
            mean, std = torch.full((h, 4), 0.5), torch.full((h, 4), cfg.init_std) * 1.5 ** (it + 1)
            continue
        if cfg.optimizer in ("cem", "icem"):
            elite = x[cost.topk(min(n_elite, int(finite.sum())), largest=False).indices]  # best first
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


GRAD_STEPS, GRAD_LR = 8, 0.04  # --optimizer grad: Adam steps per iteration on the pushes, and their step size


def optimise_grad(cost_fn, cfg: PlanConfig, workspace: torch.Tensor | None = None,
                  init_mean: torch.Tensor | None = None, device="cpu", proposals: torch.Tensor | None = None,
                  banned: torch.Tensor | None = None) -> dict:
    """--optimizer grad (as Slot-MPC): cfg.samples / 8 sequences, the aimed proposals first and draws around the mean
    after them, each moved down the cost's gradient through the model (Adam, cfg.iters x GRAD_STEPS steps, kept in
    the image); the best feasible sequence met at any step is the plan. cost_fn must be differentiable."""
    g = torch.Generator(device="cpu").manual_seed(cfg.seed)
    h, n = cfg.horizon, max(8, cfg.samples // 8)
    mean = torch.full((h, 4), 0.5) if init_mean is None else init_mean.clone().float()
    ws = workspace.cpu() if workspace is not None else None
    x, _ = draw(mean, torch.full((h, 4), cfg.init_std), n, g, ws, cfg.min_length, cfg.max_length)
    if proposals is not None and len(proposals):
        m = min(len(proposals), n // 2)
        x[1:1 + m, 0] = proposals[torch.randperm(len(proposals), generator=g)[:m]]  # the mean stays first
    x = x.to(device)
    m, v = torch.zeros_like(x), torch.zeros_like(x)  # Adam's moments, by hand: torch.optim loads the compiler stack
    best, best_cost, history, last = None, float("inf"), [], cfg.iters * GRAD_STEPS
    for step in range(last + 1):
        with torch.enable_grad():
            xg = x.detach().requires_grad_(step < last)  # the last point is only scored
            cost = cost_fn(xg).float()
            total = cost.sum()  # in the grad-enabled block: the planner itself runs under no_grad
        ok = feasible(x.cpu(), ws, cfg.min_length, cfg.max_length).all(-1) & ~near(x[:, 0].cpu(), banned)
        c = torch.where(ok, cost.detach().cpu(), torch.full_like(ok, float("inf"), dtype=torch.float32))
        i = int(c.argmin())
        if c[i] < best_cost:
            best, best_cost = x[i].cpu().clone(), float(c[i])
        if step % GRAD_STEPS == GRAD_STEPS - 1:
            history.append(best_cost)
        if step == last:
            break
        grad, = torch.autograd.grad(total, xg)
        m.mul_(0.9).add_(grad, alpha=0.1)
        v.mul_(0.999).addcmul_(grad, grad, value=0.001)
        t = step + 1
        x = (x - GRAD_LR * (m / (1 - 0.9 ** t)) / ((v / (1 - 0.999 ** t)).sqrt() + 1e-8)).clamp(0, 1)
    if best is None:
        raise ValueError("no feasible push found: the workspace is empty in this image, or --horizon is too long")
    return {"actions": best, "cost": best_cost, "history": history}


def warm_start(prev: torch.Tensor | None) -> torch.Tensor | None:
    """The next replanning's initial mean: the rest of the last plan, its last push repeated (a feasible sequence,
    so the mean itself is scored: a zero-length push at the centre never is)."""
    if prev is None or len(prev) < 2:
        return None
    return torch.cat([prev[1:], prev[-1:]])


class SlotPlanner:
    """MPC with a dynamics WorldModel: encode the current and goal images, optimise, return the plan."""

    def __init__(self, world, cfg: PlanConfig, workspace_uv=None, device="cpu", reach_uv=None, plane=None,
                 aim: dict | None = None):
        """workspace_uv: where pushes go (4 corners in the image); reach_uv: where they may start, if wider; plane:
        the homography (3, 3) from the image's (u, v) to the table's (x, y) in metres; aim: plan.aim.calibrate's
        offset and reach (with both: pushes aimed on the table, else in the image)."""
        cfg.validate()
        self.world, self.cfg, self.device, self.aim = world, cfg, torch.device(device), aim
        self.plane = None if plane is None else torch.tensor(plane, dtype=torch.float32)  # on the CPU, as the aim
        self.workspace = torch.tensor(workspace_uv, dtype=torch.float32) if workspace_uv else None
        if self.workspace is not None and reach_uv:
            self.workspace = torch.stack([torch.tensor(reach_uv, dtype=torch.float32), self.workspace])

    def futile(self) -> Futile:
        """A loop's memory of futile pushes: on where cfg.avoid_futile and the slots have frames (centres)."""
        return Futile(self.cfg.avoid_futile and self.has_frames())

    @torch.no_grad()
    def encode(self, image_uint8: torch.Tensor, gt: dict | None = None) -> torch.Tensor:
        """uint8 (H, W, 3) -> slots (K, d); gt: the view's truth, as Scene.truth gives it (ForwGNN)."""
        from slotctl.loaders import encode_states

        gt = None if gt is None else {k: torch.as_tensor(v)[None] for k, v in gt.items()}
        return encode_states(self.world, image_uint8[None], self.device, gt)[0][0]

    @torch.no_grad()
    def context(self, image_uint8: torch.Tensor):
        """What drawing a prediction from this image needs beside its slots (None but for KINet: its features)."""
        from slotctl.data import to_float

        ctx = self.world.context(to_float(image_uint8[None], self.device))
        return None if ctx is None else tuple(v.float().cpu() for v in ctx)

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
        ok = feasible(a, self.workspace, cfg.min_length, cfg.max_length).all(-1)
        if int(ok.sum()) < 2:
            return None
        pred = self.predict(z, a)[ok.to(self.device)]  # all probes through the model: the same shapes every call
        return int(pred.var(dim=0).mean(dim=-1).argmax())

    def weights(self, k: int, arm: int | None, background: int | None = None) -> torch.Tensor:
        """Per-slot weights of the cost (K,): 1, and 0 for the arm's slot (and the background's, when given)."""
        w = torch.ones(k, device=self.device)
        for i in (arm, background):
            if i is not None:
                w[i] = 0
        return w

    @staticmethod
    def slot_cost(z: torch.Tensor, z_goal: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """L_slot = sum_i w_i mean_dims (z_i - z^G_i)^2 / sum_i w_i: (..., K, d) -> (...)."""
        return ((z.float() - z_goal) ** 2).mean(dim=-1) @ w / w.sum()

    @staticmethod
    def frame_cost(z: torch.Tensor, z_goal: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """sum_i w_i |p_i - p^G_i|^2 / sum_i w_i over the slots' centres p = z[-4:-2]: (..., K, d) -> (...)."""
        return ((z[..., -4:-2].float() - z_goal[..., -4:-2]) ** 2).sum(dim=-1) @ w / w.sum()

    def has_frames(self) -> bool:
        return self.world.has_frames

    def setup(self, z: torch.Tensor, z_goal: torch.Tensor, cfg: PlanConfig) -> dict:
        """What a replanning step needs from the slots: the arm's slot, the cost (pred, goal, w) -> (N,) and its slot
        weights w, and the aimed first pushes (or None).
        Slots without frames (a SlotTransport from before them) have no centres: the slots cost, nothing aimed."""
        arm, framed = self.arm_slot(z, cfg), self.has_frames()
        background = self.world.background(z) if framed else None
        frames = cfg.cost == "frames" and framed
        on = self.world.in_use(z.to(self.device)) & self.world.in_use(z_goal.to(self.device))  # off: no cost, no aim
        w = self.weights(z.shape[0], arm, background if frames else None) * on
        objects = None
        if framed:  # object slots: not the arm's, not the background's, object-sized and in use
            objects = self.weights(z.shape[0], arm, background).cpu() * (object_radius(z.cpu()) <= 0.12) * on.cpu()
        props = None
        if cfg.proposals > 0 and objects is not None:
            props = aimed_pushes(z.cpu(), z_goal.cpu(), objects) if self.aim is None or self.plane is None else \
                aimed_on_table(z.cpu(), z_goal.cpu(), objects, self.plane, self.aim)
        return {"arm": arm, "w": w, "cost": self.frame_cost if frames else self.slot_cost, "proposals": props}

    def rollout(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """z_hat^{t+h} (N, K, d) from slots z (K, d) after each push sequence (N, h, 4): one batched rollout,
        differentiable in the pushes (--optimizer grad)."""
        with precision.autocast(self.device):
            return self.world(z.to(self.device).expand(len(actions), *z.shape), actions.to(self.device))[:, -1].float()

    @torch.no_grad()
    def predict(self, z: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """rollout without gradients: the sampling optimisers' and the arm probes' call."""
        return self.rollout(z, actions)

    @torch.no_grad()
    def plan(self, z: torch.Tensor, z_goal: torch.Tensor, seed: int | None = None,
             init_mean: torch.Tensor | None = None, banned: torch.Tensor | None = None) -> dict:
        """The best push sequence from slots z toward z_goal, its first push not one of `banned` (M, 4) (futile());
        its cost and the current one leave out the arm's slot."""
        cfg = self.cfg if seed is None else replace(self.cfg, seed=seed)
        t0 = time.perf_counter()
        s = self.setup(z, z_goal, cfg)
        zg, cost, w = z_goal.to(self.device), s["cost"], s["w"]
        model = self.rollout if cfg.optimizer == "grad" else self.predict
        out = optimise(lambda a: cost(model(z, a), zg, w), cfg, self.workspace, init_mean, self.device,
                       s["proposals"], banned)
        out["replan_ms"] = round(1000 * (time.perf_counter() - t0), 1)
        out["start_cost"] = float(cost(z.to(self.device), zg, w))
        out["arm_slot"] = s["arm"]
        return out
