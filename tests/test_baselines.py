"""Table II's baselines: ForwGNN and KINet learn a known push, KINet's keypoints follow an object, and both run
through train-gnn, evaluate, rollout and plan; bad input is refused with one line."""

from __future__ import annotations

import json
import shutil

import h5py
import numpy as np
import pytest
import torch
from PIL import Image

from conftest import in_process, slotctl, slotctl_json
from slotctl.models.config import ForwGNNConfig, KINetConfig
from slotctl.models.forwgnn import ForwGNN
from slotctl.models.keypoints import KINet, transported
from slotctl.models.slot_attention import centres
from slotctl.train.baselines import forwgnn_loss, keypoint_loss, kinet_loss

S = 32  # synthetic image side
HALF = 3  # the square's half-width in pixels


def _scene(centre: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """A red square at pixel centres (B, 2) [row, col] on a grey table: images (B, 3, S, S), entity masks (B, S, S)
    (0 table, 1 the robot, drawn nowhere, 2 the square)."""
    rows = torch.arange(S)[None, :, None]
    cols = torch.arange(S)[None, None, :]
    inside = ((rows - centre[:, :1, None]).abs() <= HALF) & ((cols - centre[:, 1:, None]).abs() <= HALF)
    img = torch.full((len(centre), 3, S, S), 0.5)
    img[:, 0] = torch.where(inside, 0.9, 0.5)
    img[:, 1:] = torch.where(inside[:, None], 0.1, 0.5)
    return img, (2 * inside).to(torch.uint8)


def _pushes(g: torch.Generator, b: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The known dynamics: the square moves by the push's vector (in pixels, S x (u1 - u0, v1 - v0)) whatever it
    touches. Returns centres before and after (B, 2) [row, col] and pushes (B, 4) (u0, v0, u1, v1)."""
    c0 = 8 + 16 * torch.rand(b, 2, generator=g)
    start = torch.rand(b, 2, generator=g)
    angle = 2 * torch.pi * torch.rand(b, generator=g)
    move = 0.15 * torch.stack([angle.cos(), angle.sin()], dim=1)  # (du, dv), 5 px in a random direction
    start = 0.2 + 0.6 * start  # both ends inside the image
    a = torch.cat([start, start + move], dim=1)
    c1 = c0 + S * move.flip(-1)  # (u, v) is (col, row)
    return c0.round(), c1.round(), a


def _gt(masks: torch.Tensor, centre: torch.Tensor) -> dict:
    b = len(masks)
    pos = torch.zeros(b, 1, 3)
    pos[:, 0, :2] = (centre / S - 0.5) * 0.6  # metres on a 0.6 m table
    return {"masks": masks, "object_pos": pos, "object_quat": torch.tensor([[[1.0, 0, 0, 0]]]).expand(b, 1, 4),
            "eef_pos": torch.zeros(b, 3)}


def test_forwgnn_learns_a_known_push():
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    world = ForwGNN(ForwGNNConfig(image_size=S, num_slots=3, app_dim=8, hidden=32, enc_channels=8, dec_channels=8))
    opt = torch.optim.Adam(world.parameters(), lr=3e-3)
    losses = []
    for _ in range(300):
        c0, c1, a = _pushes(g, 16)
        (i0, m0), (i1, m1) = _scene(c0), _scene(c1)
        img = torch.stack([i0, i1], dim=1)
        gt = {k: torch.stack([u, v], dim=1).flatten(0, 1) for (k, u), v in
              zip(_gt(m0, c0).items(), _gt(m1, c1).values())}
        loss, _ = forwgnn_loss(world, img, gt, a[:, None], image_batch=4)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])
    c0, c1, a = _pushes(torch.Generator().manual_seed(1), 64)
    with torch.no_grad():
        z = world.encode(*_scene(c0)[:1], _gt(_scene(c0)[1], c0))
        moved = world.dynamics(z, a)[:, 2, -4:-2] - z[:, 2, -4:-2]  # the square's node: its frame's centre [y, x]
    true = (c1 - c0) / S * 2  # [row, col] in the (-1, 1) frame
    cos = torch.nn.functional.cosine_similarity(moved, true, dim=-1)
    assert (cos > 0.5).float().mean() > 0.8, cos


@pytest.fixture(scope="module")
def keypoints():
    """KINet's keypoint stage trained on pairs of the moving square: 2 keypoints, 32 x 32."""
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    world = KINet(KINetConfig(image_size=S, num_slots=2, feat_dim=8, channels=16, sigma=0.15, hidden=32))
    opt = torch.optim.Adam(world.parameters(), lr=3e-3)
    for _ in range(300):
        c0, c1, _ = _pushes(g, 16)
        loss, _ = keypoint_loss(world, torch.stack([_scene(c0)[0], _scene(c1)[0]], dim=1))
        opt.zero_grad()
        loss.backward()
        opt.step()
    return world


def test_kinet_keypoints_follow_a_moved_object(keypoints):
    c0 = torch.tensor([[10.0, 10.0], [20.0, 12.0]])
    c1 = c0 + torch.tensor([[8.0, 6.0], [-6.0, 8.0]])
    with torch.no_grad():
        p0, p1 = keypoints.keypoints(_scene(c0)[0]), keypoints.keypoints(_scene(c1)[0])
    moved = (p1 - p0)  # (B, K, 2) [y, x] in (-1, 1)
    true = (c1 - c0) / S * 2
    best = moved.norm(dim=-1).argmax(-1)  # the keypoint on the square moves, the rest stay on the table
    follows = moved[torch.arange(2), best]
    assert torch.allclose(follows, true, atol=0.15), (follows, true)


def test_transport_with_unmoved_keypoints_keeps_the_features():
    coords = centres(8, 8)
    phi = torch.randn(2, 4, 8, 8)
    p = torch.tensor([[[0.1, -0.2], [0.5, 0.5]]]).expand(2, 2, 2)
    out = transported(phi, p, p, coords, 0.2)
    h = torch.exp(-((coords[None, None] - p[:, :, None, None]) ** 2).sum(-1) / (2 * 0.2 ** 2))
    keep = ((1 - h) ** 2).prod(1, keepdim=True)
    assert torch.allclose(out, (keep + h.sum(1, keepdim=True)) * phi, atol=1e-4)  # shift 0: phi scaled, not moved


def test_kinet_learns_a_known_push(keypoints):
    g = torch.Generator().manual_seed(2)
    opt = torch.optim.Adam(keypoints.dynamics_net.parameters(), lr=3e-3)
    losses = []
    for _ in range(150):
        c0, c1, a = _pushes(g, 16)
        loss, _ = kinet_loss(keypoints, torch.stack([_scene(c0)[0], _scene(c1)[0]], dim=1), a[:, None],
                             image_batch=4)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert not any(p.requires_grad for p in keypoints.f_key.parameters())  # perception fixed in this stage
    assert np.mean(losses[-10:]) < 0.5 * np.mean(losses[:10])
    c0, c1, a = _pushes(torch.Generator().manual_seed(3), 64)
    with torch.no_grad():
        z, z1 = keypoints.encode(_scene(c0)[0]), keypoints.encode(_scene(c1)[0])
        pred = keypoints.dynamics(z, a)
    on = (z1[..., -4:-2] - z[..., -4:-2]).norm(dim=-1).argmax(-1)  # the keypoint that follows the square
    idx = torch.arange(64)
    moved, true = pred[idx, on, -4:-2] - z[idx, on, -4:-2], z1[idx, on, -4:-2] - z[idx, on, -4:-2]
    cos = torch.nn.functional.cosine_similarity(moved, true, dim=-1)
    assert (cos > 0.5).float().mean() > 0.8, cos


@pytest.fixture(scope="module")
def baselines(small_dataset, tmp_path_factory):
    """ForwGNN and KINet trained briefly through the CLI on the small collected dataset."""
    root = tmp_path_factory.mktemp("baselines")
    common = ["--steps", "16", "--batch", "4", "--eval-every", "8", "--image-batch", "2"]
    fg = slotctl_json("train-gnn", small_dataset[0], "--model", "forwgnn", "--out", root / "forwgnn", *common)
    kn = slotctl_json("train-gnn", small_dataset[0], "--model", "kinet", "--out", root / "kinet", *common)
    return root, fg, kn


def test_baselines_train_evaluate_and_compare_through_the_cli(baselines, dyn, small_dataset, tmp_path):
    root, fg, kn = baselines
    assert fg["model"]["model"] == "forwgnn" and kn["model"]["model"] == "kinet"
    assert fg["steps"] == kn["steps"] == 16
    assert kn["metrics"]["stage"] == 1 and "keypoint_loss" in kn["metrics"]  # keypoints first, then their dynamics
    info = json.loads(slotctl("info", root / "kinet", "--json").stdout)
    assert info["planned_steps"] == 16
    out = slotctl_json("evaluate", dyn[0] / "gnn", small_dataset[0], "--split", "all", "--compare",
                       root / "forwgnn", "--compare", root / "kinet", "--out", tmp_path / "cmp.png")
    rows = {r["model"]: r for r in out["compare"]}
    assert set(rows) == {"gnn", "forwgnn", "kinet"} and (tmp_path / "cmp.png").exists()
    assert rows["kinet"]["miou_1step"] is None and rows["kinet"]["no_change"]["miou_1step"] is None
    assert 0 <= rows["forwgnn"]["miou_1step"] <= 1  # its nodes' decoded masks against the entities they stand for
    for r in rows.values():
        assert 0 < r["mse_1step"] < 1 and len(r["rollout_mse"]) == r["horizon"]
    table = slotctl("evaluate", root / "kinet", small_dataset[0], "--split", "all", "--out", tmp_path / "k.png")
    assert "KINet" in table.stderr and "n/a" in table.stderr  # the table goes to stderr


def test_baselines_roll_out_and_kinet_plans(baselines, small_dataset, tmp_path):
    root = baselines[0]
    for name in ("forwgnn", "kinet"):
        res = slotctl_json("rollout", root / name, "--data", small_dataset[0], "--out", tmp_path / name)
        assert res["model"] == name and len(res["mse"]) == res["horizon"] == 3
        assert (tmp_path / name / "strip.png").exists()
    frame = np.zeros((64, 64, 3), np.uint8)
    frame[20:30, 20:30] = 200
    Image.fromarray(frame).save(tmp_path / "now.png")
    Image.fromarray(np.roll(frame, 8, axis=1)).save(tmp_path / "goal.png")
    plan = slotctl_json("plan", root / "kinet", "--image", tmp_path / "now.png", "--goal", tmp_path / "goal.png",
                        "--samples", "32", "--out", tmp_path / "plan.png")
    assert len(plan["action"]) == 4 and (tmp_path / "plan.png").exists()


def test_baselines_plan_in_simulation(baselines, tmp_path):
    """ForwGNN plans in simulation, where the scene gives each view's truth; KINet beside it."""
    root = baselines[0]
    out = slotctl_json("plan", root / "forwgnn", "--sim", "--trials", "1", "--max-steps", "1", "--samples", "32",
                       "--iters", "1", "--compare", root / "kinet", "--out", tmp_path / "sim", "--oracle",
                       "--oracle-samples", "2")
    assert [c["model"] for c in out["compare"]] == ["forwgnn", "kinet"]
    assert all(len(c["success_by_budget"]) == 1 for c in out["compare"])
    assert (tmp_path / "sim" / "trial_000_forwgnn.png").exists()


def test_bad_baseline_input_is_refused(baselines, dyn, trained, small_dataset, tmp_path):
    root = baselines[0]
    bare = tmp_path / "bare.h5"
    shutil.copy(small_dataset[0], bare)
    with h5py.File(bare, "a") as f:
        for ep in f["data"].values():
            del ep["object_pos"]
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(tmp_path / "ok.png")
    (tmp_path / "a.json").write_text("[[0.1, 0.2, 0.3, 0.4]]")
    cases = [
        (["train-gnn", bare, "--model", "forwgnn", "--out", tmp_path / "x", "--steps", "2"], "no ground truth"),
        (["evaluate", root / "forwgnn", bare, "--split", "all"], "no ground truth"),
        (["train-gnn", small_dataset[0], "--model", "kinet", "--transport", trained[0], "--out", tmp_path / "y"],
         "--transport is for"),
        (["train-gnn", small_dataset[0], "--out", tmp_path / "z"], "pass --transport"),
        (["evaluate", dyn[0] / "gnn", small_dataset[0], "--compare", trained[0]], "needs a dynamics checkpoint"),
        (["rollout", root / "forwgnn", "--image", tmp_path / "ok.png", "--actions", tmp_path / "a.json", "--out",
          tmp_path / "r"], "ground truth"),
        (["plan", root / "forwgnn", "--image", tmp_path / "ok.png", "--goal", tmp_path / "ok.png"], "ForwGNN"),
    ]
    for i, (args, words) in enumerate(cases):
        proc = in_process(*args) if i else slotctl(*args, check=False)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and words in lines[0], (args, proc.stderr)
