"""Closed-loop planning in simulation: seeded scenes, goals made by object-directed pushes, MPC until success.

Per trial: reset a seeded scene of the checkpoint's dataset config; record the start state; make a goal by k
object-directed pushes (goal image and true object positions), drawn again while it lies too close to the start to
need a push; restore the start; then every method (the checkpoint, each --compare checkpoint, random pushes and,
with --oracle, the simulator itself as the model) starts from that same state and pushes until success or
max_steps. The error is the mean distance in the table plane between each object and its goal position.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from slotctl import precision
from slotctl.metrics import wilson_interval
from slotctl.plan.config import PlanConfig, TrialConfig
from slotctl.plan.mpc import SlotPlanner, optimise, warm_start

MAX_GOAL_DRAWS = 50  # after this many goals too close to the start, the farthest one drawn is kept
DISTURB_CM = (5.0, 10.0)  # how far a disturbance slides its object


def object_error_cm(scene, goal_xy: np.ndarray) -> float:
    return float(100 * np.linalg.norm(scene.object_pose()[0][:, :2] - goal_xy, axis=1).mean())


def draw_goal(scene, pusher, sampler, rng, start: np.ndarray, tcfg: TrialConfig):
    """Goal object positions, goal image, the number of goals redrawn and the goal view's truth (what ForwGNN
    encodes): goal_pushes object-directed pushes from `start` ("all": one aimed at each object, in a random order),
    drawn again while the objects end less than min_start x success_cm from where they began (a trial won before its
    first push tests nothing) or, for "all", while an object moved less than success_cm. The scene is left in the
    goal state."""
    scene.set_state(start)
    start_xy = scene.object_pose()[0][:, :2].copy()
    best = None
    for redraws in range(MAX_GOAL_DRAWS):
        scene.set_state(start)
        for target in _goal_targets(rng, len(start_xy), tcfg.goal_pushes):
            pusher.execute(sampler.sample(rng, target=target))
        xy = scene.object_pose()[0][:, :2].copy()
        moved = 100 * np.linalg.norm(xy - start_xy, axis=1)
        dist = float(moved.mean())
        every = tcfg.goal_pushes != "all" or bool(moved.min() >= tcfg.success_cm)
        if best is None or (every, dist) > (best[0], best[1]):
            best = (every, dist, xy, scene.get_state())
        if every and dist >= tcfg.min_start * tcfg.success_cm:
            break
    scene.set_state(best[3])
    img, gt = scene.render_with_arm_of(start, truth=True)  # the goal shows objects, not where the arm last rested
    return best[2], img, redraws, gt


def _goal_targets(rng, n_objects: int, goal_pushes: int | str) -> list[int | None]:
    """The object each goal push is aimed at: every object once in a random order for "all", else any (None)."""
    return [int(k) for k in rng.permutation(n_objects)] if goal_pushes == "all" else [None] * goal_pushes


def _run(scene, pusher, choose, goal_xy, tcfg: TrialConfig, disturbances: list[dict] = ()) -> dict:
    """Push with `choose(image, step) -> (action, predicted image or None, replan ms, arm slot or None, whether the
    push is predicted to bring the goal nearer)` until success or max_steps. A push predicted not to (a stall) is
    made all the same (it moves the arm, and the next view may show what it hid), or with tcfg.stop_when_stuck ends
    the trial. Each disturbance comes after its push (or as soon as the goal is reached before it), and success
    counts only once the last one has come."""
    frames, preds, actions, errors, ms, arms, events = [], [], [], [object_error_cm(scene, goal_xy)], [], [], []
    pending, now, stopped, stalls = list(disturbances), errors[0], False, 0
    while True:
        if pending and (len(actions) >= pending[0]["after_push"] or now < tcfg.success_cm):
            moved = disturb(scene, pending.pop(0))
            now = object_error_cm(scene, goal_xy)
            events.append({**moved, "after_push": len(actions), "error_cm": round(now, 3)})
            continue
        if now < tcfg.success_cm or len(actions) >= tcfg.max_steps:
            break
        rgb, _ = scene.render()
        action, pred, t, arm, improves = choose(rgb, len(actions))
        arms.append(arm)
        stalls += not improves  # the planner predicts no push sequence gets closer to the goal
        if not improves and tcfg.stop_when_stuck:
            stopped = True
            break
        frames.append(rgb)
        preds.append(pred)
        actions.append(np.asarray(action, dtype=np.float32))
        ms.append(t)
        pusher.execute(actions[-1])
        now = object_error_cm(scene, goal_xy)
        errors.append(now)
    frames.append(scene.render()[0])
    return {"success": now < tcfg.success_cm and not pending, "final_error_cm": round(now, 3),
            "start_error_cm": round(errors[0], 3), "errors_cm": [round(e, 3) for e in errors],
            "pushes": len(actions), "stopped": stopped, "stalls": stalls,
            "actions": [a.astype(np.float64).round(4).tolist() for a in actions],
            "replan_ms": ms, "arm_slots": arms, "disturbances": events, "_frames": frames, "_preds": preds}


def draw_disturbances(rng, n_objects: int, tcfg: TrialConfig) -> list[dict]:
    """A trial's tcfg.disturb displacements: each after a push drawn from the first half of the budget, an object
    drawn at random, slid DISTURB_CM in a random direction (the same for every method on the trial)."""
    half = max(1, tcfg.max_steps // 2)
    after = np.sort(rng.choice(np.arange(1, half + 1), size=tcfg.disturb, replace=tcfg.disturb > half))
    return [{"after_push": int(a), "object": int(rng.integers(n_objects)), "angle": float(rng.uniform(0, 2 * np.pi)),
             "cm": float(rng.uniform(*DISTURB_CM))} for a in after]


def disturb(scene, d: dict) -> dict:
    """Slide d's object by d's distance, in d's direction or the first of seven turns of it (by 45 degrees) that
    keeps its centre in the workspace; what it did: the object and how far it moved (cm)."""
    from slotctl.sim.push import in_workspace

    before = scene.object_pose()[0][d["object"], :2].astype(np.float64)
    turns = [d["angle"] + i * np.pi / 4 for i in range(8)]
    deltas = [d["cm"] / 100 * np.array([np.cos(a), np.sin(a)]) for a in turns]
    delta = next((v for v in deltas if in_workspace(before + v)), deltas[0] * 0.25)
    scene.displace(d["object"], delta)
    after = scene.object_pose()[0][d["object"], :2]
    return {"object": d["object"], "moved_cm": round(float(100 * np.linalg.norm(after - before)), 3)}


def _mpc_chooser(planner: SlotPlanner, goal_img: np.ndarray, seed: int, scene=None, goal_gt: dict | None = None):
    """MPC with the planner's model; a ForwGNN encodes each view from the simulator's truth (goal_gt, scene.truth())."""
    from slotctl.loaders import decode_images
    from slotctl.viz import to_uint8

    needs = planner.world.needs_gt
    z_goal = planner.encode(torch.from_numpy(goal_img.copy()), goal_gt if needs else None)
    state, futile = {"plan": None}, planner.futile()

    def choose(rgb: np.ndarray, step: int):
        z = planner.encode(torch.from_numpy(rgb.copy()), scene.truth() if needs else None)
        res = planner.plan(z, z_goal, seed=seed * 1000 + step, init_mean=warm_start(state["plan"]),
                           banned=futile.observe(z))
        state["plan"] = res["actions"]
        futile.made(res["actions"][0])
        improves = res["cost"] < res["start_cost"]
        with torch.no_grad():
            z1 = planner.world.step(z[None].to(planner.device), res["actions"][:1].to(planner.device))
        ctx = planner.context(torch.from_numpy(rgb.copy()))  # KINet draws it with this frame's features
        pred, _ = decode_images(planner.world, z1, planner.device, ctx=ctx)
        image = to_uint8(pred[0].permute(1, 2, 0).numpy())
        return res["actions"][0].numpy(), image, res["replan_ms"], res["arm_slot"], improves

    return choose


def simulated_cost(scene, pusher, goal_xy: np.ndarray):
    """The oracle's cost: (N, h, 4) push sequences -> (N,) object error to the goal (cm) after each is executed from
    the scene's current state, which is restored after every sequence (MuJoCo's physics is deterministic)."""

    def cost(actions: torch.Tensor) -> torch.Tensor:
        here, out = scene.get_state(), []
        for seq in actions.numpy():  # physics runs one push after another: ~0.1 s each
            scene.set_state(here)
            for a in seq:
                pusher.execute(a)
            out.append(object_error_cm(scene, goal_xy))
        scene.set_state(here)
        return torch.tensor(out)

    return cost


def _oracle_chooser(scene, pusher, goal_xy: np.ndarray, cfg: PlanConfig, planner: SlotPlanner,
                    goal_img: np.ndarray, seed: int, goal_gt: dict | None = None):
    """The same optimiser, horizon and proposals (from the main model's slots), every candidate sequence scored by
    the simulator (simulated_cost)."""
    state = {"plan": None}
    needs = planner.world.needs_gt
    z_goal = planner.encode(torch.from_numpy(goal_img.copy()), goal_gt if needs else None) if cfg.proposals > 0 else None
    cost = simulated_cost(scene, pusher, goal_xy)

    def choose(rgb: np.ndarray, step: int):
        t0 = time.perf_counter()
        init = warm_start(state["plan"])
        step_cfg = replace(cfg, seed=seed * 1000 + step)
        props = None
        if z_goal is not None:
            z = planner.encode(torch.from_numpy(rgb.copy()), scene.truth() if needs else None)
            props = planner.setup(z, z_goal, step_cfg)["proposals"]
        res = optimise(cost, step_cfg, planner.workspace, init, proposals=props)
        state["plan"] = res["actions"]
        ms = round(1000 * (time.perf_counter() - t0), 1)
        return res["actions"][0].numpy(), None, ms, None, res["cost"] < object_error_cm(scene, goal_xy)

    return choose


def _summary(trials: list[dict], max_steps: int) -> dict:
    """Success rate with its 95 % Wilson interval, mean final error, mean pushes, trials the planner stopped (a
    failure) and the success rate (and interval) within each push budget 1..max_steps (a trial ends at its first
    success, so: success in at most b pushes)."""
    n = len(trials)
    wins = [sum(bool(t["success"]) and t["pushes"] <= b for t in trials) for b in range(1, max_steps + 1)]
    k = sum(bool(t["success"]) for t in trials)
    ci = lambda w: [round(v, 4) for v in wilson_interval(w, n)]  # noqa: E731
    return {"success_rate": round(k / max(n, 1), 4), "success_ci95": ci(k), "n_trials": n,
            "mean_final_error_cm": round(float(np.mean([t["final_error_cm"] for t in trials])), 3),
            "mean_pushes": round(float(np.mean([t["pushes"] for t in trials])), 2),
            "stopped": int(sum(t["stopped"] for t in trials)), "stalls": int(sum(t.get("stalls", 0) for t in trials)),
            "success_by_budget": [round(w / max(n, 1), 4) for w in wins],
            "success_by_budget_ci95": [ci(w) for w in wins]}


def _budget_plot(path: Path, summaries: dict[str, dict]) -> None:
    from slotctl.viz import line_plot, save_png

    bands = {name: ([100 * lo for lo, _ in s["success_by_budget_ci95"]],
                    [100 * hi for _, hi in s["success_by_budget_ci95"]]) for name, s in summaries.items()}
    save_png(path, line_plot({name: [100 * v for v in s["success_by_budget"]] for name, s in summaries.items()},
                             xlabel="push budget (band: 95 % Wilson interval)", ylabel="success %", bands=bands))


def _error_plot(path: Path, trials: list[dict], most: int = 8) -> None:
    """Each trial's object error after every push (up to `most` trials); a disturbance is a rise at the same push."""
    from slotctl.viz import line_plot, save_png

    series, xs = {}, {}
    for i, t in enumerate(trials[:most]):
        pts = list(enumerate(t["errors_cm"]))  # (pushes so far, error)
        for d in t["disturbances"]:  # after the point of its push
            at = max(j for j, (x, _) in enumerate(pts) if x <= d["after_push"])
            pts.insert(at + 1, (d["after_push"], d["error_cm"]))
        name = f"trial {i}" + (" (reached)" if t["success"] else "")
        series[name], xs[name] = [e for _, e in pts], [x for x, _ in pts]
    save_png(path, line_plot(series, xs=xs, xlabel="pushes (a rise at one push: a disturbance)",
                             ylabel="object error to the goal (cm)"))


def _strip(path: Path, goal: np.ndarray, run: dict) -> None:
    """Row 1: goal, then the frames the robot saw (with its push); row 2: what the model predicted for each frame."""
    from slotctl.viz import draw_push, grid, save_png

    blank = np.full_like(goal, 255)
    seen = [draw_push(f, a) for f, a in zip(run["_frames"], run["actions"])] + [run["_frames"][-1]]
    pred = [blank] + [p if p is not None else blank for p in run["_preds"]]
    save_png(path, grid([[goal, *seen], [blank, *pred]]))


def _planners(ckpts: list[str | Path], cfg: PlanConfig, device) -> list:
    """(name, planner, checkpoint) of every checkpoint, all trained on one simulated scene."""
    from slotctl.plan.api import load_planner

    planners = [load_planner(c, cfg, device, truth=True) for c in ckpts]
    scene_meta = planners[0][1].meta["dataset"]["scene"]
    for _, ck in planners:
        if ck.meta["dataset"]["scene"].get("object_set") == "recorded":
            raise ValueError(f"{ck.path} was trained on recorded episodes ({ck.meta['dataset']['path']}): there is "
                             "no simulated scene to run --sim in; plan from images with --image and --goal")
    for _, ck in planners[1:]:
        if ck.meta["dataset"]["scene"] != scene_meta:
            raise ValueError(f"{ck.path}: trained on another scene config than {planners[0][1].path}")
    return [(Path(ck.path).parent.name or str(ck.path), p, ck) for p, ck in planners]


def simulate(ckpts: list[str | Path], cfg: PlanConfig, tcfg: TrialConfig, out: Path | None = None, device="cpu",
             progress=None) -> dict:
    """Closed-loop trials for every checkpoint (the first is the main one), random pushes and, with tcfg.oracle,
    the simulator as the model; the --json summary."""
    from slotctl.sim.collect import episode_seed
    from slotctl.sim.push import PushSampler, rig

    cfg.validate()
    tcfg.validate()
    methods = _planners(ckpts, cfg, device)
    scene_meta = methods[0][2].meta["dataset"]["scene"]
    scene, pusher = rig(scene_meta)
    goal_sampler = PushSampler(scene, pusher, directed=1.0)
    random_sampler = PushSampler(scene, pusher, directed=scene_meta.get("directed", 0.8))
    # the simulator has no gradient: an oracle beside --optimizer grad samples (cem)
    oracle_cfg = replace(cfg, samples=tcfg.oracle_samples,
                         optimizer="cem" if cfg.optimizer == "grad" else cfg.optimizer)
    names = [m[0] for m in methods] + ["random"] * tcfg.random_baseline + ["oracle"] * tcfg.oracle
    if len(set(names)) < len(names):
        raise ValueError("two methods share a name (run-directory names, random, oracle); give distinct run "
                         "directories")
    results, starts, redraws, done = {name: [] for name in names}, [], [], 0
    if progress:
        progress.start(total=tcfg.trials * len(names), completed=0, steps=tcfg.max_steps)
    for i in range(tcfg.trials):
        seed = episode_seed(tcfg.seed, i)
        rng = np.random.default_rng(seed)
        scene.reset(rng)
        start = scene.get_state()
        goal_xy, goal_img, n_redrawn, goal_gt = draw_goal(scene, pusher, goal_sampler, rng, start, tcfg)
        redraws.append(n_redrawn)
        choosers = [(name, _mpc_chooser(planner, goal_img, seed % 100_000, scene, goal_gt))
                    for name, planner, _ in methods]
        if tcfg.random_baseline:
            rrng = np.random.default_rng([seed, 1])
            choosers.append(("random", lambda rgb, step, rrng=rrng: (random_sampler.sample(rrng), None, 0.0, None,
                                                                     True)))
        if tcfg.oracle:
            choosers.append(("oracle", _oracle_chooser(scene, pusher, goal_xy, oracle_cfg, methods[0][1], goal_img,
                                                       seed % 100_000, goal_gt)))
        shocks = draw_disturbances(np.random.default_rng([seed, 2]), len(goal_xy), tcfg) if tcfg.disturb else []
        for name, choose in choosers:
            scene.set_state(start)
            run = {**_run(scene, pusher, choose, goal_xy, tcfg, shocks), "seed": seed}
            if out is not None and name != "random":
                _strip(out / f"trial_{i:03d}_{name}.png", goal_img, run)
                run["strip"] = str(out / f"trial_{i:03d}_{name}.png")
            results[name].append(run)
            done += 1
            if progress:
                progress.advance(done)
        starts.append(results[names[0]][-1]["start_error_cm"])
    extra = {"start_error_cm": starts, "goal_redraws": redraws, "oracle_cfg": oracle_cfg}
    return _sim_summary(methods, results, names, cfg, tcfg, out, device, extra)


def _sim_summary(methods, results: dict, names: list, cfg: PlanConfig, tcfg: TrialConfig, out: Path | None, device,
                 extra: dict) -> dict:
    """The --json summary of the trials: the main checkpoint's at the top level, every method's beside it."""
    clean = {k: [{a: b for a, b in t.items() if not a.startswith("_")} for t in v] for k, v in results.items()}
    summaries = {name: _summary(clean[name], tcfg.max_steps) for name in names}
    main_name, _, main_ck = methods[0]
    main = clean[main_name]
    ms = [m for t in main for m in t["replan_ms"]]
    oracle_cfg = extra.pop("oracle_cfg")
    summary = {"checkpoint": str(main_ck.path), "model": main_ck.meta["model"]["model"], **summaries[main_name],
               "replan_ms_mean": round(float(np.mean(ms)), 1) if ms else None,
               "baseline_random": summaries.get("random"), "trials": main, "random_trials": clean.get("random", []),
               **extra, "plan": cfg.to_dict(), "trial_config": tcfg.__dict__, "out": str(out) if out else None,
               "precision": precision.active(device)}
    if tcfg.oracle:
        oms = [m for t in clean["oracle"] for m in t["replan_ms"]]
        summary["oracle"] = {**summaries["oracle"], "samples": oracle_cfg.samples, "iters": oracle_cfg.iters,
                             "replan_ms_mean": round(float(np.mean(oms)), 1) if oms else None}
        summary["oracle_trials"] = clean["oracle"]
    summary["compare"] = [{"checkpoint": str(ck.path), "name": name, "model": ck.meta["model"]["model"],
                           **summaries[name]} for name, _, ck in methods]
    if out is not None:
        _budget_plot(out / "success_by_budget.png", summaries)
        summary["budget_plot"] = str(out / "success_by_budget.png")
        if tcfg.disturb:
            _error_plot(out / "error_over_time.png", main)
            summary["error_plot"] = str(out / "error_over_time.png")
    return summary
