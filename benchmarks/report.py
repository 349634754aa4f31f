"""Shared output of the benchmark scripts: one JSON line, or aligned `key: value` lines on stderr; with --save, the
same object (with the machine and the command that measured it) under results/bench/."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def machine() -> dict:
    """What a figure was measured on: the CPU model, whether it runs bf16 fast, cores torch uses, the commit."""
    import torch

    from slotctl.precision import cpu_bf16_fast, cpu_model

    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=ROOT, capture_output=True, text=True,
                                check=True).stdout.strip()
        dirty = bool(subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=ROOT,
                                    capture_output=True, text=True).stdout.strip())
    except (OSError, subprocess.CalledProcessError):
        commit, dirty = None, None
    return {"cpu": cpu_model(), "cpu_bf16_fast": cpu_bf16_fast(), "threads": torch.get_num_threads(),
            "torch": torch.__version__, "commit": commit, "dirty": dirty}


def emit(result: dict, as_json: bool, save: str | None = None) -> None:
    """Print the result; with save (a name), also write results/bench/NAME.json with the machine and command."""
    if save:
        out = ROOT / "results" / "bench" / f"{save}.json"
        out.parent.mkdir(parents=True, exist_ok=True)
        record = {**result, "machine": machine(), "command": " ".join(["python", *sys.argv])}
        out.write_text(json.dumps(record, indent=2) + "\n")
    if as_json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>26}: {v}", file=sys.stderr)
