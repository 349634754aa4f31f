"""The robot cue: slot 0 and the robot's own silhouette (robot_mask), collected, stored, trained and evaluated, as a
gate (slot 0 confined to it) and as a target (slot 0's mask taught it, then RGB alone)."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import torch

from conftest import slotctl, slotctl_json
from slotctl import checkpoint, episodes
from slotctl.data import Frames, PairBatches
from slotctl.loaders import load_transport
from slotctl.models.config import TransportConfig
from slotctl.models.slot_attention import FLOOR
from slotctl.models.transport import ARM_GROW, RobotCue, SlotTransport
from slotctl.train.config import LR_WARMUP
from slotctl.train.transport import ROBOT_WEIGHT, found_arm_slot, silhouette_loss


def _pair():
    """A pusher (dark square) that moves between two frames and a red object that stays; the pusher's silhouettes."""
    img = torch.full((2, 3, 32, 32), 0.9)
    robot = torch.zeros(2, 32, 32)
    robot[0, 2:12, 4:14] = 1
    robot[1, 18:30, 16:28] = 1
    img[0, :, 2:12, 4:14] = img[1, :, 18:30, 16:28] = 0.2
    img[:, 0, 20:26, 2:8], img[:, 1:, 20:26, 2:8] = 1.0, 0.1
    return img, robot


def test_the_cued_slot_is_confined_to_the_pushers_pixels_wherever_it_moves():
    """Untrained, slot 0 draws nothing off the silhouette in either frame of a pair (the pusher moved) and competes on
    it like any slot; training then gives it the robot (test_train_and_evaluate_with_the_cue)."""
    torch.manual_seed(0)
    k = 4
    model = SlotTransport(TransportConfig(image_size=32, num_slots=k, robot_cue="gate")).eval()
    img, robot = _pair()
    with torch.no_grad():
        one = model(img, robot=robot)["masks"][:, 0, 0]
        pair = model(img[:1], img[1:], robot=robot)["masks"][:, 0, 0]
        plain = model(img)["masks"][:, 0, 0]
    for m in (one, pair):
        assert m[robot == 0].max() < 1e-6 and m[robot > 0].mean() > 0.5 / k
    assert plain[robot == 0].mean() > 0.5 / k  # no silhouette: no cue


def test_a_model_without_the_cue_ignores_the_silhouette():
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig(image_size=32, num_slots=4)).eval()
    img, robot = _pair()
    with torch.no_grad():
        assert torch.equal(model(img, robot=robot)["masks"], model(img)["masks"])
    assert not any("robot_cue" in k for k in model.state_dict())  # old checkpoints load unchanged


def test_collect_stores_the_robots_silhouette(small_dataset):
    ds = episodes.Dataset.open(small_dataset[0])
    assert ds.has("robot_mask") and episodes.check(small_dataset[0]) == []
    ep = ds.split("all")[0]
    sil, masks = ds.read(ep, "robot_mask"), ds.read(ep, "masks")
    assert sil.shape == masks.shape and sil.dtype == np.uint8 and set(np.unique(sil)) <= {0, 1}
    arm = masks == 1
    assert sil.sum() > 0 and (sil.astype(bool) & arm).sum() / (sil.astype(bool) | arm).sum() > 0.9  # drawn, not labelled


def test_pair_batches_carry_the_silhouettes_through_the_flip(small_dataset):
    ds = episodes.Dataset.open(small_dataset[0])
    frames = Frames(ds, "all", "memory", extras=("robot_mask",))
    src, tgt, extra = PairBatches(frames, 6, seed=0, flip=True)[3]
    robot = extra["robot_mask"]
    assert robot.shape == (12, *src.shape[1:3])
    ep, s, t = PairBatches(frames, 6, seed=0, flip=True).indices(3)
    plain_src = frames.get(ep, s)
    for i in range(6):  # the silhouette is mirrored with its image
        mirrored = not torch.equal(src[i], plain_src[i])
        want = frames.get(ep[i:i + 1], s[i:i + 1], "robot_mask")[0]
        assert torch.equal(robot[i], want.flip(1) if mirrored else want)


def test_train_and_evaluate_with_the_cue(small_dataset, tmp_path):
    run = tmp_path / "cue"
    result = slotctl_json("train-transport", small_dataset[0], "--out", run, "--steps", "30", "--batch", "4",
                          "--robot-cue", "gate", "--eval-every", "15")
    assert result["model"]["robot_cue"] == "gate"
    ev = slotctl_json("evaluate", run, small_dataset[0], "--split", "all")
    assert ev["robot_cue"] == "gate" and ev["silhouettes"] is True
    model = load_transport(checkpoint.load(run)).eval()
    ds = episodes.Dataset.open(small_dataset[0])
    ep = ds.split("all")[0]
    img = torch.from_numpy(ds.read(ep, "images", slice(0, 4))).permute(0, 3, 1, 2).float() / 255
    robot = torch.from_numpy(ds.read(ep, "robot_mask", slice(0, 4))).float()
    with torch.no_grad():
        m = model(img, robot=robot)["masks"][:, 0, 0]
    assert m[robot == 0].max() < 1e-6 and m[robot > 0].mean() > 0.5 / model.cfg.num_slots  # the robot's, and all of it
    resumed = slotctl("train-transport", small_dataset[0], "--out", run, "--steps", "30", "--resume",
                      "--robot-cue", "off", check=False)
    assert resumed.returncode == 2 and "--robot-cue" in resumed.stderr
    gnn = slotctl("train-gnn", small_dataset[0], "--transport", run, "--out", tmp_path / "gnn", "--steps", "2",
                  check=False)  # the dynamics and the planner would see slot 0 without its silhouette
    assert gnn.returncode == 2 and "--robot-cue" in gnn.stderr and not (tmp_path / "gnn").exists()


def test_a_file_without_silhouettes_trains_as_before_and_the_cue_is_refused(small_dataset, tmp_path):
    old = tmp_path / "old.h5"
    shutil.copy(small_dataset[0], old)
    with h5py.File(old, "a") as f:
        for key in f["data"]:
            del f["data"][key]["robot_mask"]
    assert episodes.check(old) == [] and not episodes.Dataset.open(old).has("robot_mask")
    refused = slotctl("train-transport", old, "--out", tmp_path / "cue", "--steps", "5", "--robot-cue", "target", check=False)
    assert refused.returncode == 2 and "robot_mask" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1 and not (tmp_path / "cue").exists()
    plain = slotctl_json("train-transport", old, "--out", tmp_path / "plain", "--steps", "5", "--batch", "4")
    assert plain["model"]["robot_cue"] == "off"


def test_a_bad_silhouette_is_reported_by_check(small_dataset, tmp_path):
    bad = tmp_path / "bad.h5"
    shutil.copy(small_dataset[0], bad)
    with h5py.File(bad, "a") as f:
        g = f["data"][sorted(f["data"])[0]]
        a = g["robot_mask"][()]
        del g["robot_mask"]
        g["robot_mask"] = a[:, :-1]  # one row short
    problems = episodes.check(bad)
    assert len(problems) == 1 and "robot_mask" in problems[0], json.dumps(problems)


def _as_recordings(data, out, *flags):
    import subprocess
    import sys

    subprocess.run([sys.executable, "benchmarks/as_recordings.py", str(data), str(out), *flags], check=True,
                   capture_output=True)


def test_import_reads_the_robots_silhouettes_and_refuses_them_in_some_episodes_only(small_dataset, tmp_path):
    _as_recordings(small_dataset[0], tmp_path / "rec")
    result = slotctl_json("import", tmp_path / "rec", "--out", tmp_path / "rec.h5", "--size", "32")
    assert result["robot_mask"] is True
    src, rec = episodes.Dataset.open(small_dataset[0]), episodes.Dataset.open(tmp_path / "rec.h5")
    assert rec.has("robot_mask") and episodes.check(tmp_path / "rec.h5") == []
    got, want = rec.read(rec.episodes[0], "robot_mask"), src.read(src.episodes[0], "robot_mask")
    assert got.shape == (len(want), 32, 32) and np.array_equal(got, want[:, ::2, ::2])  # nearest: every other pixel
    slotctl_json("train-transport", tmp_path / "rec.h5", "--out", tmp_path / "cue", "--steps", "3", "--batch", "2",
                 "--robot-cue", "target")
    for f in sorted(tmp_path.glob("rec/*"))[-1].glob("robot_*.png"):
        f.unlink()
    proc = slotctl("import", tmp_path / "rec", "--out", tmp_path / "mixed.h5", check=False)
    assert proc.returncode == 2 and "give them in every episode or in none" in proc.stderr
    assert not (tmp_path / "mixed.h5").exists()


def test_a_fine_tune_may_take_another_cue_than_its_parents(small_dataset, trained, tmp_path):
    assert checkpoint.load(trained[0]).meta["model"]["robot_cue"] == "target"  # the default on data with silhouettes
    result = slotctl_json("train-transport", small_dataset[0], "--out", tmp_path / "tune", "--steps", "3",
                          "--batch", "2", "--init", trained[0], "--robot-cue", "gate")
    assert result["model"]["robot_cue"] == "gate"


def _moving_pusher(n: int, seed: int):
    """n frames of a dark pusher square at random places beside a red object that stays, and its silhouettes."""
    g = torch.Generator().manual_seed(seed)
    img, robot = torch.full((n, 3, 32, 32), 0.9), torch.zeros(n, 32, 32)
    img[:, 0, 22:28, 2:8], img[:, 1:, 22:28, 2:8] = 1.0, 0.1
    for i, (y, x) in enumerate(torch.randint(0, 20, (n, 2), generator=g).tolist()):
        x = x + 10  # clear of the object
        robot[i, y:y + 10, x:x + 10] = 1
        img[i, :, y:y + 10, x:x + 10] = 0.2
    return img, robot


def test_the_target_teaches_one_slot_the_pusher_and_it_then_follows_it_from_rgb_alone():
    """--robot-cue target: trained with L_rec + ROBOT_WEIGHT L_robot on frames of a moving pusher, one slot's mask
    takes the pusher's pixels in frames it has not seen, at new places, with no silhouette given."""
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig(image_size=32, num_slots=3, robot_cue="target", transport=False))
    assert model.cfg.cue_slot == -1  # no gate and a fixed count: nothing to feed at inference
    img, robot = _moving_pusher(32, seed=0)
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    for step in range(150):
        out = model(img)
        loss = ((out["recon"] - img) ** 2).mean() + ROBOT_WEIGHT * silhouette_loss(out["masks"][:, :, 0], robot)
        opt.zero_grad()
        loss.backward()
        opt.step()
    test, test_robot = _moving_pusher(8, seed=1)
    with torch.no_grad():
        m = model.eval()(test)["masks"][:, :, 0] > 0.5  # (8, K, H, W)
    r = (test_robot > 0)[:, None]
    iou = (m & r).sum((2, 3)) / (m | r).sum((2, 3)).clamp(min=1)  # (8, K)
    assert iou.mean(0).max() > 0.7, iou  # one slot, the same in every frame; untrained: about 1 / K at best
    assert found_arm_slot(model, [(test, test_robot, None)]) == int(iou.mean(0).argmax())  # found without labels


def test_train_with_the_target_then_train_gnn_on_its_slots(small_dataset, tmp_path):
    run = tmp_path / "target"
    result = slotctl_json("train-transport", small_dataset[0], "--out", run, "--steps", "20", "--batch", "4",
                          "--robot-cue", "target", "--eval-every", "10")
    assert result["model"]["robot_cue"] == "target"
    ev = slotctl_json("evaluate", run, small_dataset[0], "--split", "all")
    assert ev["robot_cue"] == "target" and ev["silhouettes"] is False  # evaluated from RGB alone
    assert checkpoint.load(run).meta["model"]["arm_slot"] == -1 == ev["arm_slot"]  # a fixed count needs none
    gnn = slotctl_json("train-gnn", small_dataset[0], "--transport", run, "--out", tmp_path / "gnn", "--steps", "2")
    assert gnn["steps"] == 2


def test_an_auto_run_finds_its_arm_slot_and_an_encode_given_the_silhouette_keeps_it_to_it(small_dataset, tmp_path):
    """--slots auto with the target cue: each checkpoint records the slot the cue taught (arm_slot), a resume takes
    it as found, not set; an encode given the silhouette keeps that slot to r's pixels, in use exactly where r has
    one, and evaluate feeds the file's silhouettes."""
    run = tmp_path / "auto"
    result = slotctl_json("train-transport", small_dataset[0], "--out", run, "--steps", "10", "--batch", "4",
                          "--slots", "auto")
    arm = checkpoint.load(run).meta["model"]["arm_slot"]
    assert 0 <= arm < result["model"]["num_slots"] and result["model"]["arm_slot"] == arm
    assert slotctl_json("train-transport", small_dataset[0], "--out", run, "--steps", "12", "--batch", "4",
                        "--slots", "auto", "--resume")["steps"] == 12
    ev = slotctl_json("evaluate", run, small_dataset[0], "--split", "all")
    assert ev["silhouettes"] is True and ev["arm_slot"] == checkpoint.load(run).meta["model"]["arm_slot"]
    model = load_transport(checkpoint.load(run)).eval()
    arm = model.cfg.arm_slot
    ds = episodes.Dataset.open(small_dataset[0])
    ep = ds.split("all")[0]
    img = torch.from_numpy(ds.read(ep, "images", slice(0, 4))).permute(0, 3, 1, 2).float() / 255
    robot = torch.from_numpy(ds.read(ep, "robot_mask", slice(0, 4))).float()
    robot[1] = 0  # the arm out of view there, as in frame 0 before it enters
    seen = (robot.flatten(1).amax(1) > 0).float()
    with torch.no_grad():
        out = model(img, robot=robot)
    assert seen.tolist() == [0.0, 0.0, 1.0, 1.0] and torch.equal(out["keep"][:, arm], seen)
    assert out["masks"][:, arm, 0][robot == 0].max() < 1e-6


def test_the_arm_slots_attention_takes_the_silhouette_widened_and_its_alpha_the_silhouette_itself():
    """RobotCue on slot 2 with grow: log r on slot 2 alone, in attention of r widened by `grow` pixels (pooled to the
    token grid, about FLOOR where none of it falls), in f_dec's alpha of r itself."""
    r = torch.zeros(1, 16, 16)
    r[0, 6:8, 6:8] = 1
    cue = RobotCue(2, grow=ARM_GROW)
    att = cue.attention(r, 8, 4)[0]  # (K, 64) over an 8 x 8 token grid: token t covers pixels 2t, 2t + 1
    grid = att[2].view(8, 8)
    near = torch.zeros(8, 8, dtype=torch.bool)
    near[2:5, 2:5] = True  # pixels 4-9: the silhouette (6-7) widened by 2
    assert (grid[near] > -2).all() and (grid[~near] < FLOOR + 1).all() and not att[[0, 1, 3]].any()
    alpha = cue.alpha(r, 4)[0, :, 0]  # (K, 16, 16)
    assert torch.equal(alpha[2] > FLOOR + 1, r[0] > 0) and not alpha[[0, 1, 3]].any()
    gate = torch.zeros(8, 8, dtype=torch.bool)
    gate[3, 3] = True  # the gate's, unwidened: the one token of pixels 6-7
    assert torch.equal(RobotCue(0).attention(r, 8, 4)[0, 0].view(8, 8) > FLOOR + 1, gate)


def test_a_bad_cue_mode_is_refused_and_old_checkpoints_read_as_the_gate(small_dataset, tmp_path):
    proc = slotctl("train-transport", small_dataset[0], "--out", tmp_path / "x", "--steps", "2", "--robot-cue",
                   "maybe", check=False)
    assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1 and "off, gate, target" in proc.stderr
    assert not (tmp_path / "x").exists()
    assert TransportConfig(robot_cue=True).robot_cue == "gate" and TransportConfig(robot_cue=False).robot_cue == "off"


def test_the_default_cue_follows_the_data_and_sets_the_warm_up(small_dataset, tmp_path):
    """--robot-cue auto (the default): target where the episodes hold silhouettes, with the cue's shorter learning-rate
    warm-up; the original recipe keeps none; a --warmup given is kept; a fine-tune of a cued parent on data without
    silhouettes trains with the cue off (it has no weights)."""
    def warmup(run):
        return checkpoint.load(run).meta["train"]["warmup"]

    auto = slotctl_json("train-transport", small_dataset[0], "--out", tmp_path / "auto", "--steps", "2", "--batch", "2")
    assert auto["model"]["robot_cue"] == "target" and warmup(tmp_path / "auto") == LR_WARMUP["target"]
    given = slotctl_json("train-transport", small_dataset[0], "--out", tmp_path / "given", "--steps", "2", "--batch",
                         "2", "--warmup", "0.02")
    assert given["model"]["robot_cue"] == "target" and warmup(tmp_path / "given") == 0.02
    original = slotctl_json("train-transport", small_dataset[0], "--out", tmp_path / "orig", "--steps", "2",
                            "--batch", "2", "--recipe", "locatello2020")
    assert original["model"]["robot_cue"] == "off" and warmup(tmp_path / "orig") == LR_WARMUP["off"]
    old = tmp_path / "old.h5"
    shutil.copy(small_dataset[0], old)
    with h5py.File(old, "a") as f:
        for key in f["data"]:
            del f["data"][key]["robot_mask"]
    tune = slotctl_json("train-transport", old, "--out", tmp_path / "tune", "--steps", "2", "--batch", "2",
                        "--init", tmp_path / "auto")
    assert tune["model"]["robot_cue"] == "off"
    refused = slotctl("train-transport", small_dataset[0], "--out", tmp_path / "x", "--steps", "2", "--recipe",
                      "locatello2020", "--robot-cue", "target", check=False)
    assert refused.returncode == 2 and "robot-cue" in refused.stderr and not (tmp_path / "x").exists()
