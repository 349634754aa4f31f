"""One precision policy for every path that runs a model (training, evaluation, the slot cache, rollout, planning).

`auto` is bf16 autocast only where the hardware runs bf16 fast: CUDA devices that support it, CPUs with AVX512-BF16
or AMX. Elsewhere bf16 is emulated (28x slower than fp32 on an AVX2-only CPU), so `auto` is fp32 there.
SLOTCTL_CPU_BF16=0 or 1 overrides the CPU's detection (a virtual machine may hide or misreport its flags).

The choice is the process's: each command's entry point sets it once from its --precision (`use`), and every
model call under it, however deep (the training step, the slot cache, decoding, the planner's rollouts), autocasts
through `autocast(device)` and reports `active(device)`. Nothing else passes a precision around.
"""

from __future__ import annotations

import os

import torch

PRECISIONS = ("auto", "bf16", "fp32")
DEVICES = ("auto", "cpu", "cuda")  # every command's --device; auto: cuda where torch sees a GPU, else cpu

_choice = "auto"


def validate(precision: str) -> None:
    """The one check of a --precision value."""
    if precision not in PRECISIONS:
        raise ValueError(f"--precision must be auto, bf16 or fp32, got {precision!r}")


def cpu_bf16_fast() -> bool:
    """Whether this CPU runs bf16 matmuls and convolutions natively (AVX512-BF16 or AMX), or SLOTCTL_CPU_BF16 says."""
    forced = os.environ.get("SLOTCTL_CPU_BF16")
    if forced in ("0", "1"):
        return forced == "1"
    return bool(getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)()
                or getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)())


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux), for every figure that says where it was measured."""
    import platform
    from pathlib import Path

    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def cpu_isa() -> list[str]:
    """The vector extensions that decide CPU speed here, as torch detects them: amx, avx512_bf16, avx512, avx2."""
    checks = {"amx": "_is_amx_tile_supported", "avx512_bf16": "_is_avx512_bf16_supported",
              "avx512": "_is_avx512_supported", "avx2": "_is_avx2_supported"}
    return [name for name, fn in checks.items() if getattr(torch.cpu, fn, lambda: False)()]


def cpu_summary() -> str:
    """'MODEL, bf16 fast' or 'MODEL, no fast bf16': the CPU a figure was measured on (and whether
    SLOTCTL_CPU_BF16 overrode what it reports)."""
    forced = os.environ.get("SLOTCTL_CPU_BF16") in ("0", "1")
    isa = "/".join(cpu_isa()) or "no AVX2"
    return (f"{cpu_model()} ({isa}), {'bf16 fast' if cpu_bf16_fast() else 'no fast bf16'}"
            + (f" (SLOTCTL_CPU_BF16={os.environ['SLOTCTL_CPU_BF16']} overrides the CPU's flags)" if forced else ""))


def check_device(device: str) -> None:
    """A --device value this machine can run: auto, cpu, or cuda where torch sees a GPU."""
    if device not in DEVICES:
        raise ValueError(f"--device must be auto, cpu or cuda, got {device!r}")
    if device == "cuda" and not torch.cuda.is_available():
        raise ValueError("--device cuda: no CUDA device is visible to torch here; use --device cpu")


def pick_device(device: str) -> str:
    """'cpu' or 'cuda': what a --device value (auto | cpu | cuda) runs on here, checked."""
    check_device(device)
    return ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device


def resolve(precision: str, device: torch.device | str) -> str:
    """'bf16' or 'fp32': what `precision` (auto | bf16 | fp32) runs as on `device`."""
    validate(precision)
    if precision != "auto":
        return precision
    device = torch.device(device)
    if device.type == "cuda":
        return "bf16" if torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if cpu_bf16_fast() else "fp32"


def dtype(precision: str, device: torch.device | str) -> torch.dtype | None:
    """The autocast dtype of `precision` on `device`: torch.bfloat16, or None for fp32 (autocast off)."""
    return torch.bfloat16 if resolve(precision, device) == "bf16" else None


def use(precision: str) -> None:
    """This process's precision (auto | bf16 | fp32), for every model call from here on."""
    global _choice
    validate(precision)
    _choice = precision
    setup_cpu()


def active(device: torch.device | str) -> str:
    """'bf16' or 'fp32': what this process's precision runs as on `device`."""
    return resolve(_choice, device)


def autocast(device: torch.device | str):
    """The autocast context of this process's precision on `device` (off for fp32)."""
    device = torch.device(device)
    return torch.autocast(device.type, dtype=torch.bfloat16, enabled=active(device) == "bf16")


def setup_cpu() -> None:
    """Flush denormal floats to zero, and keep glibc from unmapping big tensors' memory (malloc.py). Sharp slot
    masks hold values under 1e-38 (a softmax far from its argmax); on x86 every product with such a number takes a
    slow microcode path, which made fp32 training 3x slower once the slots had formed (docs/architecture.md,
    Precision). Values this small change no result.

    Threads take the flag from the thread that starts them, so each command sets its precision before its first
    parallel work. numpy's float limits are read first: read under the flag, numpy warns that the smallest
    subnormal is zero."""
    import numpy as np

    from slotctl.malloc import keep_freed_memory

    for t in (np.float16, np.float32, np.float64):
        np.finfo(t)
    torch.set_flush_denormal(True)
    keep_freed_memory()  # big tensors reused from the heap, not mapped and faulted in afresh each time
