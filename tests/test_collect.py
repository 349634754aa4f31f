"""slotctl collect and info through the real CLI: schema, determinism, interruption, bad input."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from conftest import SMALL, in_process, slotctl, slotctl_json
from slotctl.episodes import Dataset

ARRAYS = ["images", "actions", "masks", "object_pos", "object_quat", "eef_pos"]


def test_collect_json_and_schema(small_dataset):
    path, summary = small_dataset
    for key in ("path", "episodes", "pushes", "seconds", "pushes_per_s"):
        assert key in summary
    assert summary["episodes"] == 2 and summary["pushes"] == 6 and summary["pushes_per_s"] > 0
    with h5py.File(path, "r") as f:
        assert f.attrs["format"] == "slotctl-episodes" and f.attrs["format_version"] == 1
        for key in ("slotctl_version", "robosuite_version", "mujoco_version", "scene", "camera", "legend", "env_args"):
            assert key in f.attrs, key
        scene = json.loads(f.attrs["scene"])
        assert scene == {"objects": 3, "object_set": "primitives", "camera": "angled", "size": 64, "seed": 0,
                         "directed": 0.8, "steps": 3}
        camera = json.loads(f.attrs["camera"])
        assert np.array(camera["intrinsics"]).shape == (3, 3) and np.array(camera["extrinsics"]).shape == (4, 4)
        assert json.loads(f.attrs["legend"])["0"] == "background" and json.loads(f.attrs["legend"])["1"] == "robot"
        assert sorted(f["data"]) == ["demo_0", "demo_1"]
        keys = sorted(k.decode() for k in f["mask/train"][()]) + sorted(k.decode() for k in f["mask/valid"][()])
        assert sorted(keys) == ["demo_0", "demo_1"]
        g = f["data/demo_0"]
        want = {"images": (np.uint8, (4, 64, 64, 3)), "actions": (np.float32, (3, 4)), "masks": (np.uint8, (4, 64, 64)),
                "object_pos": (np.float32, (4, 3, 3)), "object_quat": (np.float32, (4, 3, 4)),
                "eef_pos": (np.float32, (4, 3))}
        for name, (dtype, shape) in want.items():
            assert g[name].dtype == dtype and g[name].shape == shape, name
            assert g[name].chunks[0] == 1 and g[name].compression == "gzip", name
        assert json.loads(g.attrs["object_names"]) == ["red_box", "green_cylinder", "blue_box"]
        assert "seed" in g.attrs
        acts = g["actions"][()]
        assert acts.min() >= 0 and acts.max() <= 1


def test_info_json_and_check(small_dataset):
    path, _ = small_dataset
    info = slotctl_json("info", path, "--check")
    assert info["kind"] == "dataset" and info["format_version"] == 1
    assert info["episodes"] == 2 and info["frames"] == 8 and info["check"]["ok"] and info["retract"] is False
    human = slotctl("info", path)
    assert "episodes" in human.stderr and "2 of 2" in human.stderr


def test_deterministic_across_workers(small_dataset, tmp_path):
    path, _ = small_dataset
    other = tmp_path / "two_workers.h5"
    slotctl("collect", "--out", other, *SMALL, "--workers", "2")
    a, b = Dataset.open(path), Dataset.open(other)
    assert [e.key for e in a.episodes] == [e.key for e in b.episodes]
    for ea, eb in zip(a.episodes, b.episodes):
        for name in ARRAYS:
            assert np.array_equal(a.read(ea, name), b.read(eb, name)), (ea.key, name)


def test_kill_leaves_valid_file_and_resume_matches(tmp_path):
    args = ["--episodes", "12", "--steps", "3"]
    out = tmp_path / "killed.h5"
    proc = subprocess.Popen([sys.executable, "-m", "slotctl", "collect", "--out", str(out), *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    parts = tmp_path / "killed.h5.parts"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(parts.glob("demo_*.h5")) if parts.exists() else []) < 3:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)  # the index is rewritten after each part: it may lag the parts by one
    proc.wait()
    info = slotctl_json("info", out, "--check")
    assert info["check"]["ok"] and 2 <= info["episodes"] < 12 and not info["complete"]
    with h5py.File(out, "r") as f:  # a plain h5py reader sees the completed episodes too
        assert f["data/demo_0/images"].shape == (4, 64, 64, 3)
    assert slotctl("collect", "--out", out, *args, check=False).returncode == 2  # exists: needs --resume
    slotctl("collect", "--out", out, *args, "--resume")
    ref = tmp_path / "uninterrupted.h5"
    slotctl("collect", "--out", ref, *args)
    a, b = Dataset.open(out), Dataset.open(ref)
    assert len(a.episodes) == 12 and a.meta["complete"]
    assert not parts.exists()
    for ea, eb in zip(a.episodes, b.episodes):
        assert ea.key == eb.key and ea.split == eb.split
        for name in ARRAYS:
            assert np.array_equal(a.read(ea, name), b.read(eb, name)), (ea.key, name)


@pytest.mark.parametrize("workers", [1, 2])
@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
def test_ctrl_c_keeps_completed_episodes(tmp_path, workers, sig, code):
    """Ctrl-C in a terminal, or a cluster's SIGTERM, reaches the whole process group, spawned simulators included:
    the driver stops cleanly once its episode is on disk (no worker prints a traceback), exits 130 or 143, and
    what was finished is kept."""
    out = tmp_path / "interrupted.h5"
    proc = subprocess.Popen([sys.executable, "-m", "slotctl", "collect", "--out", str(out), "--episodes", "12",
                             "--steps", "3", "--workers", str(workers)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    parts = tmp_path / "interrupted.h5.parts"
    deadline = time.time() + 120
    while time.time() < deadline and len(list(parts.glob("demo_*.h5")) if parts.exists() else []) < 1:
        time.sleep(0.05)
    os.killpg(proc.pid, sig)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == code and "--resume" in stderr and "Traceback" not in stderr, stderr
    info = slotctl_json("info", out, "--check")
    assert info["check"]["ok"] and info["episodes"] >= 1
    if sig == signal.SIGTERM:  # and --resume then completes it
        slotctl("collect", "--out", out, "--episodes", "12", "--steps", "3", "--workers", str(workers), "--resume")
        assert slotctl_json("info", out, "--check")["episodes"] == 12


def test_ctrl_c_while_the_simulators_start(tmp_path):
    """Ctrl-C while the spawned simulators are still starting (creating their GL contexts): one clean line, exit
    130, and --resume then collects everything."""
    out = tmp_path / "early.h5"
    args = ["--episodes", "6", "--steps", "2", "--workers", "2"]
    proc = subprocess.Popen([sys.executable, "-m", "slotctl", "collect", "--out", str(out), *args],
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, start_new_session=True)
    parts = tmp_path / "early.h5.parts"
    deadline = time.time() + 120
    while time.time() < deadline and not parts.exists():  # the driver has validated and begun: workers spawn now
        time.sleep(0.02)
    time.sleep(0.3)
    os.killpg(proc.pid, signal.SIGINT)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode in (0, 130) and "Traceback" not in stderr and "Exception ignored" not in stderr, stderr
    slotctl("collect", "--out", out, *args, "--resume")
    assert slotctl_json("info", out, "--check")["episodes"] == 6


def test_resume_grows_a_finished_dataset(tmp_path):
    out = tmp_path / "grow.h5"
    slotctl("collect", "--out", out, "--episodes", "1", "--steps", "2")
    first = Dataset.open(out)
    img0 = first.read(first.episodes[0], "images")
    first.close()
    slotctl("collect", "--out", out, "--episodes", "3", "--steps", "2", "--resume")
    grown = Dataset.open(out)
    assert [e.index for e in grown.episodes] == [0, 1, 2] and grown.meta["complete"]
    assert np.array_equal(grown.read(grown.episodes[0], "images"), img0)


def test_shards_read_as_one_dataset(tmp_path):
    folder = tmp_path / "sharded"
    for i in range(2):
        slotctl("collect", "--out", folder / f"shard_{i}.h5", "--episodes", "3", "--steps", "2", "--shard", f"{i}/2")
    ds = Dataset.open(folder)
    assert [e.index for e in ds.episodes] == [0, 1, 2]
    whole = tmp_path / "whole.h5"
    slotctl("collect", "--out", whole, "--episodes", "3", "--steps", "2")
    ref = Dataset.open(whole)
    for ea, eb in zip(ds.episodes, ref.episodes):
        assert ea.split == eb.split
        assert np.array_equal(ds.read(ea, "images"), ref.read(eb, "images"))
    assert slotctl_json("info", folder)["episodes"] == 3


def test_a_range_of_objects_draws_each_episodes_count_and_records_it(small_dataset, tmp_path):
    """--objects 2-4: each episode holds 2 to 4 of the scene's 4 objects, records which (Dataset.present), and the
    ones left out never appear in its masks; K's default counts the most (the scene's objects stay 4)."""
    out = tmp_path / "range.h5"
    slotctl("collect", "--out", out, "--episodes", 6, "--steps", 2, "--objects", "2-4", "--workers", 2)
    ds = Dataset.open(out)
    assert ds.meta["scene"]["objects"] == 4 and ds.meta["scene"]["min_objects"] == 2
    counts = []
    for ep in ds.episodes:
        present = ds.present(ep)
        counts.append(len(present))
        assert 2 <= len(present) <= 4 and list(present) == sorted(set(present.tolist()))
        seen = set(np.unique(ds.read(ep, "masks")).tolist())
        assert seen & {k + 2 for k in range(4)} <= {k + 2 for k in present}, (present, seen)
        assert {k + 2 for k in present} <= set(np.unique(ds.read(ep, "masks", 0)).tolist())
    assert len(set(counts)) > 1, counts  # the count varies from episode to episode
    assert slotctl_json("info", out)["objects_per_episode"] == [2, 4]
    fixed = Dataset.open(small_dataset[0])  # a fixed count writes no `present`: every object is on the table
    assert all(list(fixed.present(ep)) == [0, 1, 2] for ep in fixed.episodes)


def test_bad_input_exit_2_and_nothing_overwritten(small_dataset, tmp_path):
    path, _ = small_dataset
    before = path.read_bytes()
    blocker = tmp_path / "a_file"
    blocker.write_text("x")
    cases = [
        ["--out", tmp_path / "x.h5", "--episodes", "-1"],
        ["--out", tmp_path / "x.h5", "--steps", "0"],
        ["--out", tmp_path / "x.h5", "--object-set", "furniture"],
        ["--out", tmp_path / "x.h5", "--objects", "9"],
        ["--out", tmp_path / "x.h5", "--objects", "5-2"],  # a range runs backwards
        ["--out", tmp_path / "x.h5", "--objects", "0-3"],
        ["--out", tmp_path / "x.h5", "--objects", "2-9"],
        ["--out", tmp_path / "x.h5", "--objects", "two"],
        ["--out", tmp_path / "x.h5", "--camera", "side"],
        ["--out", tmp_path / "x.h5", "--size", "16"],
        ["--out", tmp_path / "x.h5", "--shard", "3/2"],
        ["--out", tmp_path / "x.h5", "--directed", "1.5"],
        ["--out", blocker / "x.h5"],
        ["--out", path],  # exists, no --resume / --overwrite
        ["--out", path, "--resume", "--seed", "5"],  # resume with other flags
        ["--out", path, "--resume", "--retract"],  # a flag the dataset's scene attribute does not hold
        ["--out", tmp_path / "x.h5", "--episodes", "many"],
    ]
    for i, args in enumerate(cases):
        proc = in_process("collect", *args) if i else slotctl("collect", *args, check=False)
        assert proc.returncode == 2, (args, proc.stderr)
        lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error:"), (args, proc.stderr)
    assert path.read_bytes() == before
    assert not (tmp_path / "x.h5").exists()
