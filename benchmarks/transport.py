"""Training throughput of SlotTransport against the usual fp32 Slot Attention autoencoder recipe, in one run.

Reference (Locatello et al. 2020 style): 4 conv 5x5 layers of 32 channels at full resolution, 3 slot-attention
iterations, a spatial broadcast decoder from 8x8 (5x5 transposed convs, 32 channels), fp32, batch 32 images.
SlotTransport: slotctl's model and loss as `train-transport` runs them (bf16 autocast where the CPU supports it,
channels_last), batch 16 pairs = 32 images. Random images: this measures compute, not data.

    python benchmarks/transport.py [--steps 20] [--key-position] [--compile] [--json]

--compile times the step of `train-transport --compile` (torch.compile'd forward); without it the default eager
step; the seconds the first three steps took (the compilation) are reported apart.
"""

from __future__ import annotations

import argparse
import sys
import time

import torch
from report import emit
from torch import nn

from slotctl.data import to_float
from slotctl.models.slot_attention import SlotAttention, SoftPositionEmbed
from slotctl.models.transport import SlotTransport, TransportConfig
from slotctl.train.loop import LoopConfig, autocast_dtype, compiled


class UsualSlotAttentionAE(nn.Module):
    def __init__(self, k: int = 5, size: int = 64, c: int = 32, d: int = 64):
        super().__init__()
        self.k = k
        self.enc = nn.Sequential(*[m for i in range(4) for m in (nn.Conv2d(3 if i == 0 else c, c, 5, padding=2),
                                                                   nn.ReLU())])
        self.pos = SoftPositionEmbed(c, size, size)
        self.mlp = nn.Sequential(nn.LayerNorm(c), nn.Linear(c, c), nn.ReLU(), nn.Linear(c, c))
        self.sa = SlotAttention(k, d, c, iters=3)
        self.dpos = SoftPositionEmbed(d, 8, 8)
        self.dec = nn.Sequential(
            nn.ConvTranspose2d(d, c, 5, 2, 2, output_padding=1), nn.ReLU(),
            nn.ConvTranspose2d(c, c, 5, 2, 2, output_padding=1), nn.ReLU(),
            nn.ConvTranspose2d(c, c, 5, 2, 2, output_padding=1), nn.ReLU(),
            nn.ConvTranspose2d(c, c, 5, 1, 2), nn.ReLU(),
            nn.ConvTranspose2d(c, 4, 3, 1, 1))

    def forward(self, img):
        x = self.mlp(self.pos(self.enc(img).permute(0, 2, 3, 1)).flatten(1, 2))
        slots, _ = self.sa(x)
        b, k, d = slots.shape
        z = self.dpos(slots.reshape(b * k, 1, 1, d).expand(-1, 8, 8, -1)).permute(0, 3, 1, 2)
        out = self.dec(z).reshape(b, k, 4, *img.shape[-2:])
        masks = torch.softmax(out[:, :, 3:], dim=1)
        return (masks * out[:, :, :3]).sum(1)


def _time(step, n: int) -> tuple[float, float]:
    """(seconds per step over n steps, seconds of the 3 warm-up steps before them)."""
    t = time.perf_counter()
    for _ in range(3):
        step()
    warm, t = time.perf_counter() - t, time.perf_counter()
    for _ in range(n):
        step()
    return (time.perf_counter() - t) / n, warm


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20)
    ap.add_argument("--key-position", action="store_true", help="SlotTransport with position in its keys")
    ap.add_argument("--dec-upsamples", type=int, default=TransportConfig.dec_upsamples,
                    help="SlotTransport's f_dec upsampling stages (its broadcast grid is 64 / 2^N)")
    ap.add_argument("--slot-frames", action=argparse.BooleanOptionalAction, default=TransportConfig.slot_frames,
                    help="SlotTransport's slots in their own frames (f_dec draws each at its position and spread)")
    ap.add_argument("--bilevel", action=argparse.BooleanOptionalAction, default=TransportConfig.bilevel,
                    help="SlotTransport's gradients through slot attention's last iteration only (BO-QSA)")
    ap.add_argument("--mix", type=float, default=1.0,
                    help="transport weight of the timed step: 1 the transport, 0 the plain decode, between: the fade-in")
    ap.add_argument("--compile", action="store_true", help="torch.compile the SlotTransport forward, as train-transport does")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    torch.manual_seed(0)
    imgs = torch.randint(0, 256, (32, 64, 64, 3), dtype=torch.uint8)

    ref = UsualSlotAttentionAE()
    opt = torch.optim.Adam(ref.parameters(), 4e-4)
    x = imgs.permute(0, 3, 1, 2).float() / 255

    def ref_step():
        loss = ((ref(x) - x) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    ref_s = _time(ref_step, args.steps)[0]

    dtype = autocast_dtype(LoopConfig(), torch.device("cpu"))
    cfg = TransportConfig(key_position=args.key_position, dec_upsamples=args.dec_upsamples, slot_frames=args.slot_frames,
                          bilevel=args.bilevel)
    ours = SlotTransport(cfg).to(memory_format=torch.channels_last)
    opt2 = torch.optim.Adam(ours.parameters(), 4e-4)
    fwd = compiled(ours) if args.compile else ours

    def our_step():
        src, tgt = to_float(imgs[:16], "cpu"), to_float(imgs[16:], "cpu")
        with torch.autocast("cpu", dtype=dtype or torch.float32, enabled=dtype is not None):
            out = fwd(src, tgt, mix=args.mix)
            loss = 0.5 * (((out["recon_t"].float() - tgt) ** 2).mean() + ((out["recon_s"].float() - src) ** 2).mean())
        opt2.zero_grad()
        loss.backward()
        opt2.step()

    our_s, warm_s = _time(our_step, args.steps)
    res = {"reference_fp32_img_per_s": round(32 / ref_s, 1), "slottransport_img_per_s": round(32 / our_s, 1),
           "speedup": round(ref_s / our_s, 2), "mix": args.mix, "compiled": args.compile, "slot_frames": args.slot_frames,
           "bilevel": args.bilevel, "warmup_steps_s": round(warm_s, 1), "precision": "bf16" if dtype else "fp32",
           "threads": torch.get_num_threads(), "target_speedup": ">= 3"}
    emit(res, args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
