"""Depth: collect --depth records it, the episode format stores it, import reads depth_NNNN.png, and
train-transport --depth-target learns it as a target beside RGB (the model still encodes RGB alone)."""

from __future__ import annotations

import shutil
import subprocess
import sys

import cv2
import h5py
import numpy as np
import pytest
import torch

from conftest import slotctl, slotctl_json
from slotctl import episodes
from slotctl.metrics import DEPTH_SCALE, depth_mse, depth_target


@pytest.fixture(scope="module")
def depth_data(tmp_path_factory):
    """Table I's scene (top camera, household objects, the arm in view) with depth: 2 episodes x 2 pushes, 64 px."""
    out = tmp_path_factory.mktemp("depth") / "depth.h5"
    slotctl_json("collect", "--out", out, "--episodes", "2", "--steps", "2", "--camera", "top", "--objects", "3",
                 "--object-set", "household", "--depth")
    return out


def test_collect_records_depth_in_millimetres_objects_nearer_than_the_table(depth_data):
    ds = episodes.Dataset.open(depth_data)
    assert ds.has("depth") and episodes.check(depth_data) == []
    assert slotctl_json("info", depth_data)["depth"] is True
    ep = ds.split("all")[0]
    d, masks = ds.read(ep, "depth"), ds.read(ep, "masks")
    assert d.dtype == np.uint16 and d.shape == masks.shape and (d > 0).all()
    table, objects = np.median(d[masks == 0]), np.median(d[masks >= 2])
    assert 300 < table < 5000 and 10 < table - objects < 300  # a top camera: the objects stand up off the table


def test_the_depth_target_is_height_above_the_median_surface():
    d = torch.full((1, 8, 8), 1000, dtype=torch.uint16)
    d[0, :2, :2] = 900  # 10 cm nearer the camera
    d[0, 7, 7] = 0  # no reading
    t, valid = depth_target(d, "cpu")
    assert t[0, 0, 0, 0] == pytest.approx(100 / DEPTH_SCALE) and t[0, 0, 5, 5] == 0 and not valid[0, 0, 7, 7]
    pred = t.clone()
    pred[0, 0, 7, 7] = 5.0  # an error where there is no reading costs nothing
    assert depth_mse(pred, d) == 0 and depth_mse(torch.zeros_like(t), d) > 0


def test_train_with_the_depth_target_and_evaluate_it(depth_data, tmp_path):
    run = tmp_path / "depth"
    result = slotctl_json("train-transport", depth_data, "--out", run, "--steps", "12", "--batch", "4",
                          "--depth-target", "--eval-every", "6")
    assert result["model"]["depth_target"] is True
    logged = [r for r in map(__import__("json").loads, (run / "metrics.jsonl").read_text().splitlines())
              if "depth_mse" in r]
    assert logged and all(np.isfinite(r["depth_mse"]) for r in logged)
    ev = slotctl_json("evaluate", run, depth_data, "--split", "all")
    assert ev["depth_mse"] is not None and 0 <= ev["depth_mse"] < 1 and ev["miou"] is not None
    plain = slotctl_json("train-transport", depth_data, "--out", tmp_path / "plain", "--steps", "3", "--batch", "2")
    assert plain["model"]["depth_target"] is False  # depth in the file changes nothing unless asked
    assert slotctl_json("evaluate", tmp_path / "plain", depth_data, "--split", "all")["depth_mse"] is None


def test_a_file_without_depth_trains_as_before_and_the_target_is_refused(depth_data, tmp_path):
    old = tmp_path / "old.h5"
    shutil.copy(depth_data, old)
    with h5py.File(old, "a") as f:
        for key in f["data"]:
            del f["data"][key]["depth"]
    assert episodes.check(old) == [] and not episodes.Dataset.open(old).has("depth")
    refused = slotctl("train-transport", old, "--out", tmp_path / "d", "--steps", "3", "--depth-target", check=False)
    assert refused.returncode == 2 and "depth" in refused.stderr and "collect it again with --depth" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1 and not (tmp_path / "d").exists()


def test_a_depth_array_of_the_wrong_shape_is_reported_and_refused(depth_data, tmp_path):
    bad = tmp_path / "bad.h5"
    shutil.copy(depth_data, bad)
    with h5py.File(bad, "a") as f:
        for key in f["data"]:  # every episode, so the training split holds one
            g = f["data"][key]
            a = g["depth"][()]
            del g["depth"]
            g["depth"] = a[:, :-1]
    problems = episodes.check(bad)
    assert len(problems) == 2 and all("depth" in p for p in problems)
    info = slotctl("info", bad, "--check", check=False)
    assert info.returncode != 0 and "depth" in info.stdout + info.stderr
    refused = slotctl("train-transport", bad, "--out", tmp_path / "d", "--steps", "3", "--depth-target", check=False)
    assert refused.returncode == 2 and "/depth is" in refused.stderr and "--check" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1 and not (tmp_path / "d").exists()


def test_import_reads_depth_pngs_and_refuses_a_wrong_one(depth_data, tmp_path):
    subprocess.run([sys.executable, "benchmarks/as_recordings.py", str(depth_data), str(tmp_path / "rec")],
                   check=True, capture_output=True)
    result = slotctl_json("import", tmp_path / "rec", "--out", tmp_path / "rec.h5")
    assert result["depth"] is True
    src, rec = episodes.Dataset.open(depth_data), episodes.Dataset.open(tmp_path / "rec.h5")
    assert np.array_equal(rec.read(rec.episodes[0], "depth"), src.read(src.episodes[0], "depth"))
    png = sorted((tmp_path / "rec").glob("*/depth_0001.png"))[0]
    cv2.imwrite(str(png), np.zeros((64, 64), np.uint8))  # 8-bit: not millimetres
    proc = slotctl("import", tmp_path / "rec", "--out", tmp_path / "bad.h5", check=False)
    assert proc.returncode == 2 and "16-bit PNG of millimetres" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad.h5").exists()


def test_an_rgbd_encoder_sees_the_depth():
    from slotctl.models.config import TransportConfig
    from slotctl.models.transport import SlotTransport

    torch.manual_seed(0)
    model = SlotTransport(TransportConfig(image_size=32, num_slots=3, depth_input=True)).eval()
    img = torch.rand(2, 3, 32, 32)
    flat = torch.full((2, 32, 32), 1000, dtype=torch.uint16)
    box = flat.clone()
    box[:, 8:16, 8:16] = 850  # a 15 cm block on the table, invisible in the colours
    with torch.no_grad():
        a, b = model.slots(img, depth=flat), model.slots(img, depth=box)
    assert not torch.allclose(a, b)
    assert model.cfg.encode_needs == ("depth",)
    with pytest.raises(ValueError, match="depth is needed"):
        model.slots(img)


def test_train_evaluate_an_rgbd_encoder_and_the_refusals(depth_data, tmp_path):
    run = tmp_path / "rgbd"
    result = slotctl_json("train-transport", depth_data, "--out", run, "--steps", "6", "--batch", "2",
                          "--depth-input", "--eval-every", "3")
    assert result["model"]["depth_input"] is True and result["model"]["depth_target"] is False
    ev = slotctl_json("evaluate", run, depth_data, "--split", "all")
    assert ev["depth_input"] is True and ev["miou"] is not None and np.isfinite(ev["mse"])
    gnn = slotctl("train-gnn", depth_data, "--transport", run, "--out", tmp_path / "g", "--steps", "2", check=False)
    assert gnn.returncode == 2 and "--depth-input" in gnn.stderr and len(gnn.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "g").exists()
    old = tmp_path / "old.h5"
    shutil.copy(depth_data, old)
    with h5py.File(old, "a") as f:
        for key in f["data"]:
            del f["data"][key]["depth"]
    for cmd in (("train-transport", old, "--out", tmp_path / "d", "--steps", "3", "--depth-input"),
                ("evaluate", run, old)):
        refused = slotctl(*cmd, check=False)
        assert refused.returncode == 2 and "no depth" in refused.stderr, refused.stderr
        assert len(refused.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "d").exists()
