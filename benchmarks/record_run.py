"""Save a quality run's figures as one record under results/bench/: the --json outputs a run folder holds.

    python benchmarks/record_run.py FOLDER --name NAME --title "a heading" --what "one line" --command "..."

FOLDER is what benchmarks/transport_quality.sh, benchmarks/dynamics_quality.sh or `make demo` (results/demo) wrote:
one JSON object per stage (`train_*.json`, `eval_*.json`, `plan.json`, or make demo's `<stage>.json`) and, for
make demo, `times/<stage>.s`. Each stage's headline figures are kept (steps, speed, precision, the metrics, the
planning success), and the record gets the machine, the date and the command (benchmarks/emit.py);
benchmarks/render_results.py then shows it in docs/results.md.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from emit import write_record

KEEP = ("steps", "seconds", "img_per_s", "precision", "restarts", "planned_steps", "mse", "miou", "miou_consistent",
        "n_images", "mse_1step", "miou_1step", "miou_1step_consistent", "success_rate", "n_trials",
        "mean_final_error_cm", "mean_start_error_cm", "replan_ms_mean", "episodes", "pushes_per_s", "slots_in_use",
        "slot_count_accuracy", "tau", "against", "area", "short_unseparated", "in_use_area")


def stage_row(name: str, out: dict) -> dict:
    """The headline figures of one stage's --json object."""
    row = {"stage": name, **{k: out[k] for k in KEEP if isinstance(out.get(k), (int, float, str, bool))}}
    if isinstance(out.get("slot_count_error"), dict):  # frames by slots in use minus entities present
        row["slot_count_error"] = out["slot_count_error"]
    if isinstance(out.get("sweep"), list):  # slot_count_loo.py: the count and mIoU at each threshold
        row["sweep"] = [{k: r[k] for k in ("tau", "slot_count_accuracy", "miou_consistent")} for r in out["sweep"]]
    if isinstance(out.get("success_ci95"), list):  # a planning rate's 95 % Wilson interval
        row["success_ci95"] = out["success_ci95"]
    if isinstance(out.get("rollout_mse"), list) and out["rollout_mse"]:
        row["rollout_mse_1"], row["rollout_mse_last"] = out["rollout_mse"][0], out["rollout_mse"][-1]
    for k, v in (out.get("visibility") or {}).items():  # a transport evaluation's split by visibility
        if k.startswith(("iou_", "claim_")):
            row[k] = v
    for ref in ("no_change", "ceiling"):  # a dynamics evaluation's references
        if isinstance(out.get(ref), dict):
            row[f"{ref}_mse_1step"], row[f"{ref}_miou_1step"] = out[ref]["mse_1step"], out[ref]["miou_1step"]
    for ref in ("baseline_random", "oracle"):  # a planning run's references
        base, name = out.get(ref), ref.replace("baseline_", "")
        if isinstance(base, dict):
            row[f"{name}_success_rate"] = base.get("success_rate")
            if base.get("success_ci95"):
                row[f"{name}_success_ci95"] = base["success_ci95"]
            row[f"{name}_final_error_cm"] = base.get("mean_final_error_cm")
    return row


def gather(folder: Path) -> dict:
    """Every stage's headline row, per-entity IoUs of each evaluation, and the stage times if any."""
    runs, entities = [], []
    for path in sorted(folder.glob("*.json")):
        try:
            out = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e}); rerun the stage that wrote it")
        if not isinstance(out, dict):
            continue
        runs.append(stage_row(path.stem, out))
        for c in out.get("compare") or []:
            runs.append(stage_row(f"{path.stem} / {c.get('model', 'compare')}", c))
        for e in out.get("entities") or []:
            entities.append({"stage": path.stem, "entity": e.get("name"), "iou": e.get("iou"),
                             "edge_share": e.get("edge_share"), "iou_hidden": e.get("iou_hidden")})
    if not runs:
        raise ValueError(f"{folder}: no stage JSON files to record")
    record = {"runs": runs}
    if entities:
        record["entities"] = entities
    curve = learning_curve(folder)
    if curve:
        record["curve"] = curve
    times = {p.stem: float(p.read_text().strip()) for p in sorted((folder / "times").glob("*.s"))}
    if times:
        record["stage_seconds"] = {**times, "total": round(sum(times.values()), 1)}
    return record


def learning_curve(folder: Path) -> list[dict]:
    """The held-out checks each run in the folder logged (RUN/metrics.jsonl rows with eval_ figures, as
    train-transport --eval-data writes them): one row per run and check."""
    rows = []
    for log in sorted(folder.glob("*/metrics.jsonl")):
        for line in log.read_text().splitlines():
            r = json.loads(line)
            if "eval_miou_consistent" in r:
                rows.append({"run": log.parent.name, "step": r["step"], "elapsed_s": r.get("elapsed_s"),
                             **{k[5:]: round(v, 6 if k == "eval_mse" else 4) if isinstance(v, float) else v
                                for k, v in r.items() if k.startswith("eval_")}})
    return rows


def plot_curve(curve: list[dict], path: Path) -> None:
    """Consistent mIoU at each held-out check against the step, a line per run."""
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))
    from slotctl.viz import line_plot, save_png

    series, steps = {}, {}
    for r in curve:
        series.setdefault(r["run"], []).append(r["miou_consistent"])
        steps.setdefault(r["run"], []).append(r["step"])
    save_png(path, line_plot(series, xlabel="training step", ylabel="consistent mIoU (held out)", xs=steps))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path)
    ap.add_argument("--name", required=True, help="results/bench/NAME.json")
    ap.add_argument("--title", required=True, help="the record's heading in docs/results.md")
    ap.add_argument("--what", default="", help="one line: what was measured, on which data")
    ap.add_argument("--command", required=True, help="the command that produced the folder")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=NUMBER",
                    help="a figure measured outside the folder, e.g. wall_clock_s=1644 (repeatable)")
    args = ap.parse_args(argv)
    try:
        if not args.folder.is_dir():
            raise ValueError(f"{args.folder}: no such folder")
        record = {"what": args.what, **gather(args.folder)} if args.what else gather(args.folder)
        for item in args.set:
            key, _, value = item.partition("=")
            try:
                record[key] = float(value) if "." in value else int(value)
            except ValueError:
                raise ValueError(f"--set {item!r}: expected KEY=NUMBER")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = write_record(args.name, args.title, record, args.command)
    if record.get("curve"):
        plot_curve(record["curve"], out.with_suffix(".png"))
    print(f"saved {out}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
