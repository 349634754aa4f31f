"""Closed-loop planning in simulation: seeded scenes, goals made by object-directed pushes, MPC until success.

Per trial: reset a seeded scene of the checkpoint's dataset config; record the start state; make a goal by k
object-directed pushes (goal image and true object positions); restore the start; then every method (the
checkpoint, each --compare checkpoint, random pushes) starts from that same state and pushes until success or
max_steps. The error is the mean distance in the table plane between each object and its goal position.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from slotctl import precision
from slotctl.plan.config import PlanConfig, TrialConfig
from slotctl.plan.mpc import SlotPlanner


def object_error_cm(scene, goal_xy: np.ndarray) -> float:
    return float(100 * np.linalg.norm(scene.object_pose()[0][:, :2] - goal_xy, axis=1).mean())


def _run(scene, pusher, choose, goal_xy, tcfg: TrialConfig) -> dict:
    """Push with `choose(image, step) -> (action, predicted image or None, replan ms, arm slot or None)` until success
    or max_steps."""
    frames, preds, actions, errors, ms, arms = [], [], [], [object_error_cm(scene, goal_xy)], [], []
    stopped = False
    while errors[-1] >= tcfg.success_cm and len(actions) < tcfg.max_steps:
        rgb, _ = scene.render()
        action, pred, t, arm = choose(rgb, len(actions))
        arms.append(arm)
        if action is None:  # the planner predicts no push sequence gets closer to the goal: it stops
            stopped = True
            break
        frames.append(rgb)
        preds.append(pred)
        actions.append(np.asarray(action, dtype=np.float32))
        ms.append(t)
        pusher.execute(actions[-1])
        errors.append(object_error_cm(scene, goal_xy))
    frames.append(scene.render()[0])
    return {"success": errors[-1] < tcfg.success_cm, "final_error_cm": round(errors[-1], 3),
            "start_error_cm": round(errors[0], 3), "errors_cm": [round(e, 3) for e in errors],
            "pushes": len(actions), "stopped": stopped, "actions": [a.astype(np.float64).round(4).tolist() for a in actions],
            "replan_ms": ms, "arm_slots": arms, "_frames": frames, "_preds": preds}


def _mpc_chooser(planner: SlotPlanner, goal_img: np.ndarray, seed: int):
    from slotctl.loaders import decode_images
    from slotctl.viz import to_uint8

    z_goal = planner.encode(torch.from_numpy(goal_img.copy()))
    state = {"plan": None}

    def choose(rgb: np.ndarray, step: int):
        z = planner.encode(torch.from_numpy(rgb.copy()))
        prev = state["plan"]
        init = None
        if prev is not None and len(prev) > 1:  # warm start: the rest of the last plan, then the image centre
            init = torch.cat([prev[1:], torch.full((1, 4), 0.5)])
        res = planner.plan(z, z_goal, seed=seed * 1000 + step, init_mean=init)
        state["plan"] = res["actions"]
        if res["cost"] >= res["start_cost"]:
            return None, None, res["replan_ms"], res["arm_slot"]
        with torch.no_grad():
            z1 = planner.world.dynamics(z[None].to(planner.device), res["actions"][:1].to(planner.device))
        pred, _ = decode_images(planner.world, z1, planner.device)
        return res["actions"][0].numpy(), to_uint8(pred[0].permute(1, 2, 0).numpy()), res["replan_ms"], res["arm_slot"]

    return choose


def _summary(trials: list[dict]) -> dict:
    return {"success_rate": round(float(np.mean([t["success"] for t in trials])), 4),
            "mean_final_error_cm": round(float(np.mean([t["final_error_cm"] for t in trials])), 3),
            "mean_pushes": round(float(np.mean([t["pushes"] for t in trials])), 2)}


def _strip(path: Path, goal: np.ndarray, run: dict) -> None:
    """Row 1: goal, then the frames the robot saw (with its push); row 2: what the model predicted for each frame."""
    from slotctl.viz import draw_push, grid, save_png

    blank = np.full_like(goal, 255)
    seen = [draw_push(f, a) for f, a in zip(run["_frames"], run["actions"])] + [run["_frames"][-1]]
    pred = [blank] + [p if p is not None else blank for p in run["_preds"]]
    save_png(path, grid([[goal, *seen], [blank, *pred]]))


def simulate(ckpts: list[str | Path], cfg: PlanConfig, tcfg: TrialConfig, out: Path | None = None, device="cpu",
             progress=None, precision_choice: str = "auto") -> dict:
    """Closed-loop trials for every checkpoint (the first is the main one) and random pushes; the --json summary."""
    from slotctl.plan.step import load_planner
    from slotctl.sim.collect import episode_seed
    from slotctl.sim.push import PushSampler, rig

    cfg.validate()
    tcfg.validate()
    planners = [load_planner(c, cfg, device, precision_choice) for c in ckpts]
    scene_meta = planners[0][1].meta["dataset"]["scene"]
    for _, ck in planners[1:]:
        if ck.meta["dataset"]["scene"] != scene_meta:
            raise ValueError(f"{ck.path}: trained on another scene config than {planners[0][1].path}")
    scene, pusher = rig(scene_meta)
    goal_sampler = PushSampler(scene, pusher, directed=1.0)
    random_sampler = PushSampler(scene, pusher, directed=scene_meta.get("directed", 0.8))
    methods = [(Path(ck.path).parent.name or str(ck.path), p, ck) for p, ck in planners]
    results = {name: [] for name, _, _ in methods}
    results["random"] = []
    names = [m[0] for m in methods] + (["random"] if tcfg.random_baseline else [])
    if len(set(names)) < len(names):
        raise ValueError("two checkpoints share a run-directory name; give them distinct run directories")
    done = 0
    if progress:
        progress.start(total=tcfg.trials * len(names), completed=0, steps=tcfg.max_steps)
    for i in range(tcfg.trials):
        seed = episode_seed(tcfg.seed, i)
        rng = np.random.default_rng(seed)
        scene.reset(rng)
        start = scene.get_state()
        for _ in range(tcfg.goal_pushes):
            pusher.execute(goal_sampler.sample(rng))
        goal_xy = scene.object_pose()[0][:, :2].copy()
        goal_img = scene.render_with_arm_of(start)  # the goal shows objects, not where the arm last rested
        for name, planner, _ in methods:
            scene.set_state(start)
            run = _run(scene, pusher, _mpc_chooser(planner, goal_img, seed % 100_000), goal_xy, tcfg)
            run["seed"] = seed
            if out is not None:
                _strip(out / f"trial_{i:03d}_{name}.png", goal_img, run)
                run["strip"] = str(out / f"trial_{i:03d}_{name}.png")
            results[name].append(run)
            done += 1
            if progress:
                progress.advance(done)
        if tcfg.random_baseline:
            scene.set_state(start)
            rrng = np.random.default_rng([seed, 1])
            run = _run(scene, pusher, lambda rgb, step: (random_sampler.sample(rrng), None, 0.0, None), goal_xy, tcfg)
            run["seed"] = seed
            results["random"].append(run)
            done += 1
            if progress:
                progress.advance(done)
    clean = {k: [{a: b for a, b in t.items() if not a.startswith("_")} for t in v] for k, v in results.items()}
    main_name, _, main_ck = methods[0]
    main = clean[main_name]
    ms = [m for t in main for m in t["replan_ms"]]
    summary = {"checkpoint": str(main_ck.path), "model": main_ck.meta["model"]["model"], **_summary(main),
               "replan_ms_mean": round(float(np.mean(ms)), 1) if ms else None,
               "baseline_random": _summary(clean["random"]) if tcfg.random_baseline else None,
               "trials": main, "random_trials": clean["random"], "plan": cfg.to_dict(),
               "trial_config": tcfg.__dict__, "out": str(out) if out else None,
               "precision": precision.active(device)}
    summary["compare"] = [{"checkpoint": str(ck.path), "name": name, "model": ck.meta["model"]["model"],
                           **_summary(clean[name])} for name, _, ck in methods]
    return summary
