"""--candidates N: N fresh initialisations, each trained to the stuck check's step, scored by the task's unsupervised
score (held-out reconstruction error; a stuck one last), and the best one goes on (docs/architecture.md, Restarts
and candidates). Each candidate is a checkpoint under RUN/candidates/cN, so a resumed run still chooses among them."""

from __future__ import annotations

from pathlib import Path

import torch

from slotctl import checkpoint


def check_steps(cfg, planned: int) -> int:
    """Steps from an initialisation to its check: --restart-check of the planned steps, never under --restart-after."""
    return max(cfg.restart_after, round(cfg.restart_check * planned))


def folder(out: Path, n: int) -> Path:
    return out / "candidates" / f"c{n}"


def due(cfg, init: dict, done: int, planned: int | None) -> bool:
    """A candidate reaches its check at this step, and the choice is not yet made."""
    return cfg.candidates > 1 and planned is not None and "chosen" not in init and \
        done - init["origin"] == check_steps(cfg, planned)


def best(tried: list[dict]) -> int:
    """The candidate with the lowest score among those not stuck (among all when every one is)."""
    pool = [i for i, c in enumerate(tried) if not c["stuck"]] or list(range(len(tried)))
    return min(pool, key=lambda i: tried[i]["score"])


def another(cfg, tried: list[dict], done: int, planned: int) -> bool:
    """Room for one more candidate: its check ends by half of the run; or, while every one tried is stuck, it starts
    by half of the run (as a restart would: a slower machine plans fewer steps, and a stuck one is not worth keeping)."""
    if done + check_steps(cfg, planned) <= planned / 2:
        return True
    return all(c["stuck"] for c in tried) and done <= planned / 2


def check(run, done: int) -> None:
    """Score the current candidate and keep it on disk; start the next one from a fresh initialisation (seed +
    1000 n), or, after the last one (or when there is no room for another), go on with the best."""
    task, cfg, dist = run.task, run.cfg, run.dist
    tried = run.init.setdefault("candidates", [])
    n = len(tried)
    why = task.stuck(run.model, dist.device) if hasattr(task, "stuck") else None
    score = float(task.score(run.model, dist.device))
    tried.append({"seed": cfg.seed + 1000 * n, "score": round(score, 6), "stuck": why, "origin": run.init["origin"],
                  "seconds": round(run.clock.elapsed - run.origin_s, 1)})
    if dist.main:
        state = {"optimizer": run.opt.state_dict(), "rng": torch.get_rng_state()}
        checkpoint.save(folder(run.out, n), task.kind, done, {**task.meta(), "candidate": tried[-1]},
                        run.model.state_dict(), state)
    planned = run.clock.planned
    if n + 1 < cfg.candidates and another(cfg, tried, done, planned):
        task.reinit(run.model, cfg.seed + 1000 * (n + 1))
        run.fresh(done)
        run.say.candidate(done, n, score, why, None)
        return
    k = best(tried)
    if k != n:
        if dist.world > 1:
            torch.distributed.barrier()  # rank 0 has written candidate n
        ck = checkpoint.load(folder(run.out, k), kind=task.kind)
        run.model.load_state_dict(ck.model)
        run.opt.load_state_dict(ck.state["optimizer"])
    run.init["chosen"] = k  # every candidate ran the same steps: the current origin is the chosen one's too
    run.origin_s = run.clock.elapsed - tried[k]["seconds"]
    run.log.write(step=done, candidates=tried, chosen=k)
    run.say.candidate(done, n, score, why, k)
