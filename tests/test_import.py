"""`slotctl import` of recorded episodes (frame folders, videos) and `--init` fine-tuning, through the real CLI."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest

from conftest import slotctl, slotctl_json
from slotctl import checkpoint, episodes
from slotctl.train.config import (IN_USE_AREA, IN_USE_TAU, MASK_SPARSITY, MERGE_GAIN, SEED_ERROR, SEED_GAIN,
                                  TransportRun)
from slotctl.train.run import slot_count


def _record(ds_path: Path, root: Path, video: bool = False) -> list[tuple[np.ndarray, np.ndarray]]:
    """Write each episode of a collected dataset as a recording (frames or episode.mp4, and actions.csv), the way
    a real robot's would be; returns the (images, actions) written."""
    ds = episodes.Dataset.open(ds_path)
    out = []
    for e in ds.episodes:
        d = root / f"episode_{e.index:03d}"
        d.mkdir(parents=True)
        images, actions = ds.read(e, "images"), ds.read(e, "actions")
        if video:
            w = cv2.VideoWriter(str(d / "episode.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 5, images.shape[2:0:-1])
            for im in images:
                w.write(np.ascontiguousarray(im[:, :, ::-1]))
            w.release()
        else:
            for t, im in enumerate(images):
                cv2.imwrite(str(d / f"frame_{t:04d}.png"), im[:, :, ::-1])
        rows = "".join(",".join(repr(float(x)) for x in a) + "\n" for a in actions)
        (d / "actions.csv").write_text("u0,v0,u1,v1\n" + rows)
        out.append((images, actions))
    ds.close()
    return out


@pytest.fixture(scope="module")
def recorded(small_dataset, tmp_path_factory):
    """The small dataset as a folder of recordings, imported."""
    root = tmp_path_factory.mktemp("rec")
    arrays = _record(small_dataset[0], root / "src")
    result = slotctl_json("import", root / "src", "--out", root / "rec.h5")
    return root, arrays, result


def test_import_folder_round_trips_exactly(recorded):
    root, arrays, result = recorded
    assert result["episodes"] == len(arrays) and result["ground_truth"] is False
    ds = episodes.Dataset.open(root / "rec.h5")
    assert not ds.has_ground_truth and ds.size == arrays[0][0].shape[1]
    for e, (images, actions) in zip(ds.episodes, arrays):
        assert np.array_equal(ds.read(e, "images"), images)
        assert np.array_equal(ds.read(e, "actions"), actions)
    assert {e.split for e in ds.episodes} == {"train", "valid"}  # split as collect splits
    info = slotctl_json("info", root / "rec.h5", "--check")
    assert info["check"]["ok"] and info["ground_truth"] is False
    assert "none (imported" in slotctl("info", root / "rec.h5").stderr


def test_import_without_objects_leaves_the_count_to_the_model(recorded, tmp_path):
    """No --objects: the file says the count is not known and train-transport defaults to --slots auto (8 slots at
    most, those in use read off the reconstruction); a known count keeps the fixed objects + 2, --slots gate takes
    + 3, and a resumed or --init run without --slots keeps its own."""
    root = recorded[0]
    assert episodes.Dataset.open(root / "rec.h5").meta["scene"]["objects"] is None
    slotctl_json("train-transport", root / "rec.h5", "--out", tmp_path / "auto", "--batch", "4", "--steps", "1")
    cfg = checkpoint.load(tmp_path / "auto").meta["model"]
    assert cfg["adaptive"] is False and cfg["in_use_tau"] == IN_USE_TAU and cfg["num_slots"] == 8
    assert cfg["in_use_area"] == IN_USE_AREA  # a slot front-most on more pixels than this is in use too
    assert (cfg["seed_error"], cfg["seed_gain"], cfg["merge_gain"]) == (SEED_ERROR, SEED_GAIN, MERGE_GAIN)  # recount
    assert cfg["mask_sparsity"] == MASK_SPARSITY  # the sparse mask term in training
    run = TransportRun(data=root / "rec.h5")
    assert slot_count(run, 3) == (5, False, 0.0) and slot_count(replace(run, slots="auto"), 3) == (5, False, IN_USE_TAU)
    assert slot_count(replace(run, slots="gate"), 3) == (6, True, 0.0)
    assert slot_count(run, 3, before=cfg) == (8, False, IN_USE_TAU)
    assert slot_count(replace(run, slots=4), None, cfg) == (4, False, 0.0)


def test_import_video_round_trips_within_codec_error(small_dataset, tmp_path):
    arrays = _record(small_dataset[0], tmp_path / "src", video=True)
    slotctl("import", tmp_path / "src", "--out", tmp_path / "vid.h5")
    ds = episodes.Dataset.open(tmp_path / "vid.h5")
    for e, (images, actions) in zip(ds.episodes, arrays):
        got = ds.read(e, "images")
        assert got.shape == images.shape
        assert np.abs(got.astype(float) - images).mean() < 8  # mp4v is lossy; 3-4 levels of 255 here
        assert np.array_equal(ds.read(e, "actions"), actions)


def test_import_resizes_with_a_note(recorded, tmp_path):
    proc = slotctl("import", recorded[0] / "src", "--out", tmp_path / "r32.h5", "--size", "32")
    assert "resized 64x64 -> 32x32 (area interpolation" in proc.stderr
    assert episodes.Dataset.open(tmp_path / "r32.h5").size == 32


def _broken(src: Path, dst: Path, how: str) -> Path:
    """A copy of a recording folder with one defect; returns the file the refusal must name."""
    shutil.copytree(src, dst)
    ep = sorted(p for p in dst.iterdir())[-1]
    if how == "frames":
        last = sorted(ep.glob("frame_*.png"))[-1]
        last.unlink()
        return ep
    if how == "unreadable":
        (ep / "frame_0001.png").write_bytes(b"not a png")
        return ep / "frame_0001.png"
    csv = ep / "actions.csv"
    lines = csv.read_text().splitlines()
    if how == "range":
        lines[1] = "0.5,0.5,1.2,0.5"
    elif how == "header":
        lines[0] = "x0,y0,x1,y1"
    csv.write_text("\n".join(lines) + "\n")
    return csv


@pytest.mark.parametrize("how, says", [("frames", "frames for"), ("unreadable", "unreadable image"),
                                       ("range", "outside [0, 1]"), ("header", "header u0,v0,u1,v1")])
def test_import_refuses_bad_recordings_and_writes_nothing(recorded, tmp_path, how, says):
    named = _broken(recorded[0] / "src", tmp_path / "src", how)
    proc = slotctl("import", tmp_path / "src", "--out", tmp_path / "out.h5", check=False)
    assert proc.returncode == 2, proc.stderr
    line = proc.stderr.strip().splitlines()[-1]  # after the progress bar, the one-line refusal
    assert line.startswith("error: ") and says in line and str(named) in line, proc.stderr
    assert not (tmp_path / "out.h5").exists() and not list(tmp_path.glob(".out.h5*"))


def test_import_refuses_unequal_or_unsquare_frames(recorded, tmp_path):
    shutil.copytree(recorded[0] / "src", tmp_path / "src")
    for f in sorted((tmp_path / "src").iterdir())[-1].glob("frame_*.png"):
        cv2.imwrite(str(f), np.zeros((48, 64, 3), np.uint8))
    proc = slotctl("import", tmp_path / "src", "--out", tmp_path / "out.h5", check=False)
    assert proc.returncode == 2 and "frames are 64x48" in proc.stderr and "--size" in proc.stderr
    proc = slotctl("import", recorded[0] / "src", "--out", recorded[0] / "rec.h5", check=False)
    assert proc.returncode == 2 and "--overwrite" in proc.stderr


def test_no_ground_truth_evaluate_and_sim(recorded, trained, tmp_path):
    """evaluate reports MSE alone on an imported file and says why; --sim refuses a model trained on one."""
    rec = recorded[0] / "rec.h5"
    r = slotctl_json("evaluate", trained[0], rec, "--split", "all")
    assert r["mse"] > 0 and r["miou"] is None and "ground-truth masks" in r["miou_error"]
    gnn = slotctl_json("train-gnn", rec, "--transport", trained[0], "--out", tmp_path / "gnn", "--steps", "5",
                       "--batch", "4", "--cache-dir", tmp_path / "cache")
    d = slotctl_json("evaluate", gnn["run_dir"], rec, "--split", "all")
    assert d["mse_1step"] > 0 and d["miou_1step"] is None and d["by_push"] == {} and "miou_error" in d
    proc = slotctl("plan", gnn["run_dir"], "--sim", "--trials", "1", check=False)
    assert proc.returncode == 2 and "recorded episodes" in proc.stderr
    goal = recorded[1][0][0][-1]
    cv2.imwrite(str(tmp_path / "now.png"), recorded[1][0][0][0][:, :, ::-1])
    cv2.imwrite(str(tmp_path / "goal.png"), goal[:, :, ::-1])
    p = slotctl_json("plan", gnn["run_dir"], "--image", tmp_path / "now.png", "--goal", tmp_path / "goal.png")
    assert len(p["action"]) == 4


def _first_loss(*args, part: str = "loss") -> float:
    """The loss (or one of its parts) of a run's first step: a one-step run logs that step."""
    return slotctl_json(*args, "--steps", "1")["metrics"][part]


def test_init_transport_starts_from_the_weights_and_records_them(small_dataset, trained, tmp_path):
    common = ["train-transport", small_dataset[0], "--batch", "8", "--seed", "3"]
    fresh = _first_loss(*common, "--out", tmp_path / "fresh")
    tuned = _first_loss(*common, "--out", tmp_path / "tuned", "--init", trained[0])
    assert tuned < 0.6 * fresh, (tuned, fresh)
    parent = checkpoint.load(trained[0])
    info = slotctl_json("info", tmp_path / "tuned")
    assert info["init_from"]["fingerprint"] == parent.fingerprint
    assert info["init_from"]["step"] == parent.meta["step"] and info["init_from"]["path"] == str(parent.path)
    # a fine-tune: no warm-up, no fade, the robot cue's target from the first step
    assert info["schedule_steps"] == {"transport_warmup": 0, "key_fade": 0, "cue_delay": 0, "keep_delay": 0,
                                     "sparse_delay": 0}
    assert info["flip"] is True and checkpoint.load(tmp_path / "fresh").meta["flip"] is False  # mirrored pairs
    assert "started from" in slotctl("info", tmp_path / "tuned").stderr
    gated = _first_loss(*common, "--out", tmp_path / "gated", "--slots", "gate", "--init", trained[0])
    assert gated < 0.6 * fresh, (gated, fresh)  # a fixed-K parent gains a keep gate (AdaSlot's recipe), open at first
    cfg = checkpoint.load(tmp_path / "gated").meta["model"]
    assert cfg["adaptive"] and cfg["num_slots"] == parent.meta["model"]["num_slots"]
    _first_loss(*common, "--out", tmp_path / "counted", "--slots", "auto", "--init", trained[0])  # no new weights
    cfg = checkpoint.load(tmp_path / "counted").meta["model"]
    assert cfg["in_use_tau"] == IN_USE_TAU and cfg["num_slots"] == parent.meta["model"]["num_slots"]
    proc = slotctl(*common, "--out", tmp_path / "k3", "--slots", "3", "--init", trained[0], "--steps", "1",
                   check=False)
    assert proc.returncode == 2 and "num_slots" in proc.stderr and "\n" not in proc.stderr.strip()


def test_init_gnn_loads_the_dynamics_and_refuses_another_shape(small_dataset, trained, dyn, tmp_path):
    _, cache, _, _ = dyn
    common = ["train-gnn", small_dataset[0], "--transport", trained[0], "--batch", "8", "--cache-dir", cache]
    slotctl("train-gnn", *common[1:], "--out", tmp_path / "parent", "--steps", "50", "--lr", "3e-3")
    # one step at a negligible learning rate: the tuned run's dynamics are the parent's, a fresh run's are not
    # (on this tiny transport the losses say little: its slots barely change from frame to frame)
    for run, extra in (("fresh", []), ("tuned", ["--init", tmp_path / "parent"])):
        slotctl(*common, "--seed", "3", "--out", tmp_path / run, "--steps", "1", "--lr", "1e-12", *extra)
    weights = {run: {k: v for k, v in checkpoint.load(tmp_path / run).model.items() if k.startswith("dynamics.")}
               for run in ("parent", "fresh", "tuned")}
    gap = lambda a, b: max(float((weights[a][k] - weights[b][k]).abs().max()) for k in weights[a])  # noqa: E731
    assert gap("tuned", "parent") < 1e-6 < gap("fresh", "parent")
    transport = {k: v for k, v in checkpoint.load(tmp_path / "tuned").model.items() if k.startswith("transport.")}
    assert all(v.equal(checkpoint.load(trained[0]).model[k[len("transport."):]]) for k, v in transport.items())
    meta = checkpoint.load(tmp_path / "tuned").meta
    assert meta["init_from"]["fingerprint"] == checkpoint.load(tmp_path / "parent").fingerprint
    assert meta["parent"]["fingerprint"] == checkpoint.load(trained[0]).fingerprint  # its own transport
    for bad, says in ((["--hidden", "64"], "hidden 128"), (["--model", "mlp"], "model gnn")):
        proc = slotctl(*common, "--out", tmp_path / "bad", "--init", tmp_path / "parent", "--steps", "1", *bad,
                       check=False)
        assert proc.returncode == 2 and says in proc.stderr, proc.stderr
    proc = slotctl(*common, "--out", tmp_path / "bad", "--init", trained[0], "--steps", "1", check=False)
    assert proc.returncode == 2 and "needs a dynamics checkpoint" in proc.stderr
    assert not (tmp_path / "bad" / "latest").exists()
    json.dumps(meta)  # the lineage is plain JSON
