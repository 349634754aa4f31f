"""SlotTransport: shapes, masks, the transport algebra, learning, checkpoints, resume, DDP, evaluate."""

from __future__ import annotations

import json
import os
import pickle
import shutil
import subprocess
import sys

import pytest
import torch

from conftest import in_process, sigterm_once_logging, slotctl, slotctl_json
from slotctl import checkpoint, episodes
from slotctl.data import Frames, PairBatches
from slotctl.models.config import TransportConfig
from slotctl.models.recount import best_offer, leave_outs, spare_offers, touching, unexplained_region
from slotctl.models.transport import SlotTransport, in_use_rule, kept_masks, slot_area, slot_effect, transport
from slotctl.train.config import MASK_SPARSITY, SCHEDULES
from slotctl.train.transport import colour_explained, mask_sparsity

FAST = ["--batch", "4", "--ckpt-every", "1000", "--precision", "fp32"]


@pytest.mark.parametrize("ups, refine", [(3, False), (2, False), (0, False), (2, True), (0, True)])
def test_shapes_and_masks_sum_to_one(ups, refine):
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig(num_slots=4, dec_upsamples=ups, dec_refine=refine,
                                          rec_kernel=3 if refine else 1))
    # the last layer emits Phi and the logit (no ReLU after it); with dec_refine a 3x3 conv at full size does
    assert isinstance(model.f_dec.net[-1], torch.nn.Conv2d if refine or ups == 0 else torch.nn.ConvTranspose2d)
    assert model.f_rec.net[0].kernel_size == ((3, 3) if refine else (1, 1))
    assert model.f_dec.g == 64 // 2 ** ups  # the broadcast grid
    img = torch.rand(2, 3, 64, 64)
    out = model(img)
    assert out["slots"].shape == (2, 4, 68)  # slot_dim 64, then the slot's frame [p, s]
    assert out["masks"].shape == (2, 4, 1, 64, 64) and out["rgb"].shape == (2, 4, 3, 64, 64)
    assert out["recon"].shape == (2, 3, 64, 64)
    assert torch.allclose(out["masks"].sum(1), torch.ones(2, 1, 64, 64), atol=1e-5)
    pair = model.pair(img, img.flip(0))
    assert pair["recon_s"].shape == pair["recon_t"].shape == (2, 3, 64, 64)


def test_slots_off_draw_nothing_and_the_rest_still_partition_the_image():
    """--slots auto and gate: M^i over the slots kept only (k_i M^i / sum_j k_j M^j); a slot off claims no pixel."""
    masks = torch.softmax(torch.randn(2, 4, 1, 8, 8), dim=1)
    keep = torch.tensor([[1.0, 0.0, 1.0, 1.0], [1.0, 1.0, 0.0, 0.0]])
    m = kept_masks(masks, keep)
    assert torch.allclose(m.sum(1), torch.ones(2, 1, 8, 8), atol=1e-6)
    assert (m[0, 1] == 0).all() and (m[1, 2:] == 0).all()
    assert torch.allclose(m[1, :2], masks[1, :2] / masks[1, :2].sum(0, keepdim=True))


def test_a_slot_that_changes_nothing_is_off_and_the_rest_keep_their_objects():
    """--slots auto: slot i is in use where taking it out changes I_hat (d_i > tau). A grey table, a red and a blue
    square and a spare slot; in the second frame the blue square is gone, in the third back: its slot goes off and
    comes back, the table and the red square keep theirs."""
    side, tau = 16, 1e-4
    logits = torch.full((3, 4, 1, side, side), -8.0)
    logits[:, 0] = 0.0  # the table, everywhere
    logits[:, 1, :, 2:6, 2:6] = 8.0  # the red square, every frame
    logits[[0, 2], 2, :, 9:13, 9:13] = 8.0  # the blue square, not in frame 1
    masks = torch.softmax(logits, dim=1)
    rgb = torch.tensor([[0.5, 0.5, 0.5], [0.9, 0.1, 0.1], [0.1, 0.1, 0.9], [0.2, 0.8, 0.2]])
    rgb = rgb[None, :, :, None, None].expand(3, 4, 3, side, side)
    use = slot_effect(masks, rgb) > tau
    assert use.tolist() == [[True, True, True, False], [True, True, False, False], [True, True, True, False]]
    claim = kept_masks(masks, use.float()).argmax(1)[:, 0]
    assert (claim[:, 2:6, 2:6] == 1).all() and (claim[1, 9:13, 9:13] == 0).all()
    assert (claim[[0, 2], 9:13, 9:13] == 2).all()
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig(num_slots=5, in_use_tau=tau)).eval()
    img = torch.rand(2, 3, 64, 64)
    out = model(img)
    assert torch.equal(out["keep"].bool(), model.in_use(out["slots"])) and model.f_keep is None
    assert torch.allclose(out["masks"].sum(1), torch.ones(2, 1, 64, 64), atol=1e-5)
    assert "keep" not in model.train().pair(img, img.flip(0))  # trained as a fixed K: every slot drawn


def test_a_slot_that_owns_pixels_stays_in_use_though_it_draws_what_the_others_would():
    """--slots auto: a white arm over a white table changes I_hat by almost nothing when taken out (d_i <= tau), yet
    it is front-most on its pixels (a_i > area): in use. A spare slot owns none and stays off; with area 0 the effect
    alone reads the arm off."""
    side, tau, area = 16, 1e-4, 1e-3
    logits = torch.full((1, 3, 1, side, side), -8.0)
    logits[:, 0] = 0.0  # the white table, everywhere
    logits[:, 1, :, 4:10, 4:10] = 8.0  # the arm: 36 of 256 pixels, drawn nearly as white as the table
    masks = torch.softmax(logits, dim=1)
    rgb = torch.tensor([[0.95, 0.95, 0.95], [0.94, 0.94, 0.95], [0.2, 0.8, 0.2]])[None, :, :, None, None]
    rgb = rgb.expand(1, 3, 3, side, side)
    assert slot_effect(masks, rgb)[0, 1] < tau
    assert torch.allclose(slot_area(masks), torch.tensor([[220 / 256, 36 / 256, 0.0]]))
    assert in_use_rule(masks, rgb, tau, area).tolist() == [[True, True, False]]
    assert in_use_rule(masks, rgb, tau).tolist() == [[True, False, False]]


def test_the_unexplained_region_is_the_worst_blob_widened():
    """The pixels over the threshold connected to the frame's worst, one pixel wider; a second blob elsewhere is left
    for the next round, and a frame drawn everywhere within the threshold offers nothing."""
    err = torch.zeros(2, 16, 16)
    err[0, 2:5, 2:5] = 0.4  # the object no slot took
    err[0, 3, 3] = 0.6
    err[0, 10:13, 10:13] = 0.2  # a second, smaller error
    err[1] = 0.01
    r = unexplained_region(err, 0.05)
    want = torch.zeros(16, 16)
    want[1:6, 1:6] = 1
    assert torch.equal(r[0], want) and r[1].sum() == 0


def test_each_frame_takes_its_best_acceptable_offer_or_none():
    """Offers to spare slots, three frames: frame 0 has two acceptable (the lower error wins), frame 1 only an
    unacceptable one (keeps its slots), frame 2 a tie (the first)."""
    frame = torch.tensor([0, 0, 0, 1, 2, 2])
    err = torch.tensor([0.30, 0.10, 0.05, 0.01, 0.2, 0.2])
    ok = torch.tensor([True, True, False, False, True, True])
    assert best_offer(frame, err, ok, 3).tolist() == [1, -1, 4]


def test_a_spare_is_offered_the_blob_and_a_half_of_a_split_object_is_left_out():
    """One frame, slots 0 (the table), 1 and 2 in use, 3 off. The blob no slot drew goes to the spare slot 3 only, and
    a retry is kept where the MSE falls by the gain with every slot in use still so. Slots 1 and 2 touch (the two
    halves of one box) and the table touches them: each is tried left out, kept out where the MSE rises by less than
    merge_gain and the rest stay; slot 3, off, is not tried."""
    from types import SimpleNamespace

    cfg = SimpleNamespace(seed_error=0.05, seed_gain=1e-3, merge_gain=1e-4)
    model = SimpleNamespace(cfg=cfg)
    use = torch.tensor([[True, True, True, False]])
    err = torch.zeros(1, 16, 16)
    err[0, 10:13, 10:13] = 0.5
    front = torch.zeros(1, 16, 16, dtype=torch.long)
    front[0, 2:6, 2:5], front[0, 2:6, 5:8] = 1, 2
    f, j, row, accept, fill = spare_offers(model, use, err, 8, front)
    assert fill is None
    assert f.tolist() == [0] and j.tolist() == [3] and row.shape == (1, 64) and row.max() == 0 and row.min() < -20
    e0 = err.mean()
    got = torch.tensor([[True, True, True, True]])
    assert accept(got, e0[None] - 2e-3).tolist() == [True]
    assert accept(got, e0[None] - 5e-4).tolist() == [False]  # too small a gain
    assert accept(torch.tensor([[True, False, True, True]]), e0[None] - 2e-3).tolist() == [False]  # one lost
    assert touching(front, 4)[0].tolist() == [[False, True, True, False], [True, False, True, False],
                                              [True, True, False, False], [False] * 4]
    f, j, row, accept, fill = leave_outs(model, use, err, 8, front)
    assert f.tolist() == [0, 0, 0] and j.tolist() == [0, 1, 2] and (row == -30).all()
    assert fill.tolist() == [3, 3, 3]  # each left-out slot then drawn as slot 3, which the rule reads off
    joined = torch.tensor([[True, True, True, False], [True, False, True, False], [True, True, False, False]])
    assert accept(joined, e0 + torch.tensor([0.0, 5e-5, 2e-4])).tolist() == [False, True, False]
    assert accept(torch.tensor([[True, True, True, False]] * 3), e0.expand(3)).tolist() == [False] * 3


def test_offering_spare_slots_never_raises_a_frames_error():
    """--slots auto at inference (seed_error > 0): a frame's slots change only to a draw of lower MSE with more
    slots in use; every other frame keeps slot attention's; training never offers."""
    torch.manual_seed(0)
    img = torch.full((6, 3, 64, 64), 0.5)
    for b in range(6):
        img[b, :, 8 + 6 * b:20 + 6 * b, 10:22] = torch.tensor([0.9, 0.1, 0.1])[:, None, None]
        img[b, :, 40:50, 30 + 3 * b:40 + 3 * b] = torch.tensor([0.1, 0.2, 0.9])[:, None, None]
    cfg = TransportConfig(num_slots=5, in_use_tau=3e-3)
    model = SlotTransport(cfg).eval()
    with torch.no_grad():
        plain = model.slots(img)
        model.cfg = TransportConfig(**{**cfg.to_dict(), "seed_error": 1e-3, "seed_gain": 1e-4})
        offered = model.slots(img)
        before, after = model.decode(plain), model.decode(offered)
    e = [(o["recon"].clamp(0, 1) - img).square().mean((1, 2, 3)) for o in (before, after)]
    changed = (offered != plain).flatten(1).any(1)
    assert torch.equal(offered[~changed], plain[~changed])
    assert (e[1][changed] < e[0][changed] - 1e-4).all()
    assert (after["keep"][changed] >= before["keep"][changed]).all()
    with torch.no_grad():
        assert torch.allclose(model.train().slots(img), plain)


def test_the_keep_gate_decides_in_eval_and_learns_through_its_draws_in_training():
    """f_keep: eval keeps slots whose logit is above 0 (the same every call, what in_use says); training draws hard
    0/1 decisions whose gradient reaches f_keep (straight-through); every slot starts in use."""
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig(num_slots=5, adaptive=True)).eval()
    img = torch.rand(2, 3, 64, 64)
    a, b = model(img), model(img)
    assert torch.equal(a["keep"], b["keep"]) and set(a["keep"].unique().tolist()) <= {0.0, 1.0}
    assert torch.equal(a["keep"].bool(), model.in_use(a["slots"])) and a["keep"].all()  # open at the start
    assert torch.allclose(a["masks"].sum(1), torch.ones(2, 1, 64, 64), atol=1e-5)
    model.train()
    out = model.pair(img, img.flip(0))
    k = out["keep"].detach()
    assert torch.allclose(k, k.round(), atol=1e-6) and out["keep_logit"].shape == (4, 5)  # 0 or 1 (+ soft - soft)
    out["recon_t"].mean().backward()
    assert model.f_keep.net[0].weight.grad.abs().sum() > 0
    model.f_keep.drawing = False  # before keep_delay: every slot in use, whatever the logits
    torch.nn.init.constant_(model.f_keep.net[-1].bias, -10.0)
    assert model.pair(img, img.flip(0))["keep"].eq(1).all()
    fixed = SlotTransport(TransportConfig(num_slots=5))
    assert fixed.f_keep is None and fixed.in_use(a["slots"]).all() and "keep" not in fixed(img)


def test_same_image_gives_same_slots_in_the_same_order():
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig())
    img = torch.rand(3, 3, 64, 64)
    a, b = model.slots(img), model.slots(img[[2, 1, 0]])
    assert torch.allclose(a, b[[2, 1, 0]], atol=1e-5)  # no random slot sampling


def test_keys_see_what_a_pixel_shows_not_where_it_is():
    """On a uniform image the keys' inputs are the same at every interior pixel (only the CNN's padding shows at the
    borders); the values' inputs carry the position embedding. With key_position the keys carry it too."""
    torch.manual_seed(0)
    img = torch.full((1, 3, 64, 64), 0.7)
    w, keys = SlotTransport(TransportConfig()).f_enc(img)
    inner = lambda t: t.reshape(32, 32, -1)[6:-6, 6:-6].reshape(-1, t.shape[-1])  # noqa: E731
    assert torch.allclose(inner(keys[0]), inner(keys[0])[:1].expand(20 * 20, -1), atol=1e-5)
    assert inner(w[0]).std(0).max() > 1e-2
    assert SlotTransport(TransportConfig(key_position=True)).f_enc(img)[1] is None  # keys = values' inputs


def test_keys_see_position_while_it_fades_out():
    """key_pos scales the position embedding in the keys: 1 gives the values' inputs exactly, 0.5 half-way; it is
    a buffer, so a checkpoint keeps it, and a state dict from before it existed loads with 0 (no position)."""
    from slotctl.train.transport import key_pos

    assert [key_pos(s, 4) for s in (0, 3, 4, 6, 8, 100)] == [1.0, 1.0, 1.0, 0.5, 0.0, 0.0]
    assert key_pos(0, 0) == 0.0
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig())
    img = torch.rand(2, 3, 64, 64)
    w, _ = model.f_enc(img)
    model.f_enc.key_pos.fill_(1.0)
    w1, keys1 = model.f_enc(img)
    assert torch.equal(w1, w) and torch.allclose(keys1, w, atol=1e-6)
    model.f_enc.key_pos.fill_(0.5)
    assert not torch.allclose(model.f_enc(img)[1], keys1, atol=1e-3)
    state = model.state_dict()
    assert float(state["f_enc.key_pos"]) == 0.5
    fresh = SlotTransport(TransportConfig())
    fresh.f_enc.key_pos.fill_(0.7)
    fresh.load_state_dict({k: v for k, v in state.items() if k != "f_enc.key_pos"})
    assert float(fresh.f_enc.key_pos) == 0.0


def test_checkpoints_without_new_fields_load_as_trained():
    """A run from before a field existed must load as it was trained, not with today's default: position in its
    keys, an 8 x 8 broadcast grid at 64 px (three upsampling stages), slots without frames, all iterations trained,
    f_dec's full-resolution refinement and f_rec's 3x3 kernel."""
    class Old:
        meta = {"model": {k: v for k, v in TransportConfig(dec_upsamples=1, slot_frames=True, bilevel=True).to_dict().items()
                          if k not in ("key_position", "dec_upsamples", "slot_frames", "bilevel", "dec_refine",
                                       "rec_kernel")}}
    cfg = checkpoint.model_config(TransportConfig, Old())
    assert cfg.key_position is True and cfg.dec_upsamples == 3 and cfg.slot_frames is False and cfg.bilevel is False
    assert cfg.dec_refine is True and cfg.rec_kernel == 3  # f_dec's full-resolution stage and f_rec's 3x3 kernel


def test_slot_frames_are_the_attention_centroid_and_spread():
    """p = attention-weighted mean position, s = the spread: a slot attending to one 2 x 2 block sits at its centre
    with a pixel-sized spread; one attending everywhere sits at the image centre with a uniform's spread."""
    from slotctl.models.slot_attention import centres, frames

    coords = centres(8, 8).flatten(0, 1)
    attn = torch.full((1, 2, 64), 1e-8)
    block = torch.zeros(8, 8)
    block[2:4, 5:7] = 1
    attn[0, 0] += block.flatten()
    attn[0, 1] += 1.0
    f = frames(attn, coords, min_scale=0.0)
    cell = 2 / 8
    assert torch.allclose(f[0, 0, :2], torch.tensor([-1 + 3 * cell, -1 + 6 * cell]), atol=1e-5)
    assert torch.allclose(f[0, 0, 2:], torch.full((2,), cell / 2), atol=1e-4)
    assert torch.allclose(f[0, 1], torch.tensor([0.0, 0.0, (63 / 192) ** 0.5 * 1.0, (63 / 192) ** 0.5]), atol=1e-4)
    model = SlotTransport(TransportConfig(num_slots=3))
    z = model.slots(torch.rand(2, 3, 64, 64))
    assert z.shape == (2, 3, model.cfg.z_dim) == (2, 3, 68)
    assert z[..., 64:66].abs().max() < 1 and (z[..., 66:] > 0).all()


def test_slot_frames_decoder_moves_the_drawing_with_the_position():
    """With slot_frames f_dec draws a slot in its own frame: moving p by two grid cells moves its alpha logit by as
    many cells' pixels (away from the borders, where the convolutions' padding differs), the same slot vector."""
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig(num_slots=2))  # 16 x 16 grid, 4 px a cell
    z = torch.randn(1, 2, 64)
    frame = torch.tensor([[[-0.25, -0.25, 0.2, 0.3], [0.1, 0.0, 0.5, 0.5]]])
    moved = frame + torch.tensor([2 * 2 / 16, 1 * 2 / 16, 0, 0])  # 2 cells down, 1 right
    a = model.f_dec(torch.cat([z, frame], -1))[1][0, 0, 0]
    b = model.f_dec(torch.cat([z, moved], -1))[1][0, 0, 0]
    assert torch.allclose(b[8 + 16:-16, 4 + 16:-16], a[16:-16 - 8, 16:-16 - 4], atol=1e-4)
    assert not torch.allclose(a, b, atol=1e-2)


def test_bilevel_slot_attention_trains_only_its_last_iteration():
    """BO-QSA: the same slots as the plain loop; the gradient is that of one iteration started from the (constant)
    slots of the first iters - 1, and what reaches that starting point goes straight to the learned init."""
    from slotctl.models.slot_attention import SlotAttention

    torch.manual_seed(0)
    x = torch.randn(1, 20, 8)
    plain = SlotAttention(3, 16, 8, iters=3)
    bilevel = SlotAttention(3, 16, 8, iters=3, bilevel=True)
    bilevel.load_state_dict(plain.state_dict())
    assert torch.allclose(plain(x)[0], bilevel(x)[0])
    with torch.no_grad():
        plain.iters = 2
        start = plain(x)[0]  # the slots the last iteration starts from
    last = SlotAttention(3, 16, 8, iters=1)
    last.load_state_dict({**plain.state_dict(), "init": start})
    for m in (bilevel, last):
        m(x)[0].square().sum().backward()
    for (name, a), b in zip(bilevel.named_parameters(), last.parameters()):
        assert torch.allclose(a.grad, b.grad, atol=1e-6), name


def test_transport_with_source_equal_target_is_the_plain_decode():
    torch.manual_seed(0)
    phi = torch.randn(2, 5, 8, 8, 8)
    hard = torch.nn.functional.one_hot(torch.randint(0, 5, (2, 8, 8)), 5).permute(0, 3, 1, 2)[:, :, None].float()
    assert torch.equal(transport(phi, hard, phi, hard), phi)  # binary masks: exactly Phi
    soft = torch.softmax(torch.randn(2, 5, 1, 8, 8), dim=1)
    # soft masks: (1 - M)^2 Phi + M Phi = Phi - M (1 - M) Phi
    assert torch.allclose(transport(phi, soft, phi, soft), phi - soft * (1 - soft) * phi, atol=1e-6)
    model = SlotTransport(TransportConfig(transport=False))
    img = torch.rand(2, 3, 64, 64)
    assert torch.allclose(model.pair(img, img)["recon_t"], model(img)["recon"], atol=1e-5)


def test_transport_uses_the_source():
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig())
    tgt = torch.rand(2, 3, 64, 64)
    a = model.pair(torch.rand(2, 3, 64, 64), tgt)["recon_t"]
    b = model.pair(torch.rand(2, 3, 64, 64), tgt)["recon_t"]
    assert not torch.allclose(a, b)


def test_transport_fades_in_from_the_plain_decode():
    from slotctl.train.transport import transport_mix

    assert [transport_mix(s, 4) for s in (0, 3, 4, 6, 8, 100)] == [0.0, 0.0, 0.0, 0.5, 1.0, 1.0]
    assert transport_mix(0, 0) == 1.0
    torch.manual_seed(0)
    model = SlotTransport(TransportConfig())
    plain = SlotTransport(TransportConfig(transport=False))
    plain.load_state_dict(model.state_dict())
    src, tgt = torch.rand(2, 3, 64, 64), torch.rand(2, 3, 64, 64)
    off, half, full = (model.pair(src, tgt, mix)["recon_t"] for mix in (0.0, 0.5, 1.0))
    assert torch.equal(off, plain.pair(src, tgt)["recon_t"])
    assert torch.equal(full, model.pair(src, tgt)["recon_t"])
    assert not torch.allclose(half, off) and not torch.allclose(half, full)
    # the fade as one-channel weights equals the interpolation (1 - mix) Phi_T + mix Phi_{T<-S}
    phi_s, phi_t = torch.randn(2, 2, 5, 8, 8, 8).unbind(0)
    m_s, m_t = torch.softmax(torch.randn(2, 2, 5, 1, 8, 8), dim=2).unbind(0)
    lerp = torch.lerp(phi_t, transport(phi_s, m_s, phi_t, m_t), 0.3)
    assert torch.allclose(transport(phi_s, m_s, phi_t, m_t, 0.3), lerp, atol=1e-6)


def test_transport_variants_compose_as_their_equations():
    """source-masks: I_hat_T = sum_i M_S^i f_rec(Phi_{T<-S}^i); refine: I_hat_T = f_rec(sum_i M_T^i Phi_{T<-S}^i),
    and at inference f_rec(sum_i M^i Phi^i). Both fade in from the plain decode."""
    torch.manual_seed(0)
    src, tgt = torch.rand(2, 3, 32, 32), torch.rand(2, 3, 32, 32)
    for variant in ("source-masks", "refine"):
        model = SlotTransport(TransportConfig(image_size=32, num_slots=3, transport_variant=variant))
        d_s, d_t = model.decode(model.slots(src)), model.decode(model.slots(tgt))
        phi = transport(d_s["phi"], d_s["masks"], d_t["phi"], d_t["masks"])  # Phi_{T<-S}
        if variant == "source-masks":
            want = (d_s["masks"] * model.f_rec(phi)).sum(1)
        else:
            want = model.f_rec((d_t["masks"] * phi).sum(1, keepdim=True))[:, 0]
            assert torch.allclose(d_t["recon"], model.f_rec((d_t["masks"] * d_t["phi"]).sum(1, keepdim=True))[:, 0])
        assert torch.allclose(model.pair(src, tgt)["recon_t"], want, atol=1e-5), variant
        assert torch.allclose(model.pair(src, tgt, 0.0)["recon_t"], d_t["recon"], atol=1e-5), variant
    with pytest.raises(ValueError, match="needs the transport"):
        TransportConfig(transport=False, transport_variant="refine").validate()
    with pytest.raises(ValueError, match="must be one of"):
        TransportConfig(transport_variant="sideways").validate()


def test_compiled_forward_follows_the_schedules():
    """torch.compile (`train-transport --compile`) computes what eager does, and sees each step's transport weight
    and the key_pos buffer the loop sets in place (not the values it was compiled with)."""
    from slotctl.train.loop import compiled, compiled_graphs

    torch.manual_seed(0)
    model = SlotTransport(TransportConfig(image_size=16, num_slots=3))
    fast = compiled(model)
    src, tgt = torch.rand(2, 3, 16, 16), torch.rand(2, 3, 16, 16)
    for mix, kp in ((0.0, 1.0), (0.5, 0.3), (1.0, 0.0)):
        model.f_enc.key_pos.fill_(kp)
        want, got = model(src, tgt, mix=mix)["recon_t"], fast(src, tgt, mix=mix)["recon_t"]
        assert torch.allclose(got, want, atol=1e-5), (mix, kp, float((got - want).abs().max()))
    assert compiled_graphs() > 0


def test_training_reduces_the_loss(trained):
    run, result = trained
    for key in ("steps", "seconds", "img_per_s", "final_loss", "checkpoint"):
        assert key in result
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    losses = [r["loss"] for r in rows if "loss" in r]
    assert result["steps"] == 60 and losses[-1] < 0.5 * losses[0], losses
    assert result["compiled_graphs"] == 0  # eager unless --compile
    assert any("eval_miou" in r for r in rows)
    assert list((run / "images").glob("step_*.png"))
    mix = {r["step"]: r["transport_mix"] for r in rows if "transport_mix" in r}
    assert 0 < mix[25] < 1 and mix[60] == 1.0, mix  # fading in at step 25 (off for the first 20), then on
    kp = {r["step"]: r["key_pos"] for r in rows if "key_pos" in r}
    assert 0 < kp[25] < 1 and kp[50] == kp[60] == 0.0, kp  # position in the keys for 20 steps, fading out by 40
    assert float(checkpoint.load(run).model["f_enc.key_pos"]) == 0.0


def test_checkpoint_metadata_and_info(trained, small_dataset):
    run, _ = trained
    ck = checkpoint.load(run, kind="transport")
    for key in ("schema_version", "kind", "slotctl_version", "model", "train", "dataset", "step", "metrics"):
        assert key in ck.meta
    assert ck.meta["dataset"]["path"] == str(small_dataset[0]) and len(ck.meta["dataset"]["fingerprint"]) == 16
    info = slotctl_json("info", run)
    assert info["kind"] == "transport" and info["step"] == 60
    # the plan and the schedules in steps: 60 steps, warm-up and key fade at a third of them (the fixture's 0.333),
    # the robot cue's target (on: the data has silhouettes) after the default 0.05
    assert info["planned_steps"] == 60
    assert info["schedule_steps"] == {"transport_warmup": 20, "key_fade": 20, "cue_delay": 3, "keep_delay": 0,
                                     "sparse_delay": 0}
    assert info["precision"] in ("bf16", "fp32") and "planned steps" in slotctl("info", run).stderr
    model = SlotTransport(TransportConfig(**ck.meta["model"]))
    model.load_state_dict(ck.model)  # round trip into a fresh model


def test_evaluate_reports_every_metric(trained, small_dataset, tmp_path):
    run, _ = trained
    out = slotctl_json("evaluate", run, small_dataset[0], "--split", "all", "--out", tmp_path / "eval.png")
    for key in ("kind", "mse", "lpips", "lpips_error", "miou", "miou_consistent", "n_images", "slot_count_accuracy"):
        assert key in out
    assert out["adaptive"] is False and out["slots_in_use"] == 5  # a fixed K: every slot, in every frame
    assert 0 <= out["slot_count_accuracy"] <= 1 and abs(sum(out["slot_count_error"].values()) - 1) < 1e-3
    assert out["slot_count_error"].get("0", 0) == out["slot_count_accuracy"]
    assert out["kind"] == "transport" and out["n_images"] == 8 and 0 < out["mse"] < 1
    assert 0 <= out["miou_consistent"] <= out["miou"] <= 1
    assert out["lpips"] is not None or "alexnet" in out["lpips_error"].lower()
    assert [e["name"] for e in out["entities"]][:2] == ["background", "robot"]
    assert all(e["iou"] is None or 0 <= e["iou"] <= 1 for e in out["entities"])
    assert (tmp_path / "eval.png").stat().st_size > 0


def test_resume_matches_an_uninterrupted_run(small_dataset, tmp_path):
    data = small_dataset[0]
    # transport off for steps 0-1, fading in across the resume (2-3), then on; position in the keys fading out
    fade = ["--transport-warmup", "0.333", "--key-fade", "0.333"]  # 2 of the 6 steps
    slotctl("train-transport", data, "--out", tmp_path / "full", "--steps", "6", *fade, *FAST, "--ckpt-every", "3")
    # a kill after step 3's checkpoint: the same run directory with `latest` still at step 3
    shutil.copytree(tmp_path / "full", tmp_path / "half")
    (tmp_path / "half" / "step_0000006.pt").unlink()
    (tmp_path / "half" / "latest").write_text("step_0000003.pt\n")
    for changed in (["--transport-warmup", "0.1"], ["--key-fade", "0.1"], ["--cue-delay", "0.2"], ["--lr", "0.01"],
                    ["--batch", "2"], ["--flip"], ["--dec-upsamples", "1"], ["--no-slot-frames"], ["--no-bilevel"]):
        args = ["--batch", "4", *FAST[2:], *changed]  # FAST with the changed flag last (it wins)
        proc = in_process("train-transport", data, "--out", tmp_path / "half", "--steps", "6", "--resume", *args)
        flag = changed[0].replace("--no-", "--")  # the error names --slot-frames for --no-slot-frames (and --bilevel)
        assert proc.returncode == 2 and flag in proc.stderr and len(proc.stderr.strip().splitlines()) == 1
    # without --transport-warmup/--key-fade the resumed run keeps its own (2 steps), not the default
    slotctl("train-transport", data, "--out", tmp_path / "half", "--steps", "6", "--resume", *FAST)
    a, b = checkpoint.load(tmp_path / "full"), checkpoint.load(tmp_path / "half")
    assert a.meta["step"] == b.meta["step"] == 6 and a.meta["planned_steps"] == b.meta["planned_steps"] == 6
    want = {"transport_warmup": 2, "key_fade": 2, "cue_delay": 1, "keep_delay": 0, "sparse_delay": 0}  # fixed K
    assert a.meta["schedule_steps"] == b.meta["schedule_steps"] == want
    # Equal up to float rounding: oneDNN may pick another summation order in a fresh process (buffer alignment),
    # which shows as ~1e-9 differences; a wrong batch, lost optimizer state or a skipped step shows as >= 1e-6.
    for k in a.model:
        diff = float((a.model[k] - b.model[k]).abs().max())
        assert torch.allclose(a.model[k], b.model[k], rtol=1e-6, atol=1e-9), (k, diff)


def test_sigterm_saves_the_current_step_and_resumes_to_the_same_weights(small_dataset, tmp_path):
    """A cluster's time limit sends SIGTERM: the run saves the step it is at (no --ckpt-every checkpoint reached),
    exits 143, and --resume ends on the weights of an uninterrupted run."""
    data, args = small_dataset[0], ["--steps", "60", *FAST]  # FAST checkpoints every 1,000 steps: none on the way
    run = tmp_path / "term"
    proc = sigterm_once_logging("train-transport", data, "--out", run, *args, run=run)  # after step 25's log line
    assert proc.returncode == 143 and "--resume" in proc.stderr and "Traceback" not in proc.stderr, proc.stderr
    assert 25 <= checkpoint.load(run).meta["step"] < 60
    slotctl("train-transport", data, "--out", run, "--resume", *args)
    slotctl("train-transport", data, "--out", tmp_path / "full", *args)
    a, b = checkpoint.load(tmp_path / "full"), checkpoint.load(run)
    assert a.meta["step"] == b.meta["step"] == 60
    for k in a.model:  # up to float rounding, as in the resume test above
        assert torch.allclose(a.model[k], b.model[k], rtol=1e-6, atol=1e-9), k


def test_flip_mirrors_both_images_of_half_the_pairs(small_dataset):
    frames = Frames(episodes.Dataset.open(small_dataset[0]), "train", "memory")
    (s0, t0), (s1, t1) = PairBatches(frames, 64, 0)[3], PairBatches(frames, 64, 0, flip=True)[3]
    mirrored = ~(s0 == s1).flatten(1).all(1)  # the same pairs; these ones changed
    assert 16 < int(mirrored.sum()) < 48
    m = mirrored[:, None, None, None]
    assert torch.equal(s1, torch.where(m, s0.flip(2), s0)) and torch.equal(t1, torch.where(m, t0.flip(2), t0))


def test_resume_keeps_the_runs_decoder(small_dataset, tmp_path):
    """Without --dec-upsamples / --slot-frames / --bilevel a resumed run keeps its own model, whatever today's
    default is."""
    run = tmp_path / "run"
    slotctl("train-transport", small_dataset[0], "--out", run, "--steps", "1", "--dec-upsamples", "1",
            "--no-slot-frames", "--no-bilevel", *FAST)
    slotctl("train-transport", small_dataset[0], "--out", run, "--steps", "2", "--resume", *FAST)
    ck = checkpoint.load(run)
    assert ck.meta["step"] == 2 and ck.meta["model"]["dec_upsamples"] == 1 and ck.meta["model"]["slot_frames"] is False
    assert ck.meta["model"]["bilevel"] is False


def test_colour_explained_by_the_masks():
    """A red square on white: masks that follow it explain all the colour variance, fixed halves or one slot none."""
    img = torch.ones(1, 3, 8, 8)
    img[:, 1:, 2:4, 2:4] = 0  # red square
    square = torch.zeros(1, 1, 8, 8)
    square[..., 2:4, 2:4] = 1
    follows = torch.stack([square, 1 - square], dim=1)
    halves = torch.zeros(1, 2, 1, 8, 8)
    halves[:, 0, ..., :4], halves[:, 1, ..., 4:] = 1, 1  # each half holds the same mix of colours
    one = torch.stack([torch.ones(1, 1, 8, 8), torch.zeros(1, 1, 8, 8)], dim=1)
    assert float(colour_explained(img, follows)) == pytest.approx(1.0)
    assert float(colour_explained(img, one)) == pytest.approx(0.0, abs=1e-6)
    assert float(colour_explained(img, halves)) < 0.1
    arm = torch.zeros(1, 8, 8)
    arm[:, 5:] = 1  # a dark arm along the bottom, slot 0's under the robot cue, and the square in slot 1 with the table
    img[:, :, 5:] = 0.2
    given = torch.stack([arm[:, None], 1 - arm[:, None]], dim=1)
    assert float(colour_explained(img, given)) > 0.5  # the arm alone looks like a partition ...
    assert float(colour_explained(img, given, 1 - arm)) == pytest.approx(0.0, abs=1e-6)  # ... off it, nothing found


def test_stuck_slots_restart_from_a_fresh_initialisation(small_dataset, tmp_path):
    """Untrained slots' masks do not follow the image: the check restarts the run once (--restarts 1), with a
    new seed's weights and the warm-ups counted again from there; a resume across the restart stays exact."""
    data = small_dataset[0]
    full = tmp_path / "full"
    args = ["--steps", "6", "--transport-warmup", "0.5", "--restart-check", "0.333", "--restart-after", "1", *FAST,
            "--ckpt-every", "3"]
    result = slotctl_json("train-transport", data, "--out", full, *args)
    assert result["restarts"] == 1
    rows = [json.loads(x) for x in (full / "metrics.jsonl").read_text().splitlines()]
    restarts = [r for r in rows if "restart" in r]
    assert [r["step"] for r in restarts] == [2] and "colour variance" in restarts[0]["why"]
    mix = {r["step"]: r["transport_mix"] for r in rows if "transport_mix" in r}
    ck = checkpoint.load(full)
    assert ck.meta["init"]["restarts"] == 1 and ck.meta["init"]["origin"] == 2
    assert mix[6] == 0.0  # 3 steps since the restart: the transport has not begun to fade in again
    assert "restarts" in slotctl("info", full).stderr and slotctl_json("info", full)["init"]["restarts"] == 1
    plain = slotctl_json("train-transport", data, "--out", tmp_path / "plain", *args, "--restarts", "0")
    assert plain["restarts"] == 0
    # stuck past half of the run (step 2 of 3): the model is kept, not restarted, and the run says so
    late = slotctl("train-transport", data, "--out", tmp_path / "late", *args[2:], "--restart-check", "0.5",
                   "--steps", "3", "--json")
    assert json.loads(late.stdout)["restarts"] == 0
    assert "past half of the run, so no restart" in " ".join(late.stderr.split())
    rows = [json.loads(x) for x in (tmp_path / "late" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows if "stuck_kept" in r] == [2] and not any("restart" in r for r in rows)
    shutil.copytree(full, tmp_path / "half")  # killed after step 3: one step after the restart
    (tmp_path / "half" / "step_0000006.pt").unlink()
    (tmp_path / "half" / "latest").write_text("step_0000003.pt\n")
    slotctl("train-transport", data, "--out", tmp_path / "half", *args, "--resume")
    b = checkpoint.load(tmp_path / "half")
    assert b.meta["init"] == ck.meta["init"]
    for k in ck.model:
        assert torch.allclose(ck.model[k], b.model[k], rtol=1e-6, atol=1e-9), k


def test_candidates_keep_the_lowest_held_out_reconstruction_error(small_dataset, tmp_path):
    """--candidates 3: three initialisations (seeds 0, 1000, 2000) each trained to the check (step 2 after its
    start), each kept under candidates/; the one with the lowest held-out MSE (not stuck, where any is not) goes on
    from step 6, its own weights and its own schedules' steps (origin 4: two steps in)."""
    data, run = small_dataset[0], tmp_path / "run"
    out = slotctl_json("train-transport", data, "--out", run, "--steps", "12", "--candidates", "3",
                       "--restart-check", "0.167", "--restart-after", "1", "--transport-warmup", "0.5", *FAST[:-4],
                       "--ckpt-every", "6", "--precision", "fp32")
    tried, k = out["candidates"], out["chosen"]
    assert [c["seed"] for c in tried] == [0, 1000, 2000] and [c["origin"] for c in tried] == [0, 2, 4]
    pool = [c for c in tried if not c["stuck"]] or tried
    assert tried[k]["score"] == min(c["score"] for c in pool) and out["restarts"] == 0
    chosen, at_6 = checkpoint.load(run / "candidates" / f"c{k}"), checkpoint.load(run / "step_0000006.pt")
    assert chosen.meta["step"] == 2 * k + 2 and chosen.meta["candidate"]["seed"] == 1000 * k
    for name in chosen.model:  # the run went on from the chosen candidate's weights
        assert torch.equal(chosen.model[name], at_6.model[name]), name
    assert checkpoint.load(run).meta["init"]["chosen"] == k
    said = slotctl("info", run).stderr
    assert "candidates" in said and "reconstruction" in said  # the row that lists the scores


def test_a_stuck_candidate_gets_a_successor_when_only_its_start_fits(small_dataset, tmp_path):
    """--candidates 2 where the second one's check would end past half of the run (a slow machine plans fewer
    steps): the first one, stuck at its check (step 6 of 14), is not kept as it is; the second starts there, by half
    of the run, as a restart would."""
    data, run = small_dataset[0], tmp_path / "run"
    out = slotctl_json("train-transport", data, "--out", run, "--steps", "14", "--candidates", "2",
                       "--restart-check", "0.43", "--restart-after", "1", "--transport-warmup", "0.5", *FAST[:-4],
                       "--ckpt-every", "7", "--precision", "fp32")
    tried = out["candidates"]
    assert tried[0]["stuck"] and [c["origin"] for c in tried] == [0, 6]
    assert [c["seed"] for c in tried] == [0, 1000] and out["chosen"] in (0, 1)


class _Evil:
    def __reduce__(self):
        return (os.system, ("echo pwned > /dev/null",))


def test_bad_checkpoints_are_refused(trained, small_dataset, tmp_path):
    run, _ = trained
    good = checkpoint.resolve(run)
    raw = torch.load(good, weights_only=True)
    cases = {}
    cases["garbage"] = tmp_path / "garbage.pt"
    cases["garbage"].write_bytes(b"not a checkpoint at all")
    cases["truncated"] = tmp_path / "truncated.pt"
    cases["truncated"].write_bytes(good.read_bytes()[:5000])
    newer = dict(raw, meta=json.dumps({**json.loads(raw["meta"]), "schema_version": 99}))
    torch.save(newer, cases.setdefault("newer", tmp_path / "newer.pt"))
    kind = dict(raw, meta=json.dumps({**json.loads(raw["meta"]), "kind": "dynamics"}))
    torch.save(kind, cases.setdefault("wrong_kind", tmp_path / "kind.pt"))
    tampered = dict(raw, model={k: v + 1 if v.is_floating_point() else v for k, v in raw["model"].items()})
    torch.save(tampered, cases.setdefault("tampered", tmp_path / "tampered.pt"))
    cases["pickle"] = tmp_path / "evil.pt"
    with open(cases["pickle"], "wb") as fh:
        pickle.dump({"meta": "{}", "model": _Evil(), "state": {}}, fh)
    for name, path in cases.items():  # the pickle through a real process: nothing of it could run in the tests' own
        args = ("evaluate", path, small_dataset[0])
        proc = slotctl(*args, check=False) if name == "pickle" else in_process(*args)
        assert proc.returncode == 2, (name, proc.stderr)
        lines = proc.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error:") and "Traceback" not in proc.stderr, (name, lines)
    assert "schema_version 99" in slotctl("info", cases["newer"], check=False).stderr
    wrong = slotctl("train-gnn", small_dataset[0], "--transport", cases["wrong_kind"], "--out", tmp_path / "g",
                    check=False)
    assert wrong.returncode == 2 and "needs a transport checkpoint" in wrong.stderr


def test_ddp_two_cpu_processes(small_dataset, tmp_path):
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc-per-node", "2",
                           "-m", "slotctl", "train-transport", str(small_dataset[0]), "--out", str(tmp_path / "ddp"),
                           "--steps", "4", *FAST, "--json"], capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    lines = [json.loads(x) for x in proc.stdout.splitlines() if x.startswith("{")]
    assert len(lines) == 1 and lines[0]["world_size"] == 2 and lines[0]["steps"] == 4
    assert checkpoint.load(tmp_path / "ddp").meta["train"]["world_size"] == 2


def test_runs_that_end_before_the_transport_fades_in_say_so(small_dataset, tmp_path):
    data = small_dataset[0]
    said = lambda proc: " ".join(proc.stderr.split())  # rich wraps long lines on a non-terminal
    timed = slotctl("train-transport", data, "--out", tmp_path / "timed", "--time-limit", "0.001", *FAST)
    assert "before the transport faded in (--transport-warmup 0.2 of its planned steps)" in said(timed)
    for args in (["--no-transport"], ["--transport-warmup", "0.1"]):
        proc = slotctl("train-transport", data, "--out", tmp_path / args[0][2:], "--steps", "3", *args, *FAST)
        assert "note:" not in proc.stderr, (args, proc.stderr)


def test_bad_training_input(small_dataset, tmp_path):
    for args in (["--steps", "0"], ["--batch", "0"], ["--lr", "-1"], ["--device", "tpu"], ["--slots", "1"],
                 ["--transport-warmup", "-1"], ["--key-fade", "0.6"], ["--decay", "1.5"], ["--restarts", "-1"],
                 ["--restart-check", "0"], ["--restart-after", "0"], ["--candidates", "0"], ["--warmup", "300"],
                 ["--dec-upsamples", "4"], ["--precision", "fp16"], ["--slots", "many"], ["--max-slots", "6"],
                 ["--slots", "auto", "--max-slots", "1"]):
        proc = in_process("train-transport", small_dataset[0], "--out", tmp_path / "x", *args)
        assert proc.returncode == 2 and proc.stderr.startswith("error:"), (args, proc.stderr)
        assert len(proc.stderr.strip().splitlines()) == 1 and not (tmp_path / "x" / "latest").exists(), proc.stderr
    proc = slotctl("train-transport", tmp_path / "missing.h5", "--out", tmp_path / "x", check=False)
    assert proc.returncode == 2 and "no such file" in proc.stderr


def test_eval_data_logs_a_held_out_learning_curve(small_dataset, tmp_path):
    """--eval-data: the periodic check runs on another dataset's frames and logs each entity's IoU with the time."""
    held_out = tmp_path / "held-out.h5"
    slotctl("collect", "--out", held_out, "--episodes", "1", "--steps", "3", "--size", "64", "--seed", "7")
    run = tmp_path / "run"
    slotctl("train-transport", small_dataset[0], "--out", run, "--steps", "4", "--eval-every", "2", "--eval-data",
            held_out, *FAST)
    rows = [json.loads(ln) for ln in (run / "metrics.jsonl").read_text().splitlines()]
    checks = [r for r in rows if "eval_miou_consistent" in r]
    assert [r["step"] for r in checks] == [2, 4]
    legend = episodes.Dataset.open(held_out).legend
    for r in checks:
        assert r["elapsed_s"] > 0 and (r["eval_iou_hidden"] is None or 0 <= r["eval_iou_hidden"] <= 1)
        assert all(0 <= r[f"eval_iou_{name}"] <= 1 for name in legend.values())
    for bad, says in ((["--eval-data", tmp_path / "none.h5", "--eval-every", "2"], "none.h5"),
                      (["--eval-data", held_out], "--eval-every")):
        proc = in_process("train-transport", small_dataset[0], "--out", tmp_path / "bad", "--steps", "2", *FAST, *bad)
        assert proc.returncode == 2 and says in proc.stderr and len(proc.stderr.strip().splitlines()) == 1, proc.stderr
        assert not (tmp_path / "bad" / "latest").exists()


def test_the_sparse_mask_term_costs_a_split_object_more_than_a_whole_one_and_an_empty_slot_nothing():
    """L_sparse = mean_b sum_i sqrt(a_i): an object of area a on one slot costs sqrt(a), split over two 2 sqrt(a/2)."""
    whole = torch.zeros(1, 4, 1, 8, 8)
    whole[0, 0, 0, :4], whole[0, 1, 0, 4:] = 1, 1  # the table and an object, two slots empty
    split = whole.clone()
    split[0, 1, 0, 4:, 4:], split[0, 2, 0, 4:, 4:] = 0, 1  # the object's right half on a third slot
    assert mask_sparsity(split) > mask_sparsity(whole) + 0.2
    assert abs(float(mask_sparsity(whole)) - 2 * 0.5 ** 0.5) < 3e-3  # the two empty slots ~1e-3 each


def test_an_auto_run_trains_with_the_sparse_mask_term_and_a_fixed_k_run_without(small_dataset, tmp_path):
    """--slots auto records MASK_SPARSITY and logs the term; a fixed K trains as before (0, no log)."""
    for slots, weight in (("auto", MASK_SPARSITY), ("4", 0.0)):
        run = tmp_path / slots
        slotctl_json("train-transport", small_dataset[0], "--out", run, "--steps", "3", "--slots", slots,
                     *FAST)
        assert checkpoint.load(run).meta["model"]["mask_sparsity"] == weight
        # from scratch the slots bind before the term fades in; a fixed K has no term to delay
        assert checkpoint.load(run).meta["schedules"]["sparse_delay"] == (SCHEDULES["sparse_delay"] if weight else 0)
        rows = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
        logged = [r["mask_sparsity"] for r in rows if "mask_sparsity" in r]
        assert (logged and all(1 < v < 4 for v in logged)) if weight else not logged


def test_an_auto_run_from_before_the_sparse_term_resumes_with_the_loss_it_was_trained_with(small_dataset, tmp_path,
                                                                                           monkeypatch):
    """A --slots auto run trained without the term (mask_sparsity 0, as every run before it) resumes without it,
    neither refused nor given a new loss halfway; a fine-tune of it (--init) trains with today's."""
    from slotctl.train import run as run_module

    old = tmp_path / "old"
    monkeypatch.setattr(run_module, "MASK_SPARSITY", 0.0)
    assert in_process("train-transport", small_dataset[0], "--out", old, "--steps", "2", "--slots", "auto",
                      *FAST).returncode == 0
    monkeypatch.undo()
    assert checkpoint.load(old).meta["model"]["mask_sparsity"] == 0.0
    proc = in_process("train-transport", small_dataset[0], "--out", old, "--steps", "4", "--slots", "auto", "--resume",
                      *FAST)
    assert proc.returncode == 0, proc.stderr
    assert checkpoint.load(old).meta["step"] == 4 and checkpoint.load(old).meta["model"]["mask_sparsity"] == 0.0
    assert in_process("train-transport", small_dataset[0], "--out", tmp_path / "ft", "--steps", "2", "--slots", "auto",
                      "--init", old, *FAST).returncode == 0
    assert checkpoint.load(tmp_path / "ft").meta["model"]["mask_sparsity"] == MASK_SPARSITY
    assert checkpoint.load(tmp_path / "ft").meta["schedules"]["sparse_delay"] == 0.0  # its slots bind: no delay
