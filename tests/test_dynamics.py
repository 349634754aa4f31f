"""SlotGNN/SlotMLP: equivariance, action conditioning, training through the CLI, slot cache, rollout, evaluate."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import SMALL, in_process, sigterm_once_logging, slotctl, slotctl_json
from slotctl import checkpoint
from slotctl.models.config import DynamicsConfig
from slotctl.models.dynamics import SlotGNN, SlotMLP, build
from slotctl.train.config import DynamicsRun


def _inputs(b=3, k=5, d=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return torch.randn(b, k, d, generator=g), torch.rand(b, 4, generator=g)


def _untrained(net):
    """Random weights in the zero-initialised output layers too, so the checks below are not about the identity."""
    with torch.no_grad():
        for p in net.parameters():
            if not p.any():
                p.normal_(0, 0.1)
    return net


GATED = dict(gate=True, frame_dim=4)


PUSH_FRAME = dict(push_frame=True)
SUBSTEPS = dict(substeps=3)


@pytest.mark.parametrize("rounds,action_frame,gate", [(1, False, {}), (2, False, {}), (1, True, {}), (1, True, GATED),
                                                      (1, True, PUSH_FRAME), (1, True, SUBSTEPS)])
def test_slotgnn_is_permutation_equivariant(rounds, action_frame, gate):
    torch.manual_seed(0)
    net = _untrained(SlotGNN(DynamicsConfig(num_slots=5, slot_dim=16, hidden=32, rounds=rounds,
                                            action_frame=action_frame, **gate)))
    z, a = _inputs()
    perm = torch.tensor([3, 0, 4, 1, 2])
    out, out_perm = net(z, a), net(z[:, perm], a)
    assert out.shape == z.shape and not torch.allclose(out, z, atol=1e-3)
    assert torch.allclose(out[:, perm], out_perm, atol=1e-5)


def test_substeps_apply_the_push_piece_by_piece_along_its_path():
    """--substeps 2: one graph step on the push's first half, then one on its second half, from where the first
    left the slots; the same weights at substeps 1 are a single step on the whole push."""
    torch.manual_seed(0)
    net = _untrained(SlotGNN(DynamicsConfig(num_slots=4, slot_dim=12, hidden=16, action_frame=True, substeps=2)))
    z, a = _inputs(k=4, d=12)
    mid = (a[:, :2] + a[:, 2:]) / 2
    want = net.step(net.step(z, torch.cat([a[:, :2], mid], -1)), torch.cat([mid, a[:, 2:]], -1))
    assert torch.allclose(net(z, a), want, atol=1e-6)
    assert not torch.allclose(net(z, a), net.step(z, a), atol=1e-4)
    with pytest.raises(ValueError, match="--substeps"):
        DynamicsConfig(num_slots=4, slot_dim=12, model="mlp", substeps=2).validate()


@pytest.mark.parametrize("model,rounds", [("gnn", 1), ("gnn", 2), ("mlp", 1)])
def test_slots_off_stay_as_they_are_and_do_not_reach_the_slots_in_use(model, rounds):
    """--slots gate: what SlotGNN (and SlotMLP) predict for the slots in use does not depend on the values held in
    the slots that are off, and those pass through the push unchanged; every slot in use is the plain model's."""
    torch.manual_seed(0)
    net = _untrained(build(DynamicsConfig(num_slots=5, slot_dim=16, hidden=32, rounds=rounds, model=model,
                                          action_frame=model == "gnn", substeps=2 if model == "gnn" else 1)))
    z, a = _inputs()
    active = torch.tensor([[True, False, True, True, False]]).expand(len(z), -1)
    other = z.clone()
    other[:, [1, 4]] = torch.randn_like(z[:, [1, 4]]) * 3  # the slots off hold something else
    out, out_other = net(z, a, active), net(other, a, active)
    assert torch.allclose(out[:, active[0]], out_other[:, active[0]], atol=1e-5)
    assert torch.equal(out[:, ~active[0]], z[:, ~active[0]]) and not torch.allclose(out, z, atol=1e-3)
    everyone = torch.ones_like(active)
    assert torch.allclose(net(z, a, everyone), net(z, a), atol=1e-5)


def test_slotmlp_shapes_and_is_not_equivariant():
    torch.manual_seed(0)
    net = _untrained(SlotMLP(DynamicsConfig(num_slots=5, slot_dim=16, hidden=32, model="mlp")))
    z, a = _inputs()
    perm = torch.tensor([3, 0, 4, 1, 2])
    assert net(z, a).shape == z.shape
    assert not torch.allclose(net(z, a)[:, perm], net(z[:, perm], a), atol=1e-4)


@pytest.mark.parametrize("model", ["gnn", "mlp"])
def test_the_action_changes_the_prediction(model):
    torch.manual_seed(0)
    net = _untrained(build(DynamicsConfig(num_slots=4, slot_dim=16, hidden=32, model=model)))
    z, a = _inputs(k=4)
    assert not torch.allclose(net(z, a), net(z, 1 - a), atol=1e-4)


@pytest.mark.parametrize("model", ["gnn", "mlp"])
def test_loss_falls_on_a_known_push_dynamics(model):
    """Each slot moves along a push-dependent direction, by an amount its own content sets: both models learn it."""
    torch.manual_seed(0)
    net = build(DynamicsConfig(num_slots=4, slot_dim=8, hidden=64, model=model))
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    w = torch.randn(4, 8)
    losses = []
    for step in range(300):
        z, a = _inputs(b=64, k=4, d=8, seed=step)
        target = z + torch.tanh(z[..., :1]) * ((a * 2 - 1) @ w).unsqueeze(1)
        loss = ((net(z, a) - target) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(loss.item())
    assert np.mean(losses[-20:]) < 0.2 * np.mean(losses[:5]), (losses[:5], losses[-20:])


def test_one_batched_step_for_1000_slot_sets():
    """The planner's load runs as one batched call (speed is measured in benchmarks/dynamics.py, not here)."""
    net = build(DynamicsConfig(num_slots=5, slot_dim=64))
    z, a = _inputs(b=1000, d=64)
    with torch.no_grad():
        assert net(z, a).shape == (1000, 5, 64)


def test_training_reduces_the_loss_and_uses_the_cache(dyn, trained):
    root, cache, gnn, mlp = dyn
    for key in ("steps", "seconds", "img_per_s", "final_loss", "checkpoint"):
        assert key in gnn
    assert gnn["slot_cache"]["hit"] is False and mlp["slot_cache"]["hit"] is True  # built once, then reused
    assert gnn["slot_cache"]["path"] == mlp["slot_cache"]["path"]
    rows = [json.loads(x) for x in (root / "gnn" / "metrics.jsonl").read_text().splitlines()]
    assert all(np.isfinite([r["loss"] for r in rows if "loss" in r]))
    assert any("eval_mse_1step" in r for r in rows)
    ck = checkpoint.load(root / "gnn", kind="dynamics")
    assert ck.meta["parent"]["fingerprint"] == checkpoint.load(trained[0]).fingerprint
    assert ck.meta["model"]["model"] == "gnn" and ck.meta["loss"]["rollout_steps"] == DynamicsRun.rollout_steps
    assert slotctl_json("info", root / "mlp")["kind"] == "dynamics"


@torch.no_grad()
def test_trained_model_beats_no_change_on_its_training_tuples(dyn, small_dataset):
    """The objective L_slot + L_rec over every training tuple, trained model against z^{t+1} = z^t (its start)."""
    from slotctl import episodes
    from slotctl.data import to_float
    from slotctl.loaders import load_world

    world, _ = load_world(dyn[0] / "gnn")
    ds = episodes.Dataset.open(small_dataset[0])
    table = np.load(dyn[2]["slot_cache"]["path"])
    objective = {"trained": 0.0, "no change": 0.0}
    for i, e in enumerate(ds.split("all")):
        if e.split != "train":
            continue
        n = ds.length(e)
        z = torch.from_numpy(table["slots"][table["lengths"][:i].sum():][: n + 1])
        a = torch.from_numpy(ds.read(e, "actions")).float()
        nxt = to_float(torch.from_numpy(ds.read(e, "images")[1:]), "cpu")
        for name, pred in (("trained", world.dynamics(z[:-1], a)), ("no change", z[:-1])):
            recon = world.decode(pred)["recon"]
            objective[name] += float(((pred - z[1:]) ** 2).mean() + ((recon - nxt) ** 2).mean())
    assert objective["trained"] < objective["no change"], objective


def test_slot_cache_is_invalidated_when_its_inputs_change(trained, small_dataset, dyn, tmp_path):
    _, cache, _, _ = dyn
    data = tmp_path / "grown.h5"
    data.write_bytes(small_dataset[0].read_bytes())
    common = ["--steps", "2", "--batch", "4", "--cache-dir", cache]
    same = slotctl_json("train-gnn", data, "--transport", trained[0], "--out", tmp_path / "a", *common)
    assert same["slot_cache"]["hit"] is True  # same content under another name: same fingerprint
    slotctl("collect", "--out", data, *SMALL[:1], "3", *SMALL[2:], "--resume")  # one more episode
    grown = slotctl_json("train-gnn", data, "--transport", trained[0], "--out", tmp_path / "b", *common)
    assert grown["slot_cache"]["hit"] is False and grown["slot_cache"]["path"] != same["slot_cache"]["path"]
    ck = checkpoint.load(trained[0], kind="transport")  # the same weights read another way (--slots auto's rule)
    checkpoint.save(tmp_path / "read", "transport", ck.meta["step"], {**ck.meta, "model": {**ck.meta["model"],
                    "in_use_tau": 0.5}}, ck.model, ck.state)
    read = slotctl_json("train-gnn", data, "--transport", tmp_path / "read", "--out", tmp_path / "r", *common)
    assert read["slot_cache"]["hit"] is False and read["slot_cache"]["path"] != grown["slot_cache"]["path"]
    t2 = tmp_path / "transport2"
    slotctl("train-transport", small_dataset[0], "--out", t2, "--steps", "2", "--batch", "2")
    other = slotctl_json("train-gnn", data, "--transport", t2, "--out", tmp_path / "c", *common)
    assert other["slot_cache"]["hit"] is False and other["slot_cache"]["path"] != grown["slot_cache"]["path"]
    bad = slotctl("train-gnn", data, "--transport", t2, "--out", tmp_path / "b", "--resume", *common, check=False)
    assert bad.returncode == 2 and "trained on transport" in bad.stderr and len(bad.stderr.strip().splitlines()) == 1
    changed = in_process("train-gnn", data, "--transport", trained[0], "--out", tmp_path / "b", "--resume", *common,
                         "--image-weight", "0.5")
    assert changed.returncode == 2 and "--image-weight" in changed.stderr
    changed = in_process("train-gnn", data, "--transport", trained[0], "--out", tmp_path / "b", "--resume", *common,
                         "--frame-weight", "5")
    assert changed.returncode == 2 and "--frame-weight" in changed.stderr


def test_evaluate_compares_dynamics_checkpoints(dyn, small_dataset, tmp_path):
    root = dyn[0]
    out = slotctl_json("evaluate", root / "gnn", small_dataset[0], "--split", "all", "--compare", root / "mlp",
                       "--out", tmp_path / "plot.png")
    for key in ("kind", "model", "mse_1step", "miou_1step", "miou_1step_consistent", "rollout_mse"):
        assert key in out
    assert out["kind"] == "dynamics" and out["model"] == "gnn" and out["n_tuples"] == 6
    assert len(out["rollout_mse"]) == 3 and all(0 < v < 1 for v in out["rollout_mse"])  # H = episode length
    assert [c["model"] for c in out["compare"]] == ["gnn", "mlp"]
    assert (tmp_path / "plot.png").stat().st_size > 0
    for ref in ("no_change", "ceiling"):  # the reference rows, in --json too
        assert set(out[ref]) == {"mse_1step", "miou_1step"} and 0 < out[ref]["mse_1step"] < 1
    assert sum(v["n"] for v in out["by_push"].values()) == out["n_tuples"]


def test_rollout_from_an_episode_and_from_files(dyn, small_dataset, tmp_path):
    root = dyn[0]
    ep = slotctl_json("rollout", root / "gnn", "--data", small_dataset[0], "--episode", "1", "--out", tmp_path / "e")
    assert ep["horizon"] == 3 and len(ep["mse"]) == 3
    for name in ("strip.png", "rollout.gif", "rollout.json", "pred_003.png", "masks_003.png"):
        assert (tmp_path / "e" / name).stat().st_size > 0
    assert json.loads((tmp_path / "e" / "rollout.json").read_text())["mse"] == ep["mse"]
    (tmp_path / "a.json").write_text(json.dumps([[0.3, 0.6, 0.5, 0.6], [0.5, 0.6, 0.5, 0.4]]))
    files = slotctl_json("rollout", root / "gnn", "--image", tmp_path / "e" / "pred_000.png",
                         "--actions", tmp_path / "a.json", "--out", tmp_path / "f")
    assert files["horizon"] == 2 and "mse" not in files and (tmp_path / "f" / "pred_002.png").exists()


def test_bad_rollout_and_training_input_is_refused(dyn, trained, small_dataset, tmp_path):
    root = dyn[0]
    Image.fromarray(np.zeros((32, 32, 3), np.uint8)).save(tmp_path / "small.png")
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(tmp_path / "ok.png")
    (tmp_path / "short.json").write_text("[[0.1, 0.2]]")
    (tmp_path / "range.json").write_text("[[0.1, 0.2, 1.5, 0.3]]")
    (tmp_path / "broken.json").write_text("[[0.1, 0.2")
    (tmp_path / "a.json").write_text("[[0.1, 0.2, 0.3, 0.4]]")
    o = ["--out", tmp_path / "o"]
    cases = [
        ([*o, "rollout", root / "gnn", "--image", tmp_path / "small.png", "--actions", tmp_path / "a.json"], "32x32"),
        ([*o, "rollout", root / "gnn", "--image", tmp_path / "ok.png", "--actions", tmp_path / "short.json"], "4 numbers"),
        ([*o, "rollout", root / "gnn", "--image", tmp_path / "ok.png", "--actions", tmp_path / "range.json"], "[0, 1]"),
        ([*o, "rollout", root / "gnn", "--image", tmp_path / "ok.png", "--actions", tmp_path / "broken.json"], "JSON"),
        ([*o, "rollout", root / "gnn", "--image", tmp_path / "a.json", "--actions", tmp_path / "a.json"], "image"),
        ([*o, "rollout", trained[0], "--data", small_dataset[0]], "needs a dynamics checkpoint"),
        ([*o, "rollout", root / "gnn", "--data", small_dataset[0], "--episode", "7"], "no episode 7"),
        (["train-gnn", small_dataset[0], "--transport", root / "gnn", "--out", tmp_path / "x"], "transport checkpoint"),
        (["train-gnn", small_dataset[0], "--transport", trained[0], "--out", tmp_path / "x", "--model", "rnn"], "gnn or mlp"),
        (["train-gnn", small_dataset[0], "--transport", trained[0], "--out", root / "gnn"], "--resume"),
    ]
    for i, (args, words) in enumerate(cases):
        if args[0] == "--out":  # rollout's --out goes after the command name
            args = [args[2], *args[:2], *args[3:]]
        proc = in_process(*args) if i else slotctl(*args, check=False)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and words in lines[0], (args, proc.stderr)


@pytest.mark.parametrize("rounds,action_frame,gate", [(1, False, {}), (2, False, {}), (2, True, {}), (2, True, GATED),
                                                      (2, True, {**GATED, **PUSH_FRAME})])
def test_fast_slotgnn_equals_the_edge_by_edge_form(rounds, action_frame, gate):
    torch.manual_seed(0)
    net = _untrained(SlotGNN(DynamicsConfig(num_slots=5, slot_dim=16, hidden=32, rounds=rounds,
                                            action_frame=action_frame, **gate)))
    z, a = _inputs()
    assert torch.allclose(net(z, a), net.reference(z, a), atol=1e-5)


def test_a_closed_gate_keeps_a_slot_exactly_itself():
    """Hand-made: f_gate's output set shut (-1e4) for slot 2 by a hook, open (+30) for the others; slot 2 passes
    through the push unchanged, appearance and frame, while the rest move as they do ungated."""
    torch.manual_seed(0)
    net = _untrained(SlotGNN(DynamicsConfig(num_slots=4, slot_dim=16, hidden=32, action_frame=True, **GATED)))
    z, a = _inputs(k=4)
    with torch.no_grad():
        net.f_gate.weight.zero_()
        net.f_gate.bias.fill_(30.0)
        out_open = net(z, a)
        hook = net.f_gate.register_forward_hook(lambda m, i, o: o.index_fill(1, torch.tensor([2]), -1e4))
        out = net(z, a)
        hook.remove()
    assert torch.equal(out[:, 2], z[:, 2])
    assert torch.allclose(out[:, [0, 1, 3]], out_open[:, [0, 1, 3]])
    assert not torch.allclose(out[:, [0, 1, 3]], z[:, [0, 1, 3]], atol=1e-3)


def test_multi_step_rollout_training(dyn, trained, small_dataset, tmp_path):
    out = slotctl_json("train-gnn", small_dataset[0], "--transport", trained[0], "--out", tmp_path / "k3",
                       "--rollout-steps", "3", "--steps", "3", "--batch", "4", "--cache-dir", dyn[1])
    assert out["steps"] == 3 and np.isfinite(out["final_loss"]) and out["slot_cache"]["hit"] is True
    assert checkpoint.load(tmp_path / "k3").meta["loss"]["rollout_steps"] == 3
    bad = slotctl("train-gnn", small_dataset[0], "--transport", trained[0], "--out", tmp_path / "k9",
                  "--rollout-steps", "9", "--cache-dir", dyn[1], check=False)
    assert bad.returncode == 2 and "--rollout-steps" in bad.stderr


def test_the_push_in_each_slots_frame_depends_on_where_the_slot_is():
    """--action-frame: a node sees the push relative to its slot's centre, so moving a slot's frame changes what
    the push does to it (and only the frame: the first 16 - 4 entries carry no position)."""
    torch.manual_seed(0)
    net = _untrained(SlotGNN(DynamicsConfig(num_slots=4, slot_dim=16, hidden=32, action_frame=True)))
    z, a = _inputs(k=4)
    feats = net.push_features(z, a)
    assert feats.shape == (3, 4, 8) and torch.allclose(feats[..., :4], (a * 2 - 1)[:, None].expand(3, 4, 4))
    assert torch.allclose(feats[:, 0, 4:6], (a[:, :2] * 2 - 1) - z[:, 0, -4:-2].flip(-1))
    with pytest.raises(ValueError, match="--action-frame"):
        DynamicsConfig(num_slots=4, slot_dim=16, model="mlp", action_frame=True).validate()


def test_moved_split_on_known_poses():
    """A push moved an object when one moved more than 5 mm in the table plane; lifting (z) does not count."""
    from slotctl.eval.dynamics import moved_objects

    p = np.zeros((4, 2, 3))
    p[1:, 0, 0] = 0.01  # push 0 moves object 0 by 1 cm
    p[2:, 1, 1] = 0.003  # push 1 moves object 1 by 3 mm: under the threshold, the arm alone
    p[3:, 1, 2] = 0.05  # push 2 lifts object 1 straight up: no motion in the table plane
    other = np.zeros((2, 2, 3))
    other[1, 1, :2] = 0.004  # a second episode: 4 mm along each axis, 5.7 mm in the plane
    assert moved_objects([p, other]).tolist() == [True, False, False, True]


@torch.no_grad()
def test_reference_rows_on_hand_made_cases(dyn, small_dataset):
    """A dynamics model that is the identity scores exactly no_change; the ceiling is SlotTransport's own
    reconstruction of I_t+1; the moved / still split covers every tuple."""
    from slotctl import episodes, precision
    from slotctl.data import Frames, to_float
    from slotctl import metrics
    from slotctl.eval.dynamics import displacements, evaluate_one, moved_objects
    from slotctl.loaders import load_world

    precision.use("fp32")
    world, ck = load_world(dyn[0] / "gnn")
    world.dynamics.f_out.weight.zero_()
    world.dynamics.f_out.bias.zero_()  # z^{t+1} = z^t + 0
    ds = episodes.Dataset.open(small_dataset[0])
    frames = Frames(ds, "all", "memory", with_masks=True)
    actions = [ds.read(e, "actions") for e in frames.episodes]
    poses = [ds.read(e, "object_pos") for e in frames.episodes]
    moved = moved_objects(poses)
    r = evaluate_one(world, ck, frames, actions, len(ds.legend), "cpu", 3, displacements(poses), ds.legend)
    assert r["mse_1step"] == r["no_change"]["mse_1step"] and r["miou_1step"] == r["no_change"]["miou_1step"]
    nxt = torch.from_numpy(np.concatenate([o + np.arange(1, k) for o, k in zip(frames.offsets, frames.lengths)]))
    x = to_float(frames.images[nxt], "cpu", channels_last=False)
    own = metrics.mse(world.transport(x)["recon"].float().clamp(0, 1), x).mean()
    assert abs(r["ceiling"]["mse_1step"] - float(own)) < 1e-5
    assert sum(v["n"] for v in r["by_push"].values()) == r["n_tuples"] == len(moved)
    assert r["by_push"].get("moved", {"n": 0})["n"] == int(moved.sum())
    for entity, row in r["slot_error"].items():  # the identity's slot error is no change's, part by part
        assert entity in ds.legend.values() and row["all"]["appearance"] == row["all"]["appearance_no_change"]


def test_frame_weight_weighs_only_the_slot_frames(trained, small_dataset, tmp_path):
    """L_slot with --frame-weight f: the 4 frame entries of z count f times, the appearance entries once."""
    from slotctl.checkpoint import load, model_config
    from slotctl.models.config import TransportConfig
    from slotctl.train.dynamics import DynamicsTask

    tcfg = model_config(TransportConfig, load(trained[0]))
    cfg = DynamicsConfig(num_slots=tcfg.num_slots, slot_dim=tcfg.z_dim)
    z = torch.zeros(2, 2, tcfg.num_slots, tcfg.z_dim)  # (B, 1 + k, K, d): z^t and the true z^{t+1}
    pred = z[:, 1:].clone()
    pred[..., tcfg.slot_dim:] = 1.0  # wrong in the frames only
    losses = {}
    for f in (0.0, 1.0, 3.0):
        task = DynamicsTask(data=small_dataset[0], transport_ckpt=trained[0], model_cfg=cfg, batch=2, seed=0,
                            image_weight=0.0, frame_weight=f, cache_dir=tmp_path)
        losses[f] = float(task.loss(lambda z0, a: pred, (z, torch.zeros(2, 1, 4), None), "cpu")[0])
    assert losses[0.0] == 0.0 and losses[1.0] == pytest.approx(4 / tcfg.z_dim)
    assert losses[3.0] == pytest.approx(3 * losses[1.0])


def test_image_batch_decodes_only_the_first_windows(trained, small_dataset, tmp_path):
    """--image-batch n: L_rec is the image MSE of the first n windows alone; L_slot still covers the whole batch."""
    from slotctl.checkpoint import load, model_config
    from slotctl.data import to_float
    from slotctl.models.config import TransportConfig
    from slotctl.train.dynamics import DynamicsTask

    tcfg = model_config(TransportConfig, load(trained[0]))
    cfg = DynamicsConfig(num_slots=tcfg.num_slots, slot_dim=tcfg.z_dim)
    g = torch.Generator().manual_seed(0)
    z = torch.randn(3, 2, tcfg.num_slots, tcfg.z_dim, generator=g)  # (B, 1 + k, K, d)
    a = torch.rand(3, 1, 4, generator=g)
    img = torch.randint(0, 256, (3, 1, tcfg.image_size, tcfg.image_size, 3), generator=g, dtype=torch.uint8)
    logs = {}
    for n in (0, 1):
        task = DynamicsTask(data=small_dataset[0], transport_ckpt=trained[0], model_cfg=cfg, batch=3, seed=0,
                            image_batch=n, cache_dir=tmp_path)
        with torch.no_grad():
            logs[n] = task.loss(task.model, (z, a, img), "cpu")[1]
            one = task.model.decode(task.model(z[:1, 0], a[:1])[:, 0])["recon"].float()
    assert logs[1]["slot_loss"] == logs[0]["slot_loss"]  # the same zero-initialised model: the same L_slot
    assert logs[1]["image_loss"] == pytest.approx(float(((one - to_float(img[:1, 0], "cpu")) ** 2).mean()), abs=1e-6)
    assert logs[1]["image_loss"] != logs[0]["image_loss"]


def test_slotgnn_gets_the_push_in_each_slots_frame_by_default(dyn):
    """Unless told, SlotGNN's nodes get the push relative to their slot's centre, SlotMLP (one input) does not;
    slots without frames have no centre to take it from."""
    from slotctl.train.config import DynamicsRun

    _, _, gnn, mlp = dyn
    assert gnn["model"]["action_frame"] is True and mlp["model"]["action_frame"] is False
    run = DynamicsRun(data=Path("d.h5"), transport=Path("t"))
    assert run.action_frame_for(slot_frames=True) and not run.action_frame_for(slot_frames=False)
    assert not DynamicsRun(data=Path("d.h5"), transport=Path("t"), action_frame=False).action_frame_for(True)
    # SlotGNN applies a push in DynamicsRun.SUBSTEPS pieces unless told; SlotMLP has no graph step to repeat
    assert gnn["model"]["substeps"] == DynamicsRun.SUBSTEPS == 2 and mlp["model"]["substeps"] == 1
    assert DynamicsRun(data=Path("d.h5"), transport=Path("t"), substeps=1).substeps_for() == 1


def test_sigterm_saves_the_dynamics_step_and_resumes(dyn, trained, small_dataset, tmp_path):
    """train-gnn under a cluster's time limit: SIGTERM saves the step it is at, exit 143, --resume finishes it."""
    run = tmp_path / "gnn"
    args = ["train-gnn", small_dataset[0], "--transport", trained[0], "--out", run, "--steps", "120", "--batch", "8",
            "--ckpt-every", "1000", "--cache-dir", dyn[1]]
    proc = sigterm_once_logging(*args, run=run)
    assert proc.returncode == 143 and "--resume" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert 25 <= checkpoint.load(run).meta["step"] < 120  # stopped soon after step 25's log line
    slotctl(*args, "--resume")
    assert checkpoint.load(run).meta["step"] == 120


def test_translate_moves_every_slot_and_the_push_together():
    """--shift: past the first `keep` windows, every slot's centre and both ends of the push move by one offset per
    window, so the push seen from each slot, and the slots seen from each other, stay as they were."""
    from slotctl.train.dynamics import translate

    d = 8
    torch.manual_seed(0)
    z, a = torch.rand(3, 3, 4, d + 4) * 2 - 1, torch.rand(3, 2, 4)
    z2, a2 = translate(z, a, 0.3, keep=1, d=d)
    assert torch.equal(z2[0], z[0]) and torch.equal(a2[0], a[0])  # decoded against its real images: kept
    assert torch.equal(z2[..., :d], z[..., :d]) and torch.equal(z2[..., d + 2:], z[..., d + 2:])
    moved = (z2 - z)[1:, :, :, d:d + 2]
    assert moved.abs().amax() <= 0.3 and moved.abs().amin() > 0
    assert torch.allclose(moved, moved[:, :1, :1].expand_as(moved))  # one offset per window
    start = lambda z, a: (a * 2 - 1)[:, :, None, :2] - z[:, :-1, :, d:d + 2].flip(-1)  # noqa: E731  [x, y] from p
    end = lambda z, a: (a * 2 - 1)[:, :, None, 2:] - z[:, :-1, :, d:d + 2].flip(-1)  # noqa: E731
    assert torch.allclose(start(z2, a2), start(z, a), atol=1e-6) and torch.allclose(end(z2, a2), end(z, a), atol=1e-6)


def test_the_push_frame_turns_with_the_push():
    """--push-frame: a node's view of the push (both ends' offsets along and across it) is the same for a scene and
    the scene turned a quarter about the slot's centre, and the centre's predicted move turns with the push."""
    net = SlotGNN(DynamicsConfig(num_slots=2, slot_dim=8, hidden=16, action_frame=True, push_frame=True))
    z = torch.zeros(1, 2, 8)
    z[0, 0, -4:-2] = torch.tensor([0.0, 0.0])  # slot 0 at the image's centre, [y, x]
    push = torch.tensor([[0.25, 0.5, 0.75, 0.5]])  # x from -0.5 to +0.5 through the centre, at y = 0
    turned = torch.tensor([[0.5, 0.25, 0.5, 0.75]])  # the same push turned a quarter: y from -0.5 to +0.5
    rel, rel_turned = net.push_features(z, push)[0, 0, 4:], net.push_features(z, turned)[0, 0, 4:]
    assert torch.allclose(rel, torch.tensor([-0.5, 0.0, 0.5, 0.0])) and torch.allclose(rel, rel_turned)
    with torch.no_grad():
        net.f_out.bias[-4:-2] = torch.tensor([0.1, 0.0])  # a move of 0.1 along the push, whatever the node sees
    move = lambda a: (net(z, a) - z)[0, 0, -4:-2]  # noqa: E731  [y, x]
    assert torch.allclose(move(push), torch.tensor([0.0, 0.1])) and torch.allclose(move(turned), torch.tensor([0.1, 0.0]))
    with pytest.raises(ValueError, match="--push-frame needs --action-frame"):
        DynamicsConfig(num_slots=2, slot_dim=8, push_frame=True).validate()
