"""Torch datasets over episodes: (source, target) frame pairs of one episode, and every frame for evaluation.

Batches are whole items: item `step` of PairBatches is the step-th batch, drawn from a generator seeded by
(seed, step, rank), so a resumed run reads exactly the batches an uninterrupted one would.
"""

from __future__ import annotations

import numpy as np
import torch

from slotctl.episodes import Dataset

CACHE_BYTES = 4 << 30  # splits up to 4 GiB of frames are held in memory; larger ones stream from HDF5
NEEDS = {"robot_mask": "the robot's own silhouette, which --robot-cue needs",
         "depth": "each frame's depth, which --depth-target and --depth-input need"}
REMEDY = {"robot_mask": "collect it again with this slotctl, or train with --robot-cue off",
          "depth": "collect it again with --depth (or import depth_NNNN.png), or use a model that encodes RGB alone"}


class Frames:
    """Every frame of a split, addressed by (episode position, frame); in memory when small, else read lazily."""

    def __init__(self, ds: Dataset, split: str, cache: str = "auto", with_masks: bool = False,
                 extras: tuple[str, ...] = ()):
        """extras: optional arrays per frame held too (robot_mask, depth: episodes.OPTIONAL), refused where the
        dataset lacks one."""
        self.ds, self.episodes = ds, ds.split(split)
        if not self.episodes:
            raise ValueError(f"{ds.path}: split '{split}' holds no episodes")
        self.lengths = np.array([ds.length(e) + 1 for e in self.episodes])  # frames per episode
        self.offsets = np.concatenate([[0], np.cumsum(self.lengths)[:-1]])
        size = ds.size
        nbytes = int(self.lengths.sum()) * size * size * 3
        self.cached = cache == "memory" or (cache == "auto" and nbytes <= CACHE_BYTES)
        self.images = self.masks = None
        for name in extras:
            if not ds.has(name):
                raise ValueError(f"{ds.path}: no {name} ({NEEDS[name]}) in its episodes; {REMEDY[name]}")
            for e, n in zip(self.episodes, self.lengths):
                if ds.shape(e, name) != (n, size, size):
                    raise ValueError(f"{ds.path}: {e.key}/{name} is {ds.shape(e, name)}, not one {size}x{size} map "
                                     f"per frame ({n}); `slotctl info {ds.path} --check` lists every problem")
        self.extras, self.held = tuple(extras), {}
        if self.cached:
            self.images = torch.from_numpy(np.concatenate([ds.read(e, "images") for e in self.episodes]))
            if with_masks and ds.has_ground_truth:  # imported recordings have none: masks stay None
                self.masks = torch.from_numpy(np.concatenate([ds.read(e, "masks") for e in self.episodes]))
            for name in extras:
                self.held[name] = torch.from_numpy(np.concatenate([ds.read(e, name) for e in self.episodes]))
        ds.close()  # lazy readers reopen per process (DataLoader workers)

    @property
    def robot(self) -> torch.Tensor | None:
        """The robot's silhouettes (N, H, W) uint8 where held in memory."""
        return self.held.get("robot_mask")

    def encode_inputs(self, idx) -> dict[str, torch.Tensor]:
        """What an encode of held frames idx takes beside the images: robot= (the silhouettes) and depth=, where
        held (the model's cfg.encode_needs)."""
        names = {"robot_mask": "robot", "depth": "depth"}
        key = idx if isinstance(idx, (slice, torch.Tensor)) else torch.as_tensor(idx)
        return {names[k]: v[key] for k, v in self.held.items() if k in names}

    @property
    def with_robot(self) -> bool:
        return "robot_mask" in self.extras

    def __len__(self) -> int:
        return int(self.lengths.sum())

    def spread(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """min(n, len) frame indices spread evenly over the split, and the episode position of each."""
        idx = np.linspace(0, len(self) - 1, min(n, len(self))).astype(np.int64)
        return idx, np.searchsorted(self.offsets, idx, side="right") - 1

    def get(self, ep: np.ndarray, frame: np.ndarray, name: str = "images") -> torch.Tensor:
        """uint8 (n, H, W, 3) images, or (n, H, W) of an extra (robot_mask, depth), for episode positions ep and
        frame indices frame."""
        if self.cached:
            held = self.images if name == "images" else self.held[name]
            return held[torch.from_numpy(self.offsets[ep] + frame)]
        return torch.from_numpy(np.stack([self.ds.read(self.episodes[e], name, int(f)) for e, f in zip(ep, frame)]))


class PairBatches(torch.utils.data.Dataset):
    """Item `step` -> (src, tgt) uint8 (B, H, W, 3): B random frame pairs, each from one episode, |s - t| <= max_gap;
    with flip, a random half of the pairs mirrored left-right (both images of a pair alike). Frames with extras
    add them: (src, tgt, {name: (2B, H, W), src's then tgt's}), e.g. the robot's silhouettes and depth."""

    def __init__(self, frames: Frames, batch: int, seed: int, rank: int = 0, max_gap: int | None = None,
                 flip: bool = False):
        self.frames, self.batch, self.seed, self.rank, self.max_gap = frames, batch, seed, rank, max_gap
        self.flip = flip

    def __len__(self) -> int:
        return 2 ** 62

    def indices(self, step: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng([self.seed, step, self.rank])
        n = self.frames.lengths
        ep = rng.integers(len(n), size=self.batch)
        s = (rng.random(self.batch) * n[ep]).astype(np.int64)
        gap = n[ep] - 1 if self.max_gap is None else np.minimum(self.max_gap, n[ep] - 1)
        lo, hi = np.maximum(s - gap, 0), np.minimum(s + gap, n[ep] - 1)
        t = lo + (rng.random(self.batch) * (hi - lo + 1)).astype(np.int64)
        return ep, s, t

    def __getitem__(self, step: int) -> tuple[torch.Tensor, ...]:
        ep, s, t = self.indices(step)
        names = self.frames.extras
        out = [self.frames.get(ep, s), self.frames.get(ep, t)]
        out += [torch.cat([self.frames.get(ep, s, n), self.frames.get(ep, t, n)]) for n in names]
        if self.flip:  # axis 2 is the width of images (B, H, W, 3) and of extras (2B, H, W)
            mirror = torch.from_numpy(np.random.default_rng([self.seed, step, self.rank, 1]).random(self.batch) < 0.5)
            out = [torch.where(mirror.repeat(len(x) // self.batch).view(-1, *[1] * (x.dim() - 1)), x.flip(2), x)
                   for x in out]
        return (out[0], out[1]) if not names else (out[0], out[1], dict(zip(names, out[2:])))


def to_float(images: torch.Tensor, device, channels_last: bool = True) -> torch.Tensor:
    """uint8 (B, H, W, 3) -> float (B, 3, H, W) in [0, 1] on device (a channels_last view: no copy)."""
    x = images.to(device, non_blocking=True).permute(0, 3, 1, 2).float().div_(255.0)
    return x.contiguous(memory_format=torch.channels_last) if channels_last else x.contiguous()


class WindowBatches(torch.utils.data.Dataset):
    """Item `step` -> B random windows of k pushes: slots z^{t..t+k} (B, k+1, K, d), pushes a_{t..t+k-1} (B, k, 4),
    frames I_{t+1..t+k} uint8 (B, k, H, W, 3). Seeded by (seed, step, rank) like PairBatches."""

    def __init__(self, slots: torch.Tensor, actions: torch.Tensor, images: torch.Tensor, lengths: np.ndarray,
                 batch: int, k: int, seed: int, rank: int = 0):
        """slots/images hold every frame of the split's episodes back to back (lengths: frames per episode); actions
        every push, back to back (lengths - 1 per episode)."""
        self.slots, self.actions, self.images = slots, actions, images
        self.lengths, self.batch, self.k, self.seed, self.rank = lengths, batch, k, seed, rank
        self.frame_off = np.concatenate([[0], np.cumsum(lengths)[:-1]])
        self.push_off = np.concatenate([[0], np.cumsum(lengths - 1)[:-1]])
        self.usable = np.flatnonzero(lengths - 1 >= k)
        if not len(self.usable):
            raise ValueError(f"no episode has {k} pushes; lower --rollout-steps")

    def __len__(self) -> int:
        return 2 ** 62

    def __getitem__(self, step: int):
        rng = np.random.default_rng([self.seed, step, self.rank])
        ep = self.usable[rng.integers(len(self.usable), size=self.batch)]
        t = (rng.random(self.batch) * (self.lengths[ep] - self.k)).astype(np.int64)
        j = np.arange(self.k + 1)
        frames = torch.from_numpy(self.frame_off[ep, None] + t[:, None] + j)
        pushes = torch.from_numpy(self.push_off[ep, None] + t[:, None] + j[:-1])
        return self.slots[frames], self.actions[pushes], self.images[frames[:, 1:]]
