"""What a model shows on frames: its slot metrics and its pictures, for training's periodic checks and evaluate."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from slotctl import metrics, precision
from slotctl.data import to_float


@torch.no_grad()
def forward_batches(model, images: torch.Tensor, device, batch: int = 64, robot: torch.Tensor | None = None,
                    depth: torch.Tensor | None = None, n: int | None = None):
    """(x, model(x)) over the first n (all) uint8 frames (N, H, W, 3) in batches, under the device's autocast;
    robot, depth: the frames' silhouettes and depths (N, H, W), where the model's encodes need them."""
    end = len(images) if n is None else min(n, len(images))
    for i in range(0, end, batch):
        j = min(i + batch, end)
        x = to_float(images[i:j], device)
        with precision.autocast(device):
            out = model(x, robot=None if robot is None else robot[i:j].to(device),
                        depth=None if depth is None else depth[i:j])
        yield x, out


@torch.no_grad()
def slot_metrics(model, images: torch.Tensor, gt: torch.Tensor, episode: np.ndarray, num_entities: int, device,
                 batch: int = 64, lpips_net=None, robot: torch.Tensor | None = None,
                 depth: torch.Tensor | None = None) -> dict:
    """Metrics over uint8 frames (N, H, W, 3) with ground-truth masks (N, H, W) and episode ids (N,); without
    masks (None) the reconstruction's alone, mIoU None. robot, depth: the frames' robot silhouettes and depths
    (N, H, W), where the model's encodes need them."""
    errs, lp, preds, in_use = [], [], [], []
    for x, out in forward_batches(model, images, device, batch, robot, depth):
        recon = out["recon"].float().clamp(0, 1)
        errs.append(metrics.mse(recon, x).cpu())
        preds.append(out["masks"][:, :, 0].float().argmax(1).cpu())
        in_use.append(out["keep"].sum(1).round().long().cpu() if "keep" in out else
                      torch.full((len(x),), model.cfg.num_slots))
        if lpips_net is not None:
            lp.append(lpips_net(recon.contiguous() * 2 - 1, x.contiguous() * 2 - 1).flatten().cpu())
    in_use = torch.cat(in_use).numpy()
    out = {"mse": float(torch.cat(errs).mean()), "lpips": float(torch.cat(lp).mean()) if lp else None,
           "slots_in_use": float(in_use.mean())}
    if gt is None:
        return {**out, "miou": None, "miou_consistent": None, "entity_iou": None, "edge_share": None,
                "visibility": None, "slot_count_accuracy": None, "slot_count_error": None}
    scores = metrics.slot_scores(torch.cat(preds), gt, episode, model.cfg.num_slots, num_entities)
    count_error = metrics.slot_count_error(in_use, gt, num_entities)
    return {**out, "miou": float(scores["miou"].mean()), "miou_consistent": float(scores["miou_consistent"].mean()),
            "entity_iou": scores["entity_iou"], "edge_share": scores["edge_share"], "visibility": scores["visibility"],
            "slot_count_accuracy": count_error.get("0", 0.0), "slot_count_error": count_error}


@torch.no_grad()
def slot_picture(model, images: torch.Tensor, device, path: Path, gt_masks: torch.Tensor | None = None,
                 robot: torch.Tensor | None = None, depth: torch.Tensor | None = None) -> None:
    """PNG rows per frame: input, reconstruction, slot argmax, [ground truth], each slot's masked reconstruction."""
    from slotctl.viz import save_png, slot_panel

    model.eval()
    x = to_float(images, device)
    with precision.autocast(device):
        out = model(x, robot=None if robot is None else robot.to(device), depth=depth)
    f = lambda t: t.float().cpu().numpy()  # noqa: E731
    save_png(path, slot_panel(f(x.permute(0, 2, 3, 1)), f(out["recon"].permute(0, 2, 3, 1)),
                              f(out["masks"][:, :, 0]), f(out["rgb"].permute(0, 1, 3, 4, 2)),
                              gt_masks=None if gt_masks is None else gt_masks.numpy(), n=len(images)))


@torch.no_grad()
def step_picture(world, z: torch.Tensor, a: torch.Tensor, nxt: torch.Tensor, device, path: Path, ctx=None) -> None:
    """Rows: I_t reconstructed, true I_t+1, predicted I_t+1 and, where the world has them, its masks (with the push
    drawn); ctx: the frames' context (KINet)."""
    from slotctl.loaders import to
    from slotctl.viz import colour, draw_push, grid, save_png, to_uint8

    world.eval()
    dev = torch.device(device)
    z, ctx = z.to(dev), to(ctx, dev)
    with precision.autocast(dev):
        now = world.decode(z, ctx)["recon"].float().clamp(0, 1)
        out = world.decode(world.step(z, a.to(dev)), ctx)
    pred = out["recon"].float().clamp(0, 1).permute(0, 2, 3, 1).cpu().numpy()
    labels = out["masks"][:, :, 0].float().argmax(1).cpu().numpy() if "masks" in out else None
    now = now.permute(0, 2, 3, 1).cpu().numpy()
    rows = [[draw_push(to_uint8(now[i]), a[i].tolist()), nxt[i].numpy(), to_uint8(pred[i])] +
            ([colour(labels[i])] if labels is not None else []) for i in range(len(z))]
    save_png(path, grid(rows))
