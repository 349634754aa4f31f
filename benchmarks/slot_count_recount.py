"""Issue 53's count recounted by slot attention run again (models/recount.py): a `--slots auto` RUN's weights read
four ways on each held-out DATA file (every split): every slot drawn (the fixed K), the rule alone, the rule with
spare slots offered the worst-drawn blob (seed_error, seed_gain), and that with split objects joined (merge_gain);
the committed SEED_ERROR, SEED_GAIN, MERGE_GAIN unless given. Per reading: consistent mIoU, slots in use, the count
right (the share of frames whose slots in use equal the entities present), its 95 % interval over frames (Wilson)
and over episodes (a bootstrap of whole episodes: the misses come in runs along an episode), the entities' IoU, and
the count over every file together. A run with a cue slot (the gate's, or the arm's) reads the files' silhouettes
(an arm slot in use exactly where r is in view, models/transport.py RobotCue); one from before arm_slot finds it on
--arm-data (its training file) as training now does.

    python benchmarks/slot_count_recount.py RUN DATA [DATA ...] [--seed-error E] [--seed-gain G] [--merge-gain M]
        [--arm-data TRAIN] [--json] [--save N]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch
from emit import emit

from slotctl import checkpoint, episodes, metrics
from slotctl.data import Frames
from slotctl.loaders import load_transport
from slotctl.probes import forward_batches
from slotctl.train.config import IN_USE_AREA, IN_USE_TAU, MERGE_GAIN, SEED_ERROR, SEED_GAIN
from slotctl.train.transport import check_batches, found_arm_slot


@torch.no_grad()
def read(model, frames: Frames, batch: int = 64) -> tuple[torch.Tensor, np.ndarray]:
    """The argmax over the slots in use (N, H, W) and the slots in use (N,) of every frame."""
    preds, in_use = [], []
    extra = frames.encode_inputs(slice(None))
    for x, out in forward_batches(model, frames.images, torch.device("cpu"), batch, **extra):
        preds.append(out["masks"][:, :, 0].float().argmax(1))
        every = torch.full((len(x),), model.cfg.num_slots)
        in_use.append(out["keep"].sum(1).round().long() if "keep" in out else every)
    return torch.cat(preds), torch.cat(in_use).numpy()


def episode_interval(right: np.ndarray, episode: np.ndarray, draws: int = 2000) -> list[float]:
    """95 % interval of the share of right frames, whole episodes resampled with replacement."""
    ids = np.unique(episode)
    per = np.array([[right[episode == e].sum(), (episode == e).sum()] for e in ids])
    pick = np.random.default_rng(0).integers(0, len(ids), (draws, len(ids)))
    share = per[pick, 0].sum(1) / per[pick, 1].sum(1)
    return [round(float(np.quantile(share, q)), 4) for q in (0.025, 0.975)]


def summary(right: np.ndarray, episode: np.ndarray) -> dict:
    k, n = int(right.sum()), len(right)
    return {"slot_count_accuracy": round(k / n, 4), "frames": n, "episodes": len(np.unique(episode)),
            "ci95_frames": [round(v, 4) for v in metrics.wilson_interval(k, n)],
            "ci95_episodes": episode_interval(right, episode)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("data", nargs="+", help="held-out episodes (every split is measured)")
    ap.add_argument("--seed-error", type=float, default=SEED_ERROR)
    ap.add_argument("--seed-gain", type=float, default=SEED_GAIN)
    ap.add_argument("--merge-gain", type=float, default=MERGE_GAIN)
    ap.add_argument("--arm-data", default=None, help="find a run's arm slot on this file where it has none")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--save", default=None)
    args = ap.parse_args()
    ck = checkpoint.load(args.run, kind="transport")
    model = load_transport(ck).eval()
    if args.arm_data is not None and model.cfg.robot_cue == "target" and model.cfg.arm_slot < 0:
        train = Frames(episodes.Dataset.open(args.arm_data), "train", "memory", extras=("robot_mask",))
        model.cfg = dataclasses.replace(model.cfg, arm_slot=found_arm_slot(model, check_batches(train, "cpu")))
    cue = ("robot_mask",) if model.cfg.cue_slot >= 0 else ()  # the gate's slot 0 or the arm's
    tau, area = model.cfg.in_use_tau or IN_USE_TAU, model.cfg.in_use_area or IN_USE_AREA
    offer = dict(in_use_tau=tau, in_use_area=area, seed_error=args.seed_error, seed_gain=args.seed_gain)
    readings = {"every_slot": dict(in_use_tau=0.0, in_use_area=0.0, seed_error=0.0, merge_gain=0.0),
                "rule": dict(in_use_tau=tau, in_use_area=area, seed_error=0.0, merge_gain=0.0),
                "offer": {**offer, "merge_gain": 0.0}, "recount": {**offer, "merge_gain": args.merge_gain}}
    rows, pooled = [], {name: ([], []) for name in readings}
    for f, data in enumerate(args.data):
        ds = episodes.Dataset.open(data)
        frames = Frames(ds, "all", "memory", with_masks=True, extras=cue if ds.has("robot_mask") else ())
        episode = np.repeat(np.arange(len(frames.lengths)), frames.lengths)
        for name, setting in readings.items():
            model.cfg = dataclasses.replace(model.cfg, **setting)
            torch.manual_seed(0)
            preds, in_use = read(model, frames)
            scores = metrics.slot_scores(preds, frames.masks, episode, model.cfg.num_slots, len(ds.legend))
            diff = metrics.slot_count_diff(in_use, frames.masks, len(ds.legend))
            pooled[name][0].append(diff == 0)
            pooled[name][1].append(episode + 1000 * f)
            rows.append({"data": data, "reading": name, **setting,
                         "miou_consistent": round(float(scores["miou_consistent"].mean()), 4),
                         "slots_in_use": round(float(in_use.mean()), 3), **summary(diff == 0, episode),
                         "entity_iou": {ds.legend.get(e, str(e)): round(float(v), 4)
                                        for e, v in enumerate(scores["entity_iou"])},
                         "slot_count_error": {k: round(v, 4) for k, v in
                                              metrics.slot_count_error(in_use, frames.masks, len(ds.legend)).items()}})
    every = [{"data": "all", "reading": name, **summary(np.concatenate(r), np.concatenate(e))}
             for name, (r, e) in pooled.items()]
    emit({"run": args.run, "step": ck.meta["step"], "arm_slot": model.cfg.arm_slot,
          "mask_sparsity": model.cfg.mask_sparsity, "seed_error": args.seed_error, "seed_gain": args.seed_gain,
          "merge_gain": args.merge_gain, "runs": rows + every}, args.json, args.save,
         title="--slots auto recounted: spare slots offered what no slot drew, split objects joined")


if __name__ == "__main__":
    main()
