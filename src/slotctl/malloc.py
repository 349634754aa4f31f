"""Keep glibc's malloc from handing every large tensor back to the kernel (torch-free).

glibc serves an allocation above its mmap threshold (128 kB, raised only as far as the largest block freed so far)
with a fresh mmap, and gives the top of its heap back once more than the trim threshold is free. A planner's batch
of 512 samples through SlotGNN allocates tensors of a few MB dozens of times a call: each was mapped, page-faulted
and zeroed by the kernel, then unmapped. With the threshold at its highest (32 MB) and the trim threshold at 256 MB
they are reused from the heap: 7x fewer page faults and about 40 % less time a rollout (docs/experiments.md,
"Memory the allocator keeps"). SLOTCTL_MALLOC_TUNE=0 leaves glibc's defaults.
"""

from __future__ import annotations

import ctypes
import os
import sys

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # mallopt's parameters (malloc.h)
MMAP_THRESHOLD = 32 << 20  # glibc's largest on 64-bit: blocks up to it come from the heap, and are reused
TRIM_THRESHOLD = 256 << 20  # free memory at the heap's top kept for the next allocations, not returned


def keep_freed_memory() -> bool:
    """Set both thresholds on glibc (Linux); elsewhere, or with SLOTCTL_MALLOC_TUNE=0, do nothing. True if set."""
    if os.environ.get("SLOTCTL_MALLOC_TUNE") == "0" or not sys.platform.startswith("linux"):
        return False
    try:
        mallopt = ctypes.CDLL(None).mallopt
    except (OSError, AttributeError):  # not glibc (musl has no mallopt)
        return False
    return bool(mallopt(M_MMAP_THRESHOLD, MMAP_THRESHOLD)) and bool(mallopt(M_TRIM_THRESHOLD, TRIM_THRESHOLD))
