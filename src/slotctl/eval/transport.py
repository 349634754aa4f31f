"""Evaluation of a SlotTransport checkpoint on a dataset split: MSE, LPIPS, mIoU, consistent mIoU, a picture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from slotctl import checkpoint, episodes, precision
from slotctl.data import Frames, to_float
from slotctl.eval import metrics
from slotctl.loaders import load_transport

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


@torch.no_grad()
def slot_metrics(model, images: torch.Tensor, gt: torch.Tensor, episode: np.ndarray, num_entities: int, device,
                 batch: int = 64, lpips_net=None) -> dict:
    """Metrics over uint8 frames (N, H, W, 3) with ground-truth masks (N, H, W) and episode ids (N,); without
    masks (None) the reconstruction's alone, mIoU None."""
    errs, lp, preds = [], [], []
    for i in range(0, len(images), batch):
        x = to_float(images[i:i + batch], device)
        with precision.autocast(device):
            out = model(x)
        recon = out["recon"].float().clamp(0, 1)
        errs.append(metrics.mse(recon, x).cpu())
        preds.append(out["masks"][:, :, 0].float().argmax(1).cpu())
        if lpips_net is not None:
            lp.append(lpips_net(recon.contiguous() * 2 - 1, x.contiguous() * 2 - 1).flatten().cpu())
    out = {"mse": float(torch.cat(errs).mean()), "lpips": float(torch.cat(lp).mean()) if lp else None}
    if gt is None:
        return {**out, "miou": None, "miou_consistent": None, "entity_iou": None, "edge_share": None,
                "visibility": None}
    scores = metrics.slot_scores(torch.cat(preds), gt, episode, model.cfg.num_slots, num_entities)
    return {**out, "miou": float(scores["miou"].mean()), "miou_consistent": float(scores["miou_consistent"].mean()),
            "entity_iou": scores["entity_iou"], "edge_share": scores["edge_share"], "visibility": scores["visibility"]}


def evaluate(ckpt: str | Path, data: str | Path, split: str = "valid", device: str = "cpu",
             picture: Path | None = None, precision_choice: str = "auto") -> dict:
    precision.use(precision_choice)
    ck = checkpoint.load(ckpt, kind="transport")
    ds = episodes.Dataset.open(data)
    model = load_transport(ck).to(device)
    if ds.size != model.cfg.image_size:
        raise ValueError(f"{data}: images are {ds.size}px but {ck.path} was trained on {model.cfg.image_size}px")
    frames = Frames(ds, split, "memory", with_masks=True)
    episode = np.repeat(np.arange(len(frames.lengths)), frames.lengths)
    net, why = lpips_model()
    dev = torch.device(device)
    torch.manual_seed(0)  # --recipe locatello2020 samples its initial slots: the same draws at every evaluation
    m = slot_metrics(model, frames.images, frames.masks, episode, len(ds.legend), dev, lpips_net=net)
    if picture is not None:
        _picture(model, frames, dev, picture)
    masks = frames.masks is not None
    return {"kind": "transport", "checkpoint": str(ck.path), "data": str(data), "split": split,
            "precision": precision.active(dev),
            "transport": model.cfg.transport, "step": ck.meta["step"], "mse": round(m["mse"], 6),
            "lpips": None if m["lpips"] is None else round(m["lpips"], 5), "lpips_error": why,
            "miou": _round(m["miou"]), "miou_consistent": _round(m["miou_consistent"]),
            "miou_error": None if masks else NO_MASKS.format(data=data),
            "visibility": _visibility(m["visibility"]) if masks else None,
            "entities": [{"name": ds.legend.get(e, str(e)), "iou": _round(m["entity_iou"][e]),
                          "edge_share": _round(m["edge_share"][e]), **_visibility(m["visibility"], e)}
                         for e in range(len(ds.legend))] if masks else [],
            "n_images": len(frames), "n_episodes": len(frames.lengths), "picture": str(picture) if picture else None}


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


@torch.no_grad()
def slot_picture(model, images: torch.Tensor, device, path: Path, gt_masks: torch.Tensor | None = None) -> None:
    """PNG rows per frame: input, reconstruction, slot argmax, [ground truth], each slot's masked reconstruction."""
    from slotctl.viz import save_png, slot_panel

    model.eval()
    x = to_float(images, device)
    with precision.autocast(device):
        out = model(x)
    f = lambda t: t.float().cpu().numpy()  # noqa: E731
    save_png(path, slot_panel(f(x.permute(0, 2, 3, 1)), f(out["recon"].permute(0, 2, 3, 1)),
                              f(out["masks"][:, :, 0]), f(out["rgb"].permute(0, 1, 3, 4, 2)),
                              gt_masks=None if gt_masks is None else gt_masks.numpy(), n=len(images)))


def _picture(model, frames: Frames, device, path: Path, n: int = 6) -> None:
    """Frames spread evenly over the split, with their ground truth."""
    idx = torch.from_numpy(frames.spread(n)[0])
    slot_picture(model, frames.images[idx], device, path, None if frames.masks is None else frames.masks[idx])
