"""The training loop's learning-rate schedule: warm-up, flat, cosine to 0 over the last part of the run."""

from __future__ import annotations

import math

import pytest

from slotctl.train.loop import LoopConfig, lr_factor


def test_step_limited_schedule_warms_up_stays_flat_then_decays_to_zero():
    cfg = LoopConfig(steps=1000, warmup=0.1, decay=0.2)
    assert lr_factor(0, cfg, 0.0) == pytest.approx(0.01)  # (step + 1) / (0.1 x steps)
    assert lr_factor(99, cfg, 0.0) == 1.0
    assert lr_factor(500, cfg, 0.0) == lr_factor(800, cfg, 0.0) == 1.0  # flat until the last 20 %
    assert lr_factor(900, cfg, 0.0) == pytest.approx(0.5)  # half way down the cosine
    assert lr_factor(850, cfg, 0.0) == pytest.approx(0.5 * (1 + math.cos(math.pi / 4)))
    assert lr_factor(1000, cfg, 0.0) == pytest.approx(0.0, abs=1e-12)
    factors = [lr_factor(s, cfg, 0.0) for s in range(800, 1001)]
    assert all(a >= b for a, b in zip(factors, factors[1:]))  # never rises during the decay


def test_time_limit_ends_the_decay_when_it_stops_the_run():
    cfg = LoopConfig(steps=100_000, time_limit=10, warmup=0.05, decay=0.2)  # 600 s; --steps far away
    assert lr_factor(50, cfg, 15.0) == pytest.approx(0.5)  # the warm-up is the first 5 % of the minutes
    assert lr_factor(50, cfg, 400.0) == 1.0  # 2/3 of the time: still flat
    assert lr_factor(50, cfg, 540.0) == pytest.approx(0.5)  # 90 % of the time
    assert lr_factor(50, cfg, 600.0) == pytest.approx(0.0, abs=1e-12)
    assert lr_factor(90_000, cfg, 10.0) == pytest.approx(0.5)  # whichever limit is nearer decides


def test_no_decay_and_bad_decay():
    assert lr_factor(999, LoopConfig(steps=1000, warmup=0.001, decay=0.0), 0.0) == 1.0
    for bad in (-0.1, 1.5):
        with pytest.raises(ValueError, match="--decay"):
            LoopConfig(decay=bad).validate()
