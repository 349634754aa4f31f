"""Evaluation of a SlotTransport checkpoint on a dataset split: MSE, LPIPS, mIoU, consistent mIoU, a picture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from slotctl import checkpoint, episodes, precision
from slotctl.data import Frames
from slotctl.loaders import load_transport
from slotctl.probes import forward_batches, slot_metrics, slot_picture

NO_MASKS = ("mIoU needs ground-truth masks, which {data} lacks (imported recordings have none): the reconstruction "
            "error is measured alone")
LPIPS_HELP = ("the lpips AlexNet backbone needs torchvision's alexnet-owt-7be5be79.pth; put it in "
              "$TORCH_HOME/hub/checkpoints/ (default ~/.cache/torch/hub/checkpoints/) on a machine without network")


def lpips_model():
    """(model, None) with the pretrained AlexNet LPIPS, or (None, why) — never a random backbone."""
    import contextlib
    import io
    import warnings

    try:
        with warnings.catch_warnings(), contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            warnings.simplefilter("ignore")
            import lpips

            return lpips.LPIPS(net="alex", pretrained=True, verbose=False).eval(), None
    except Exception as exc:  # no network, no cached weights, or no torchvision
        return None, f"LPIPS unavailable: {type(exc).__name__}: {str(exc).splitlines()[0][:120]}; {LPIPS_HELP}"


def evaluate(ckpt: str | Path, data: str | Path, split: str = "valid", device: str = "cpu",
             picture: Path | None = None) -> dict:
    ck = checkpoint.load(ckpt, kind="transport")
    ds = episodes.Dataset.open(data)
    model = load_transport(ck).to(device)
    if ds.size != model.cfg.image_size:
        raise ValueError(f"{data}: images are {ds.size}px but {ck.path} was trained on {model.cfg.image_size}px")
    cue = model.cfg.cue_slot >= 0 and ds.has("robot_mask")  # without silhouettes the cue's slot is one more slot
    depth = (model.cfg.depth_target and ds.has("depth")) or model.cfg.depth_input  # an RGB-D encoder needs it
    frames = Frames(ds, split, "memory", with_masks=True,
                    extras=(("robot_mask",) if cue else ()) + (("depth",) if depth else ()))
    encode = frames.encode_inputs(slice(None))
    episode = np.repeat(np.arange(len(frames.lengths)), frames.lengths)
    net, why = lpips_model()
    dev = torch.device(device)
    torch.manual_seed(0)  # --recipe locatello2020 samples its initial slots: the same draws at every evaluation
    m = slot_metrics(model, frames.images, frames.masks, episode, len(ds.legend), dev, lpips_net=net, **encode)
    depth_error = _depth_error(model, frames, dev) if model.cfg.depth_target and depth else None
    if picture is not None:
        _picture(model, frames, dev, picture)
    masks = frames.masks is not None
    count_error = None if m["slot_count_error"] is None else {k: _round(v) for k, v in m["slot_count_error"].items()}
    return {"kind": "transport", "checkpoint": str(ck.path), "data": str(data), "split": split,
            "precision": precision.active(dev),
            "transport": model.cfg.transport, "robot_cue": model.cfg.robot_cue, "silhouettes": cue,
            "depth_input": model.cfg.depth_input,
            "step": ck.meta["step"], "mse": round(m["mse"], 6),
            "lpips": None if m["lpips"] is None else round(m["lpips"], 5), "lpips_error": why,
            "depth_mse": depth_error, "miou": _round(m["miou"]), "miou_consistent": _round(m["miou_consistent"]),
            "adaptive": model.cfg.adaptive, "in_use_tau": model.cfg.in_use_tau,
            "in_use_area": model.cfg.in_use_area, "seed_error": model.cfg.seed_error, "seed_gain": model.cfg.seed_gain,
            "merge_gain": model.cfg.merge_gain, "arm_slot": model.cfg.arm_slot,
            "slots_in_use": round(m["slots_in_use"], 3),
            "slot_count_accuracy": _round(m["slot_count_accuracy"]), "slot_count_error": count_error,
            "miou_error": None if masks else NO_MASKS.format(data=data),
            "visibility": _visibility(m["visibility"]) if masks else None,
            "entities": [{"name": ds.legend.get(e, str(e)), "iou": _round(m["entity_iou"][e]),
                          "edge_share": _round(m["edge_share"][e]), **_visibility(m["visibility"], e)}
                         for e in range(len(ds.legend))] if masks else [],
            "n_images": len(frames), "n_episodes": len(frames.lengths), "picture": str(picture) if picture else None}


@torch.no_grad()
def _depth_error(model, frames: Frames, device, batch: int = 64) -> float:
    """MSE of the drawn depth against depth_target (valid pixels), over every frame (held with its depth)."""
    from slotctl.metrics import depth_mse

    depth, total, i = frames.held["depth"], 0.0, 0
    for x, out in forward_batches(model, frames.images, device, batch, depth=depth):
        total += float(depth_mse(out["depth"], depth[i:i + len(x)])) * len(x)
        i += len(x)
    return round(total / len(frames), 6)


def _visibility(v: dict, e: int | None = None) -> dict:
    """metrics.by_visibility's figures, overall (e None) or of entity e, as JSON: IoU in view and partly hidden,
    and the share its slot claims while it is out of view, each with its count of frames."""
    pick = (lambda x: (x["n_all"], x["all"])) if e is None else (lambda x: (int(x["n"][e]), x["value"][e]))  # noqa: E731
    out = {}
    for name, key in (("in_view", "iou_in_view"), ("hidden", "iou_hidden"), ("out_of_view", "claim_out_of_view")):
        n, value = pick(v[name])
        out[key], out[f"n_{name}"] = _round(value), n
    return out


def _round(x: float | None) -> float | None:
    return None if x is None or np.isnan(x) else round(float(x), 4)


def _picture(model, frames: Frames, device, path: Path, n: int = 6) -> None:
    """Frames spread evenly over the split, with their ground truth."""
    idx = torch.from_numpy(frames.spread(n)[0])
    slot_picture(model, frames.images[idx], device, path, None if frames.masks is None else frames.masks[idx],
                 **frames.encode_inputs(idx))
