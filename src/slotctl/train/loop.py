"""One training loop for every trainer: AMP, clipping, warm-up/flat/cosine lr, time limit, DDP, checkpoints, logs,
and a restart from a fresh initialisation when the task finds its model stuck."""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Protocol

import torch
from torch import nn

from slotctl import checkpoint, precision
from slotctl.train import candidates
from slotctl.train.config import LoopConfig


class Task(Protocol):
    """What a trainer adds to the loop."""

    kind: str
    model: nn.Module
    images_per_item: int

    def batches(self, rank: int) -> torch.utils.data.Dataset: ...
    def loss(self, model: nn.Module, batch, device, step: int) -> tuple[torch.Tensor, dict]: ...
    def evaluate(self, model: nn.Module, device) -> dict: ...
    def picture(self, model: nn.Module, batch, device, path: Path) -> None: ...
    def meta(self) -> dict: ...
    # optional: plan(steps) (place the task's schedules, fractions of the run, on its planned steps),
    # stuck(model, device) -> str | None (why the model is stuck), reinit(model, seed) and score(model, device)
    # (an unsupervised error, lower is better: --candidates)


@dataclass
class Dist:
    rank: int = 0
    world: int = 1
    device: torch.device = torch.device("cpu")

    @property
    def main(self) -> bool:
        return self.rank == 0


def setup(cfg: LoopConfig) -> Dist:
    """Device and, under torchrun (WORLD_SIZE > 1), the process group: nccl on CUDA, gloo on CPU."""
    use_cuda = cfg.device == "cuda" or (cfg.device == "auto" and torch.cuda.is_available())
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank, local = int(os.environ.get("RANK", "0")), int(os.environ.get("LOCAL_RANK", "0"))
    if world > 1 and not torch.distributed.is_initialized():
        torch.distributed.init_process_group("nccl" if use_cuda else "gloo")
    if use_cuda:
        torch.cuda.set_device(local)
        return Dist(rank, world, torch.device("cuda", local))
    return Dist(rank, world, torch.device("cpu"))


def run_progress(step: int, cfg: LoopConfig, elapsed: float) -> float:
    """How far the run is, in [0, 1]: the larger of step / --steps and, with --time-limit, this invocation's
    training time over the limit."""
    progress = step / cfg.steps
    return max(progress, elapsed / (cfg.time_limit * 60)) if cfg.time_limit else progress


def lr_factor(step: int, cfg: LoopConfig, elapsed: float, origin: tuple[int, float] = (0, 0.0)) -> float:
    """lr / peak: linear warm-up over the first `warmup` of the run, flat, then 0.5 (1 + cos(pi u)) over the last
    `decay` of it, u in [0, 1].

    The run's progress is the larger of step / --steps and, with --time-limit, this invocation's training time
    over the limit: a step-limited run's schedule depends on the step alone (resume stays exact); a time-limited
    one warms up over the same share of its minutes and ends at lr 0 whenever the limit stops it, however fast the
    machine. The warm-up counts from `origin`, the (step, seconds) at which the current initialisation began."""
    since = run_progress(step + 1, cfg, elapsed) - run_progress(origin[0], cfg, origin[1])
    warm = min(1.0, since / cfg.warmup) if cfg.warmup > 0 else 1.0
    progress = run_progress(step, cfg, elapsed)
    if cfg.decay <= 0 or progress <= 1 - cfg.decay:
        return warm
    u = min((progress - 1 + cfg.decay) / cfg.decay, 1.0)
    return warm * 0.5 * (1 + math.cos(math.pi * u))


def compiled(net: nn.Module) -> nn.Module:
    """torch.compile of the training forward: inductor fuses the elementwise work on K x B full-resolution maps
    (masks, transport, composition) that eager runs op by op. Where compilation fails (no C++ compiler, an
    unsupported op) dynamo falls back to eager for that frame and training goes on."""
    import logging

    import torch._dynamo

    torch._dynamo.config.suppress_errors = True
    logging.getLogger("torch.utils.cpp_extension").setLevel(logging.ERROR)  # "No CUDA runtime is found" on CPUs
    return torch.compile(net)


def compiled_graphs() -> int:
    """How many graphs torch.compile built in this process (0 where every compilation fell back to eager)."""
    import torch._dynamo.utils

    return int(torch._dynamo.utils.counters["stats"]["unique_graphs"])


def _agreed_flag(flag: bool, dist: Dist) -> bool:
    """True on every rank when it is true on any (rank 0's view decides nothing alone)."""
    if dist.world == 1:
        return flag
    t = torch.tensor([float(flag)], device=dist.device)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return bool(t.item())


def planned_steps(cfg: LoopConfig, done: int, elapsed: float, rate: float) -> int:
    """The steps this run will reach: --steps, or with --time-limit what the measured rate (steps/s) fits into the
    minutes left, whichever is fewer. Fractions of the run (warm-ups, fades, the stuck check) are placed on it."""
    if not cfg.time_limit:
        return cfg.steps
    return max(done + 1, min(cfg.steps, done + int(rate * max(cfg.time_limit * 60 - elapsed, 0.0))))


CALIBRATE = (5, 15)  # a time-limited run's step rate is timed from its 5th step to its 15th (after compilation)
# and timed again once this share of the limit has passed, from the rate since CALIBRATE[1]: a start that shared
# the cores (planned 4,395 steps of a run that made 8,605) no longer places the schedules at half their steps
REPLAN = 0.1


def _restart_if_stuck(task: Task, model: nn.Module, cfg: LoopConfig, init: dict, done: int, dist: Dist,
                      elapsed: float, planned: int | None) -> tuple[dict | None, str | None]:
    """At --restart-check of the planned steps (not before --restart-after steps) after the current initialisation,
    with restarts left: if the task finds the model stuck (on any rank), re-initialise it in place (seed + 1000 n)
    and return (the new init record, None).
    Past half of the run it keeps the model and returns (None, why): a fresh start gets less of the budget than
    the stuck one had, and the learning rate may already be decaying. (None, None): not stuck, or no check due."""
    if planned is None or cfg.candidates > 1 or init["restarts"] >= cfg.restarts or not hasattr(task, "stuck") or \
            done - init["origin"] != candidates.check_steps(cfg, planned):
        return None, None
    why = task.stuck(model, dist.device)
    if not _agreed_flag(why is not None, dist):
        return None, None
    why = why or "stuck on another rank"
    if run_progress(done, cfg, elapsed) > 0.5:
        return None, why
    n = init["restarts"] + 1
    task.reinit(model, cfg.seed + 1000 * n)
    return {"restarts": n, "origin": done, "why": [*init["why"], why]}, None


def _agreed_elapsed(elapsed: float, dist: Dist) -> float:
    """The slowest rank's training time, so every rank uses the same learning rate and stops at the same step."""
    if dist.world == 1:
        return elapsed
    t = torch.tensor([elapsed], dtype=torch.float64, device=dist.device)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return float(t.item())


class Log:
    """metrics.jsonl in the run directory: one JSON object per line, appended and flushed."""

    def __init__(self, path: Path, enabled: bool):
        self.fh = open(path, "a", buffering=1) if enabled else None

    def write(self, **row) -> None:
        if self.fh:
            self.fh.write(json.dumps(row) + "\n")

    def close(self) -> None:
        if self.fh:
            self.fh.close()


class _Quiet:
    """The progress of a rank that does not print (or of a run without a console): every call does nothing."""

    def __getattr__(self, name):
        return lambda *args, **kwargs: None


def _resume(task: Task, cfg: LoopConfig, out: Path, model: nn.Module, opt) -> tuple[int, dict, int | None]:
    """(first step, initialisation record, planned steps): the stored run's with --resume, else a fresh start's.
    A time-limited fresh run has no plan yet: it measures its step rate first."""
    init = {"restarts": 0, "origin": 0, "why": []}  # origin: the step the current initialisation began
    planned = None if cfg.time_limit else cfg.steps
    if not (cfg.resume and (out / "latest").exists()):
        return 0, init, planned
    ck = checkpoint.load(out, kind=task.kind)
    model.load_state_dict(ck.model)
    opt.load_state_dict(ck.state["optimizer"])
    torch.set_rng_state(ck.state["rng"])
    # the run's own plan: its schedules stay where they were
    return ck.meta["step"], ck.meta.get("init", init), ck.meta.get("planned_steps") or planned


class Clock:
    """The run's clock: training seconds (the slowest rank's), the throughput after 5 warm-up steps, and a
    time-limited run's planned steps, timed from its CALIBRATE steps."""

    def __init__(self, cfg: LoopConfig, dist: Dist, start: int, planned: int | None, per_step: int):
        self.cfg, self.dist, self.start, self.planned, self.per_step = cfg, dist, start, planned, per_step
        self.t0, self.elapsed, self.limit = time.perf_counter(), 0.0, cfg.time_limit * 60 if cfg.time_limit else None
        self.warm, self.calib_s = None, None  # (time, step) after 5 steps; seconds at CALIBRATE[0]
        self.replan = None  # (step, seconds) at CALIBRATE[1] until the plan is timed again at REPLAN of the limit

    def tick(self, done: int, origin: int = 0) -> bool:
        """After step `done`: the clock moves on; True when the time limit ends the run. A newly planned run's
        planned steps are set here (self.planned), and set again at REPLAN of the limit, never so few that the
        current initialisation (from step `origin`) is already past its check."""
        self.elapsed = _agreed_elapsed(time.perf_counter() - self.t0, self.dist)
        if done - self.start == 5:
            self.warm = (time.perf_counter(), done)
        if self.planned is None and done - self.start == CALIBRATE[0]:
            self.calib_s = self.elapsed
        elif self.planned is None and done - self.start == CALIBRATE[1]:
            rate = (CALIBRATE[1] - CALIBRATE[0]) / max(self.elapsed - self.calib_s, 1e-6)
            self.planned, self.replan = planned_steps(self.cfg, done, self.elapsed, rate), (done, self.elapsed)
        elif self.replan is not None and self.elapsed >= REPLAN * self.limit:
            rate = (done - self.replan[0]) / max(self.elapsed - self.replan[1], 1e-6)
            since = done - origin  # the current initialisation's steps: its check, not yet run, must stay ahead
            ahead = self.cfg.restart_after <= since < candidates.check_steps(self.cfg, self.planned)
            floor = math.ceil((since + 1) / self.cfg.restart_check) if ahead else 0
            self.planned = min(max(planned_steps(self.cfg, done, self.elapsed, rate), floor), self.cfg.steps)
            self.replan = None
        return self.limit is not None and self.elapsed >= self.limit

    def rate(self, done: int) -> float | None:
        """Images (or samples) per second since the 5th step."""
        if self.warm is None or done <= self.warm[1]:
            return None
        return round((done - self.warm[1]) * self.per_step / (time.perf_counter() - self.warm[0]), 2)


class Run:
    """One invocation of the loop: the task, its model and optimiser, where it saves, and what it reports."""

    def __init__(self, task: Task, cfg: LoopConfig, out: Path, progress, lineage: dict | None):
        self.task, self.cfg, self.out, self.lineage, self.dist = task, cfg, out, lineage or {}, setup(cfg)
        self.say = progress if progress is not None and self.dist.main else _Quiet()
        torch.manual_seed(cfg.seed)
        self.model = task.model.to(self.dist.device, memory_format=torch.channels_last)
        self.opt = torch.optim.Adam(self.model.parameters(), lr=cfg.lr)
        self.start, self.init, planned = _resume(task, cfg, out, self.model, self.opt)
        self.origin_s, self.last = 0.0, {}  # seconds at which the current initialisation began; the last log row
        self.clock = Clock(cfg, self.dist, self.start, planned, cfg.batch * self.dist.world * task.images_per_item)
        if planned is not None and hasattr(task, "plan"):
            task.plan(planned)
        (out / "images").mkdir(parents=True, exist_ok=True)
        self.log = Log(out / "metrics.jsonl", self.dist.main)

    def save(self, step: int) -> Path | None:
        if not self.dist.main:
            return None
        meta = {**self.task.meta(), **self.lineage, "train": {**asdict(self.cfg), "world_size": self.dist.world},
                "metrics": self.last, "init": self.init, "planned_steps": self.clock.planned,
                "precision": precision.active(self.dist.device)}
        state = {"optimizer": self.opt.state_dict(), "rng": torch.get_rng_state()}
        return checkpoint.save(self.out, self.task.kind, step, meta, self.model.state_dict(), state)

    def step(self, net, step: int, batch) -> tuple[float, dict]:
        """One optimiser step at this step's learning rate; (the gradient norm, the task's logs + loss, lr)."""
        self.model.train()
        lr = self.cfg.lr * lr_factor(step, self.cfg, self.clock.elapsed, (self.init["origin"], self.origin_s))
        for group in self.opt.param_groups:
            group["lr"] = lr
        with precision.autocast(self.dist.device):
            loss, logs = self.task.loss(net, batch, self.dist.device, step - self.init["origin"])
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = torch.nn.utils.clip_grad_norm_(self.model.parameters(), self.cfg.clip)
        self.opt.step()
        return grad_norm, {"loss": loss, "lr": lr, **logs}

    def periodic(self, done: int, grad_norm, logs: dict, batch, stop: bool) -> None:
        """What runs every so many steps: the log row, the picture, the held-out check."""
        cfg, task = self.cfg, self.task
        if done % cfg.log_every == 0 or done == cfg.steps or stop:
            self.last = {"step": done, "loss": round(logs.pop("loss").item(), 6), "lr": logs.pop("lr"),
                         "grad_norm": round(grad_norm.item(), 4), "img_per_s": self.clock.rate(done),
                         "elapsed_s": round(self.clock.elapsed, 1), **logs}
            self.log.write(**self.last)
            self.say.update(done - self.start, self.clock.elapsed, self.last)
        if self.dist.main and cfg.image_every and done % cfg.image_every == 0:
            task.picture(self.model, batch, self.dist.device, self.out / "images" / f"step_{done:07d}.png")
        if self.dist.main and cfg.eval_every and done % cfg.eval_every == 0:
            ev = {f"eval_{k}": v for k, v in (task.evaluate(self.model, self.dist.device) or {}).items()}
            if ev:
                self.log.write(step=done, elapsed_s=round(self.clock.elapsed, 1), **ev)
                self.last.update(ev)
                self.say.evaluated(done, {k[5:]: v for k, v in ev.items()})

    def fresh(self, done: int) -> None:
        """A new initialisation begins at this step: a new optimiser, the lr warm-up from here."""
        self.init["origin"], self.origin_s = done, self.clock.elapsed
        self.opt = torch.optim.Adam(self.model.parameters(), lr=self.cfg.lr)

    def check(self, done: int) -> None:
        """At an initialisation's check: with --candidates the next candidate or the best one, else the stuck check
        (a fresh initialisation, or past half of the run the model kept)."""
        if candidates.due(self.cfg, self.init, done, self.clock.planned):
            candidates.check(self, done)
            return
        fresh, kept = _restart_if_stuck(self.task, self.model, self.cfg, self.init, done, self.dist,
                                        self.clock.elapsed, self.clock.planned)
        if kept:
            self.log.write(step=done, stuck_kept=kept)
            self.say.stuck_kept(done, kept)
        elif fresh:
            self.init = fresh
            self.fresh(done)
            self.log.write(step=done, restart=self.init["restarts"], why=self.init["why"][-1])
            self.say.restarted(done, self.init["restarts"], self.init["why"][-1])

    def summary(self, done: int, path: Path | None, seconds: float) -> dict:
        """The --json summary of the run."""
        return {"steps": done, "new_steps": done - self.start, "seconds": round(seconds, 2),
                "img_per_s": self.clock.rate(done), "final_loss": self.last.get("loss"),
                "checkpoint": str(path) if path else None, "run_dir": str(self.out), "device": str(self.dist.device),
                "precision": precision.active(self.dist.device), "world_size": self.dist.world,
                "planned_steps": self.clock.planned, "restarts": self.init["restarts"],
                "candidates": self.init.get("candidates"), "chosen": self.init.get("chosen"),
                "compiled_graphs": compiled_graphs() if self.cfg.compile else 0, "metrics": self.last}


def train(task: Task, cfg: LoopConfig, out: Path, progress=None, lineage: dict | None = None) -> dict:
    """Run the loop under the process's precision (the command set it); returns the --json summary. Ctrl-C
    checkpoints the current step before it propagates. `lineage` goes into every checkpoint's metadata as it is."""
    cfg.validate()
    run = Run(task, cfg, out, progress, lineage)
    net = torch.nn.parallel.DistributedDataParallel(run.model) if run.dist.world > 1 else run.model
    net = compiled(net) if cfg.compile else net
    loader = torch.utils.data.DataLoader(
        task.batches(run.dist.rank), batch_size=None, sampler=range(run.start, cfg.steps), num_workers=cfg.workers,
        persistent_workers=cfg.workers > 0, prefetch_factor=4 if cfg.workers else None)
    run.say.start(total=(cfg.steps - run.start) if not cfg.time_limit else None, limit=run.clock.limit)
    if cfg.compile:
        run.say.compiling()
    done, batch = run.start, None
    try:
        for step, batch in enumerate(loader, start=run.start):
            grad_norm, logs = run.step(net, step, batch)
            done = step + 1
            planned = run.clock.planned
            stop = run.clock.tick(done, run.init["origin"])
            if planned != run.clock.planned and hasattr(task, "plan"):
                task.plan(run.clock.planned)
                run.say.planned(run.clock.planned, cfg.time_limit)
            run.periodic(done, grad_norm, logs, batch, stop)
            if not stop:
                run.check(done)
            if cfg.ckpt_every and done % cfg.ckpt_every == 0 and done < cfg.steps and not stop:
                run.save(done)
            if stop:
                break
    except KeyboardInterrupt:
        run.save(done)
        raise
    finally:
        run.log.close()
        run.say.stop()
    seconds = time.perf_counter() - run.clock.t0
    if run.dist.main and cfg.image_every and batch is not None:
        task.picture(run.model, batch, run.dist.device, out / "images" / f"step_{done:07d}.png")
    path = run.save(done) if done > run.start or not (out / "latest").exists() else checkpoint.resolve(out)
    if run.dist.world > 1:
        torch.distributed.barrier()
    return run.summary(done, path, seconds)
