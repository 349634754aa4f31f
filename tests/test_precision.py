"""The precision policy (auto is bf16 only where the hardware runs it fast, on every path) and schedules placed as
fractions of the run (the same shape at any step rate)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import torch

from conftest import in_process, slotctl
from slotctl import checkpoint, precision
from slotctl.train.config import SCHEDULES, LoopConfig
from slotctl.train.loop import lr_factor, planned_steps
from slotctl.train.transport import key_pos, schedule_steps, transport_mix


def _cli_json(*args, bf16: str) -> dict:
    """The real CLI on a CPU reported as having (bf16 "1") or lacking ("0") fast bf16."""
    env = {**os.environ, "SLOTCTL_CPU_BF16": bf16}
    proc = subprocess.run([sys.executable, "-m", "slotctl", *map(str, args), "--json"], capture_output=True,
                          text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)


def test_auto_is_bf16_only_where_the_cpu_runs_it_fast(monkeypatch):
    monkeypatch.delenv("SLOTCTL_CPU_BF16", raising=False)
    monkeypatch.setattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: False)
    assert precision.resolve("auto", "cpu") == "fp32" and precision.dtype("auto", "cpu") is None
    assert precision.resolve("bf16", "cpu") == "bf16" and precision.resolve("fp32", "cpu") == "fp32"
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True)
    assert precision.resolve("auto", "cpu") == "bf16" and precision.dtype("auto", "cpu") is torch.bfloat16
    monkeypatch.setenv("SLOTCTL_CPU_BF16", "0")  # the override wins over the detected flags
    assert precision.resolve("auto", "cpu") == "fp32"
    with pytest.raises(ValueError, match="--precision"):
        precision.resolve("fp16", "cpu")


def test_inference_follows_the_policy(monkeypatch):
    """The autocast every inference path uses is off on a CPU without fast bf16, whatever the device type."""
    monkeypatch.setenv("SLOTCTL_CPU_BF16", "0")
    precision.use("auto")
    with precision.autocast("cpu"):
        assert (torch.ones(4, 4) @ torch.ones(4, 4)).dtype == torch.float32
    precision.use("bf16")
    with precision.autocast("cpu"):
        assert (torch.ones(4, 4) @ torch.ones(4, 4)).dtype == torch.bfloat16
    precision.use("auto")


def test_every_command_runs_and_records_the_precision(trained, small_dataset, dyn, tmp_path):
    """On a CPU lacking fast bf16, auto runs fp32 in training, evaluation, rollout and planning, and says so;
    --precision bf16 is honoured; a run's metadata records what ran."""
    data = small_dataset[0]
    run = tmp_path / "run"
    res = _cli_json("train-transport", data, "--out", run, "--steps", "2", "--batch", "2", bf16="0")
    assert res["precision"] == "fp32" and checkpoint.load(run).meta["precision"] == "fp32"
    assert _cli_json("evaluate", trained[0], data, "--out", tmp_path / "e.png", bf16="0")["precision"] == "fp32"
    assert _cli_json("evaluate", trained[0], data, "--out", tmp_path / "e.png", "--precision", "bf16",
                     bf16="0")["precision"] == "bf16"
    assert _cli_json("evaluate", trained[0], data, "--out", tmp_path / "e.png", bf16="1")["precision"] == "bf16"
    gnn = dyn[0] / "gnn"
    assert _cli_json("evaluate", gnn, data, "--out", tmp_path / "d.png", bf16="0")["precision"] == "fp32"
    assert _cli_json("rollout", gnn, "--data", data, "--out", tmp_path / "r", bf16="0")["precision"] == "fp32"
    img = tmp_path / "r" / "pred_000.png"
    plan = _cli_json("plan", gnn, "--image", img, "--goal", img, "--samples", "16", "--iters", "1", bf16="0")
    assert plan["precision"] == "fp32"


def test_bad_precision_is_refused_with_one_line(trained, small_dataset, dyn, tmp_path):
    data, gnn = small_dataset[0], dyn[0] / "gnn"
    for args in (["evaluate", trained[0], data], ["rollout", gnn, "--data", data, "--out", tmp_path / "r"],
                 ["plan", gnn, "--sim", "--trials", "1"],
                 ["train-gnn", data, "--transport", trained[0], "--out", tmp_path / "g"]):
        args = [*args, "--precision", "half"]
        proc = slotctl(*args, check=False) if args[0] == "evaluate" else in_process(*args)
        assert proc.returncode == 2 and len(proc.stderr.strip().splitlines()) == 1, (args, proc.stderr)
        assert "--precision must be auto, bf16 or fp32" in proc.stderr


_MAPPED = """
import ctypes, torch
from slotctl import precision
class Info(ctypes.Structure):  # glibc's struct mallinfo2
    _fields_ = [(n, ctypes.c_size_t) for n in ("arena", "ordblks", "smblks", "hblks", "hblkhd", "usmblks", "fsmblks",
                                                 "uordblks", "fordblks", "keepcost")]
info = ctypes.CDLL(None).mallinfo2
info.restype = Info
precision.use("fp32")
before = info().hblkhd
x = torch.ones(30 << 18)  # a 30 MB tensor
print((info().hblkhd - before) >> 20)  # MB of it in blocks of its own, mmap'd (and unmapped when freed)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="mallopt is glibc's")
def test_big_tensors_come_from_the_heap_not_a_fresh_mapping_each():
    """Every command's setup raises glibc's mmap threshold: a 30 MB tensor is served from the heap (reused when
    freed), where glibc's defaults (SLOTCTL_MALLOC_TUNE=0) map it on its own, to be unmapped, mapped and
    page-faulted in again by the next one."""
    def mapped_mb(tune: str) -> int:
        env = {**os.environ, "SLOTCTL_MALLOC_TUNE": tune}
        proc = subprocess.run([sys.executable, "-c", _MAPPED], capture_output=True, text=True, env=env, timeout=120)
        if proc.returncode != 0 and "mallinfo2" in proc.stderr:
            pytest.skip("glibc before 2.33 has no mallinfo2")
        assert proc.returncode == 0, proc.stderr
        return int(proc.stdout.split()[-1])

    assert mapped_mb("1") == 0 and mapped_mb("0") == 30


def test_schedules_have_the_same_shape_at_any_step_rate():
    """A 30-minute run on a CPU three times slower plans a third of the steps; its warm-up, fade-in and key fade
    sit at the same fractions of it, so the weights at a given share of the run are the same."""
    cfg = LoopConfig(time_limit=30)
    fast, slow = planned_steps(cfg, 15, 2.0, 9.0), planned_steps(cfg, 15, 6.0, 3.0)
    assert fast == pytest.approx(3 * slow, rel=0.01)
    for frac in SCHEDULES.values():
        assert schedule_steps(frac, fast) == pytest.approx(3 * schedule_steps(frac, slow), rel=0.01)
    for share in (0.1, 0.25, 0.3, 0.5, 0.9):
        tw = [schedule_steps(SCHEDULES["transport_warmup"], n) for n in (fast, slow)]
        kf = [schedule_steps(SCHEDULES["key_fade"], n) for n in (fast, slow)]
        mix = [transport_mix(int(share * n), w) for n, w in zip((fast, slow), tw)]
        kp = [key_pos(int(share * n), k) for n, k in zip((fast, slow), kf)]
        assert mix[0] == pytest.approx(mix[1], abs=0.02) and kp[0] == pytest.approx(kp[1], abs=0.02)
    assert transport_mix(int(0.7 * slow), schedule_steps(SCHEDULES["transport_warmup"], slow)) == 1.0  # on, 30 %+
    # the learning rate follows the clock: the same factor at the same share of the minutes, at any step count
    assert lr_factor(fast // 2, cfg, 900.0) == lr_factor(slow // 2, cfg, 900.0) == 1.0
    assert lr_factor(fast - 1, cfg, 1710.0) == lr_factor(slow - 1, cfg, 1710.0) < 0.15  # 95 % of the minutes
    # a step-limited run places them on its --steps; --steps caps a time-limited plan
    assert planned_steps(LoopConfig(steps=500), 15, 2.0, 9.0) == 500
    assert planned_steps(LoopConfig(steps=500, time_limit=30), 15, 2.0, 9.0) == 500


def test_a_start_that_shared_the_cores_is_planned_again(monkeypatch):
    """Steps 5-15 at 1 step/s (another job on the cores), then 4 steps/s: the plan made at step 15 is a quarter of
    what the run will reach; at REPLAN of the limit it is timed again from the rate since then."""
    from slotctl.train import loop

    now = [0.0]
    monkeypatch.setattr(loop.time, "perf_counter", lambda: now[0])
    cfg = LoopConfig(time_limit=10, steps=10**6)  # 600 s
    clock = loop.Clock(cfg, loop.Dist(), start=0, planned=None, per_step=1)
    done = 0
    while now[0] < 0.1 * 600 + 1:
        done += 1
        now[0] += 1.0 if done <= 15 else 0.25
        clock.tick(done)
        if done == 15:
            first = clock.planned
    assert first == pytest.approx(15 + 585, rel=0.02)  # 1 step/s for the 585 s left
    assert clock.planned == pytest.approx(done + 4 * (600 - now[0]), rel=0.02)  # 4 steps/s: timed again
    again = clock.planned
    for _ in range(100):
        done += 1
        now[0] += 0.25
        clock.tick(done)
    assert clock.planned == again  # once only


def test_a_time_limited_run_plans_its_steps_and_resumes_on_the_same_plan(small_dataset, tmp_path):
    data = small_dataset[0]
    run = tmp_path / "run"
    proc = slotctl("train-transport", data, "--out", run, "--time-limit", "0.3", "--steps", "40", "--batch", "2",
                   "--precision", "fp32", "--ckpt-every", "20", "--json")
    res = json.loads(proc.stdout)
    ck = checkpoint.load(run)
    assert res["planned_steps"] == ck.meta["planned_steps"] and 15 < res["planned_steps"] <= 40
    steps = ck.meta["schedule_steps"]
    want = {k: schedule_steps(f, res["planned_steps"]) for k, f in SCHEDULES.items()}
    assert steps == {**want, "keep_delay": 0, "sparse_delay": 0}  # a fixed K: no gate, no sparse term
    assert "planned" in " ".join(proc.stderr.split())


def test_runs_whose_schedules_counted_steps_load_but_are_not_resumed(trained, small_dataset, tmp_path):
    """A checkpoint from before the plan (no planned_steps) still evaluates; --resume refuses it in one line."""
    ck = checkpoint.load(trained[0], kind="transport")
    meta = {k: v for k, v in ck.meta.items() if k not in ("planned_steps", "schedule_steps", "schema_version", "kind",
                                                           "slotctl_version", "step", "fingerprint")}
    meta.update(transport_warmup=20, key_fade=20)  # the old layout: schedules in steps
    old = tmp_path / "old"
    checkpoint.save(old, "transport", ck.meta["step"], meta, ck.model, ck.state)
    assert _cli_json("evaluate", old, small_dataset[0], "--out", tmp_path / "e.png", bf16="0")["miou"] >= 0
    proc = slotctl("train-transport", small_dataset[0], "--out", old, "--resume", "--steps", "80", check=False)
    assert proc.returncode == 2 and "older slotctl" in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
