"""Shared fixtures: small real collections through the real CLI."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")
SMALL = ["--episodes", "2", "--steps", "3", "--size", "64"]


def slotctl(*args: str, check: bool = True, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run the real command line in a subprocess; returns the completed process (stdout, stderr, returncode)."""
    proc = subprocess.run([sys.executable, "-m", "slotctl", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"slotctl {' '.join(map(str, args))} exited {proc.returncode}:\n{proc.stderr}")
    return proc


def slotctl_json(*args: str) -> dict:
    proc = slotctl(*args, "--json")
    lines = [ln for ln in proc.stdout.splitlines() if ln.strip()]
    assert len(lines) == 1, f"--json must print exactly one line on stdout, got {proc.stdout!r}"
    return json.loads(lines[0])


@pytest.fixture(scope="session")
def small_dataset(tmp_path_factory) -> tuple[Path, dict]:
    """2 episodes x 3 pushes at 64x64 on the default scene, collected by `slotctl collect` with one worker."""
    out = tmp_path_factory.mktemp("data") / "small.h5"
    return out, slotctl_json("collect", "--out", out, *SMALL)
