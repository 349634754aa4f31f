"""What a scene and a collection are, and their defaults: light to import (the command line reads them), checked
without touching the simulator."""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass
from pathlib import Path


@dataclass(frozen=True)
class SceneConfig:
    """What defines a scene: the objects, the camera and the image size."""

    objects: int = 3
    object_set: str = "primitives"
    camera: str = "angled"
    size: int = 64

    def validate(self) -> None:
        from slotctl.sim.camera import CAMERAS
        from slotctl.sim.objects import MAX_OBJECTS, OBJECT_SETS

        if not 1 <= self.objects <= MAX_OBJECTS:
            raise ValueError(f"--objects must be between 1 and {MAX_OBJECTS}, got {self.objects}")
        if self.object_set not in OBJECT_SETS:
            raise ValueError(f"unknown object set {self.object_set!r}; choose one of {', '.join(OBJECT_SETS)}")
        if self.camera not in CAMERAS:
            raise ValueError(f"unknown camera {self.camera!r}; choose one of {', '.join(CAMERAS)}")
        if not 32 <= self.size <= 256:
            raise ValueError(f"--size must be between 32 and 256, got {self.size}")

    def object_names(self) -> list[str]:
        from slotctl.sim.objects import object_names

        return object_names(self.object_set, self.objects)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class CollectConfig:
    out: Path
    episodes: int = 750
    steps: int = 20
    objects: int = 3  # the most objects an episode holds (all of them without min_objects)
    object_set: str = "primitives"
    camera: str = "angled"
    size: int = 64
    min_objects: int | None = None  # with it, each episode draws its count in [min_objects, objects]
    seed: int = 0
    directed: float = 0.8
    retract: bool = False  # the arm back at rest before each frame: out of view, so frames show no robot
    depth: bool = False  # each frame's depth too (the episodes' depth array, millimetres)
    workers: int = 1
    shard: tuple[int, int] = (0, 1)
    resume: bool = False
    overwrite: bool = False

    def validate(self) -> None:
        if self.episodes < 1:
            raise ValueError(f"--episodes must be at least 1, got {self.episodes}")
        if self.steps < 1:
            raise ValueError(f"--steps must be at least 1, got {self.steps}")
        if self.workers < 1:
            raise ValueError(f"--workers must be at least 1, got {self.workers}")
        if not 0.0 <= self.directed <= 1.0:
            raise ValueError(f"--directed must be in [0, 1], got {self.directed}")
        i, n = self.shard
        if not (n >= 1 and 0 <= i < n):
            raise ValueError(f"--shard must be I/N with 0 <= I < N, got {i}/{n}")
        if self.out.suffix != ".h5":
            raise ValueError(f"--out must name a .h5 file, got {self.out}")
        if self.out.is_dir():
            raise ValueError(f"--out {self.out} is a folder; name a .h5 file inside it")
        if self.resume and self.overwrite:
            raise ValueError("--resume and --overwrite exclude each other; choose one")
        if self.out.exists() and not (self.resume or self.overwrite):
            raise ValueError(f"{self.out} exists; pass --resume to continue it or --overwrite to replace it")
        SceneConfig(self.objects, self.object_set, self.camera, self.size).validate()
        if self.min_objects is not None and not 1 <= self.min_objects <= self.objects:
            raise ValueError(f"--objects range {self.min_objects}-{self.objects} must lie within 1-{self.objects}")
        parent = self.out.parent if str(self.out.parent) else Path(".")
        probe = parent
        while not probe.exists():
            probe = probe.parent
        if not probe.is_dir():
            raise ValueError(f"cannot write to {parent}: {probe} is a file, not a folder")
        if not os.access(probe, os.W_OK):
            raise ValueError(f"cannot write to {parent}: permission denied")

    def scene_dict(self) -> dict:
        """The dataset's `scene` attribute; `retract`, `depth` and `min_objects` only when set, so older datasets keep
        their fingerprint (and --resume refuses a change of any)."""
        return {"objects": self.objects, "object_set": self.object_set, "camera": self.camera, "size": self.size,
                "seed": self.seed, "directed": self.directed, "steps": self.steps,
                **({"retract": True} if self.retract else {}), **({"depth": True} if self.depth else {}),
                **({"min_objects": self.min_objects} if self.min_objects is not None else {})}

    def shard_indices(self) -> list[int]:
        i, n = self.shard
        return [k for k in range(self.episodes) if k % n == i]
