"""Speed of one replanning step: S samples x horizon h x I iterations of CEM (or --optimizer mppi / grad) through
SlotGNN, and where time goes (defaults: `slotctl plan`'s).

    python benchmarks/plan.py [--samples 512] [--horizon 1] [--iters 1] [--cost frames] [--proposals 0.99]
                              [--arm-probes 64] [--optimizer cem] [--repeats 10] [--precision auto] [--json]
                              [--save] [--name NAME]

Uses a SlotGNN of train-gnn's defaults (K = 5 slots of 64 + 4 frame entries, hidden 128, the push in each slot's
frame, --substeps sub-pushes a push) with random weights: speed does not depend on the weights. `dynamics_ms` is the
time spent in the batched dynamics rollouts (the arm's probes, then the feasible samples of each iteration:
`rolled_per_plan` sequences in all); the rest of `replan_ms` is sampling, feasibility checks and the refit.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
from emit import emit

from slotctl import precision
from slotctl.models.config import DynamicsConfig, TransportConfig
from slotctl.models.dynamics import WorldModel
from slotctl.models.transport import SlotTransport
from slotctl.plan.config import PlanConfig
from slotctl.plan.mpc import SlotPlanner
from slotctl.train.config import DynamicsRun


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=PlanConfig.samples)
    ap.add_argument("--horizon", type=int, default=PlanConfig.horizon)
    ap.add_argument("--iters", type=int, default=PlanConfig.iters)
    ap.add_argument("--optimizer", default=PlanConfig.optimizer, help="cem, mppi or grad, as plan --optimizer")
    ap.add_argument("--model", default="gnn")
    ap.add_argument("--rounds", type=int, default=DynamicsConfig.rounds)
    ap.add_argument("--substeps", type=int, default=None, help="SlotGNN's sub-pushes a push (train-gnn's default)")
    ap.add_argument("--cost", default=PlanConfig.cost)
    ap.add_argument("--proposals", type=float, default=PlanConfig.proposals)
    ap.add_argument("--arm-probes", type=int, default=PlanConfig.arm_probes, help="random pushes that find the arm")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--precision", default="auto", help="auto, bf16 or fp32, as plan --precision")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--save", action="store_true", help="write results/bench/NAME.json")
    ap.add_argument("--name", default=None, help="the record's name (default plan-PRECISION)")
    args = ap.parse_args()
    precision.use(args.precision)
    torch.manual_seed(0)
    tcfg = TransportConfig()
    substeps = DynamicsRun(data=None, transport=None, model=args.model, substeps=args.substeps).substeps_for()
    world = WorldModel(SlotTransport(tcfg), DynamicsConfig(num_slots=5, slot_dim=tcfg.z_dim, model=args.model,
                                                           action_frame=args.model == "gnn", rounds=args.rounds,
                                                           substeps=substeps))
    world.eval()
    ws = [[0.169, 0.311], [0.022, 0.806], [0.978, 0.806], [0.831, 0.311]]  # the default angled camera's workspace
    planner = SlotPlanner(world, PlanConfig(horizon=args.horizon, samples=args.samples, iters=args.iters,
                                            cost=args.cost, proposals=args.proposals, optimizer=args.optimizer,
                                            arm_probes=args.arm_probes), ws)
    z, zg = torch.randn(5, tcfg.z_dim), torch.randn(5, tcfg.z_dim)
    for _ in range(3):
        planner.plan(z, zg)
    inner, spent, rolled = planner.rollout, [0.0], [0]  # predict and --optimizer grad both call rollout

    def timed(z, actions):  # the batched dynamics rollouts (the feasible samples, the arm probes) inside plan()
        t = time.perf_counter()
        out = inner(z, actions)
        spent[0] += time.perf_counter() - t
        rolled[0] += len(actions)
        return out

    planner.rollout = timed
    total, dyn, n = [], [], []
    for _ in range(args.repeats):
        spent[0], rolled[0] = 0.0, 0
        total.append(planner.plan(z, zg)["replan_ms"])
        dyn.append(1000 * spent[0])
        n.append(rolled[0])
    emit({"samples": args.samples, "horizon": args.horizon, "iters": args.iters, "optimizer": args.optimizer,
          "model": args.model,
          "rounds": args.rounds, "substeps": substeps,
          "cost": args.cost, "proposals": args.proposals, "arm_probes": args.arm_probes,
          "threads": torch.get_num_threads(), "replan_ms": round(statistics.median(total), 1),
          "dynamics_ms": round(statistics.median(dyn), 1),
          "rolled_per_plan": round(statistics.mean(n), 1),
          "other_ms": round(statistics.median(total) - statistics.median(dyn), 1),
          "precision": precision.active("cpu"), "target_replan_ms": "<= 100"}, args.json,
         (args.name or f"plan-{precision.active('cpu')}") if args.save else None,
         f"One replanning step, {precision.active('cpu')}, {args.optimizer}, {args.samples} x horizon {args.horizon} "
         f"x {args.iters} iterations (`benchmarks/plan.py`)")


if __name__ == "__main__":
    main()
