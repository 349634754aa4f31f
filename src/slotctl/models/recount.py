"""--slots auto at inference: the slots in use recounted by running slot attention again with one slot steered.

An object slot attention left to the background's slot is offered to a spare slot (`spare_offers`); one object split
over two slots loses one (`leave_outs`). Each frame keeps a retry only where the reconstruction says so."""

from __future__ import annotations

import torch
from torch import nn

from slotctl.models.slot_attention import FLOOR, log_share

PASSES = 2  # rounds of each, on the frames that took the last one's: two objects missed, or split
DRAWN = ("recon", "keep", "masks")  # what the retries read of a decode


def unexplained_region(err: torch.Tensor, thresh: float, grow: int = 12, dilate: int = 1) -> torch.Tensor:
    """(B, H, W) squared errors -> (B, H, W) in {0, 1}: the pixels of err > thresh 8-connected (within `grow` steps)
    to the frame's worst, widened by `dilate` pixels; all 0 where no pixel exceeds thresh."""
    bad = (err > thresh).float()[:, None]
    flat = (err * bad[:, 0]).flatten(1)
    blob = nn.functional.one_hot(flat.argmax(1), flat.shape[1]).float().view_as(bad) * bad
    for _ in range(grow):
        blob = nn.functional.max_pool2d(blob, 3, 1, 1) * bad
    for _ in range(dilate):
        blob = nn.functional.max_pool2d(blob, 3, 1, 1)
    return blob[:, 0]


def best_offer(frame: torch.Tensor, err: torch.Tensor, ok: torch.Tensor, n: int) -> torch.Tensor:
    """Per frame of n, the retry (index into P retries of frame (P,), error (P,), acceptable (P,)) of lowest error
    among the acceptable ones, the first on a tie; -1 where none is acceptable."""
    e = torch.where(ok, err, torch.inf)
    best = e.new_full((n,), torch.inf).scatter_reduce(0, frame, e, "amin")
    win = ok & (e == best[frame])
    index = torch.arange(len(frame), device=frame.device)
    first = torch.full((n,), len(frame), device=frame.device).scatter_reduce(0, frame[win], index[win], "amin")
    return torch.where(first < len(frame), first, -1)


def spare_offers(model, use: torch.Tensor, err: torch.Tensor, side: int, front: torch.Tensor):
    """Each frame's worst blob r (unexplained_region over cfg.seed_error), where it holds more error than
    cfg.seed_gain, offered to every slot off there: log r on its logits. Kept where the MSE falls by > seed_gain,
    the spare in use and every slot in use before still so."""
    region = unexplained_region(err, model.cfg.seed_error)
    worth = (err * region).mean((1, 2)) > model.cfg.seed_gain
    f, j = (~use & worth[:, None]).nonzero(as_tuple=True)
    row = log_share(nn.functional.adaptive_avg_pool2d(region[f, None], side).flatten(1))
    before, e0, pair = use[f], err.mean((1, 2))[f], torch.arange(len(f), device=use.device)

    def accept(got: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        return (got >= before).all(1) & got[pair, j] & (e < e0 - model.cfg.seed_gain)
    return f, j, row, accept, None


def touching(front: torch.Tensor, k: int) -> torch.Tensor:
    """(B, H, W) front-most slot per pixel -> (B, K, K) bool: slots i and j (i != j) share an 8-connected edge."""
    own = nn.functional.one_hot(front, k).permute(0, 3, 1, 2).float()  # (B, K, H, W)
    near = nn.functional.max_pool2d(own, 3, 1, 1)
    meet = torch.einsum("bihw,bjhw->bij", near, own) > 0
    return meet & ~torch.eye(k, dtype=torch.bool, device=front.device)


def leave_outs(model, use: torch.Tensor, err: torch.Tensor, side: int, front: torch.Tensor):
    """Every slot in use that touches another in use beside the frame's widest (the background's; two halves of one
    object meet, as may two of the table), left out of slot attention: FLOOR on its logits, and its z then that of a
    slot the rule reads off in the frame (left out, a slot still draws the tokens' mean), where there is one. Kept
    where the rule then reads it off, the others stay as they were and the MSE rises by < cfg.merge_gain."""
    k = use.shape[1]
    area = nn.functional.one_hot(front.flatten(1), k).sum(1)  # (B, K) pixels front-most
    other = use & (area < area.amax(1, keepdim=True))  # in use and not the widest
    f, j = (use & (touching(front, k) & other[:, None]).any(2)).nonzero(as_tuple=True)
    row = torch.full((len(f), side * side), FLOOR, device=use.device)
    pair = torch.arange(len(f), device=use.device)
    after, e0 = use[f].clone(), err.mean((1, 2))[f]
    after[pair, j] = False
    empty = torch.where((~use[f]).any(1), (~use[f]).float().argmax(1), -1)  # (P,): a slot off there, or -1

    def accept(got: torch.Tensor, e: torch.Tensor) -> torch.Tensor:
        return (got == after).all(1) & (e < e0 + model.cfg.merge_gain)
    return f, j, row, accept, empty


def retry(model, img: torch.Tensor, z: torch.Tensor, enc: tuple, robot: torch.Tensor | None, propose,
          drawn: dict | None = None) -> tuple[torch.Tensor, dict]:
    """Up to PASSES rounds: propose(model, use (b, K), err (b, H, W), side, front-most slot (b, H, W)) -> (frames f
    (P,), slots j (P,), logit rows (P, N), accept(use (P, K), mse (P,)), fill (P,) or None); f_slot again on those
    frames with row added to slot j's logits (beside the robot cue's bias), slot j's z then the frame's slot fill's
    where fill >= 0; each frame takes its acceptable retry of lowest MSE (best_offer). drawn: z's decode (DRAWN),
    where known. Returns z and that decode, a frame that took a retry with the retry's: no frame is decoded twice."""
    w, w_keys, bias = enc
    k, side, x = model.cfg.num_slots, img.shape[-1] // 2, img.float()
    z, idx = z.clone(), torch.arange(len(z), device=z.device)  # idx: the frames still retried
    pick = lambda t, i: None if t is None else t[i]  # noqa: E731
    if drawn is None:
        drawn = {key: v for key, v in model.decode(z, robot).items() if key in DRAWN}
    for _ in range(PASSES):
        out = {key: v[idx] for key, v in drawn.items()}
        err = (out["recon"].float().clamp(0, 1) - x[idx]).square().mean(1)  # (b, H, W)
        f, j, row, accept, fill = propose(model, out["keep"] > 0.5, err, side, out["masks"][:, :, 0].argmax(1))
        if len(f) == 0:
            break
        g, pair = idx[f], torch.arange(len(f), device=z.device)
        logits = torch.zeros(len(f), k, side * side, device=z.device)
        logits[pair, j] = row
        zz = model.attend(w[g], pick(w_keys, g), logits if bias is None else logits + bias[g])
        if fill is not None:  # slot j drawn as the slot `fill` the rule reads off in that frame
            has = fill >= 0
            zz[pair[has], j[has]] = z[g[has], fill[has]].to(zz.dtype)
        got = model.decode(zz, pick(robot, g))
        e = (got["recon"].float().clamp(0, 1) - x[g]).square().mean((1, 2, 3))
        first = best_offer(f, e, accept(got["keep"] > 0.5, e), len(idx))
        won = first >= 0
        if not won.any():
            break
        z[idx[won]] = zz[first[won]].to(z.dtype)
        drawn = {key: v.index_copy(0, idx[won], got[key][first[won]].to(v.dtype)) for key, v in drawn.items()}
        idx = idx[won]
    return z, drawn


def recount(model, img: torch.Tensor, z: torch.Tensor, enc: tuple, robot: torch.Tensor | None = None) -> torch.Tensor:
    """z (B, K, z_dim) of images (B, 3, H, W) recounted: spare slots offered what no slot drew (cfg.seed_error > 0),
    then split objects joined (cfg.merge_gain > 0). enc: f_enc's (W, W_keys) and the cue's attention bias or None."""
    drawn = None
    if model.cfg.seed_error > 0:
        z, drawn = retry(model, img, z, enc, robot, spare_offers)
    if model.cfg.merge_gain > 0:
        z, drawn = retry(model, img, z, enc, robot, leave_outs, drawn)
    return z
