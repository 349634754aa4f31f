"""The pipeline's results beside the paper's: read the stages' --json outputs in a results folder, write report.md.

A results folder (what `make demo` fills) holds one JSON file per stage, named below, optional `times/<stage>.s`
files (seconds the stage took), and the pictures the stages wrote. Missing stages are reported as missing.
"""

from __future__ import annotations

import json
import os
import platform
from datetime import datetime, timezone
from pathlib import Path

from slotctl.models.config import MODEL_NAMES

# The paper's Table I (object discovery, x1e-2 for MSE and LPIPS) and Table II (single-step dynamics).
PAPER = {
    "SlotTransport": {"mse": 0.0017, "lpips": 0.0129, "miou": 0.934},
    "SlotAttention": {"mse": 0.0043, "lpips": 0.0479, "miou": 0.505},
    "SlotGNN": {"mse_1step": 0.0014, "miou_1step": 0.869},
    "SlotMLP": {"mse_1step": 0.0032, "miou_1step": 0.726},
    "ForwGNN": {"mse_1step": 0.0050},  # mIoU N.A. in the paper: its masks come from the ground truth
    "KINet": {"mse_1step": 0.0186},  # keypoints have no masks
}
STAGES = [("collect-train", "collect training episodes"), ("collect-test", "collect held-out episodes"),
          ("train-transport", "train SlotTransport"), ("train-slot-attention", "train Slot Attention baseline"),
          ("eval-transport", "evaluate SlotTransport"), ("eval-slot-attention", "evaluate Slot Attention"),
          ("train-gnn", "train SlotGNN"), ("train-mlp", "train SlotMLP"), ("train-forwgnn", "train ForwGNN (make baselines)"),
          ("train-kinet", "train KINet (make baselines)"), ("eval-dynamics", "evaluate dynamics"),
          ("rollout", "one rollout"), ("plan", "simulated planning trials")]


def _load(folder: Path, name: str) -> dict | None:
    path = folder / f"{name}.json"
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError:
        raise ValueError(f"{path}: not valid JSON (an interrupted stage?); delete it and rerun make demo")


def _seconds(folder: Path, name: str) -> float | None:
    path = folder / "times" / f"{name}.s"
    try:
        return float(path.read_text().strip())
    except (OSError, ValueError):
        return None


def gather(folder: str | os.PathLike) -> dict:
    """Every stage's summary, its time, and the rows of the comparison table."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: no such results folder (run make demo first)")
    s = {name: _load(folder, name) for name, _ in STAGES}
    if not any(s.values()):
        raise ValueError(f"{folder}: holds none of the stage results ({', '.join(n + '.json' for n, _ in STAGES)})")
    rows = []  # (table, method, metric, ours, paper)
    for name, key in (("SlotTransport", "eval-transport"), ("SlotAttention", "eval-slot-attention")):
        r = s[key]
        for m in ("mse", "lpips", "miou", "miou_consistent"):
            rows.append(("I", name, m, None if r is None else r.get(m), PAPER[name].get(m)))
    dyn = s["eval-dynamics"]
    for r in (dyn.get("compare") or [dyn]) if dyn else []:
        for m in ("mse_1step", "miou_1step", "miou_1step_consistent"):
            if r.get(m) is not None or m == "mse_1step":
                rows.append(("II", r["name"], m, r.get(m), PAPER[r["name"]].get(m)))
        rows.append(("II", r["name"], "rollout_mse@H", r["rollout_mse"][-1], None))
    plan = s["plan"]
    if plan:
        start = [t["start_error_cm"] for t in plan.get("trials", [])]
        if start:
            rows.append(("plan", "goal distance at the start", "mean_final_error_cm", sum(start) / len(start), None))
        for c in plan.get("compare", []):
            name = MODEL_NAMES[c["model"]]
            rows.append(("plan", name, "success_rate", c["success_rate"], None))
            rows.append(("plan", name, "mean_final_error_cm", c["mean_final_error_cm"], None))
        if plan.get("baseline_random"):
            rows.append(("plan", "random pushes", "success_rate", plan["baseline_random"]["success_rate"], None))
            rows.append(("plan", "random pushes", "mean_final_error_cm",
                         plan["baseline_random"]["mean_final_error_cm"], None))
    times = {name: _seconds(folder, name) for name, _ in STAGES}
    return {"folder": str(folder), "stages": s, "times": times, "rows": rows, "budgets": budgets(s),
            "total_s": round(sum(t for t in times.values() if t), 1)}


def budgets(s: dict) -> str | None:
    """One line on what each trained model got: where the budgets differ, a gap in the table is not the method's
    alone."""
    got = [(label, s.get(stage)) for label, stage in (
        ("SlotTransport", "train-transport"), ("Slot Attention", "train-slot-attention"), ("SlotGNN", "train-gnn"),
        ("SlotMLP", "train-mlp"))]
    got = [(label, r) for label, r in got if r]
    if not got:
        return None
    parts = ", ".join(f"{label} {r.get('steps')} steps in {r.get('seconds', 0):.0f} s" for label, r in got)
    seconds = {round(r.get("seconds", 0)) for _, r in got}
    if len(seconds) == 1:
        return f"Budgets: {parts}."
    return (f"Budgets: {parts}. They differ, so a gap between SlotTransport and Slot Attention, or between SlotGNN "
            "and SlotMLP, is not the method's alone: at equal budgets (30 minutes each) see docs/results.md, where "
            "`--no-transport` has not been beaten by the transport in any setting measured.")


def fmt(metric: str, v) -> str:
    if v is None:
        return "—"
    if metric in ("mse", "lpips", "mse_1step", "rollout_mse@H"):
        return f"{100 * v:.2f}"
    if metric.startswith("miou") or metric == "success_rate":
        return f"{100 * v:.1f}"
    return f"{v:.2f}"


UNITS = {"mse": "MSE x1e-2", "lpips": "LPIPS x1e-2", "miou": "mIoU %", "miou_consistent": "consistent mIoU %",
         "mse_1step": "1-step MSE x1e-2", "miou_1step": "1-step mIoU %", "miou_1step_consistent": "1-step consistent %",
         "rollout_mse@H": "rollout MSE at H x1e-2", "success_rate": "success %", "mean_final_error_cm": "final error cm"}


def _pictures(folder: Path, g: dict) -> list[str]:
    out = []

    def pic(rel: str, caption: str):
        if (folder / rel).exists():
            out.extend([f"**{caption}**", "", f"![{caption}]({rel})", ""])

    pic("eval-transport.png", "SlotTransport on held-out scenes: input, reconstruction, slot masks, ground truth, "
                              "each slot's reconstruction")
    pic("eval-slot-attention.png", "Slot Attention baseline, same layout")
    pic("rollout-error.png", "Rollout error against horizon (held-out episodes)")
    pic("rollout/strip.png", "One rollout: ground truth (top), SlotGNN prediction with the pushes, predicted slot masks")
    for p in sorted((folder / "plan").glob("trial_*.png"))[:6]:
        pic(str(p.relative_to(folder)), f"Planning {p.stem.replace('_', ' ')}: goal, then the frames the robot saw "
                                        f"with its push (top) and the predicted next frame (bottom)")
    return out


def write_markdown(g: dict, path: Path) -> Path:
    from slotctl.precision import cpu_summary

    folder = Path(g["folder"])
    s, t = g["stages"], g["times"]
    lines = ["# slotctl demo report", "",
             f"Generated {datetime.now(timezone.utc).strftime('%Y-%m-%d %H:%M UTC')} on {platform.node()} "
             f"({os.cpu_count()} CPUs, {cpu_summary()}).", ""]
    tr = s.get("train-transport") or {}
    col = s.get("collect-train") or {}
    if col:
        lines += [f"Data: {col.get('episodes')} training episodes x {col.get('config', {}).get('steps', '?')} pushes "
                  f"(seed 0), evaluated on held-out episodes from another seed.", ""]
    if tr:
        lines += [f"SlotTransport: {tr.get('steps')} steps in {tr.get('seconds', 0):.0f} s "
                  f"({tr.get('img_per_s')} img/s, {tr.get('device')}, {tr.get('precision')}).", ""]
    lines += ["## Measured beside the paper", "",
              "The paper trains at larger scale (about 750 episodes, long GPU training); this run is the demo's "
              "budget on the machine above, so the gap is expected. Numbers are measured, none are copied.", "",
              "| table | method | metric | this run | paper |", "|---|---|---|---|---|"]
    for table, method, metric, ours, paper in g["rows"]:
        lines.append(f"| {table} | {method} | {UNITS[metric]} | {fmt(metric, ours)} | {fmt(metric, paper)} |")
    if g.get("budgets"):
        lines += ["", g["budgets"]]
    lines += ["", "## Stages", "", "| stage | seconds |", "|---|---|"]
    for name, label in STAGES:
        lines.append(f"| {label} | {'—' if t[name] is None else f'{t[name]:.0f}'} |")
    lines += [f"| **total** | **{g['total_s']:.0f}** |", "", "## Pictures", ""] + _pictures(folder, g)
    path.write_text("\n".join(lines) + "\n")
    return path
