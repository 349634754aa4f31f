"""`--recipe locatello2020` (the original Slot Attention) and evaluate's split of each entity by visibility."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest
import torch

from conftest import in_process, slotctl, slotctl_json
from slotctl import checkpoint, metrics
from slotctl.models.config import TransportConfig
from slotctl.models.transport import SlotTransport
from slotctl.train.config import RECIPES

MODEL_FIELDS = {f.name for f in fields(TransportConfig)}
LOCATELLO = TransportConfig(**{k: v for k, v in RECIPES["locatello2020"].items() if k in MODEL_FIELDS})


def test_sampled_initial_slots_follow_the_seed():
    """The original recipe draws its initial slots per image: another seed gives other slots, one seed the same."""
    model = SlotTransport(LOCATELLO).eval()
    img = torch.rand(2, 3, 64, 64)
    draws = {}
    for seed in (1, 1, 2):
        torch.manual_seed(seed)
        draws.setdefault(seed, []).append(model.slots(img))
    assert torch.equal(draws[1][0], draws[1][1])
    assert (draws[1][0] - draws[2][0]).abs().max() > 1e-3
    ours = SlotTransport(TransportConfig()).eval()
    torch.manual_seed(1)
    a = ours.slots(img)
    torch.manual_seed(2)
    assert torch.equal(a, ours.slots(img))  # today's learned initial slots do not depend on the seed


def test_transport_refuses_sampled_slots():
    with pytest.raises(ValueError, match="learned initial slots"):
        TransportConfig(sampled_init=True).validate()


def test_visibility_split_on_a_hand_made_sequence():
    """Entity 1 is whole in frames 0 and 3, half hidden in frame 1, gone in frame 2, where its slot keeps 1 pixel."""
    gt = torch.zeros(4, 4, 4, dtype=torch.long)
    gt[0, 0, :4] = gt[3, 0, :4] = 1
    gt[1, 0, :2] = 1
    pred = gt.clone()
    pred[1, 0, 2:] = 1  # where it is hidden its slot covers its whole outline: half of that is wrong
    pred[2, 3, 0] = 1
    episode = np.zeros(4, dtype=np.int64)
    vis = metrics.visibility(gt, episode, 2)
    assert vis[:, 1].tolist() == [metrics.IN_VIEW, metrics.PART_HIDDEN, metrics.OUT_OF_VIEW, metrics.IN_VIEW]
    v = metrics.slot_scores(pred, gt, episode, 2, 2)["visibility"]
    assert v["in_view"]["n"][1] == 2 and v["in_view"]["value"][1] == 1.0
    assert v["hidden"]["n"][1] == 1 and v["hidden"]["value"][1] == pytest.approx(0.5)
    assert v["out_of_view"]["n"][1] == 1 and v["out_of_view"]["value"][1] == pytest.approx(1 / 16)
    assert np.isnan(v["out_of_view"]["value"][0])  # the background is never out of view
    other = metrics.visibility(gt, np.array([0, 0, 1, 1]), 2)  # two episodes: frame 2 is in an episode with frame 3
    assert other[2, 1] == metrics.OUT_OF_VIEW and other[1, 1] == metrics.PART_HIDDEN


def test_locatello_recipe_trains_round_trips_and_evaluates(small_dataset, tmp_path):
    run = tmp_path / "locatello"
    out = slotctl_json("train-transport", small_dataset[0], "--recipe", "locatello2020", "--out", run, "--steps", "4",
                       "--batch", "4")
    assert out["recipe"] == "locatello2020" and out["restarts"] == 0
    ck = checkpoint.load(run)
    cfg = checkpoint.model_config(TransportConfig, ck)
    assert (cfg.transport, cfg.key_position, cfg.slot_frames, cfg.bilevel, cfg.sampled_init) == \
        (False, True, False, False, True)
    assert ck.meta["recipe"] == "locatello2020" and ck.meta["schedules"] == {"transport_warmup": 0.0, "key_fade": 0.0,
                                                                                          "cue_delay": 0.0,
                                                                                          "keep_delay": 0.0,
                                                                                          "sparse_delay": 0.0}
    first = slotctl_json("evaluate", run, small_dataset[0], "--split", "all")
    again = slotctl_json("evaluate", run, small_dataset[0], "--split", "all")
    assert first["mse"] == again["mse"] and first["miou"] == again["miou"]  # evaluate seeds the draws
    assert first["visibility"]["n_in_view"] > 0 and "iou_hidden" in first["entities"][1]
    for bad, says in ((["--slot-frames"], "slot-frames False"), (["--key-fade", "0.1"], "key-fade 0.0"),
                      (["--recipe", "bogus"], "--recipe must be")):
        args = ["train-transport", small_dataset[0], "--out", tmp_path / "bad", "--steps", "1"]
        proc = in_process(*args, *(["--recipe", "locatello2020"] if bad[0] != "--recipe" else []), *bad)
        assert proc.returncode == 2 and says in proc.stderr, proc.stderr


def test_a_refine_variant_checkpoint_still_loads_and_evaluates(small_dataset, tmp_path):
    """--transport-variant is retired (its other values measured worse), but checkpoints trained with `refine` or
    `source-masks` still load: the variant lives in the model config, and a resumed one keeps it."""
    run = tmp_path / "run"
    slotctl_json("train-transport", small_dataset[0], "--out", run, "--steps", "2", "--batch", "4", "--precision",
                 "fp32")
    ck = checkpoint.load(run)
    checkpoint.save(tmp_path / "refine", "transport", ck.meta["step"],
                    {**ck.meta, "model": {**ck.meta["model"], "transport_variant": "refine"}}, ck.model, ck.state)
    out = slotctl_json("evaluate", tmp_path / "refine", small_dataset[0], "--split", "all")
    assert out["mse"] > 0 and 0 <= out["miou"] <= 1
    slotctl("train-transport", small_dataset[0], "--out", tmp_path / "refine", "--steps", "3", "--batch", "4",
            "--precision", "fp32", "--resume")
    assert checkpoint.model_config(TransportConfig, checkpoint.load(tmp_path / "refine")).transport_variant == "refine"
