"""Entry points the CLI calls: a run's flags and its loop config in, the trained run's summary out."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from slotctl import episodes
from slotctl.precision import use as use_precision
from slotctl.models.config import BASELINES
from slotctl.train.config import (DYNAMICS_LOOP, RECIPES, SCHEDULES, TRANSPORT_LOOP, DynamicsRun, LoopConfig,
                                  TransportRun)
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


def _refuse_existing(out: Path, loop: LoopConfig) -> None:
    if out.exists() and (out / "latest").exists() and not loop.resume:
        raise ValueError(f"{out} already holds a run; pass --resume to continue it or choose another --out")


def _init_weights(model, ck, cfg: dict, old_meta: dict | None, prefix: str = "") -> dict:
    """--init: load the trained checkpoint ck's weights under `prefix` into `model` (its config must be `cfg`);
    returns the lineage the run's checkpoints record ({"init_from": {path, fingerprint, step, dataset}}). A resumed
    run keeps the one it has."""
    if old_meta is not None:
        stored = old_meta.get("init_from")
        if ck is not None and (stored is None or stored["fingerprint"] != ck.fingerprint):
            raise ValueError(f"--init {ck.path}: the run being resumed started from "
                             f"{stored['path'] if stored else 'a fresh initialisation'}; pass the same --init or none")
        return {"init_from": stored} if stored else {}
    if ck is None:
        return {}
    theirs = ck.meta.get("model") or {}
    diff = [f"{k} {theirs.get(k)} (this run: {v})" for k, v in cfg.items() if theirs.get(k, v) != v]
    if diff:
        raise ValueError(f"--init {ck.path}: another model shape than this run's: {', '.join(diff)}; pass the flags "
                         "it was trained with")
    try:
        model.load_state_dict({k[len(prefix):]: v for k, v in ck.model.items() if k.startswith(prefix)})
    except RuntimeError as exc:
        raise ValueError(f"--init {ck.path}: its weights do not fit this run's model ({str(exc).splitlines()[0][:120]})")
    return {"init_from": {"path": str(ck.path), "fingerprint": ck.fingerprint, "step": ck.meta["step"],
                          "dataset": (ck.meta.get("dataset") or {}).get("path")}}


def train_transport(run: TransportRun, loop: LoopConfig = TRANSPORT_LOOP, progress=None) -> dict:
    """Train SlotTransport (or plain Slot Attention) as `run` says, with `loop`'s schedule; resume exactly."""
    from slotctl import checkpoint
    from slotctl.models.config import TransportConfig
    from slotctl.train.transport import TransportTask

    use_precision(loop.precision)  # before any parallel work: its threads inherit the denormal flush
    meta = episodes.Dataset.open(run.data).meta
    _refuse_existing(run.out, loop)
    run.validate()
    loop.validate()
    k = run.slots if run.slots is not None else meta["scene"]["objects"] + 2
    init = checkpoint.load(run.init, kind="transport") if run.init is not None else None
    recipe = RECIPES[run.recipe]
    own = {"dec_upsamples": run.dec_upsamples, "slot_frames": run.slot_frames, "bilevel": run.bilevel,
           "transport_variant": run.transport_variant}
    own = {name: recipe.get(name, v) for name, v in own.items()}
    if run.recipe != "slotctl":  # the original recipe: neither schedule applies, no stuck restarts
        run = replace(run, transport=recipe["transport"], key_position=recipe["key_position"])
        schedules_fixed = {"transport_warmup": 0.0, "key_fade": 0.0}
        loop = replace(loop, restarts=0)
    else:
        schedules_fixed = {}
    schedules = {**run.schedules(), **schedules_fixed}
    old = old_cfg = None
    if loop.resume and (run.out / "latest").exists():
        old = checkpoint.load(run.out, kind="transport")
        _refuse_step_schedules(run.out, old.meta)
        old_cfg = checkpoint.model_config(TransportConfig, old)
        own = {name: getattr(old_cfg, name) if v is None else v for name, v in own.items()}
    elif init is not None:  # a fine-tune keeps its parent's decoder and attention unless told otherwise
        parent_cfg = checkpoint.model_config(TransportConfig, init)
        own = {name: getattr(parent_cfg, name) if v is None else v for name, v in own.items()}
    # a fine-tune starts from slots that already bind: no stuck restarts (they would discard them)
    fine_tune = run.init is not None or (old is not None and "init_from" in old.meta)
    if fine_tune:
        loop = replace(loop, restarts=0)
    cfg = TransportConfig(image_size=meta["scene"]["size"], num_slots=k, transport=run.transport,
                          key_position=run.key_position, sampled_init=recipe.get("sampled_init", False),
                          **{name: v for name, v in own.items() if v is not None})
    cfg.validate()
    if old is not None:
        if old_cfg.to_dict() != cfg.to_dict():
            raise ValueError(f"{run.out}: its model config differs from these flags ({old.meta['model']}); pass the "
                             "same --slots/--no-transport/--key-position/--dec-upsamples/--slot-frames/--bilevel/"
                             "--transport-variant to resume")
        stored = {**old.meta["train"], **old.meta["schedules"], "max_gap": old.meta.get("max_gap", run.max_gap),
                  "flip": old.meta.get("flip", False)}
        run = replace(run, flip=stored["flip"] if run.flip is None else run.flip)
        schedules = {name: stored[name] if v is None else v for name, v in schedules.items()}
        _refuse_changed(run.out, stored, {**_loop_flags(loop), **schedules, "max_gap": run.max_gap, "flip": run.flip,
                                          "restarts": loop.restarts, "restart_check": loop.restart_check,
                                          "restart_after": loop.restart_after})
    # ... and no transport warm-up or key fade unless given, and mirrored pairs (twice the scenes of a few episodes)
    schedules = {name: (0.0 if fine_tune else SCHEDULES[name]) if v is None else v for name, v in schedules.items()}
    run = replace(run, flip=fine_tune if run.flip is None else run.flip)
    task = TransportTask(data=run.data, model_cfg=cfg, batch=loop.batch, seed=loop.seed, max_gap=run.max_gap,
                          flip=run.flip, **schedules)
    lineage = _init_weights(task.model, init, cfg.to_dict(), old.meta if old else None)
    rank = int(os.environ.get("RANK", "0"))
    result = train(task, loop, run.out, progress, {**lineage, "recipe": run.recipe})
    if run.transport and progress is not None and rank == 0 and result["metrics"].get("transport_mix") == 0:
        progress.note(f"note: the run stopped at step {result['steps']}, before the transport faded in "
                      f"(--transport-warmup {schedules['transport_warmup']:g} of "
                      f"{result['planned_steps'] or 'its planned'} steps): so far it is plain slot attention; "
                      "--resume it to go on")
    result["rank"] = rank
    result["model"] = cfg.to_dict()
    result["recipe"] = run.recipe
    return result


def train_gnn(run: DynamicsRun, loop: LoopConfig = DYNAMICS_LOOP, progress=None) -> dict:
    """Train SlotGNN or SlotMLP on the slots of run.transport (frozen), with `loop`'s schedule; resume exactly."""
    from slotctl import checkpoint
    from slotctl.models.config import DynamicsConfig, TransportConfig
    from slotctl.train.dynamics import DynamicsTask

    use_precision(loop.precision)  # before any parallel work, and the slot cache is encoded under it too
    _refuse_existing(run.out, loop)
    run.validate()
    if run.model in BASELINES:
        return _train_baseline(run, loop, progress)
    parent = checkpoint.load(run.transport, kind="transport")
    tcfg = checkpoint.model_config(TransportConfig, parent)
    cfg = DynamicsConfig(num_slots=tcfg.num_slots, slot_dim=tcfg.z_dim, model=run.model, hidden=run.hidden,
                         rounds=run.rounds, action_frame=run.action_frame_for(tcfg.slot_frames))
    cfg.validate()
    if cfg.action_frame and not tcfg.slot_frames:
        raise ValueError(f"--action-frame needs slots that carry their frames; {parent.path} has none")
    loop.validate()
    old = None
    if loop.resume and (run.out / "latest").exists():
        old = checkpoint.load(run.out, kind="dynamics")
        _refuse_step_schedules(run.out, old.meta)
        if old.meta["parent"]["fingerprint"] != parent.fingerprint:
            raise ValueError(f"{run.out} was trained on transport {old.meta['parent']['fingerprint']} "
                             f"({old.meta['parent']['path']}), not {parent.path} ({parent.fingerprint}); "
                             "resume with that --transport or start a new --out")
        if checkpoint.model_config(DynamicsConfig, old) != cfg:
            raise ValueError(f"{run.out}: its model config differs from these flags ({old.meta['model']}); "
                             "pass the same --model/--rounds/--hidden/--action-frame to resume")
        _refuse_changed(run.out, {**old.meta["train"], **run.LEGACY_LOSS, **old.meta.get("loss", {})},
                        {**_loop_flags(loop), **run.loss_flags()})
    task = DynamicsTask(data=run.data, transport_ckpt=run.transport, model_cfg=cfg, batch=loop.batch, seed=loop.seed,
                        cache_dir=run.cache_dir, **run.loss_flags())
    # the dynamics alone: this run's (perhaps fine-tuned) SlotTransport stays
    init = checkpoint.load(run.init, kind="dynamics") if run.init is not None else None
    lineage = _init_weights(task.model.dynamics, init, cfg.to_dict(), old.meta if old else None, prefix="dynamics.")
    if progress is not None:
        progress.note(f"slot cache {'hit' if task.table.hit else 'built'}: {task.table.path}")
    result = train(task, loop, run.out, progress, lineage)
    result["rank"] = int(os.environ.get("RANK", "0"))
    result["model"] = cfg.to_dict()
    result["slot_cache"] = {"path": str(task.table.path), "hit": task.table.hit}
    result["samples_per_s"] = result["img_per_s"]
    return result


def _train_baseline(run: DynamicsRun, loop: LoopConfig, progress=None) -> dict:
    """ForwGNN or KINet, end to end from the frames (no SlotTransport); resume exactly."""
    from slotctl import checkpoint
    from slotctl.models.config import ForwGNNConfig, KINetConfig
    from slotctl.train.baselines import BaselineTask

    meta = episodes.Dataset.open(run.data).meta
    size = meta["scene"]["size"]
    if run.model == "forwgnn":
        cfg = ForwGNNConfig(image_size=size, num_slots=len(meta["legend"]), hidden=run.hidden, rounds=run.rounds)
    else:
        cfg = KINetConfig(image_size=size, num_slots=run.keypoints, hidden=run.hidden, rounds=run.rounds)
        cfg.validate()
    loop.validate()
    flags = {**run.loss_flags(), "keypoint_fraction": run.keypoint_fraction}
    old = None
    if loop.resume and (run.out / "latest").exists():
        old = checkpoint.load(run.out, kind="dynamics")
        if old.meta["model"] != cfg.to_dict():
            raise ValueError(f"{run.out}: its model config differs from these flags ({old.meta['model']}); "
                             "pass the same --model/--rounds/--hidden/--keypoints to resume")
        _refuse_changed(run.out, {**old.meta["train"], **old.meta["loss"]}, {**_loop_flags(loop), **flags})
    task = BaselineTask(data=run.data, model_cfg=cfg.to_dict(), batch=loop.batch, seed=loop.seed, **flags)
    init = checkpoint.load(run.init, kind="dynamics") if run.init is not None else None
    lineage = _init_weights(task.model, init, cfg.to_dict(), old.meta if old else None)
    result = train(task, loop, run.out, progress, lineage)
    result["rank"] = int(os.environ.get("RANK", "0"))
    result["model"] = cfg.to_dict()
    result["samples_per_s"] = result["img_per_s"]
    return result
