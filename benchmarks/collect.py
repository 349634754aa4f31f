"""Collection speed: pushes/s with 1 and 2 workers, and the ratio to the bare simulation cost.

Bare = the same MuJoCo model stepped through the same servo targets (recorded from real pushes) with the same
number of RGB + segmentation renders, and nothing else: no IK, sampling, HDF5 or processes.

    python benchmarks/collect.py [--episodes 16] [--steps 20] [--json] [--save]

--save writes results/bench/collect.json (with the CPU and the command).
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from emit import emit

from slotctl.sim.collect import collect, episode_seed, run_episode
from slotctl.sim.config import CollectConfig, SceneConfig
from slotctl.sim.push import Pusher, PushSampler
from slotctl.sim.render import make_renderer
from slotctl.sim.scene import Scene

import mujoco  # noqa: E402  (after slotctl.sim, which selects the headless GL backend)


def bare_rate(episodes: int, steps: int, seed: int = 0) -> tuple[float, dict]:
    scene = Scene(SceneConfig())
    pusher = Pusher(scene)
    sampler = PushSampler(scene, pusher)
    recorded = []
    for i in range(episodes):  # record servo targets of real pushes (not timed)
        scene.reset(np.random.default_rng(episode_seed(seed, i)))
        start = (scene.data.qpos.copy(), scene.data.ctrl.copy())
        pusher.trace = []
        run_episode(scene, pusher, sampler, episode_seed(seed, i), steps)
        recorded.append((start, pusher.trace))
    model, data = scene.model, mujoco.MjData(scene.model)
    renderer = make_renderer(model, scene.cfg.size)
    opt, cam, acts, n = scene.vis_opt, scene.cam_id, scene.arm_act_ids, pusher.p.ctrl_every
    t_phys = t_render = 0.0
    physics_steps = 0

    def render():
        renderer.update_scene(data, camera=cam, scene_option=opt)
        renderer.render()
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=cam, scene_option=opt)
        renderer.render()
        renderer.disable_segmentation_rendering()

    render()  # warm the GL context
    for (qpos, ctrl), trace in recorded:
        mujoco.mj_resetData(model, data)
        data.qpos[:], data.ctrl[:] = qpos, ctrl
        mujoco.mj_forward(model, data)
        t = time.perf_counter()
        render()
        t_render += time.perf_counter() - t
        for q in trace:
            t = time.perf_counter()
            for qk in q:
                data.ctrl[acts] = qk
                mujoco.mj_step(model, data, nstep=n)
            t_phys += time.perf_counter() - t
            physics_steps += len(q) * n
            t = time.perf_counter()
            render()
            t_render += time.perf_counter() - t
    scene.close()
    pushes = episodes * steps
    return pushes / (t_phys + t_render), {"physics_s": round(t_phys, 3), "render_s": round(t_render, 3),
                                          "physics_steps_per_push": physics_steps // pushes}


def collect_rate(workers: int, episodes: int, steps: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        result = collect(CollectConfig(out=Path(tmp) / "bench.h5", episodes=episodes, steps=steps, workers=workers))
    return result["pushes_per_s"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=16)
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--save", action="store_true", help="write results/bench/collect.json")
    args = ap.parse_args(argv)
    bare, parts = bare_rate(args.episodes, args.steps)
    one = collect_rate(1, args.episodes, args.steps)
    two = collect_rate(2, args.episodes, args.steps)
    out = {"episodes": args.episodes, "steps": args.steps, "bare_pushes_per_s": round(bare, 2),
           "pushes_per_s_1_worker": round(one, 2), "pushes_per_s_2_workers": round(two, 2),
           "ratio_1_worker_to_bare": round(one / bare, 3), "speedup_2_workers": round(two / one, 3),
           "targets": {"ratio_1_worker_to_bare": ">= 0.8", "speedup_2_workers": ">= 1.7"}, "bare_breakdown": parts}
    emit(out, args.json, "collect" if args.save else None, "Collection speed (`benchmarks/collect.py`)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
