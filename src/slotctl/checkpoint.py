"""Versioned checkpoints: saved atomically, loaded with torch.load(weights_only=True) — never arbitrary pickles.

A run directory holds `step_<N>.pt` files and a `latest` pointer (a text file naming one of them). Every command
that takes CKPT accepts a run directory (meaning its latest) or a checkpoint file.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import warnings
import zipfile
from dataclasses import dataclass
from pathlib import Path

import torch

from slotctl import __version__, storage

SCHEMA_VERSION = 1
KINDS = ("transport", "dynamics")
KEEP = 3  # step checkpoints kept per run directory (the newest ones)


class CheckpointError(ValueError):
    """A checkpoint that cannot be used; the message is one line saying what is wrong."""


@dataclass
class Checkpoint:
    path: Path
    meta: dict  # schema_version, kind, slotctl_version, model, train, dataset, step, metrics, ...
    model: dict  # state dict
    state: dict  # optimizer, scheduler, rng: what --resume needs

    @property
    def kind(self) -> str:
        return self.meta["kind"]

    @property
    def fingerprint(self) -> str:
        return self.meta["fingerprint"]


def _fingerprint(model_state: dict) -> str:
    h = hashlib.sha256()
    for k in sorted(model_state):
        h.update(k.encode())
        h.update(model_state[k].detach().cpu().contiguous().reshape(-1).view(torch.uint8).numpy().tobytes())
    return h.hexdigest()[:16]


def save(run_dir: Path, kind: str, step: int, meta: dict, model_state: dict, state: dict) -> Path:
    """Write step_<step>.pt atomically, point `latest` at it, keep the newest KEEP step files."""
    if kind not in KINDS:
        raise ValueError(f"unknown checkpoint kind {kind!r}")
    run_dir.mkdir(parents=True, exist_ok=True)
    full = {"schema_version": SCHEMA_VERSION, "kind": kind, "slotctl_version": __version__, "step": step,
            **meta, "fingerprint": _fingerprint(model_state)}
    path = run_dir / f"step_{step:07d}.pt"
    buf = io.BytesIO()  # the whole file first: a full disk then fails one plain write (storage.DiskFull)
    torch.save({"meta": json.dumps(full), "model": model_state, "state": state}, buf)
    storage.write_atomic(path, buf.getbuffer())
    storage.write_atomic(run_dir / "latest", (path.name + "\n").encode())
    for old in sorted(run_dir.glob("step_*.pt"))[:-KEEP]:
        old.unlink(missing_ok=True)
    return path


def resolve(path: str | os.PathLike) -> Path:
    """A checkpoint file, or the `latest` of a run directory."""
    path = Path(path)
    if path.is_dir():
        pointer = path / "latest"
        if not pointer.exists():
            raise CheckpointError(f"{path}: run directory has no checkpoint yet (no 'latest' file)")
        path = path / pointer.read_text().strip()
    if not path.exists():
        raise CheckpointError(f"{path}: no such checkpoint")
    return path


def load(path: str | os.PathLike, kind: str | None = None, map_location="cpu") -> Checkpoint:
    """Load and check schema, kind and integrity; every failure is a one-line CheckpointError."""
    file = resolve(path)
    try:
        with warnings.catch_warnings():  # torch warns about old pickle protocols before refusing them
            warnings.simplefilter("ignore")
            raw = torch.load(file, map_location=map_location, weights_only=True)
    except (pickle.UnpicklingError, RuntimeError, EOFError, zipfile.BadZipFile, OSError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise CheckpointError(f"{file}: not a readable slotctl checkpoint ({first})")
    if not isinstance(raw, dict) or not {"meta", "model", "state"} <= raw.keys() or not isinstance(raw["meta"], str):
        raise CheckpointError(f"{file}: not a slotctl checkpoint (missing meta/model/state)")
    try:
        meta = json.loads(raw["meta"])
    except json.JSONDecodeError:
        raise CheckpointError(f"{file}: checkpoint metadata is corrupt")
    version = meta.get("schema_version")
    if version != SCHEMA_VERSION:
        raise CheckpointError(f"{file}: checkpoint schema_version {version} is not supported; this slotctl reads "
                              f"schema_version {SCHEMA_VERSION}")
    if meta.get("kind") not in KINDS:
        raise CheckpointError(f"{file}: unknown checkpoint kind {meta.get('kind')!r}")
    if kind is not None and meta["kind"] != kind:
        raise CheckpointError(f"{file}: is a {meta['kind']} checkpoint; this command needs a {kind} checkpoint")
    if _fingerprint(raw["model"]) != meta.get("fingerprint"):
        raise CheckpointError(f"{file}: weights do not match the checkpoint's fingerprint (corrupt file)")
    return Checkpoint(file, meta, raw["model"], raw["state"])


def summary(path: str | os.PathLike) -> dict:
    """What `slotctl info CKPT` prints."""
    ck = load(path)
    m = ck.meta
    return {"kind": m["kind"], "path": str(ck.path), "schema_version": m["schema_version"],
            "slotctl_version": m["slotctl_version"], "step": m["step"], "fingerprint": m["fingerprint"],
            "model": m.get("model"), "train": m.get("train"), "dataset": m.get("dataset"),
            "metrics": m.get("metrics"), "parent": m.get("parent"), "init_from": m.get("init_from"),
            "init": m.get("init"),
            "precision": m.get("precision"), "planned_steps": m.get("planned_steps"),
            "schedule_steps": m.get("schedule_steps"), "flip": m.get("flip"),
            "parameters": int(sum(v.numel() for v in ck.model.values())),
            "size_bytes": ck.path.stat().st_size}


def model_config(cls, ck: Checkpoint, key: str = "model"):
    """The dataclass config stored under meta[key] (fields it lacks take cls.LEGACY's values, then the defaults);
    a one-line CheckpointError when its fields do not fit."""
    try:
        return cls(**{**getattr(cls, "LEGACY", {}), **ck.meta[key]})
    except (TypeError, KeyError) as exc:
        raise CheckpointError(f"{ck.path}: its {key} config does not fit this slotctl {__version__} ({exc})")
