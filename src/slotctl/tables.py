"""The rich tables commands print on stderr: datasets, checkpoints, evaluations, plans, the report's table."""

from __future__ import annotations

from pathlib import Path

from rich.table import Table

from slotctl.console import err
from slotctl.models.config import MODEL_NAMES


def _bytes(n: int) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return str(n)


def print_dataset_summary(s: dict) -> None:
    t = Table(title=f"dataset {s['path']}", show_header=False, title_justify="left")
    t.add_column(style="bold")
    t.add_column()
    state = "complete" if s["complete"] else "in progress / interrupted (resume with --resume)"
    rows = [
        ("format", f"{s['format']} v{s['format_version']} ({state})"),
        ("episodes", f"{s['episodes']} of {s['episodes_total']} planned" + (f", shard {s['shard']}" if s.get("shard") not in (None, "0/1") else "")),
        ("frames / pushes", f"{s['frames']} / {s['pushes']}"),
        ("splits", ", ".join(f"{k} {v}" for k, v in s["splits"].items())),
        ("objects", f"{s['object_set']}: " + ", ".join(f"{k}={v}" for k, v in s["objects"].items())
         + (" ({}-{} an episode)".format(*s["objects_per_episode"]) if len(set(s.get("objects_per_episode", ()))) > 1
            else "")),
        ("camera / size", f"{s['camera']}, {s['image_size']}x{s['image_size']}"),
        ("seed / directed", f"{s['seed']} / {s['directed']}" + (", arm retracted" if s.get("retract") else "")),
        ("ground truth", "masks, object poses, pusher position" if s.get("ground_truth", True) else
         f"none (imported from {s.get('source')}): evaluate reports MSE, not mIoU; no --sim"),
        ("robot silhouette", "yes (train-transport --robot-cue can use it)" if s.get("robot_mask") else
         "none (older or imported without robot_NNNN.png: --robot-cue off only)"),
        ("depth", "yes, millimetres (train-transport --depth-target can use it)" if s.get("depth") else
         "none (collect --depth, or import depth_NNNN.png, records it)"),
        ("versions", ", ".join(f"{k} {v}" for k, v in (s.get("versions") or {}).items())),
        ("size on disk", _bytes(s["size_bytes"])),
    ]
    if "check" in s:
        rows.append(("check", "[green]ok[/]" if s["check"]["ok"] else f"[red]{len(s['check']['problems'])} problem(s)[/]"))
    for k, v in rows:
        t.add_row(k, v)
    err.print(t)


def print_eval(r: dict) -> None:
    t = Table(title=f"evaluate {r['checkpoint']} on {r['data']} ({r['split']}, {r['n_images']} images)",
              title_justify="left")
    for col in ("model", "MSE (x1e-2)", "LPIPS (x1e-2)", "mIoU %", "consistent mIoU %"):
        t.add_column(col, justify="right")
    lp = "n/a" if r["lpips"] is None else f"{100 * r['lpips']:.2f}"
    name = "SlotTransport" if r.get("transport", True) else "SlotAttention"
    pct = lambda x: "n/a" if x is None else f"{100 * x:.1f}"  # noqa: E731
    t.add_row(name, f"{100 * r['mse']:.3f}", lp, pct(r["miou"]), pct(r["miou_consistent"]))
    err.print(t)
    if r.get("entities"):
        t = Table(title="per entity, slots held per episode (IoU % where it is in view / partly hidden; out of view: "
                        "the image % its slot still claims; frames in brackets)", title_justify="left")
        for col in ("entity", "IoU %", "wrong pixels at its edge %", "in view", "partly hidden", "out of view"):
            t.add_column(col, justify="right")
        key_of = {"in_view": "iou_in_view", "hidden": "iou_hidden", "out_of_view": "claim_out_of_view"}
        seen = lambda e, k: "" if e.get(f"n_{k}") in (None, 0) else f"{pct(e[key_of[k]])} ({e[f'n_{k}']})"  # noqa: E731
        for e in [*r["entities"], {"name": "all", "iou": r.get("miou_consistent"), "edge_share": None,
                                   **(r.get("visibility") or {})}]:
            t.add_row(e["name"], pct(e["iou"]), "" if e["edge_share"] is None else pct(e["edge_share"]),
                      *(seen(e, k) for k in key_of))
        err.print(t)
    for key in ("miou_error", "lpips_error"):
        if r.get(key):
            err.print(f"[yellow]note:[/] {r[key]}")
    if r.get("picture"):
        err.print(f"slot masks{' beside ground truth' if r.get('miou') is not None else ''}: {r['picture']}")


def _plan(s: dict) -> str:
    """The run's planned steps and where its schedules sit in them."""
    if not s.get("planned_steps"):
        return "not recorded (schedules counted steps)"
    where = ", ".join(f"{k} {v:,}" for k, v in (s.get("schedule_steps") or {}).items() if v is not None)
    return f"{s['planned_steps']:,}" + (f" ({where})" if where else "")


def print_checkpoint(s: dict) -> None:
    t = Table(title=f"checkpoint {s['path']}", show_header=False, title_justify="left")
    t.add_column(style="bold")
    t.add_column()
    ds = s.get("dataset") or {}
    rows = [("kind", f"{s['kind']} (schema v{s['schema_version']}, slotctl {s['slotctl_version']})"),
            ("step", str(s["step"])), ("parameters", f"{s['parameters']:,}"), ("fingerprint", s["fingerprint"]),
            ("precision", s.get("precision") or "not recorded"),
            ("planned steps", _plan(s)),
            ("model", ", ".join(f"{k}={v}" for k, v in (s.get("model") or {}).items())),
            ("dataset", f"{ds.get('path')} (fingerprint {ds.get('fingerprint')})"),
            ("metrics", ", ".join(f"{k}={v}" for k, v in (s.get("metrics") or {}).items())),
            ("size on disk", _bytes(s["size_bytes"]))]
    if s.get("flip"):
        rows.insert(-2, ("pairs", "half mirrored left-right (--flip)"))
    if s.get("parent"):  # a SlotGNN/SlotMLP's frozen SlotTransport
        p = s["parent"]
        rows.insert(-2, ("transport", f"{p['path']} (fingerprint {p['fingerprint']}, step {p['step']})"))
    if s.get("init_from"):  # --init: the checkpoint this run started from
        p = s["init_from"]
        rows.insert(-2, ("started from", f"{p['path']} (fingerprint {p['fingerprint']}, step {p['step']}, trained on "
                                         f"{p.get('dataset')})"))
    init = s.get("init") or {}
    if init.get("restarts"):
        rows.insert(2, ("restarts", f"{init['restarts']}, this initialisation from step {init['origin']} "
                                    f"({'; '.join(init['why'])})"))
    if init.get("candidates"):
        tried = init["candidates"]
        rows.insert(2, ("candidates", f"{len(tried)} (held-out reconstruction MSE " + ", ".join(
            f"{c['score']:.5f}" + (" stuck" if c["stuck"] else "") for c in tried) + f"); candidate "
            f"{init.get('chosen', len(tried) - 1)} went on"))
    for k, v in rows:
        t.add_row(k, v)
    err.print(t)


def print_dynamics_eval(r: dict) -> None:
    rows = r.get("compare") or [r]
    t = Table(title=f"evaluate dynamics on {r['data']} ({r['split']}, {r['n_tuples']} tuples, "
                    f"{r['n_episodes']} episodes)", title_justify="left")
    for col in ("model", "run", "1-step MSE (x1e-2)", "1-step mIoU %", "consistent %",
                f"rollout MSE @1 / @{min(5, r['horizon'])} / @{r['horizon']} (x1e-2)"):
        t.add_column(col, justify="right")
    pct = lambda v: "n/a" if v is None else f"{100 * v:.1f}"  # noqa: E731  KINet has no masks
    for x in rows:
        t.add_row(x["name"], Path(x["checkpoint"]).parent.name, f"{100 * x['mse_1step']:.3f}",
                  pct(x["miou_1step"]), pct(x["miou_1step_consistent"]),
                  " / ".join(f"{100 * x['rollout_mse'][i]:.3f}" for i in (0, min(5, len(x["rollout_mse"])) - 1, -1)))
    if "no_change" in r:  # the references, on the first checkpoint's state (each row's own are in --json)
        t.add_section()
        for label, key in (("no change", "no_change"), ("ceiling", "ceiling")):
            t.add_row(f"{label} ({r['name']})" if len(rows) > 1 else label, "", f"{100 * r[key]['mse_1step']:.3f}",
                      pct(r[key]["miou_1step"]), "", "")
    err.print(t)
    if r.get("by_push"):
        s = Table(title="1-step MSE (x1e-2), pushes that moved an object or not", title_justify="left")
        for col in ("model", *(f"{k} ({v['n']})" for k, v in r["by_push"].items())):
            s.add_column(col, justify="right")
        for x in rows:
            s.add_row(x["name"], *(f"{100 * v['mse_1step']:.3f}" for v in x["by_push"].values()))
        s.add_section()
        for label, key in (("no change", "no_change_mse"), ("ceiling", "ceiling_mse")):
            s.add_row(label, *(f"{100 * v[key]:.3f}" for v in r["by_push"].values()))
        err.print(s)
    if r.get("slot_error"):
        s = Table(title=f"{r['name']}'s slot error, z^t+1 predicted against true (x1e-2; no change in brackets)",
                  title_justify="left")
        for col in ("entity", "slots", "appearance z(:d)", "frame (p, s)", "moved: slots", "appearance",
                    "frame"):
            s.add_column(col, justify="right")

        def cells(x: dict | None) -> list[str]:
            if x is None:
                return ["", "", ""]
            return [str(x["n"]), *(f"{100 * x[p]:.2f} ({100 * x[p + '_no_change']:.2f})" if p in x else ""
                                   for p in ("appearance", "frame"))]

        for entity, row in r["slot_error"].items():
            s.add_row(entity, *cells(row.get("all")), *cells(row.get("moved")))
        err.print(s)
    if r.get("mse_by_entity"):
        s = Table(title=f"{r['name']}'s 1-step image MSE by the true entity's pixels (x1e-2; the rows add up to it)",
                  title_justify="left")
        for col in ("entity", r["name"], "no change", "ceiling"):
            s.add_column(col, justify="right")
        for entity, row in r["mse_by_entity"].items():
            s.add_row(entity, *(f"{100 * row[w]:.3f}" for w in ("model", "no_change", "ceiling")))
        err.print(s)
    if r.get("miou_error"):
        err.print(f"[yellow]note:[/] {r['miou_error']}")
    if r.get("plot"):
        err.print(f"error against horizon: {r['plot']}")


def print_plan(r: dict) -> None:
    a, p = r["action"], r["action_px"]
    err.print(f"next push: ({a[0]:.3f}, {a[1]:.3f}) -> ({a[2]:.3f}, {a[3]:.3f}) normalised, "
              f"({p[0]:.1f}, {p[1]:.1f}) -> ({p[2]:.1f}, {p[3]:.1f}) px of {r['image_size']}x{r['image_size']}")
    err.print(f"plan of {len(r['plan'])}: " + "; ".join("(" + ", ".join(f"{x:.3f}" for x in s) + ")" for s in r["plan"]))
    arm = "all slots" if r.get("arm_slot") is None else f"slot {r['arm_slot']} (the arm's) left out"
    iters = f"{r['iters']} iteration" + ("s" if r["iters"] != 1 else "")
    err.print(f"{r.get('cost', 'slots')} cost {r['current_cost']:.5f} now -> {r['predicted_cost']:.5f} predicted after "
              f"the plan, {arm} ({r['optimizer']}, {r['samples']} samples x {iters}, {r['replan_ms']:.0f} ms)")
    if r.get("picture"):
        err.print(f"current, goal, predicted: {r['picture']}")


def print_sim(r: dict) -> None:
    tc = r["trial_config"]
    goals = "goals moving every object" if tc["goal_pushes"] == "all" else f"{tc['goal_pushes']}-push goals"
    if tc.get("disturb"):
        goals += f", {tc['disturb']} disturbances a trial"
    t = Table(title=f"closed-loop planning: {tc['trials']} trials, {goals}, at most "
                    f"{tc['max_steps']} pushes, success < {tc['success_cm']} cm", title_justify="left")
    for col in ("method", "success %", "95 % interval", "mean final error (cm)", "mean pushes", "stalls",
                "stopped early"):
        t.add_column(col, justify="right")

    def row(name: str, c: dict) -> None:
        lo, hi = c.get("success_ci95") or (None, None)  # a summary from before the intervals has none
        ci = "—" if lo is None else f"{100 * lo:.0f}-{100 * hi:.0f}"
        t.add_row(name, f"{100 * c['success_rate']:.0f}", ci, f"{c['mean_final_error_cm']:.2f}",
                  f"{c['mean_pushes']:.1f}", str(c.get("stalls", "—")), str(c["stopped"]))

    for c in r["compare"]:
        row(f"{MODEL_NAMES.get(c['model'], c['model'])} ({c['name']})", c)
    if r.get("baseline_random"):
        row("random pushes", r["baseline_random"])
    if r.get("oracle"):
        row(f"oracle (simulator, {r['oracle']['samples']} samples)", r["oracle"])
    err.print(t)
    start = sum(r["start_error_cm"]) / max(len(r["start_error_cm"]), 1)
    ms = "no push planned" if r["replan_ms_mean"] is None else f"replanning {r['replan_ms_mean']} ms per push"
    err.print(f"mean start error {start:.2f} cm ({sum(r['goal_redraws'])} goals redrawn as too close); {ms}"
              + (f"; strips and success_by_budget.png in {r['out']}" if r.get("out") else ""))


def print_results(g: dict) -> None:
    from slotctl.report import UNITS, fmt

    t = Table(title=f"slotctl pipeline results ({g['folder']}) beside the paper", title_justify="left")
    for col, just in (("table", "left"), ("method", "left"), ("metric", "left"), ("this run", "right"),
                      ("paper", "right")):
        t.add_column(col, justify=just)
    last = None
    for table, method, metric, ours, paper in g["rows"]:
        if last is not None and table != last:
            t.add_section()
        last = table
        t.add_row(table, method, UNITS[metric], fmt(metric, ours), fmt(metric, paper))
    err.print(t)
    if g.get("budgets"):
        err.print(g["budgets"])
    done = {k: v for k, v in g["times"].items() if v is not None}
    err.print("stage times: " + ", ".join(f"{k} {v:.0f} s" for k, v in done.items()) + f"; total {g['total_s']:.0f} s")
