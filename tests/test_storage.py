"""A full disk: one line naming the file and the space it needed, exit 74, what was written before intact, and
--resume completing once space is freed. On a real small filesystem (a tmpfs in a user namespace) where the
machine allows it, and by failing the real write call with ENOSPC everywhere."""

from __future__ import annotations

import errno
import json
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest
import torch

from conftest import slotctl
from slotctl import checkpoint, episodes, storage


def _can_mount() -> bool:
    if not shutil.which("unshare"):
        return False
    probe = subprocess.run(["unshare", "-rm", "sh", "-c", "mount -t tmpfs -o size=64k tmpfs /mnt"],
                           capture_output=True)
    return probe.returncode == 0


small_disk = pytest.mark.skipif(not _can_mount(), reason="no user namespace for a tmpfs here; the ENOSPC tests cover it")


def _on_small_disk(tmp_path, size_kb: int, script: str) -> list[str]:
    """Run a shell script with $D a fresh tmpfs of size_kb (remount it larger with `grow`); its stdout lines."""
    disk = tmp_path / "disk"
    disk.mkdir()
    prelude = (f'D={disk}; S="{sys.executable} -m slotctl"; mount -t tmpfs -o size={size_kb}k tmpfs "$D"; '
               'grow() { mount -o remount,size=64m "$D"; }; ')
    proc = subprocess.run(["unshare", "-rm", "sh", "-c", prelude + script], capture_output=True, text=True,
                          timeout=600, env={**os.environ, "SLOTCTL_CACHE": str(tmp_path / "cache")})
    assert proc.returncode == 0, proc.stderr
    return proc.stdout.splitlines()


@small_disk
def test_collect_on_a_full_disk_keeps_the_finished_episodes_and_resumes(tmp_path):
    args = "--episodes 24 --steps 3"
    out = _on_small_disk(tmp_path, 300, (
        f'$S collect --out "$D/d.h5" {args} 2> "$D/../err.txt"; echo "rc=$?"; '
        '$S info "$D/d.h5" --check --json; grow; '
        f'$S collect --out "$D/d.h5" {args} --resume > /dev/null 2>&1; echo "rc=$?"; '
        '$S info "$D/d.h5" --check --json'))
    text = (tmp_path / "err.txt").read_text()
    errors = [line for line in text.splitlines() if line.startswith("error:")]  # beside the progress bar's last line
    assert out[0] == "rc=74" and len(errors) == 1 and "Traceback" not in text and "Segmentation" not in text, text
    assert "no space left on the disk for" in errors[0] and "needs" in errors[0] and "--resume" in errors[0]
    first = json.loads(out[1])
    assert first["check"]["ok"] and 1 <= first["episodes"] < 24 and not first["complete"]
    assert out[2] == "rc=0"
    last = json.loads(out[3])
    assert last["check"]["ok"] and last["episodes"] == 24 and last["complete"]


@small_disk
def test_a_checkpoint_on_a_full_disk_keeps_the_last_one_and_resumes(small_dataset, tmp_path):
    data, args = small_dataset[0], "--steps 30 --ckpt-every 10 --batch 4 --precision fp32"
    probe = tmp_path / "probe"
    slotctl("train-transport", data, "--out", probe, "--steps", "1", "--batch", "4", "--precision", "fp32")
    size_kb = int(1.5 * (probe / "step_0000001.pt").stat().st_size / 1024) + 64  # one checkpoint fits, two do not
    out = _on_small_disk(tmp_path, size_kb, (
        f'$S train-transport {data} --out "$D/run" {args} 2> "$D/../err.txt"; echo "rc=$?"; cat "$D/run/latest"; '
        f'grow; $S train-transport {data} --out "$D/run" {args} --resume > /dev/null 2>&1; echo "rc=$?"; '
        'cat "$D/run/latest"; ls -a "$D/run"'))
    text = (tmp_path / "err.txt").read_text()
    errors = [line for line in text.splitlines() if line.startswith("error:")]
    assert out[0] == "rc=74" and len(errors) == 1 and "Traceback" not in text, text
    assert "no space left on the disk for" in errors[0] and "step_0000020.pt" in errors[0], errors
    assert out[1] == "step_0000010.pt"  # the previous checkpoint stays the run's latest
    assert out[2] == "rc=0" and out[3] == "step_0000030.pt"
    assert not [name for name in out[4:] if ".tmp-" in name]  # no half-written temporary left behind


def _no_space(*args, **kwargs):
    raise OSError(errno.ENOSPC, "No space left on device")


def test_enospc_at_the_write_leaves_the_previous_checkpoint_loadable(trained, tmp_path, monkeypatch):
    ckpt = checkpoint.load(trained[0])
    run = tmp_path / "run"
    first = checkpoint.save(run, ckpt.kind, 1, {k: v for k, v in ckpt.meta.items() if k not in ("step",)}, ckpt.model,
                            {})
    monkeypatch.setattr(storage.os, "fsync", _no_space)
    with pytest.raises(storage.DiskFull, match="step_0000002.pt: it needs"):
        checkpoint.save(run, ckpt.kind, 2, {}, ckpt.model, {})
    monkeypatch.undo()
    assert checkpoint.resolve(run) == first and checkpoint.load(run).meta["step"] == 1
    assert sorted(p.name for p in run.iterdir()) == ["latest", "step_0000001.pt"]
    assert all(torch.equal(checkpoint.load(run).model[k], ckpt.model[k]) for k in ckpt.model)


def test_enospc_at_the_write_leaves_the_episode_file_valid(small_dataset, tmp_path, monkeypatch):
    path = tmp_path / "d.h5"
    shutil.copy(small_dataset[0], path)
    before = episodes.Dataset.open(path)
    images = before.read(before.episodes[0], "images")
    monkeypatch.setattr(storage.os, "fsync", _no_space)
    with pytest.raises(storage.DiskFull, match="d.h5"):
        episodes.merge(path, before.meta, {i: small_dataset[0] for i in range(2)})
    monkeypatch.undo()
    after = episodes.Dataset.open(path)
    assert len(after.episodes) == len(before.episodes) and np.array_equal(after.read(after.episodes[0], "images"), images)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.h5"]
    assert slotctl("info", path, "--check").returncode == 0
