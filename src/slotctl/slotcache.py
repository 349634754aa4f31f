"""Slots z_{1:K} of every frame of a dataset under one frozen SlotTransport, extracted once and cached on disk.

The cache file is named by the transport checkpoint's fingerprint, its model config's (the same weights read with
other --slots auto settings encode other slots) and the dataset's content fingerprint, so a changed checkpoint, config
or dataset never reads a stale cache: it misses and is rebuilt. Files are plain .npz
(no pickles), written atomically.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from slotctl import episodes, precision, storage
from slotctl.data import to_float


def default_dir() -> Path:
    return Path(os.environ.get("SLOTCTL_CACHE") or Path.home() / ".cache" / "slotctl")


@dataclass
class SlotTable:
    """Slots of every frame of every episode, episodes in dataset order: slots[offsets[e] + t] is z^t of episode e."""

    slots: torch.Tensor  # (N, K, d) float32
    offsets: np.ndarray  # (E,) first frame of each episode
    lengths: np.ndarray  # (E,) frames per episode (pushes + 1)
    keys: list[str]  # episode names, dataset order
    path: Path | None = None
    hit: bool = False


@torch.no_grad()
def encode_frames(model, images: torch.Tensor, device, batch: int = 128) -> torch.Tensor:
    """uint8 (N, H, W, 3) -> slots (N, K, d) float32, in batches, under the process's precision."""
    out = []
    for i in range(0, len(images), batch):
        x = to_float(images[i:i + batch], device)
        with precision.autocast(device):
            out.append(model.slots(x).float().cpu())
    return torch.cat(out) if out else torch.zeros(0)


def slot_table(ds: episodes.Dataset, transport, transport_fp: str, device, cache_dir: Path | None = None,
               progress=None, data_fp: str | None = None) -> SlotTable:
    """The cached table for (transport_fp, dataset fingerprint), building and saving it on a miss. Pass data_fp
    when the caller already has ds.fingerprint() (it reads every episode)."""
    cache_dir = Path(cache_dir) if cache_dir else default_dir()
    eps = ds.split("all")
    read = hashlib.sha256(json.dumps(transport.cfg.to_dict(), sort_keys=True).encode()).hexdigest()[:8]
    path = cache_dir / f"slots-{transport_fp}-{read}-{data_fp or ds.fingerprint()}-{precision.active(device)}.npz"
    lengths = np.array([ds.length(e) + 1 for e in eps])
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    keys = [e.key for e in eps]
    if path.exists():
        try:
            with np.load(path, allow_pickle=False) as f:
                if list(f["keys"]) == keys and f["lengths"].tolist() == lengths.tolist():
                    return SlotTable(torch.from_numpy(f["slots"]), offsets, lengths, keys, path, hit=True)
        except (OSError, ValueError, KeyError):
            pass  # unreadable cache: rebuild it
    chunks = []
    for i, e in enumerate(eps):
        chunks.append(encode_frames(transport, torch.from_numpy(ds.read(e, "images")), device))
        if progress:
            progress(i + 1, len(eps))
    slots = torch.cat(chunks)
    cache_dir.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    np.savez(buf, slots=slots.numpy(), lengths=lengths, keys=np.array(keys))
    storage.write_atomic(path, buf.getbuffer())
    return SlotTable(slots, offsets, lengths, keys, path, hit=False)
