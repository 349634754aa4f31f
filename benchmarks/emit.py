"""Shared output of the benchmark scripts: one JSON line, or aligned `key: value` lines on stderr; with --save, the
same object (with the machine, the date and the command that measured it) under results/bench/, which
benchmarks/render_results.py renders as docs/results.md."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from datetime import datetime, timezone
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def machine() -> dict:
    """What a figure was measured on: the CPU model, its vector extensions, whether it runs bf16 fast (and whether
    SLOTCTL_CPU_BF16 overrode that), the threads torch uses, the commit and the date."""
    import torch

    from slotctl.precision import cpu_bf16_fast, cpu_isa, cpu_model

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                                    capture_output=True, text=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = None, None
    return {"cpu": cpu_model(), "cpu_isa": cpu_isa(), "cpu_bf16_fast": cpu_bf16_fast(),
            "cpu_bf16_env": os.environ.get("SLOTCTL_CPU_BF16"), "threads": torch.get_num_threads(),
            "torch": torch.__version__, "commit": commit, "dirty": dirty,
            "date": datetime.now(timezone.utc).strftime("%Y-%m-%d")}


def write_record(name: str, title: str, record: dict, command: str | None = None) -> Path:
    """Write results/bench/NAME.json: its title (docs/results.md's heading), the record, the machine and the command
    that measured it."""
    out = ROOT / "results" / "bench" / f"{name}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    full = {"title": title, **record, "machine": machine(), "command": command or " ".join(["python", *sys.argv])}
    out.write_text(json.dumps(full, indent=2) + "\n")
    return out


def emit(result: dict, as_json: bool, save: str | None = None, title: str = "") -> None:
    """Print the result; with save (a name), also write results/bench/NAME.json with its title, the machine and
    the command."""
    if save:
        save_path = write_record(save, title or save, result)
        print(f"saved {save_path.relative_to(ROOT)}", file=sys.stderr)
    if as_json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>26}: {v}", file=sys.stderr)
