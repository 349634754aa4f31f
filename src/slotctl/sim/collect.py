"""Collection: episodes of random pushes, one simulator per worker process, shards, resume."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
from contextlib import contextmanager
from dataclasses import asdict
from functools import partial
from pathlib import Path
from queue import Queue

import numpy as np

from slotctl import __version__, episodes
from slotctl.signals import interrupt_for
from slotctl.sim.config import CollectConfig

# The simulator (robosuite, EGL) loads only inside worker functions: importing this module stays cheap.


def episode_seed(seed: int, index: int) -> int:
    """Per-episode seed: a function of the run seed and the global episode index only (not of workers)."""
    return int(np.random.SeedSequence([seed, index]).generate_state(1)[0])


# --- worker side ---------------------------------------------------------------------------------------
_WORKER: dict = {}


def _worker_init(cfg: CollectConfig, closing=None) -> None:
    """Build this process's simulator; a spawned one (`closing`, the pool's event) leaves SIGTERM to the driver."""
    if closing is not None:
        signal.signal(signal.SIGTERM, partial(_on_sigterm, closing))
    from slotctl.sim.push import PushSampler, rig

    scene, pusher = rig(cfg.scene_dict())
    _WORKER.update(cfg=cfg, scene=scene, pusher=pusher, sampler=PushSampler(scene, pusher, cfg.directed))


def _on_sigterm(closing, signum, frame) -> None:
    """A spawned simulator's SIGTERM ends it only once the driver closes the pool (`closing` set): one sent to the
    whole process group (a cluster's time limit) is the driver's to act on, after its episode is on disk."""
    if closing.is_set():
        os._exit(0)


def draw_present(rng: np.random.Generator, fewest: int, most: int) -> np.ndarray:
    """The objects an episode of a range holds: a count in [fewest, most], then that many of the `most`, sorted."""
    return np.sort(rng.choice(most, size=int(rng.integers(fewest, most + 1)), replace=False))


def run_episode(scene, pusher, sampler, seed: int, steps: int, depth: bool = False,
                fewest: int | None = None) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Reset to a seeded layout, then `steps` sampled pushes; frames rendered once each, after the scene settles;
    with depth, each frame's depth too. With `fewest`, the episode holds draw_present's objects, the rest parked.
    Returns the arrays and the indices of the objects present."""
    rng = np.random.default_rng(seed)
    scene.reset(rng)
    n = len(scene.object_names)
    present = np.arange(n) if fewest is None else draw_present(rng, fewest, n)
    if fewest is not None:  # a fixed count parks nothing
        scene.park(np.setdiff1d(np.arange(n), present))
    sampler.present = present
    names = ("images", "masks", "object_pos", "object_quat", "eef_pos", "robot_mask", "actions")
    out = {k: [] for k in names + (("depth",) if depth else ())}

    def record():
        rgb, mask = scene.render()
        pos, quat = scene.object_pose()
        out["images"].append(rgb)
        out["masks"].append(mask)
        out["object_pos"].append(pos)
        out["object_quat"].append(quat)
        out["eef_pos"].append(scene.eef_pos())
        out["robot_mask"].append(scene.robot_silhouette())
        if depth:
            out["depth"].append(scene.depth())

    record()
    for _ in range(steps):
        action = sampler.sample(rng)
        pusher.execute(action)
        out["actions"].append(action)
        record()
    return {k: np.stack(v) for k, v in out.items()}, present


def _worker_episode(index: int) -> int:
    cfg, scene = _WORKER["cfg"], _WORKER["scene"]
    seed = episode_seed(cfg.seed, index)
    arrays, present = run_episode(scene, _WORKER["pusher"], _WORKER["sampler"], seed, cfg.steps, cfg.depth,
                                  cfg.min_objects)
    ranged = {"present": present} if cfg.min_objects is not None else {}
    episodes.write_part(episodes.parts_dir(cfg.out) / f"{episodes.demo_key(index)}.h5", index, arrays,
                        {"seed": seed, "object_names": scene.object_names, **ranged})
    return index


# --- driver side ---------------------------------------------------------------------------------------

@contextmanager
def _spawned_ignoring_ctrl_c(helpers: int, cfg: CollectConfig):
    """A pool of spawned simulators that ignore SIGINT and SIGTERM: both reach the whole process group, and the
    driver alone decides what stops (a worker interrupted mid-render only printed a traceback). An ignored signal
    stays ignored across exec, and Python keeps it so, so the workers are spawned while the driver ignores SIGINT
    too; SIGTERM, which the pool itself sends to close, a worker obeys once the driver sets `closing`."""
    on_main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if on_main else None
    ctx = mp.get_context("spawn")
    closing = ctx.Event()
    try:
        pool = ctx.Pool(helpers, initializer=_worker_init, initargs=(cfg, closing))
    finally:
        if on_main:
            signal.signal(signal.SIGINT, old)
    with pool:
        try:
            yield pool
        finally:
            closing.set()


def _run_all(cfg: CollectConfig, todo: list[int]):
    """Yield episode indices as they finish.

    The driver simulates too (its scene is already built), beside workers - 1 spawned simulators; a finished
    worker gets its next episode at once from the pool's callback thread, so no core idles between episodes."""
    queue = list(todo)
    if cfg.workers == 1 or len(queue) <= 1:
        yield from map(_worker_episode, queue)
        return
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one core per simulator
        os.environ.setdefault(var, "1")
    lock, results = threading.Lock(), Queue()

    def take(front: bool):
        with lock:
            return (queue.pop(0) if front else queue.pop()) if queue else None

    def dispatch(*finished):
        for item in finished:
            results.put(item)
        index = take(front=False)
        if index is not None:
            pool.apply_async(_worker_episode, (index,), callback=dispatch, error_callback=dispatch)

    total, helpers = len(queue), min(cfg.workers - 1, len(queue) - 1)
    with _spawned_ignoring_ctrl_c(helpers, cfg) as pool:
        for _ in range(helpers):
            dispatch()
        for _ in range(total):
            index = None if not results.empty() else take(front=True)
            item = _worker_episode(index) if index is not None else results.get()
            if isinstance(item, BaseException):
                raise item
            yield item


def dataset_meta(cfg: CollectConfig, camera: dict, legend: dict, versions: dict) -> dict:
    return {
        "scene": cfg.scene_dict(), "camera": camera, "legend": {str(k): v for k, v in legend.items()},
        "versions": {"slotctl": __version__, **versions}, "slotctl_version": __version__,
        "robosuite_version": versions["robosuite"], "mujoco_version": versions["mujoco"],
        "episodes_total": cfg.episodes, "shard": f"{cfg.shard[0]}/{cfg.shard[1]}",
        "env_args": {"env_name": "slotctl.sim.env.PushEnv", "type": "robosuite",
                     "env_kwargs": {"robots": "UR5e", "gripper_types": "PusherGripper", **cfg.scene_dict()}},
    }


def _scene_facts(scene, cfg: CollectConfig) -> tuple[dict, dict, dict]:
    """Camera (intrinsics, extrinsics), mask legend and library versions of a built scene."""
    from slotctl.sim.camera import Camera
    from slotctl.sim.scene import versions

    cam = Camera.from_mujoco(scene.model, scene.data, scene.cam_id, cfg.size).to_dict()
    cam["name"] = cfg.camera
    return cam, scene.legend(), versions()


def _existing(cfg: CollectConfig, meta: dict) -> dict[int, Path]:
    if cfg.overwrite:
        episodes.remove_parts(cfg.out)
        return {}
    if not cfg.out.exists() and not episodes.parts_dir(cfg.out).is_dir():
        return {}
    old = episodes.read_meta(cfg.out) if cfg.out.exists() else None
    if old is not None:
        diffs = [k for k in {**old["scene"], **meta["scene"]} if old["scene"].get(k) != meta["scene"].get(k)]
        if old.get("shard") != meta["shard"]:
            diffs.append("shard")
        if diffs:
            was = ", ".join(f"{k}={old['scene'].get(k, old.get(k))}" for k in diffs)
            raise episodes.DatasetError(f"{cfg.out} was collected with different {', '.join(diffs)} ({was}); "
                                        "pass the same flags to --resume, or --overwrite")
    return episodes.completed_sources(cfg.out)


STOPS = (signal.SIGINT, signal.SIGTERM)  # Ctrl-C, and a cluster's time limit or `kill`


@contextmanager
def _ctrl_c_between_episodes():
    """Ctrl-C or SIGTERM stops collection once the episode being simulated is on disk (a second one stops at once).

    A KeyboardInterrupt raised at an arbitrary point can land in a finaliser of h5py or the renderer, where Python
    ignores it and collection would go on; checking a flag between episodes always stops. hit["signal"] is the
    first signal's number (0 while none came)."""
    hit = {"n": 0, "signal": 0}
    if threading.current_thread() is not threading.main_thread():
        yield hit
        return

    def handler(signum, frame):
        hit["n"] += 1
        hit["signal"] = hit["signal"] or signum
        if hit["n"] > 1:
            raise interrupt_for(hit["signal"])

    old = {sig: signal.signal(sig, handler) for sig in STOPS}
    try:
        yield hit
    finally:
        for sig, was in old.items():
            signal.signal(sig, was)


def collect(cfg: CollectConfig, progress=None) -> dict:
    """Collect this shard's episodes into cfg.out; resumable; returns a summary for --json."""
    cfg.validate()
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    _worker_init(cfg)  # the driver's own simulator: facts for the metadata, and the only one when workers == 1
    camera, legend, versions = _scene_facts(_WORKER["scene"], cfg)
    meta = dataset_meta(cfg, camera, legend, versions)
    sources = _existing(cfg, meta)
    wanted = cfg.shard_indices()
    todo = [i for i in wanted if i not in sources]
    done = {i: sources[i] for i in wanted if i in sources}
    parts = episodes.parts_dir(cfg.out)
    parts.mkdir(parents=True, exist_ok=True)
    if todo and cfg.out in done.values():  # growing a finished file: keep its episodes reachable from the index
        base = episodes.adopt_complete(cfg.out)
        done = {i: (base if p == cfg.out else p) for i, p in done.items()}
    if todo:
        episodes.write_index(cfg.out, meta, done)
    if progress:
        progress.start(total=len(wanted), completed=len(done), steps=cfg.steps)
    t0 = time.perf_counter()
    new = 0
    with _ctrl_c_between_episodes() as ctrl_c:
        for index in _run_all(cfg, todo):
            done[index] = parts / f"{episodes.demo_key(index)}.h5"
            new += 1
            episodes.write_index(cfg.out, meta, done)
            if progress:
                progress.advance(new)
            if ctrl_c["n"]:
                raise interrupt_for(ctrl_c["signal"])
    seconds = time.perf_counter() - t0
    if todo or not all(p == cfg.out for p in done.values()):
        episodes.merge(cfg.out, meta, done)
    episodes.remove_parts(cfg.out)
    pushes = new * cfg.steps
    return {"path": str(cfg.out), "episodes": len(wanted), "new_episodes": new, "pushes": pushes,
            "frames": len(wanted) * (cfg.steps + 1), "seconds": round(seconds, 3),
            "pushes_per_s": round(pushes / seconds, 3) if seconds > 0 and pushes else 0.0,
            "workers": cfg.workers, "shard": f"{cfg.shard[0]}/{cfg.shard[1]}", "config": asdict(cfg) | {"out": str(cfg.out)}}
