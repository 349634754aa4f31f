"""A screen of `--slots auto`'s sparse mask term, not part of slotctl: `slotctl train-transport ARGS` with the term's
weight (train/config.py MASK_SPARSITY, L + w mean_b sum_i sqrt(mean_x M^i)) set to SLOTCTL_MASK_SPARSITY; the run
records the weight it trained with (its model config's mask_sparsity) and reads as any.

    SLOTCTL_MASK_SPARSITY=0.001 python benchmarks/mask_sparsity_screen.py real.h5 --out RUN --init PARENT \
        --slots auto --time-limit 10
"""

from __future__ import annotations

import os
import sys

from slotctl.train import run as run_module

if __name__ == "__main__":
    run_module.MASK_SPARSITY = float(os.environ["SLOTCTL_MASK_SPARSITY"])
    from slotctl.cli import app

    sys.argv = ["slotctl", "train-transport", *sys.argv[1:]]
    app()
