"""Rebuild docs/results.md from the benchmarks' records in results/bench/*.json.

    python benchmarks/render_results.py           # write docs/results.md (make results)
    python benchmarks/render_results.py --check   # exit 1 if docs/results.md is not what the records give (a test runs it)

Each record is one benchmark's figures with the machine it ran on (CPU model, vector extensions, fast bf16 or not,
threads, commit, date) and the command that measured it (benchmarks/emit.py). Scalars become a figure/value
table, lists of objects a table each; nothing here computes or edits a figure.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "results" / "bench"
DOC = ROOT / "docs" / "results.md"

# The headline figures docs/results.md opens with: one figure and one setting a row, each read from its record as
# (record, the stage of its `runs` or None for a top-level figure, the key). The README's table quotes these.
HEADLINE = [
    ("SlotTransport consistent mIoU", "default scene, 30 min, seed 0", "default-scene-avx2-30min",
     "eval_transport-s0", "miou_consistent"),
    ("`--no-transport` consistent mIoU", "default scene, 30 min, seed 0", "default-scene-avx2-30min",
     "eval_slot-attention-s0", "miou_consistent"),
    ("`--recipe locatello2020` consistent mIoU", "default scene, 30 min, seed 0", "default-scene-avx2-30min",
     "eval_locatello-s0", "miou_consistent"),
    ("SlotTransport consistent mIoU", "Table I's setting, 30 min, seed 0", "table1-household-top-avx2-30min",
     "eval_transport-s0", "miou_consistent"),
    ("SlotTransport consistent mIoU", "Table I's setting, 30 min, seed 1", "table1-household-top-avx2-30min",
     "eval_transport-s1", "miou_consistent"),
    ("`--no-transport` consistent mIoU", "Table I's setting, 30 min, seed 0", "table1-household-top-avx2-30min",
     "eval_slot-attention-s0", "miou_consistent"),
    ("`--no-transport` consistent mIoU", "Table I's setting, 30 min, seed 1", "table1-household-top-avx2-30min",
     "eval_slot-attention-s1", "miou_consistent"),
    ("`--recipe locatello2020` consistent mIoU", "Table I's setting, 30 min, seed 0",
     "table1-household-top-avx2-30min", "eval_locatello-s0", "miou_consistent"),
    ("`--recipe locatello2020` consistent mIoU", "Table I's setting, 30 min, seed 1",
     "table1-household-top-avx2-30min", "eval_locatello-s1", "miou_consistent"),
    ("SlotGNN 1-step MSE", "Table II, 15 min on 30-min slots", "table2-baselines-avx2", "eval_dynamics / gnn",
     "mse_1step"),
    ("SlotMLP 1-step MSE", "Table II, 15 min on 30-min slots", "table2-baselines-avx2", "eval_dynamics / mlp",
     "mse_1step"),
    ("ForwGNN 1-step MSE", "Table II, 15 min from the frames", "table2-baselines-avx2", "eval_dynamics / forwgnn",
     "mse_1step"),
    ("KINet 1-step MSE", "Table II, 15 min from the frames", "table2-baselines-avx2", "eval_dynamics / kinet",
     "mse_1step"),
    ("the slots' own 1-step MSE (ceiling)", "Table II's slots", "table2-baselines-avx2", "eval_dynamics",
     "ceiling_mse_1step"),
    ("planning success rate", "2-push goals, 20 trials of seed 1000, 10 pushes", "plan-quality-avx2",
     "plan_defaults / gnn", "success_rate"),
    ("planning success rate", "2-push goals, 20 trials of seed 2000, 10 pushes", "plan-quality-avx2",
     "plan_defaults_seed2000 / gnn", "success_rate"),
    ("random pushes' success rate", "the same 20 trials of seed 1000", "plan-quality-avx2", "plan_defaults",
     "random_success_rate"),
    ("fine-tune consistent mIoU", "`--init`, 20 household episodes, 10 min", "finetune-household-avx2-routes",
     "eval_transport_transport-init-flip", "miou_consistent"),
    ("from-scratch consistent mIoU", "20 household episodes, 10 min", "finetune-household-avx2-routes",
     "eval_transport_transport-scratch", "miou_consistent"),
    ("replanning step, ms", "512 samples x horizon 1 x 3 iterations, fp32", "plan-fp32-avx2-defaults", None,
     "replan_ms"),
    ("SlotTransport training, img/s", "batch 16 pairs, fp32", "transport", None, "slottransport_fp32_img_per_s"),
    ("SlotTransport training, img/s", "batch 16 pairs, bf16", "transport", None, "slottransport_bf16_img_per_s"),
    ("collection, pushes/s", "2 workers", "collect", None, "pushes_per_s_2_workers"),
    ("`make demo` seconds, the install included", "fresh clone, today's budgets", "demo-avx2-issue48", None,
     "wall_clock_s"),
    ("`make demo` seconds, the stages", "fresh clone, today's budgets", "demo-avx2-issue48", None,
     "stage_seconds.total"),
    ("`make demo` SlotTransport consistent mIoU", "fresh clone, today's budgets", "demo-avx2-issue48",
     "eval-transport", "miou_consistent"),
    ("`make demo` planning success rate", "fresh clone, today's budgets", "demo-avx2-issue48", "plan / gnn",
     "success_rate"),
    ("`make demo` seconds, the stages", "fresh clone, the earlier budgets (SlotGNN 2 min, 4 trials)",
     "demo-fresh-clone-bf16", None, "stage_seconds.total"),
    ("`make demo` SlotTransport consistent mIoU", "fresh clone, the earlier budgets (6,000 steps or 15 min)",
     "demo-fresh-clone-bf16", "eval-transport", "miou_consistent"),
    ("replanning step, ms", "the older 512 samples x horizon 3 x 4 iterations, bf16", "plan-bf16", None,
     "replan_ms"),
]

HEADER = """# Results

The benchmarks' current figures, each with the machine it was measured on and the command that measured it.
This file is generated: `make results` (`python benchmarks/render_results.py`) rebuilds it from `results/bench/*.json`,
which the benchmarks write with `--save` (`make bench`), `benchmarks/record_run.py` for quality runs. Do not edit it by
hand; a test fails when it is out of date. What was tried and what earlier runs gave: [experiments.md](experiments.md).

CPU kinds: a CPU with fast bf16 (AMX or AVX512-BF16) runs `--precision auto` as bf16; one without (AVX2 only) runs
fp32. Records made with `--precision fp32` or `SLOTCTL_CPU_BF16=0` on a bf16 CPU stand in for the second kind and
say so in their command or machine line.
"""


def machine_line(m: dict | None) -> str:
    if not m:
        return "**Measured on:** not recorded."
    isa = "/".join(m["cpu_isa"]) if m.get("cpu_isa") else "extensions not recorded"
    bf16 = "fast bf16" if m.get("cpu_bf16_fast") else "no fast bf16"
    if m.get("cpu_bf16_env") in ("0", "1"):
        bf16 += f" (SLOTCTL_CPU_BF16={m['cpu_bf16_env']})"
    commit = m.get("commit") or "unknown commit"
    if m.get("dirty"):
        commit += " with uncommitted changes"
    parts = [f"{m.get('cpu', 'unknown CPU')} ({isa}), {bf16}", f"{m.get('threads', '?')} threads",
             f"torch {m.get('torch', '?')}", f"commit {commit}"]
    if m.get("date"):
        parts.append(m["date"])
    return "**Measured on:** " + "; ".join(parts) + "."


def cell(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, list):
        return ", ".join(cell(x) for x in v)
    if isinstance(v, dict):  # e.g. slot_count_error: {"-1": share, "0": share}
        return ", ".join(f"{k}: {cell(x)}" for k, x in v.items())
    return str(v).replace("|", "\\|").replace("\n", " ")


def flatten(obj: dict, prefix: str = "") -> tuple[list[tuple[str, object]], list[tuple[str, list[dict]]]]:
    """(scalar figures as (dotted key, value), tables as (key, rows)) of a record, the machine left out."""
    scalars, tables = [], []
    for k, v in obj.items():
        key = f"{prefix}{k}"
        if k in ("machine", "command", "what", "title") and not prefix:
            continue
        if isinstance(v, dict):
            s, t = flatten(v, key + ".")
            scalars += s
            tables += t
        elif isinstance(v, list) and v and all(isinstance(x, dict) for x in v):
            tables.append((key, v))
        else:
            scalars.append((key, v))
    return scalars, tables


def table(rows: list[dict]) -> list[str]:
    cols = list(dict.fromkeys(k for r in rows for k in r if k != "machine"))
    out = ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    out += ["| " + " | ".join(cell(r.get(c)) for c in cols) + " |" for r in rows]
    return out


def section(name: str, rec: dict) -> list[str]:
    lines = [f"## {rec['title']}", "", f"`results/bench/{name}.json`. " + machine_line(rec.get("machine"))]
    if rec.get("command"):
        lines[-1] += f" **Command:** `{rec['command']}`"
    if rec.get("what"):
        lines += ["", rec["what"]]
    if (BENCH / f"{name}.png").exists():  # a learning curve (benchmarks/record_run.py draws it)
        lines += ["", f"![{rec['title']}](../results/bench/{name}.png)"]
    scalars, tables = flatten(rec)
    if scalars:
        lines += ["", "| figure | value |", "|---|---|"] + [f"| {k} | {cell(v)} |" for k, v in scalars]
    for key, rows in tables:
        lines += ["", f"{key}:", ""] + table(rows)
    return lines + [""]


def figure(rec: dict, stage: str | None, key: str):
    """One figure of a record: `key` (dotted) of its top level, or of the `runs` row of that stage."""
    if stage is not None:
        rows = [r for r in rec.get("runs", []) if r.get("stage") == stage]
        if not rows:
            raise ValueError(f"no run {stage!r}")
        rec = rows[0]
    for part in key.split("."):
        rec = rec[part]
    return rec


def cpu(m: dict | None) -> str:
    """The CPU of a record's machine line, short: model, bf16 or not."""
    if not m:
        return "not recorded"
    return f"{m.get('cpu', '?')}, {'bf16' if m.get('cpu_bf16_fast') else 'no fast bf16'}"


def headline(records: dict) -> list[str]:
    lines = ["## Headline figures", "", "| figure | setting | value | CPU | record |", "|---|---|---|---|---|"]
    for label, setting, name, stage, key in HEADLINE:
        if name not in records:
            raise ValueError(f"the headline figure {label!r} ({setting}) names a record that is missing: {name}")
        try:
            value = figure(records[name], stage, key)
        except (KeyError, ValueError) as e:
            raise ValueError(f"results/bench/{name}.json has no {stage or ''} {key}: {e}")
        lines.append(f"| {label} | {setting} | {cell(value)} | {cpu(records[name].get('machine'))} | "
                     f"[{name}](#{slug(records[name]['title'])}) |")
    return lines + [""]


def slug(heading: str) -> str:
    """GitHub's anchor for a heading."""
    import re

    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def render(bench: Path = BENCH) -> str:
    records = {}
    for path in sorted(bench.glob("*.json")):
        try:
            records[path.stem] = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})")
        if not records[path.stem].get("title"):
            raise ValueError(f"{path}: has no title (benchmarks/emit.py writes one)")
    # newest first, as docs/experiments.md
    order = sorted(records, key=lambda n: ((records[n].get("machine") or {}).get("date") or "", n), reverse=True)
    lines = [HEADER, *headline(records)]
    for name in order:
        lines += section(name, records[name])
    return "\n".join(lines).rstrip() + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if docs/results.md is out of date")
    args = ap.parse_args(argv)
    try:
        text = render()
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if args.check:
        if not DOC.exists() or DOC.read_text() != text:
            print("docs/results.md is out of date with results/bench/: run `make results`", file=sys.stderr)
            return 1
        return 0
    DOC.write_text(text)
    print(f"wrote {DOC.relative_to(ROOT)} from {len(list(BENCH.glob('*.json')))} records", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
