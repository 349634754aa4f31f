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
    # stuck(model, device) -> str | None (why the model is stuck) and reinit(model, seed)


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


def _restart_if_stuck(task: Task, model: nn.Module, cfg: LoopConfig, init: dict, done: int, dist: Dist,
                      elapsed: float, planned: int | None) -> tuple[dict | None, str | None]:
    """At --restart-check of the planned steps (not before --restart-after steps) after the current initialisation,
    with restarts left: if the task finds the model stuck (on any rank), re-initialise it in place (seed + 1000 n)
    and return (the new init record, None).
    Past half of the run it keeps the model and returns (None, why): a fresh start gets less of the budget than
    the stuck one had, and the learning rate may already be decaying. (None, None): not stuck, or no check due."""
    if planned is None or init["restarts"] >= cfg.restarts or not hasattr(task, "stuck") or \
            done - init["origin"] != max(cfg.restart_after, round(cfg.restart_check * planned)):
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


def train(task: Task, cfg: LoopConfig, out: Path, progress=None, lineage: dict | None = None) -> dict:
    """Run the loop; returns the --json summary. Ctrl-C checkpoints the current step before it propagates.
    `lineage` goes into every checkpoint's metadata as it is (--init's parent)."""
    cfg.validate()
    dist = setup(cfg)
    precision.use(cfg.precision)  # the task's checks and pictures run under it too
    say = progress if progress is not None and dist.main else _Quiet()
    torch.manual_seed(cfg.seed)
    model = task.model.to(dist.device, memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    start, init, planned = _resume(task, cfg, out, model, opt)
    if planned is not None and hasattr(task, "plan"):
        task.plan(planned)
    (out / "images").mkdir(parents=True, exist_ok=True)
    log = Log(out / "metrics.jsonl", dist.main)
    net = torch.nn.parallel.DistributedDataParallel(model) if dist.world > 1 else model
    net = compiled(net) if cfg.compile else net
    dtype = precision.dtype(cfg.precision, dist.device)
    loader = torch.utils.data.DataLoader(
        task.batches(dist.rank), batch_size=None, sampler=range(start, cfg.steps), num_workers=cfg.workers,
        persistent_workers=cfg.workers > 0, prefetch_factor=4 if cfg.workers else None)

    def save(step: int, metrics: dict) -> Path | None:
        if not dist.main:
            return None
        meta = {**task.meta(), **(lineage or {}), "train": {**asdict(cfg), "world_size": dist.world},
                "metrics": metrics, "init": init,
                "planned_steps": planned, "precision": precision.active(dist.device)}
        state = {"optimizer": opt.state_dict(), "rng": torch.get_rng_state()}
        return checkpoint.save(out, task.kind, step, meta, model.state_dict(), state)

    limit = cfg.time_limit * 60 if cfg.time_limit else None
    say.start(total=(cfg.steps - start) if not limit else None, limit=limit)
    if cfg.compile:
        say.compiling()
    per_step = cfg.batch * dist.world * task.images_per_item
    t0 = time.perf_counter()
    warm_t, warm_step, done, last, batch, elapsed = None, None, start, {}, None, 0.0
    origin_s, calib_s = 0.0, None  # seconds at which the current initialisation began; at CALIBRATE[0]
    try:
        for step, batch in enumerate(loader, start=start):
            # one optimiser step at this step's learning rate
            model.train()
            lr = cfg.lr * lr_factor(step, cfg, elapsed, (init["origin"], origin_s))
            for group in opt.param_groups:
                group["lr"] = lr
            with torch.autocast(dist.device.type, dtype=dtype or torch.float32, enabled=dtype is not None):
                loss, logs = task.loss(net, batch, dist.device, step - init["origin"])
            opt.zero_grad(set_to_none=True)
            loss.backward()
            grad_norm = torch.nn.utils.clip_grad_norm_(model.parameters(), cfg.clip)
            opt.step()
            done = step + 1
            elapsed = _agreed_elapsed(time.perf_counter() - t0, dist)
            stop = limit is not None and elapsed >= limit

            # the clock: throughput after 5 warm-up steps; a time-limited run plans its steps from steps 5-15
            if done - start == 5:
                warm_t, warm_step = time.perf_counter(), done
            if planned is None and done - start == CALIBRATE[0]:
                calib_s = elapsed
            elif planned is None and done - start == CALIBRATE[1]:
                rate = (CALIBRATE[1] - CALIBRATE[0]) / max(elapsed - calib_s, 1e-6)
                planned = planned_steps(cfg, done, elapsed, rate)
                if hasattr(task, "plan"):
                    task.plan(planned)
                    say.planned(planned, cfg.time_limit)

            # logs, pictures, held-out checks
            if done % cfg.log_every == 0 or done == cfg.steps or stop:
                last = {"step": done, "loss": round(loss.item(), 6), "lr": lr,
                        "grad_norm": round(grad_norm.item(), 4), "img_per_s": _rate(warm_t, warm_step, done, per_step),
                        "elapsed_s": round(elapsed, 1), **logs}
                log.write(**last)
                say.update(done - start, elapsed, last)
            if dist.main and cfg.image_every and done % cfg.image_every == 0:
                task.picture(model, batch, dist.device, out / "images" / f"step_{done:07d}.png")
            if dist.main and cfg.eval_every and done % cfg.eval_every == 0:
                ev = task.evaluate(model, dist.device)
                if ev:
                    log.write(step=done, **{f"eval_{k}": v for k, v in ev.items()})
                    last.update({f"eval_{k}": v for k, v in ev.items()})
                    say.evaluated(done, ev)

            # the stuck check: a fresh initialisation, or (past half of the run) the model kept
            fresh, kept = (None, None) if stop else _restart_if_stuck(task, model, cfg, init, done, dist, elapsed,
                                                                      planned)
            if kept:
                log.write(step=done, stuck_kept=kept)
                say.stuck_kept(done, kept)
            elif fresh:
                init, opt, origin_s = fresh, torch.optim.Adam(model.parameters(), lr=cfg.lr), elapsed
                log.write(step=done, restart=init["restarts"], why=init["why"][-1])
                say.restarted(done, init["restarts"], init["why"][-1])

            if cfg.ckpt_every and done % cfg.ckpt_every == 0 and done < cfg.steps and not stop:
                save(done, last)
            if stop:
                break
    except KeyboardInterrupt:
        save(done, last)
        raise
    finally:
        log.close()
        say.stop()
    seconds = time.perf_counter() - t0
    if dist.main and cfg.image_every and batch is not None:
        task.picture(model, batch, dist.device, out / "images" / f"step_{done:07d}.png")
    path = save(done, last) if done > start or not (out / "latest").exists() else checkpoint.resolve(out)
    if dist.world > 1:
        torch.distributed.barrier()
    return {"steps": done, "new_steps": done - start, "seconds": round(seconds, 2),
            "img_per_s": _rate(warm_t, warm_step, done, per_step), "final_loss": last.get("loss"),
            "checkpoint": str(path) if path else None, "run_dir": str(out), "device": str(dist.device),
            "precision": "bf16" if dtype else "fp32", "world_size": dist.world, "planned_steps": planned,
            "restarts": init["restarts"], "compiled_graphs": compiled_graphs() if cfg.compile else 0, "metrics": last}


def _rate(warm_t, warm_step, done, per_step) -> float | None:
    if warm_t is None or done <= warm_step:
        return None
    return round((done - warm_step) * per_step / (time.perf_counter() - warm_t), 2)
