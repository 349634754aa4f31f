"""The training configuration and its defaults, one home for them: the loop, the trainers and the CLI's flags and
help all read these (no torch import here, so the command line starts fast)."""

from __future__ import annotations

from dataclasses import dataclass

PRECISIONS = ("auto", "bf16", "fp32")  # slotctl.precision holds what each runs as


def validate_precision(precision: str) -> None:
    """The one check of a --precision value (here, torch-free, so LoopConfig and slotctl.precision share it)."""
    if precision not in PRECISIONS:
        raise ValueError(f"--precision must be auto, bf16 or fp32, got {precision!r}")

# SlotTransport's schedules as fractions of the run's planned steps, and their defaults (docs/architecture.md):
# plain slot attention before the transport fades in; position in slot attention's keys before it fades out.
SCHEDULES = {"transport_warmup": 0.2, "key_fade": 0.04}
TRANSPORT_BATCH = 8  # train-transport's pairs per step: on 2 CPU cores, more steps beat bigger ones (docs/experiments.md)


@dataclass(frozen=True)
class LoopConfig:
    steps: int = 100_000
    time_limit: float | None = None  # minutes of training; then checkpoint and exit 0
    batch: int = 32
    lr: float = 1e-3  # peak (Adam)
    warmup: float = 0.02  # linear learning-rate warm-up over this first fraction of the run
    decay: float = 0.2  # then flat, then a cosine to 0 over this last fraction of the run (steps or time limit)
    clip: float = 1.0  # gradient-norm clipping
    seed: int = 0
    device: str = "auto"
    precision: str = "auto"  # auto | bf16 | fp32
    workers: int = 0  # DataLoader worker processes
    eval_every: int = 0
    ckpt_every: int = 500
    image_every: int = 500
    log_every: int = 25
    resume: bool = False
    restarts: int = 0  # fresh initialisations allowed when the task's stuck check fails
    restart_check: float = 0.2  # fraction of the planned steps after an initialisation at which that check runs,
    restart_after: int = 1000  # but never before this many steps: slots leave their early state at ~1,000-1,500
    compile: bool = False  # torch.compile the training forward (eager where it cannot compile)

    def validate(self) -> None:
        for name in ("steps", "batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be at least 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"--lr must be positive, got {self.lr}")
        if self.restarts < 0 or not 0 < self.restart_check <= 0.5 or self.restart_after < 1:
            raise ValueError(f"--restarts must be >= 0, --restart-check a fraction of the run in (0, 0.5] and "
                             f"--restart-after >= 1 step, got {self.restarts}, {self.restart_check} and "
                             f"{self.restart_after}")
        for name in ("warmup", "decay"):
            if not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"--{name} must be a fraction of the run in [0, 1], got {getattr(self, name)}")
        if self.time_limit is not None and self.time_limit <= 0:
            raise ValueError(f"--time-limit must be positive minutes, got {self.time_limit}")
        if self.device not in ("auto", "cpu", "cuda"):
            raise ValueError(f"--device must be auto, cpu or cuda, got {self.device!r}")
        if self.device == "cuda":
            import torch

            if not torch.cuda.is_available():
                raise ValueError("--device cuda: no CUDA device is visible to torch here; use --device cpu")
        validate_precision(self.precision)
