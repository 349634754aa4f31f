"""Rebuild docs/results.md from the benchmarks' records in results/bench/*.json.

    python benchmarks/results.py           # write docs/results.md (make results)
    python benchmarks/results.py --check   # exit 1 if docs/results.md is not what the records give (a test runs it)

Each record is one benchmark's figures with the machine it ran on (CPU model, vector extensions, fast bf16 or not,
threads, commit, date) and the command that measured it (benchmarks/report.py). Scalars become a figure/value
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

# Known records first, in reading order, with a title; any other record follows under its file name.
TITLES = {
    "collect": "Collection speed (`benchmarks/collect.py`)",
    "transport": "SlotTransport throughput (`benchmarks/transport.py`)",
    "dynamics": "One batched dynamics step (`benchmarks/dynamics.py`)",
    "plan-fp32": "One replanning step, fp32 (`benchmarks/plan.py`)",
    "plan-bf16": "One replanning step, bf16 (`benchmarks/plan.py`)",
    "transport-quality-fp32": "SlotTransport quality, 30 minutes in fp32 (`benchmarks/transport_quality.sh`)",
    "table1-household-top-avx2": "Table I's setting: top camera, five household objects, the arm in view; the three "
                                 "`--transport-variant`s, 15 minutes each (AVX2)",
    "finetune-household-avx2-routes": "Fine-tuning on 20 imported household episodes: the routes, one parent, one day "
                                      "(AVX2)",
    "table1-household-top-avx2-30min": "Table I's setting: top camera, five household objects, the arm in view; "
                                       "SlotTransport, `--no-transport` and `--recipe locatello2020`, 30 minutes "
                                       "each (AVX2)",
    "table1-household-top96-avx2-30min": "Table I's setting at 96 x 96: SlotTransport, 30 minutes (AVX2)",
    "default-scene-avx2-30min": "The default scene: SlotTransport, `--no-transport` and `--recipe locatello2020`, "
                                "30 minutes each (AVX2)",
    "finetune-household-avx2-max-gap": "Fine-tuning on 20 imported household episodes: `--max-gap 3` and 19 (AVX2)",
    "demo-fresh-clone-bf16": "`make demo` from a fresh clone, bf16 (stage by stage)",
    "demo": "`make demo` from a fresh clone, both CPU kinds (earlier budgets)",
}

HEADER = """# Results

The benchmarks' current figures, each with the machine it was measured on and the command that measured it.
This file is generated: `make results` (`python benchmarks/results.py`) rebuilds it from `results/bench/*.json`,
which the benchmarks write with `--save` (`make bench`), `benchmarks/record.py` for quality runs. Do not edit it by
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
    return str(v).replace("|", "\\|").replace("\n", " ")


def flatten(obj: dict, prefix: str = "") -> tuple[list[tuple[str, object]], list[tuple[str, list[dict]]]]:
    """(scalar figures as (dotted key, value), tables as (key, rows)) of a record, the machine left out."""
    scalars, tables = [], []
    for k, v in obj.items():
        key = f"{prefix}{k}"
        if k in ("machine", "command", "what") and not prefix:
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
    lines = [f"## {TITLES.get(name, name)}", "", f"`results/bench/{name}.json`. " + machine_line(rec.get("machine"))]
    if rec.get("command"):
        lines[-1] += f" **Command:** `{rec['command']}`"
    if rec.get("what"):
        lines += ["", rec["what"]]
    scalars, tables = flatten(rec)
    if scalars:
        lines += ["", "| figure | value |", "|---|---|"] + [f"| {k} | {cell(v)} |" for k, v in scalars]
    for key, rows in tables:
        lines += ["", f"{key}:", ""] + table(rows)
    return lines + [""]


def render(bench: Path = BENCH) -> str:
    records = {}
    for path in sorted(bench.glob("*.json")):
        try:
            records[path.stem] = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise ValueError(f"{path}: not valid JSON ({e})")
    order = [n for n in TITLES if n in records] + sorted(n for n in records if n not in TITLES)
    lines = [HEADER]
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
