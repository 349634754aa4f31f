"""The metric definitions on hand-made masks with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from slotctl import metrics


def _maps():
    gt = torch.zeros(2, 4, 4, dtype=torch.long)
    gt[:, :2, :2] = 1  # entity 1: top-left 2x2
    gt[:, 2:, 2:] = 2  # entity 2: bottom-right 2x2
    return gt


def test_iou_is_intersection_over_union():
    gt = _maps()[:1]
    pred = torch.zeros(1, 4, 4, dtype=torch.long)
    pred[0, :2, :3] = 1  # slot 1 covers entity 1 plus 2 extra pixels: IoU 4 / 6
    iou = metrics.iou_matrix(pred, gt, 3, 3)
    assert iou[0, 1, 1].item() == pytest.approx(4 / 6)  # not 2*4/(6+4), the Dice score
    assert iou[0, 0, 0].item() == pytest.approx(6 / 12)  # background: 6 shared of 12 in either


def test_perfect_and_permuted_slots_score_one():
    gt = _maps()
    perm = torch.tensor([2, 0, 1])[gt]  # slots relabelled: still a perfect partition
    assert np.allclose(metrics.miou(perm, gt, 3, 3), 1.0)
    assert np.allclose(metrics.miou_consistent(perm, gt, np.array([0, 0]), 3, 3), 1.0)


def test_unmatched_entity_scores_zero():
    gt = _maps()[:1]
    pred = torch.zeros(1, 4, 4, dtype=torch.long)  # one slot covers everything
    iou = metrics.iou_matrix(pred, gt, 1, 3)
    out = metrics.miou(pred, gt, 1, 3)
    # only one slot: it matches the background (IoU 8/16); both objects are unmatched and score 0
    assert iou[0, 0, 0].item() == pytest.approx(0.5)
    assert out[0] == pytest.approx(0.5 / 3)


def test_slot_switching_objects_is_penalised_only_by_the_consistent_metric():
    gt = _maps()
    pred = gt.clone()
    pred[1] = torch.tensor([0, 2, 1])[gt[1]]  # frame 1: slots 1 and 2 swap objects
    assert np.allclose(metrics.miou(pred, gt, 3, 3), 1.0)
    consistent = metrics.miou_consistent(pred, gt, np.array([0, 0]), 3, 3)
    # one assignment for the episode: frame 0 perfect, frame 1 gets background right and both objects wrong
    assert consistent[0] == pytest.approx(1.0) and consistent[1] == pytest.approx(1 / 3)
    separate = metrics.miou_consistent(pred, gt, np.array([0, 1]), 3, 3)  # separate episodes: no penalty
    assert np.allclose(separate, 1.0)


def test_entity_breakdown_separates_outline_errors_from_the_rest():
    gt = torch.zeros(1, 8, 8, dtype=torch.long)
    gt[0, 1:5, 1:5] = 1  # entity 1: a 4x4 square; its 1-px band is rows/cols 0-5 less the 2x2 core at 2-3
    pred = gt.clone()
    pred[0, 1, 1] = 0  # a corner missed: at the edge
    pred[0, 2, 2] = 0  # a core pixel missed: not at the edge
    pred[0, 7, 7] = 1  # a far pixel claimed: not at the edge
    scores = metrics.slot_scores(pred, gt, np.array([0]), 3, 3)
    iou, edge = scores["entity_iou"], scores["edge_share"]
    assert iou[1] == pytest.approx(14 / 17) and edge[1] == pytest.approx(1 / 3)
    assert iou[0] == pytest.approx(47 / 50) and edge[0] == pytest.approx(1 / 3)  # the same 3 pixels, seen from the table
    assert np.isnan(iou[2]) and np.isnan(edge[2])  # entity 2 is in no image
    assert metrics.miou_consistent(pred, gt, np.array([0]), 3, 3)[0] == pytest.approx((14 / 17 + 47 / 50) / 2)
    assert scores["miou_consistent"][0] == scores["miou"][0] == pytest.approx((14 / 17 + 47 / 50) / 2)


def test_absent_entities_are_not_counted():
    gt = torch.zeros(1, 4, 4, dtype=torch.long)
    gt[0, :2, :2] = 1  # entity 2 absent from this image
    assert metrics.miou(gt.clone(), gt, 3, 3)[0] == pytest.approx(1.0)


def test_slot_count_against_the_entities_present():
    gt = torch.cat([_maps(), torch.zeros(1, 4, 4, dtype=torch.long)])  # 3, 3 and 1 entities present (any pixel)
    in_use = np.array([3, 4, 1])
    assert metrics.slot_count_accuracy(in_use, gt, 3) == pytest.approx(2 / 3)
    error = metrics.slot_count_error(in_use, gt, 3)
    assert error.keys() == {"0", "+1"} and error["0"] == pytest.approx(2 / 3, abs=1e-4)


def test_many_slots_fall_back_to_hungarian():
    rng = np.random.default_rng(0)
    gt = torch.from_numpy(rng.integers(0, 9, size=(3, 8, 8)))
    pred = torch.from_numpy(rng.integers(0, 10, size=(3, 8, 8)))
    fast = metrics.miou(pred, gt, 10, 9)  # 10P9 = 3.6M maps: Hungarian path
    iou = metrics.iou_matrix(pred, gt, 10, 9).numpy()
    from scipy.optimize import linear_sum_assignment

    for n in range(3):
        r, c = linear_sum_assignment(-iou[n])
        assert fast[n] == pytest.approx(iou[n][r, c].sum() / 9)


def test_each_entitys_share_of_the_mse_adds_up_to_it():
    """mse_by_entity: the squared error on each entity's pixels over all pixels; the shares sum to the MSE."""
    from slotctl.metrics import mse, mse_by_entity

    target = torch.zeros(2, 3, 4, 4)
    pred = target.clone()
    gt = torch.zeros(2, 4, 4, dtype=torch.long)
    gt[:, :2] = 1  # entity 1 the top half
    pred[0, :, 0, 0] = 1.0  # one wrong pixel of entity 1 (error 1 in every channel)
    pred[1, 0, 3, 3] = 0.6  # one of entity 0, in one channel: 0.36 / 3
    share = mse_by_entity(pred, target, gt, 3)
    assert share.tolist() == pytest.approx([0.12 / 32, 1 / 32, 0.0])
    assert float(share.sum()) == pytest.approx(float(mse(pred, target).mean()))


def test_the_wilson_interval_on_known_counts():
    lo, hi = metrics.wilson_interval(14, 20)  # 70 % of 20 trials: 48-85 %, as the tables quote it
    assert (round(lo, 4), round(hi, 4)) == (0.4810, 0.8545)
    assert [round(v, 4) for v in metrics.wilson_interval(0, 10)] == [0.0, 0.2775]  # never below 0
    assert [round(v, 4) for v in metrics.wilson_interval(10, 10)] == [0.7225, 1.0]  # never above 1
    assert metrics.wilson_interval(90, 100)[0] == pytest.approx(0.8256, abs=1e-4)
    assert metrics.wilson_interval(0, 0) == (0.0, 1.0)  # no trials: nothing known
