"""Speed of one batched dynamics step on the planner's load: N slot sets (K slots of d) and N pushes at once.

    python benchmarks/dynamics.py [--n 1000] [--slots 5] [--dim 64] [--repeats 50] [--json] [--save]

Reports the median wall time per call for SlotGNN and SlotMLP in fp32 and under CPU bf16 autocast, inference only
(torch.inference_mode), with the model shapes train-gnn uses by default. --save writes results/bench/dynamics.json.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from emit import emit

from slotctl.models.config import DynamicsConfig
from slotctl.models.dynamics import build


def median_ms(fn, repeats: int) -> float:
    for _ in range(5):
        fn()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return round(1000 * statistics.median(times), 2)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=1000)
    ap.add_argument("--slots", type=int, default=5)
    ap.add_argument("--dim", type=int, default=64)
    ap.add_argument("--repeats", type=int, default=50)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--save", action="store_true", help="write results/bench/dynamics.json")
    args = ap.parse_args()
    torch.manual_seed(0)
    z, a = torch.randn(args.n, args.slots, args.dim), torch.rand(args.n, 4)
    result = {"n": args.n, "slots": args.slots, "dim": args.dim, "threads": torch.get_num_threads()}
    for model in ("gnn", "mlp"):
        net = build(DynamicsConfig(num_slots=args.slots, slot_dim=args.dim, model=model)).eval()
        for prec in ("fp32", "bf16"):
            def step():
                with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=prec == "bf16"):
                    net(z, a)
            result[f"{model}_{prec}_ms"] = median_ms(step, args.repeats)
    result["target_gnn_bf16_ms"] = "<= 15"
    emit(result, args.json, "dynamics" if args.save else None,
         "One batched dynamics step (`benchmarks/dynamics.py`)")


if __name__ == "__main__":
    main()
