"""evaluate's and rollout's settings and their defaults (torch-free: the command line reads them)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

SPLITS = ("train", "valid", "all")


@dataclass(frozen=True)
class EvalConfig:
    split: str = "valid"  # train | valid | all
    compare: tuple[Path, ...] = ()  # more dynamics checkpoints for the same table and plot
    horizon: int = 10  # rollout horizon H for dynamics (capped by episode length)
    out: Path | None = None  # the picture or plot; None: beside the checkpoint
    device: str = "auto"
    precision: str = "auto"

    def validate(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"--split must be train, valid or all, got {self.split!r}")
        if self.horizon < 1:
            raise ValueError(f"--horizon must be at least 1, got {self.horizon}")


@dataclass(frozen=True)
class RolloutConfig:
    out: Path = Path("results/rollout")  # frames, strip, GIF, rollout.json
    data: Path | None = None  # the first frame and pushes from this dataset's --episode ...
    episode: int = 0
    image: Path | None = None  # ... or from a PNG and a JSON list of pushes
    actions: Path | None = None
    horizon: int | None = None  # only the first N pushes
    device: str = "auto"
    precision: str = "auto"

    def validate(self) -> None:
        if self.horizon is not None and self.horizon < 1:
            raise ValueError(f"--horizon must be at least 1, got {self.horizon}")
        if self.data is not None and (self.image is not None or self.actions is not None):
            raise ValueError("give either --data/--episode or --image/--actions, not both")
