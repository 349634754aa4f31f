"""Training throughput of SlotTransport in fp32 and in bf16 autocast against the usual fp32 Slot Attention
autoencoder recipe, all in one run, and which of the two `--precision auto` picks on this CPU.

Reference (Locatello et al. 2020 style): 4 conv 5x5 layers of 32 channels at full resolution, 3 slot-attention
iterations, a spatial broadcast decoder from 8x8 (5x5 transposed convs, 32 channels), fp32, batch 32 images.
SlotTransport: slotctl's model and loss as `train-transport` runs them (channels_last, denormals flushed), batch
`--batch` pairs (default 16 pairs = 32 images, the reference's batch; train-transport's default is 8). Random
images: this measures compute, not data. On a CPU without fast bf16 the bf16 rows are emulated and slow (skip
them with --precisions fp32).

    python benchmarks/transport.py [--steps 10] [--batch 16] [--precisions fp32,bf16] [--compile] [--json] [--save]

--compile times the step of `train-transport --compile` (torch.compile'd forward); without it the default eager
step; the seconds the first three steps took (the compilation) are reported apart. --save writes
results/bench/transport.json with the CPU model, its bf16 support, the commit and the command.
"""

from __future__ import annotations

import argparse
import sys
import time

import torch
from emit import emit
from torch import nn

from slotctl import precision
from slotctl.data import to_float
from slotctl.models.slot_attention import SlotAttention, SoftPositionEmbed
from slotctl.models.config import TransportConfig
from slotctl.models.transport import SlotTransport
from slotctl.train.loop import compiled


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
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--batch", type=int, default=16, help="SlotTransport pairs per step (16: 32 images, as the "
                    "reference)")
    ap.add_argument("--precisions", default="fp32,bf16", help="comma-separated: fp32, bf16")
    ap.add_argument("--key-position", action="store_true", help="SlotTransport with position in its keys")
    ap.add_argument("--dec-upsamples", type=int, default=TransportConfig.dec_upsamples,
                    help="SlotTransport's f_dec upsampling stages (its broadcast grid is 64 / 2^N)")
    ap.add_argument("--slot-frames", action=argparse.BooleanOptionalAction, default=TransportConfig.slot_frames,
                    help="SlotTransport's slots in their own frames (f_dec draws each at its position and spread)")
    ap.add_argument("--bilevel", action=argparse.BooleanOptionalAction, default=TransportConfig.bilevel,
                    help="SlotTransport's gradients through slot attention's last iteration only (BO-QSA)")
    ap.add_argument("--dec-refine", action=argparse.BooleanOptionalAction, default=TransportConfig.dec_refine,
                    help="f_dec's full-resolution 16-channel layer and 3x3 conv (and f_rec's 3x3 kernel)")
    ap.add_argument("--depth-input", action="store_true", help="SlotTransport's f_enc sees a depth channel (RGB-D)")
    ap.add_argument("--mix", type=float, default=1.0,
                    help="transport weight of the timed step: 1 the transport, 0 the plain decode, between: the fade-in")
    ap.add_argument("--compile", action="store_true", help="torch.compile the SlotTransport forward, as train-transport does")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--save", action="store_true", help="write results/bench/transport.json")
    args = ap.parse_args(argv)
    precision.setup_cpu()
    torch.manual_seed(0)
    imgs = torch.randint(0, 256, (2 * max(args.batch, 16), 64, 64, 3), dtype=torch.uint8)

    ref = UsualSlotAttentionAE()
    opt = torch.optim.Adam(ref.parameters(), 4e-4)
    x = imgs[:32].permute(0, 3, 1, 2).float() / 255

    def ref_step():
        loss = ((ref(x) - x) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    ref_s = _time(ref_step, args.steps)[0]
    res = {"reference_fp32_img_per_s": round(32 / ref_s, 1), "batch_pairs": args.batch}
    cfg = TransportConfig(key_position=args.key_position, dec_upsamples=args.dec_upsamples, slot_frames=args.slot_frames,
                          bilevel=args.bilevel, dec_refine=args.dec_refine, rec_kernel=3 if args.dec_refine else 1,
                          depth_input=args.depth_input)
    b = args.batch
    depth = torch.randint(500, 1500, (2 * b, 64, 64)).to(torch.uint16) if args.depth_input else None
    for name in args.precisions.split(","):
        dtype = precision.dtype(name, "cpu")
        torch.manual_seed(0)
        ours = SlotTransport(cfg).to(memory_format=torch.channels_last)
        opt2 = torch.optim.Adam(ours.parameters(), 4e-4)
        fwd = compiled(ours) if args.compile else ours

        def our_step():
            src, tgt = to_float(imgs[:b], "cpu"), to_float(imgs[b:2 * b], "cpu")
            with torch.autocast("cpu", dtype=dtype or torch.float32, enabled=dtype is not None):
                out = fwd(src, tgt, mix=args.mix, depth=depth)
                loss = 0.5 * (((out["recon_t"].float() - tgt) ** 2).mean() + ((out["recon_s"].float() - src) ** 2).mean())
            opt2.zero_grad()
            loss.backward()
            opt2.step()

        our_s, warm_s = _time(our_step, args.steps)
        res[f"slottransport_{name}_img_per_s"] = round(2 * b / our_s, 1)
        res[f"speedup_{name}"] = round(2 * b / our_s / res["reference_fp32_img_per_s"], 2)
        res[f"warmup_steps_{name}_s"] = round(warm_s, 1)
        ours.eval()
        x64 = to_float(imgs[:64], "cpu")

        @torch.no_grad()
        def infer():  # what evaluate and the slot cache run: slots, masks and the reconstruction of 64 images
            with torch.autocast("cpu", dtype=dtype or torch.float32, enabled=dtype is not None):
                ours(x64, depth=None if depth is None else depth[:1].expand(64, -1, -1))

        res[f"inference_{name}_img_per_s"] = round(64 / _time(infer, max(args.steps // 2, 3))[0], 1)
    auto = precision.resolve("auto", "cpu")
    for what in ("slottransport", "inference"):
        rates = [res[f"{what}_{n}_img_per_s"] for n in args.precisions.split(",")]
        if f"{what}_{auto}_img_per_s" in res:
            res[f"auto_{what}_vs_best"] = round(res[f"{what}_{auto}_img_per_s"] / max(rates), 3)
    res.update({"auto_runs": auto, "mix": args.mix, "compiled": args.compile, "dec_refine": args.dec_refine,
                "threads": torch.get_num_threads(), "target_speedup_fp32": ">= 3", "target_auto_vs_best": ">= 0.87"})
    emit(res, args.json, "transport" if args.save else None, "SlotTransport throughput (`benchmarks/transport.py`)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
