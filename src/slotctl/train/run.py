"""Entry points the CLI calls: a run's flags and its loop config in, the trained run's summary out."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

from slotctl import episodes
from slotctl.precision import use as use_precision
from slotctl.recorded import MAX_OBJECTS as UNKNOWN_OBJECTS
from slotctl.models.config import BASELINES
from slotctl.train.config import (DYNAMICS_LOOP, IN_USE_AREA, IN_USE_TAU, INHERITED, LR_WARMUP, MASK_SPARSITY,
                                  MERGE_GAIN, RECIPES, SEED_ERROR, SEED_GAIN, SLOT_RULES, TRANSPORT_LOOP, DynamicsRun,
                                  LoopConfig, TransportRun, inherit, resolve_cue)
from slotctl.train.loop import train

# Flags that set a run's course: --resume continues the stored run exactly, so these must match it.
_SAME_ON_RESUME = ("batch", "lr", "warmup", "decay", "seed")


def refuse_changed(out: Path, stored: dict, now: dict, what: str = "was trained with") -> None:
    """The one "differs from the checkpoint" refusal: one line naming each setting in `now` whose value differs
    from the stored run's (as its flag: --name value (now value))."""
    flag = {"num_slots": "slots"}
    diff = [f"--{flag.get(k, k).replace('_', '-')} {stored[k]} (now {now[k]})" for k in now
            if k in stored and stored[k] != now[k]]
    if diff:
        raise ValueError(f"{out} {what} {', '.join(diff)}; pass the same values to --resume it")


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


def _resumed(out: Path, loop: LoopConfig, kind: str):
    """The run in `out` that --resume continues (its latest checkpoint), or None for a fresh run."""
    from slotctl import checkpoint

    if not (loop.resume and (out / "latest").exists()):
        return None
    old = checkpoint.load(out, kind=kind)
    _refuse_step_schedules(out, old.meta)
    return old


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
    # the cue and the in-use rule have no weights: a fine-tune takes any, whatever its parent's; a fixed-K parent
    # may gain f_keep
    gains_gate = cfg.get("adaptive") and not theirs.get("adaptive", False)
    free = ("robot_cue", "in_use_tau", "in_use_area", "seed_error", "seed_gain", "merge_gain", "arm_slot",
            "mask_sparsity")
    diff = [f"{k} {theirs.get(k)} (this run: {v})" for k, v in cfg.items()
            if theirs.get(k, v) != v and k not in free and not (k == "adaptive" and gains_gate)]
    if diff:
        raise ValueError(f"--init {ck.path}: another model shape than this run's: {', '.join(diff)}; pass the flags "
                         "it was trained with")
    try:
        got = model.load_state_dict({k[len(prefix):]: v for k, v in ck.model.items() if k.startswith(prefix)},
                                    strict=not gains_gate)
    except RuntimeError as exc:
        raise ValueError(f"--init {ck.path}: its weights do not fit this run's model ({str(exc).splitlines()[0][:120]})")
    if gains_gate and (got.unexpected_keys or any(not k.startswith("f_keep.") for k in got.missing_keys)):
        raise ValueError(f"--init {ck.path}: its weights do not fit this run's model (beside f_keep)")
    return {"init_from": {"path": str(ck.path), "fingerprint": ck.fingerprint, "step": ck.meta["step"],
                          "dataset": (ck.meta.get("dataset") or {}).get("path")}}


def slot_count(run: TransportRun, objects: int | None, before: dict | None = None) -> tuple[int, bool, float]:
    """(K, adaptive, in_use_tau): --slots K; --slots auto (the slots in use by their effect, IN_USE_TAU) or gate
    (f_keep), or a scene of unknown count (an import without --objects: auto): K is --max-slots, default `before`'s
    K, else objects + 2 (auto) or + 3 (gate), UNKNOWN_OBJECTS where the count is not known; no --slots: `before`'s,
    else objects + 2 (table and robot). before: the resumed run's or the --init parent's TransportConfig dict."""
    if run.slots is None and before is not None:
        return before["num_slots"], before.get("adaptive", False), before.get("in_use_tau", 0.0)
    rule = run.slots if run.slots in SLOT_RULES else "auto" if run.slots is None and objects is None else None
    if rule is None:
        return (run.slots if run.slots is not None else objects + 2), False, 0.0
    k = run.max_slots or (before["num_slots"] if before is not None else
                          (objects or UNKNOWN_OBJECTS) + (3 if rule == "gate" else 2))
    return k, rule == "gate", IN_USE_TAU if rule == "auto" else 0.0


def _transport_settings(old, init) -> tuple[dict | None, dict | None]:
    """The inherited settings (INHERITED) of the run being resumed and of the --init parent, as far as each exists."""
    from slotctl import checkpoint
    from slotctl.models.config import TransportConfig

    resumed = parent = None
    if old is not None:
        m = old.meta
        resumed = {**checkpoint.model_config(TransportConfig, old).to_dict(), "cue_delay": 0.0, "keep_delay": 0.0,
                   "sparse_delay": 0.0, **m["schedules"],
                   "max_gap": m.get("max_gap"), "flip": m.get("flip", False)}
    if init is not None:
        parent = checkpoint.model_config(TransportConfig, init).to_dict()
    return resumed, parent


def train_transport(run: TransportRun, loop: LoopConfig = TRANSPORT_LOOP, progress=None) -> dict:
    """Train SlotTransport (or plain Slot Attention) as `run` says, with `loop`'s schedule; resume exactly."""
    from slotctl import checkpoint
    from slotctl.models.config import TransportConfig
    from slotctl.train.transport import TransportTask

    use_precision(loop.precision)  # before any parallel work: its threads inherit the denormal flush
    data = episodes.Dataset.open(run.data)
    meta = data.meta
    _refuse_existing(run.out, loop)
    run.validate()
    loop.validate()
    recipe = RECIPES[run.recipe]
    run = replace(run, **{k: recipe[k] for k in ("transport", "key_position") if k in recipe})
    init = checkpoint.load(run.init, kind="transport") if run.init is not None else None
    old = _resumed(run.out, loop, "transport")
    resumed, parent = _transport_settings(old, init)
    got = inherit(run.flags(), resumed, parent)
    got["robot_cue"] = resolve_cue(got["robot_cue"], data.has("robot_mask"))
    if loop.warmup is None:  # the learning-rate warm-up the cue wants (LR_WARMUP)
        loop = replace(loop, warmup=LR_WARMUP[got["robot_cue"]])
    # a fine-tune starts from slots that already bind, the original recipe has none: no stuck restarts
    if init is not None or (old is not None and "init_from" in old.meta) or run.recipe != "slotctl":
        loop = replace(loop, restarts=0, candidates=1)
    model = {k: got[k] for k in ("dec_upsamples", "slot_frames", "bilevel", "transport_variant", "robot_cue",
                                 "depth_target", "depth_input")}
    k, adaptive, tau = slot_count(run, meta["scene"]["objects"], resumed or parent)
    got["keep_delay"] = got["keep_delay"] if adaptive else 0.0  # only a gate has a delay
    cfg = TransportConfig(image_size=meta["scene"]["size"], transport=run.transport, key_position=run.key_position,
                          num_slots=k, adaptive=adaptive, in_use_tau=tau, in_use_area=IN_USE_AREA if tau else 0.0,
                          seed_error=SEED_ERROR if tau else 0.0, seed_gain=SEED_GAIN if tau else 0.0,
                          merge_gain=MERGE_GAIN if tau else 0.0,
                          # a resumed run keeps the loss it was trained with (runs from before the term read 0)
                          mask_sparsity=resumed["mask_sparsity"] if old else MASK_SPARSITY if tau else 0.0,
                          sampled_init=recipe.get("sampled_init", False), **model)
    cfg.validate()
    got["sparse_delay"] = got["sparse_delay"] if cfg.mask_sparsity > 0 else 0.0  # only the term has a delay
    if old is not None:
        found = ("arm_slot",)  # found at each save, not set
        refuse_changed(run.out, resumed, {**{k: v for k, v in cfg.to_dict().items() if k not in found},
                                          **{k: got[k] for k in INHERITED}})
        refuse_changed(run.out, {**old.meta["train"]}, {**_loop_flags(loop), **{
            k: getattr(loop, k) for k in ("restarts", "restart_check", "restart_after", "candidates")}})
    task = TransportTask(data=run.data, model_cfg=cfg, batch=loop.batch, seed=loop.seed, max_gap=got["max_gap"],
                         flip=got["flip"], transport_warmup=got["transport_warmup"], key_fade=got["key_fade"],
                         cue_delay=got["cue_delay"], keep_delay=got["keep_delay"], sparse_delay=got["sparse_delay"],
                         eval_data=run.eval_data)
    if run.eval_data is not None:  # refused now, not at the first check
        if not loop.eval_every:
            raise ValueError("--eval-data is what the held-out checks run on: give --eval-every N as well")
        task.valid_frames()
    lineage = _init_weights(task.model, init, cfg.to_dict(), old.meta if old else None)
    rank = int(os.environ.get("RANK", "0"))
    result = train(task, loop, run.out, progress, {**lineage, "recipe": run.recipe})
    if run.transport and progress is not None and rank == 0 and result["metrics"].get("transport_mix") == 0:
        progress.note(f"note: the run stopped at step {result['steps']}, before the transport faded in "
                      f"(--transport-warmup {got['transport_warmup']:g} of "
                      f"{result['planned_steps'] or 'its planned'} steps): so far it is plain slot attention; "
                      "--resume it to go on")
    saved = result["checkpoint"]  # the model as the last save recorded it (arm_slot is found there)
    model_cfg = checkpoint.load(saved).meta["model"] if saved else cfg.to_dict()
    return {**result, "rank": rank, "model": model_cfg, "recipe": run.recipe}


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
                         rounds=run.rounds, action_frame=run.action_frame_for(tcfg.slot_frames), gate=run.gate,
                         push_frame=run.push_frame, substeps=run.substeps_for(),
                         # the frame's entries of z, set only with the gate: an ungated run's config stays as it was
                         frame_dim=tcfg.z_dim - tcfg.slot_dim if run.gate else 0)
    cfg.validate()
    if cfg.action_frame and not tcfg.slot_frames:
        raise ValueError(f"--action-frame needs slots that carry their frames; {parent.path} has none")
    loop.validate()
    old = _resumed(run.out, loop, "dynamics")
    if old is not None:
        if old.meta["parent"]["fingerprint"] != parent.fingerprint:
            raise ValueError(f"{run.out} was trained on transport {old.meta['parent']['fingerprint']} "
                             f"({old.meta['parent']['path']}), not {parent.path} ({parent.fingerprint}); "
                             "resume with that --transport or start a new --out")
        refuse_changed(run.out, {**checkpoint.model_config(DynamicsConfig, old).to_dict(), **old.meta["train"],
                                 **run.LEGACY_LOSS, **old.meta.get("loss", {})},
                       {**cfg.to_dict(), **_loop_flags(loop), **run.loss_flags()})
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
    old = _resumed(run.out, loop, "dynamics")
    if old is not None:
        refuse_changed(run.out, {**old.meta["model"], **old.meta["train"], **old.meta["loss"]},
                       {**cfg.to_dict(), **_loop_flags(loop), **flags})
    task = BaselineTask(data=run.data, model_cfg=cfg.to_dict(), batch=loop.batch, seed=loop.seed, **flags)
    init = checkpoint.load(run.init, kind="dynamics") if run.init is not None else None
    lineage = _init_weights(task.model, init, cfg.to_dict(), old.meta if old else None)
    result = train(task, loop, run.out, progress, lineage)
    result["rank"] = int(os.environ.get("RANK", "0"))
    result["model"] = cfg.to_dict()
    result["samples_per_s"] = result["img_per_s"]
    return result
