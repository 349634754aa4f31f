"""A robot loop's latency, from a camera frame in memory to the next push: a new `slotctl plan` process per push
(today's docs/real-robot.md loop) against the Planner kept in one process and `slotctl serve` over a pipe, and
1,000 pushes in a row through `serve` (frames of held-out episodes, the goal changed every 50): its memory growth and
latency tail.

    python benchmarks/robot_loop.py CKPT DATA [--pushes 1000] [--goal-every 50] [--process-calls 10]
                                    [--api-calls 100] [--precision auto] [--json] [--save NAME]

CKPT: a dynamics run (SlotGNN); DATA: an episode file of scenes it was not trained on. Every figure is in
milliseconds of wall time per push at the planner's defaults: `process_*` from the subprocess's start to its exit,
`api_*` around Planner.next_push(frame array), `serve_*` from writing the request line to reading its answer
(`serve_with_goal_*`: the requests that also carry a new goal), after a first goal request that waits for the
model to load. `serve_rss_*`: the server's resident memory after the first --goal-every pushes and at the end.
"""

from __future__ import annotations

import argparse
import base64
import io
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from emit import emit
from PIL import Image

from slotctl import Planner, episodes


def _png(img: np.ndarray) -> bytes:
    buf = io.BytesIO()
    Image.fromarray(img).save(buf, format="PNG")
    return buf.getvalue()


def _stats(prefix: str, ms: list[float]) -> dict:
    a = np.asarray(ms)
    med = float(np.median(a))
    return {f"{prefix}_median_ms": round(med, 1), f"{prefix}_p99_ms": round(float(np.percentile(a, 99)), 1),
            f"{prefix}_p99_over_median": round(float(np.percentile(a, 99)) / med, 3), f"{prefix}_n": len(a)}


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for process {pid}")


def held_out_frames(data: Path) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Every frame of the file, and each episode's last frame as a goal."""
    ds = episodes.Dataset.open(data)
    frames, goals = [], []
    for e in ds.episodes:
        imgs = ds.read(e, "images")
        frames.extend(imgs[:-1])
        goals.append(imgs[-1])
    return frames, goals


def process_per_push(ckpt: Path, frames, goal, calls: int, precision: str) -> list[float]:
    """A new `slotctl plan --image --goal --json` process per push, the frame written as a PNG first."""
    ms = []
    with tempfile.TemporaryDirectory() as tmp:
        g = Path(tmp) / "goal.png"
        g.write_bytes(_png(goal))
        for i in range(calls):
            t0 = time.perf_counter()
            f = Path(tmp) / "now.png"
            f.write_bytes(_png(frames[i % len(frames)]))
            subprocess.run([sys.executable, "-m", "slotctl", "plan", str(ckpt), "--image", str(f), "--goal", str(g),
                            "--json", "--precision", precision], check=True, capture_output=True)
            ms.append(1000 * (time.perf_counter() - t0))
    return ms


def api(ckpt: Path, frames, goal, calls: int, precision: str) -> list[float]:
    planner = Planner.load(ckpt, precision=precision)
    planner.set_goal(goal)
    ms = []
    for i in range(calls + 1):
        t0 = time.perf_counter()
        planner.next_push(frames[i % len(frames)])
        ms.append(1000 * (time.perf_counter() - t0))
    return ms[1:]  # the first call pays for the first graph: not the loop's steady state


def serve(ckpt: Path, frames, goals, pushes: int, goal_every: int, precision: str) -> dict:
    """pushes image requests through one `slotctl serve`, a new goal every goal_every; latency and memory."""
    proc = subprocess.Popen([sys.executable, "-m", "slotctl", "serve", str(ckpt), "--precision", precision],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    ms, errors, rss = [], 0, {}
    try:
        proc.stdin.write(json.dumps({"goal_b64": base64.b64encode(_png(goals[0])).decode()}) + "\n")
        proc.stdin.flush()
        proc.stdout.readline()  # answered once the model is loaded: start-up is not the loop's latency
        for i in range(pushes):
            req = {"image_b64": base64.b64encode(_png(frames[i % len(frames)])).decode()}
            if i % goal_every == 0:
                req["goal_b64"] = base64.b64encode(_png(goals[(i // goal_every) % len(goals)])).decode()
            t0 = time.perf_counter()
            proc.stdin.write(json.dumps(req) + "\n")
            proc.stdin.flush()
            answer = json.loads(proc.stdout.readline())
            ms.append(1000 * (time.perf_counter() - t0))
            errors += "error" in answer
            if i + 1 in (goal_every, pushes):
                rss[i + 1] = _rss_mb(proc.pid)
    finally:
        proc.stdin.close()
        proc.wait(timeout=60)
    steady = [m for i, m in enumerate(ms) if i % goal_every]  # pushes without a new goal to encode
    return {**_stats("serve", steady), **_stats("serve_with_goal", [m for i, m in enumerate(ms) if not i % goal_every]),
            "serve_pushes": pushes, "serve_errors": errors, "serve_exit": proc.returncode,
            "serve_rss_mb_after_first": round(rss[goal_every], 1), "serve_rss_mb_at_end": round(rss[pushes], 1),
            "serve_rss_growth_mb": round(rss[pushes] - rss[goal_every], 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("data", type=Path)
    ap.add_argument("--pushes", type=int, default=1000)
    ap.add_argument("--goal-every", type=int, default=50)
    ap.add_argument("--process-calls", type=int, default=10)
    ap.add_argument("--api-calls", type=int, default=100)
    ap.add_argument("--precision", default="auto")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--save", metavar="NAME", help="also write results/bench/NAME.json")
    args = ap.parse_args()
    frames, goals = held_out_frames(args.data)
    result = {"checkpoint": str(args.ckpt), "data": str(args.data), "precision": args.precision}
    result.update(_stats("process", process_per_push(args.ckpt, frames, goals[0], args.process_calls, args.precision)))
    result.update(_stats("api", api(args.ckpt, frames, goals[0], args.api_calls, args.precision)))
    result.update(serve(args.ckpt, frames, goals, args.pushes, args.goal_every, args.precision))
    result["speedup_api_over_process"] = round(result["process_median_ms"] / result["api_median_ms"], 1)
    emit(result, args.json, args.save,
         title=f"Robot loop, precision {args.precision}: a push per frame in one process against a process per push")


if __name__ == "__main__":
    main()
