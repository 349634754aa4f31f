"""Issue 53's count read off the reconstruction instead of a trained gate: slot i is in use where taking it out
changes the reconstruction, d_i > tau, with I_hat_{-i} = (I_hat - M^i R^i) / (1 - M^i) (the other slots' masks
renormalised over its pixels) and d_i = MSE(I_hat_{-i}, I_hat) (--against recon: from the slots alone, as a planner
has them; `--slots auto`'s rule, slot_effect) or MSE(I_hat_{-i}, I) - MSE(I_hat, I) (--against image). tau is
chosen on CALIBRATE's frames (training data) as the one whose count is right most often, then the count and the
consistent mIoU (the argmax over the slots in use) are measured on DATA's held-out frames, with the share of frames
counted short where the partition itself leaves an entity in view to no slot (short_unseparated). A model with f_keep
counts only the slots it keeps. RUN's slots are drawn all K (an auto run's own rule is set aside), so any fixed-K,
gated or auto run can be read; --area A also keeps a slot front-most on more than A of the pixels (`--slots auto`'s
IN_USE_AREA; 0, the default here: the effect alone).

    python benchmarks/slot_count_loo.py RUN DATA --calibrate TRAIN [--against recon|image] [--area A] [--frames 630]
"""

from __future__ import annotations

import argparse
import dataclasses

import numpy as np
import torch
from emit import emit

from slotctl import checkpoint, episodes, metrics
from slotctl.data import Frames
from slotctl.models.config import TransportConfig
from slotctl.models.transport import SlotTransport, slot_area, slot_effect
from slotctl.probes import forward_batches

TAUS = (0.0, 1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 3e-4, 5e-4, 1e-3)


@torch.no_grad()
def importance(model, frames: Frames, n: int, against: str,
               batch: int = 64) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """d (N, K) per slot, the share of pixels each is front-most on (N, K), masks (N, K, H, W) and the gate's keep
    (N, K) of the first n frames."""
    cue = frames.encode_inputs(slice(None)).get("robot")
    d, area, masks, keep = [], [], [], []
    for x, out in forward_batches(model, frames.images, torch.device("cpu"), batch, robot=cue, n=n):
        m, drawn = out["masks"].float(), (out["masks"] * out["rgb"]).float()
        if against == "recon":  # the rule --slots auto applies (models/transport.py)
            d.append(slot_effect(m, out["rgb"].float()))
        else:
            recon = drawn.sum(1)
            without = (recon[:, None] - drawn) / (1 - m).clamp_min(1e-6)  # (B, K, 3, H, W): I_hat_{-i}
            base = ((recon.clamp(0, 1) - x) ** 2).mean((1, 2, 3))
            d.append(((without.clamp(0, 1) - x[:, None]) ** 2).mean((2, 3, 4)) - base[:, None])
        area.append(slot_area(m))
        masks.append(m[:, :, 0])
        keep.append(out["keep"].float() if "keep" in out else torch.ones(m.shape[:2]))
    return torch.cat(d), torch.cat(area), torch.cat(masks), torch.cat(keep) > 0.5


def sweep(model, data: str, n: int | None, against: str, min_area: float = 0.0) -> list[dict]:
    """The count and consistent mIoU of every tau in TAUS (or a front-most share above min_area, where > 0) on
    data's frames (all splits, the first n)."""
    ds = episodes.Dataset.open(data)
    frames = Frames(ds, "all", "memory", with_masks=True, extras=("robot_mask",) if model.cfg.gated else ())
    n = len(frames) if n is None else min(n, len(frames))
    d, area, masks, keep = importance(model, frames, n, against)
    gt, e = frames.masks[:n], len(ds.legend)
    episode = np.repeat(np.arange(len(frames.lengths)), frames.lengths)[:n]
    unseparated = _unseparated(masks.argmax(1), gt, model.cfg.num_slots, e)
    rows = []
    for tau in TAUS:
        use = ((d > tau) | (area > min_area) if min_area > 0 else d > tau) & keep
        scores = metrics.slot_scores((masks * use[:, :, None, None]).argmax(1), gt, episode, model.cfg.num_slots, e)
        in_use = use.sum(1).numpy()
        error = metrics.slot_count_error(in_use, gt, e)
        short = metrics.slot_count_diff(in_use, gt, e) < 0
        rows.append({"tau": tau, "slot_count_accuracy": round(error.get("0", 0.0), 4),
                     "slot_count_error": {k: round(v, 4) for k, v in error.items()},
                     "slots_in_use": round(float(in_use.mean()), 3),
                     "miou_consistent": round(float(scores["miou_consistent"].mean()), 4), "n_images": n,
                     "short_unseparated": round(float((short & unseparated).mean()), 4)})
    return rows


def _unseparated(pred: torch.Tensor, gt: torch.Tensor, k: int, e: int) -> np.ndarray:
    """(N,) bool: frames where an entity in view is the majority of no slot's pixels in the argmax over every slot
    (the partition does not separate it, whatever the count reads)."""
    slot = torch.nn.functional.one_hot(pred.flatten(1).long(), k).float()  # (N, HW, K)
    ent = torch.nn.functional.one_hot(gt.flatten(1).long(), e).float()  # (N, HW, E)
    counts = torch.einsum("npk,npe->nke", slot, ent)
    major = torch.nn.functional.one_hot(counts.argmax(-1), e).bool() & (counts.sum(-1, keepdim=True) > 0)
    return (ent.sum(1).gt(0) & ~major.any(1)).any(1).numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("run")
    ap.add_argument("data", help="held-out episodes (every split is measured)")
    ap.add_argument("--calibrate", required=True, help="training episodes on which tau is chosen")
    ap.add_argument("--frames", type=int, default=630, help="calibration frames (the file's first)")
    ap.add_argument("--against", choices=("recon", "image"), default="recon")
    ap.add_argument("--area", type=float, default=0.0, help="also in use where front-most on more than this share")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--save", default=None)
    args = ap.parse_args()
    ck = checkpoint.load(args.run, kind="transport")
    cfg = dataclasses.replace(checkpoint.model_config(TransportConfig, ck), in_use_tau=0.0)  # every slot drawn
    model = SlotTransport(cfg)
    model.load_state_dict(ck.model)
    model.eval()
    calib = sweep(model, args.calibrate, args.frames, args.against, args.area)
    best = max(calib, key=lambda r: r["slot_count_accuracy"])
    held = sweep(model, args.data, None, args.against, args.area)
    chosen = next(r for r in held if r["tau"] == best["tau"])
    emit({"run": args.run, "data": args.data, "calibrate": args.calibrate, "against": args.against,
          "area": args.area, **chosen,
          "calibration": calib, "sweep": held}, args.json, args.save,
         title="Slots in use read off the reconstruction (leave one out)")


if __name__ == "__main__":
    main()
