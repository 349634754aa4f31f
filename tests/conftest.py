"""Shared fixtures: small real collections through the real CLI."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch._dynamo  # noqa: F401  torch.optim's first use imports it (and triton), which crashes once EGL is loaded

os.environ.setdefault("MUJOCO_GL", "egl")
SMALL = ["--episodes", "2", "--steps", "3", "--size", "64"]


# commands run here (in_process), without an interpreter start each: a subprocess of them spends most of its time
# importing torch (torch.optim's first use imports torch._dynamo, 3 s); collect's workers and the tests that signal
# a run (sigterm_once_logging, Popen) keep real processes
IN_PROCESS = ("info", "train-transport", "train-gnn", "evaluate", "rollout", "plan")


def slotctl(*args: str, check: bool = True, timeout: float = 600) -> subprocess.CompletedProcess:
    """Run the real command line: IN_PROCESS commands in this process (main(), as `slotctl` runs it), the others in
    a subprocess; returns the completed process (stdout, stderr, returncode)."""
    if args and str(args[0]) in IN_PROCESS:
        proc = in_process(*args)
    else:
        proc = subprocess.run([sys.executable, "-m", "slotctl", *map(str, args)], capture_output=True, text=True,
                              timeout=timeout)
    if check and proc.returncode != 0:
        raise AssertionError(f"slotctl {' '.join(map(str, args))} exited {proc.returncode}:\n{proc.stderr}")
    return proc


def in_process(*args: str) -> subprocess.CompletedProcess:
    """Run the real command line's main() in this process and return what a subprocess would (returncode, stdout,
    stderr): for refusals, which end before any work, and for IN_PROCESS commands, so a loop of them costs no
    interpreter start each. collect's refusals, test_precision's commands and the signalled runs go through real
    subprocesses: the exit code as a shell sees it."""
    from contextlib import redirect_stderr, redirect_stdout

    from slotctl.cli import main

    out, err, argv = io.StringIO(), io.StringIO(), sys.argv
    sys.argv = ["slotctl", *map(str, args)]
    try:
        with redirect_stdout(out), redirect_stderr(err):
            main()
        rc = 0
    except SystemExit as exc:
        rc = exc.code if isinstance(exc.code, int) else int(exc.code is not None)
    finally:
        sys.argv = argv
    return subprocess.CompletedProcess(args, rc, out.getvalue(), err.getvalue())


def sigterm_once_logging(*args, run: Path) -> subprocess.CompletedProcess:
    """Start `slotctl ARGS`, send it SIGTERM once its run directory's log has a loss line (a cluster's time limit
    mid-run), and return the finished process (returncode, stderr)."""
    import signal
    import time

    proc = subprocess.Popen([sys.executable, "-m", "slotctl", *map(str, args)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    log, deadline = run / "metrics.jsonl", time.time() + 300
    while time.time() < deadline and not (log.exists() and '"loss"' in log.read_text()):
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(proc.args, proc.returncode, "", stderr)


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


@pytest.fixture(scope="session")
def trained(small_dataset, tmp_path_factory):
    """A SlotTransport run: 60 real training steps on the small dataset through the CLI (20 without the transport,
    20 fading it in, 20 with it; position in slot attention's keys for 20 steps, fading out over 20: schedules are
    fractions of the run)."""
    run = tmp_path_factory.mktemp("runs") / "transport"
    result = slotctl_json("train-transport", small_dataset[0], "--out", run, "--steps", "60", "--lr", "1e-3",
                          "--warmup", "0.17", "--batch", "8", "--eval-every", "30", "--transport-warmup",
                          "0.333", "--key-fade", "0.333")
    return run, result


@pytest.fixture(scope="session")
def dyn(trained, small_dataset, tmp_path_factory):
    """SlotGNN and SlotMLP trained briefly on the small dataset's cached slots, with their own slot cache."""
    root = tmp_path_factory.mktemp("dyn")
    cache = root / "cache"
    common = ["--transport", trained[0], "--steps", "80", "--batch", "8", "--warmup", "0.06", "--lr", "2e-3",
              "--cache-dir", cache]
    gnn = slotctl_json("train-gnn", small_dataset[0], "--out", root / "gnn", "--eval-every", "40", *common)
    mlp = slotctl_json("train-gnn", small_dataset[0], "--out", root / "mlp", "--model", "mlp", *common)
    return root, cache, gnn, mlp
