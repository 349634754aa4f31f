"""Entry points the CLI calls: build a task and a loop config from flags, run the loop."""

from __future__ import annotations

import os
from pathlib import Path

from slotctl import episodes
from slotctl.precision import use as use_precision
from slotctl.train.config import SCHEDULES, LoopConfig
from slotctl.train.loop import train

# Flags that set a run's course: --resume continues the stored run exactly, so these must match it.
_SAME_ON_RESUME = ("batch", "lr", "warmup", "decay", "seed")


def _refuse_changed(out: Path, stored: dict, now: dict) -> None:
    """One-line refusal naming each course-setting flag whose value differs from the run being resumed."""
    diff = [f"--{k.replace('_', '-')} {stored[k]} (now {now[k]})" for k in now if k in stored and stored[k] != now[k]]
    if diff:
        raise ValueError(f"{out} was trained with {', '.join(diff)}; pass the same values to --resume it")


def _loop_flags(loop: LoopConfig) -> dict:
    return {k: getattr(loop, k) for k in _SAME_ON_RESUME}


def _refuse_step_schedules(out: Path, meta: dict) -> None:
    """Runs from before schedules were fractions of the run placed them in steps: this slotctl cannot continue them."""
    if "planned_steps" not in meta:
        raise ValueError(f"{out} was trained by an older slotctl whose schedules count steps, not fractions of the "
                         "run; it loads for evaluate, rollout and plan, but cannot be resumed: start a new --out")


def train_transport(data: Path, out: Path, slots: int | None, steps: int, time_limit: float | None, batch: int,
                    lr: float, warmup: float, decay: float, seed: int, device: str, precision: str, transport: bool,
                    key_position: bool, resume: bool, max_gap: int | None, eval_every: int, ckpt_every: int, workers: int,
                    transport_warmup: float | None, key_fade: float | None = None, restarts: int = 1,
                    restart_check: float = LoopConfig.restart_check, restart_after: int = LoopConfig.restart_after,
                    compile: bool = False, dec_upsamples: int | None = None,
                    slot_frames: bool | None = None, bilevel: bool | None = None, progress=None) -> dict:
    """transport_warmup / key_fade / dec_upsamples / slot_frames / bilevel None: the resumed run's own value, else the default."""
    from slotctl.models.transport import TransportConfig
    from slotctl.train.transport import TransportTask

    use_precision(precision)  # before any parallel work: its threads inherit the denormal flush
    meta = episodes.Dataset.open(data).meta
    if out.exists() and (out / "latest").exists() and not resume:
        raise ValueError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    if max_gap is not None and max_gap < 0:
        raise ValueError(f"--max-gap must be >= 0, got {max_gap}")
    schedules = {"transport_warmup": transport_warmup, "key_fade": key_fade}
    for name, value in schedules.items():
        if value is not None and not 0 <= value <= 0.5:
            raise ValueError(f"--{name.replace('_', '-')} must be a fraction of the run in [0, 0.5], got {value}")
    k = slots if slots is not None else meta["scene"]["objects"] + 2
    loop = LoopConfig(steps=steps, time_limit=time_limit, batch=batch, lr=lr, warmup=warmup, decay=decay, seed=seed,
                      device=device, precision=precision, workers=workers, eval_every=eval_every,
                      ckpt_every=ckpt_every, resume=resume, restarts=restarts, restart_check=restart_check,
                      restart_after=restart_after, compile=compile)
    loop.validate()
    old = old_cfg = None
    if resume and (out / "latest").exists():
        from slotctl import checkpoint

        old = checkpoint.load(out, kind="transport")
        _refuse_step_schedules(out, old.meta)
        old_cfg = checkpoint.model_config(TransportConfig, old)
    own = {"dec_upsamples": dec_upsamples, "slot_frames": slot_frames, "bilevel": bilevel}  # None: the resumed run's, else the default
    if old_cfg is not None:
        own = {name: getattr(old_cfg, name) if v is None else v for name, v in own.items()}
    cfg = TransportConfig(image_size=meta["scene"]["size"], num_slots=k, transport=transport, key_position=key_position,
                          **{name: v for name, v in own.items() if v is not None})
    cfg.validate()
    if old is not None:
        if old_cfg.to_dict() != cfg.to_dict():
            raise ValueError(f"{out}: its model config differs from these flags ({old.meta['model']}); "
                             "pass the same --slots/--no-transport/--key-position/--dec-upsamples/--slot-frames/--bilevel to resume")
        stored = {**old.meta["train"], **old.meta["schedules"], "max_gap": old.meta.get("max_gap", max_gap)}
        schedules = {k: stored[k] if v is None else v for k, v in schedules.items()}
        _refuse_changed(out, stored, {**_loop_flags(loop), **schedules, "max_gap": max_gap, "restarts": restarts,
                                      "restart_check": restart_check, "restart_after": restart_after})
    schedules = {k: SCHEDULES[k] if v is None else v for k, v in schedules.items()}
    task = TransportTask(data=data, model_cfg=cfg, batch=batch, seed=seed, max_gap=max_gap, **schedules)
    rank, w = int(os.environ.get("RANK", "0")), schedules["transport_warmup"]
    result = train(task, loop, out, progress)
    if transport and progress is not None and rank == 0 and result["metrics"].get("transport_mix") == 0:
        progress.note(f"note: the run stopped at step {result['steps']}, before the transport faded in "
                      f"(--transport-warmup {w:g} of {result['planned_steps'] or 'its planned'} steps): so far it is "
                      "plain slot attention; --resume it to go on")
    result["rank"] = rank
    result["model"] = cfg.to_dict()
    return result


def train_gnn(data: Path, transport: Path, out: Path, model: str, rounds: int, hidden: int, steps: int,
              time_limit: float | None, batch: int, lr: float, warmup: float, decay: float, seed: int, device: str,
              precision: str, resume: bool, rollout_steps: int, image_weight: float, eval_every: int, ckpt_every: int,
              cache_dir: Path | None, progress=None) -> dict:
    from slotctl import checkpoint
    from slotctl.models.dynamics import DynamicsConfig
    from slotctl.train.dynamics import DynamicsTask

    use_precision(precision)  # before any parallel work, and the slot cache is encoded under it too
    if out.exists() and (out / "latest").exists() and not resume:
        raise ValueError(f"{out} already holds a run; pass --resume to continue it or choose another --out")
    if rollout_steps < 1:
        raise ValueError(f"--rollout-steps must be at least 1, got {rollout_steps}")
    if image_weight < 0:
        raise ValueError(f"--image-weight must be >= 0, got {image_weight}")
    parent = checkpoint.load(transport, kind="transport")
    from slotctl.models.transport import TransportConfig

    tcfg = checkpoint.model_config(TransportConfig, parent)
    cfg = DynamicsConfig(num_slots=tcfg.num_slots, slot_dim=tcfg.z_dim,
                         model=model, hidden=hidden, rounds=rounds)
    cfg.validate()
    loop = LoopConfig(steps=steps, time_limit=time_limit, batch=batch, lr=lr, warmup=warmup, decay=decay, seed=seed,
                      device=device, precision=precision, eval_every=eval_every, ckpt_every=ckpt_every,
                      resume=resume)
    loop.validate()
    if resume and (out / "latest").exists():
        old = checkpoint.load(out, kind="dynamics")
        _refuse_step_schedules(out, old.meta)
        if old.meta["parent"]["fingerprint"] != parent.fingerprint:
            raise ValueError(f"{out} was trained on transport {old.meta['parent']['fingerprint']} "
                             f"({old.meta['parent']['path']}), not {parent.path} ({parent.fingerprint}); "
                             "resume with that --transport or start a new --out")
        if checkpoint.model_config(DynamicsConfig, old) != cfg:
            raise ValueError(f"{out}: its model config differs from these flags ({old.meta['model']}); "
                             "pass the same --model/--rounds/--hidden to resume")
        _refuse_changed(out, {**old.meta["train"], **old.meta.get("loss", {})},
                        {**_loop_flags(loop), "rollout_steps": rollout_steps, "image_weight": image_weight})
    task = DynamicsTask(data=data, transport_ckpt=transport, model_cfg=cfg, batch=batch, seed=seed,
                        rollout_steps=rollout_steps, image_weight=image_weight, cache_dir=cache_dir)
    if progress is not None:
        progress.note(f"slot cache {'hit' if task.table.hit else 'built'}: {task.table.path}")
    result = train(task, loop, out, progress)
    result["rank"] = int(os.environ.get("RANK", "0"))
    result["model"] = cfg.to_dict()
    result["slot_cache"] = {"path": str(task.table.path), "hit": task.table.hit}
    result["samples_per_s"] = result["img_per_s"]
    return result
