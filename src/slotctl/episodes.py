"""The HDF5 episode format, v1: the only code that knows its layout (spec: docs/episode-format.md).

A dataset is one `.h5` file, or a folder of shard files read as one. While `collect` runs, the `.h5` is a small
index whose `data/demo_<i>` are external links into `<name>.h5.parts/demo_<i>.h5`; every part and every index is
written to a temporary name and renamed, so a kill at any moment leaves a readable dataset of the completed
episodes. When collection completes, the parts are merged into one self-contained file (again by rename).
"""

from __future__ import annotations

import json
import os
import re
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from slotctl import storage

FORMAT = "slotctl-episodes"
FORMAT_VERSION = 1
ARRAYS = {  # name: (dtype, per-frame shape from (H, W, N), frames offset: T+1 -> 1, T -> 0)
    "images": (np.uint8, lambda h, w, n: (h, w, 3), 1),
    "actions": (np.float32, lambda h, w, n: (4,), 0),
    "masks": (np.uint8, lambda h, w, n: (h, w), 1),
    "object_pos": (np.float32, lambda h, w, n: (n, 3), 1),
    "object_quat": (np.float32, lambda h, w, n: (n, 4), 1),
    "eef_pos": (np.float32, lambda h, w, n: (3,), 1),
    "robot_mask": (np.uint8, lambda h, w, n: (h, w), 1),
    "depth": (np.uint16, lambda h, w, n: (h, w), 1),
}
GROUND_TRUTH = ("masks", "object_pos", "object_quat", "eef_pos")  # absent from files with ground_truth = false
# optional in any file: the robot's own silhouette, drawn from its kinematics and the camera (files before it lack
# it), and depth in millimetres (collect --depth, an RGB-D camera's recordings)
OPTIONAL = ("robot_mask", "depth")
JSON_ATTRS = ("scene", "camera", "legend", "env_args", "versions")
_DEMO = re.compile(r"^demo_(\d+)$")


def _episode_keys(group) -> dict[int, str]:
    """Global episode index -> group name, for every `demo_<i>` in a data group."""
    return {int(m.group(1)): k for k in group if (m := _DEMO.match(k))}


class DatasetError(ValueError):
    """A file that is not a usable slotctl dataset; the message is one line saying what is wrong."""


def demo_key(i: int) -> str:
    return f"demo_{i}"


def parts_dir(path: Path) -> Path:
    return path.with_name(path.name + ".parts")


def _atomic_h5(path: Path):
    """Context manager: an h5py.File built in memory and written onto path whole when it closes cleanly
    (storage.write_atomic: a full disk raises DiskFull naming the file and leaves path as it was)."""
    class _Atomic:
        def __enter__(self):
            self.f = h5py.File(f"{path.name}-{os.getpid()}", "w", libver=("v110", "latest"), driver="core",
                               backing_store=False)
            return self.f

        def __exit__(self, exc_type, exc, tb):
            if exc_type is None:
                self.f.flush()
                image = self.f.id.get_file_image()
            self.f.close()
            if exc_type is None:
                storage.write_atomic(path, image)
            return False

    return _Atomic()


def _set_root_attrs(f: h5py.File, meta: dict, complete: bool) -> None:
    f.attrs["format"] = FORMAT
    f.attrs["format_version"] = FORMAT_VERSION
    f.attrs["complete"] = complete
    for k, v in meta.items():
        f.attrs[k] = json.dumps(v) if k in JSON_ATTRS else v


def split_keys(indices: list[int], total: int, seed: int, valid_fraction: float = 0.1) -> dict[str, list[str]]:
    """Filter keys by episode: a seeded choice of round(valid_fraction * total) of all planned episodes is `valid`."""
    n_valid = 0 if total < 2 else max(1, round(valid_fraction * total))
    valid = set(np.random.default_rng([seed, 7919]).permutation(total)[:n_valid].tolist())
    idx = sorted(indices)
    return {"train": [demo_key(i) for i in idx if i not in valid], "valid": [demo_key(i) for i in idx if i in valid]}


def _write_masks(f: h5py.File, indices: list[int], meta: dict) -> None:
    for name, keys in split_keys(indices, meta["episodes_total"], meta["scene"]["seed"]).items():
        f.create_dataset(f"mask/{name}", data=np.array(keys, dtype="S"))


def _write_episode(g: h5py.Group, index: int, arrays: dict[str, np.ndarray], attrs: dict) -> None:
    """One episode's arrays (in ARRAYS order, one frame per gzip chunk) and attributes into group g."""
    for name, (dtype, _, _) in ARRAYS.items():
        if name in arrays:
            a = np.ascontiguousarray(arrays[name], dtype=dtype)
            g.create_dataset(name, data=a, chunks=(1, *a.shape[1:]), compression="gzip", compression_opts=4)
    g.attrs["episode_index"] = index
    g.attrs["num_samples"] = len(arrays["actions"])
    for k, v in attrs.items():
        g.attrs[k] = v


def write_part(path: Path, index: int, arrays: dict[str, np.ndarray], attrs: dict) -> None:
    """Write one finished episode as a self-contained part file (atomic)."""
    with _atomic_h5(path) as f:
        extra = {"present": np.asarray(attrs["present"], dtype=np.int64)} if "present" in attrs else {}
        _write_episode(f.create_group(f"data/{demo_key(index)}"), index, arrays,
                       {"seed": attrs["seed"], "object_names": json.dumps(attrs["object_names"]), **extra})


def write_index(path: Path, meta: dict, sources: dict[int, Path]) -> None:
    """The in-progress dataset: root metadata plus external links to every completed episode's part (atomic)."""
    with _atomic_h5(path) as f:
        _set_root_attrs(f, meta, complete=False)
        data = f.create_group("data")
        for i in sorted(sources):
            rel = f"{sources[i].parent.name}/{sources[i].name}"
            data[demo_key(i)] = h5py.ExternalLink(rel, f"/data/{demo_key(i)}")
        data.attrs["total"] = len(sources)
        _write_masks(f, list(sources), meta)


def merge(path: Path, meta: dict, sources: dict[int, Path]) -> None:
    """One self-contained dataset from every episode's source file (chunks copied, not recompressed), atomic."""
    with _atomic_h5(path) as f:
        _set_root_attrs(f, meta, complete=True)
        data = f.create_group("data")
        for i in sorted(sources):
            with h5py.File(sources[i], "r") as src:
                src.copy(src[f"data/{demo_key(i)}"], data, name=demo_key(i))
        data.attrs["total"] = len(sources)
        _write_masks(f, list(sources), meta)


def write_recorded(path: Path, meta: dict, episodes) -> int:
    """A complete dataset without ground truth (`ground_truth = false`) from an iterable of ({images (T+1, S, S, 3)
    uint8, actions (T, 4) float32[, robot_mask (T+1, S, S) uint8]}, attrs) per episode, meta["episodes_total"] of
    them, written atomically: an error raised while the iterable runs leaves nothing at path. Returns the number of
    episodes written."""
    with _atomic_h5(path) as f:
        _set_root_attrs(f, {**meta, "ground_truth": False}, complete=True)
        data = f.create_group("data")
        n = 0
        for n, (arrays, attrs) in enumerate(episodes, start=1):
            _write_episode(data.create_group(demo_key(n - 1)), n - 1, arrays, attrs)
        if n == 0:
            raise DatasetError(f"{path}: no episodes to write")
        data.attrs["total"] = n
        _write_masks(f, list(range(n)), meta)
    return n


def remove_parts(path: Path) -> None:
    shutil.rmtree(parts_dir(path), ignore_errors=True)


def completed_sources(path: Path) -> dict[int, Path]:
    """Episode index -> file holding it, for a dataset being (or having been) collected at path."""
    sources: dict[int, Path] = {}
    if path.exists():
        with _open(path) as f:
            if f.attrs.get("complete", False):
                sources = dict.fromkeys(_episode_keys(f["data"]), path)
    parts = parts_dir(path)
    if parts.is_dir():
        for p in sorted(parts.iterdir()):
            if p.name.startswith("."):
                p.unlink(missing_ok=True)  # a temporary left by a killed writer
            elif p.suffix == ".h5":
                with _open(p) as f:
                    for i in _episode_keys(f.get("data", {})):
                        sources.setdefault(i, p)
    return sources


def adopt_complete(path: Path) -> Path:
    """Before adding episodes to a finished file, hard-link it into the parts folder so the index can point at it."""
    base = parts_dir(path) / "base.h5"
    base.parent.mkdir(parents=True, exist_ok=True)
    base.unlink(missing_ok=True)
    os.link(path, base)
    return base


def read_meta(path: Path) -> dict:
    """Root metadata of one dataset file, checked for format and version."""
    with _open(path) as f:
        return _meta(f, path)


def _open(path: Path) -> h5py.File:
    try:
        return h5py.File(path, "r", locking=False)
    except FileNotFoundError:
        raise DatasetError(f"{path}: no such file")
    except OSError as exc:
        raise DatasetError(f"{path}: not a readable HDF5 file ({str(exc).splitlines()[0][:120]})")


def _meta(f: h5py.File, path: Path) -> dict:
    if f.attrs.get("format") != FORMAT:
        raise DatasetError(f"{path}: not a slotctl dataset (no '{FORMAT}' format attribute)")
    version = f.attrs.get("format_version")
    if not isinstance(version, (int, np.integer)) or version != FORMAT_VERSION:
        raise DatasetError(f"{path}: episode format_version {version} is not supported; this slotctl reads "
                           f"format_version {FORMAT_VERSION} (upgrade slotctl or re-collect)")
    meta = {}
    for k, v in f.attrs.items():
        meta[k] = json.loads(v) if k in JSON_ATTRS else (v.item() if isinstance(v, np.generic) else v)
    return meta


@dataclass
class Episode:
    """One episode of a dataset: its global index, the file that holds it and its group name."""

    index: int
    file: Path
    key: str
    split: str = "train"


@dataclass
class Dataset:
    """A dataset read lazily: a file, or a folder of shard files, as one list of episodes.

    Files open on first read in each process, so DataLoader workers forked after construction each get their own."""

    path: Path
    meta: dict
    episodes: list[Episode]
    _files: dict = field(default_factory=dict, repr=False)

    @classmethod
    def open(cls, path: str | os.PathLike) -> "Dataset":
        path = Path(path)
        if path.is_dir():
            files = sorted(p for p in path.glob("*.h5") if p.is_file())
            if not files:
                raise DatasetError(f"{path}: folder holds no .h5 dataset files")
        elif path.exists():
            files = [path]
        else:
            raise DatasetError(f"{path}: no such file or folder")
        metas, episodes, seen = [], [], {}
        for p in files:
            with _open(p) as f:
                meta = _meta(f, p)
                if "data" not in f:
                    raise DatasetError(f"{p}: dataset has no 'data' group (truncated or not finished)")
                valid = set(_keys(f, "mask/valid"))
                for i, k in _episode_keys(f["data"]).items():
                    if i in seen:
                        raise DatasetError(f"{p}: episode {i} also in {seen[i]}; shards overlap")
                    seen[i] = p
                    episodes.append(Episode(i, p, k, "valid" if k in valid else "train"))
            metas.append(meta)
        for p, m in zip(files[1:], metas[1:]):
            if m["scene"] != metas[0]["scene"] or m["episodes_total"] != metas[0]["episodes_total"]:
                raise DatasetError(f"{p}: scene config differs from {files[0]}; shards of one dataset must share it")
        episodes.sort(key=lambda e: e.index)
        return cls(path, metas[0], episodes)

    # --- reading -------------------------------------------------------------------------------------
    def _group(self, ep: Episode) -> h5py.Group:
        key = (os.getpid(), ep.file)
        f = self._files.get(key)
        if f is None:
            f = self._files[key] = h5py.File(ep.file, "r", locking=False)
        return f["data"][ep.key]

    def read(self, ep: Episode, name: str, index=slice(None)) -> np.ndarray:
        """One array of an episode (or frames of it): images, actions, masks, object_pos, object_quat, eef_pos,
        robot_mask, depth."""
        return self._group(ep)[name][index]

    def shape(self, ep: Episode, name: str) -> tuple[int, ...]:
        """The shape of one array of an episode, read from the file's metadata (no data)."""
        return tuple(self._group(ep)[name].shape)

    def has(self, name: str) -> bool:
        """Whether every episode stores array `name` (an OPTIONAL one may be missing from older files)."""
        return all(name in self._group(ep) for ep in self.episodes)

    def length(self, ep: Episode) -> int:
        """Number of pushes T (the episode has T + 1 frames)."""
        return int(self._group(ep)["actions"].shape[0])

    def present(self, ep: Episode) -> np.ndarray:
        """Indices of the scene's objects on the table in this episode (`present`, written by a range of
        --objects; every object where it is absent). The others rest off camera: their ids never appear in masks."""
        g = self._group(ep)
        if "present" in g.attrs:
            return np.asarray(g.attrs["present"], dtype=np.int64)
        return np.arange(int(self.meta["scene"]["objects"] or 0))  # None: an import without --objects

    def split(self, name: str) -> list[Episode]:
        if name == "all":
            return list(self.episodes)
        if name not in ("train", "valid"):
            raise DatasetError(f"unknown split {name!r}; choose train, valid or all")
        return [e for e in self.episodes if e.split == name]

    @property
    def has_ground_truth(self) -> bool:
        """Masks and poses are stored (collect's files); imported recordings have `ground_truth = false`."""
        return bool(self.meta.get("ground_truth", True))

    @property
    def size(self) -> int:
        return int(self.meta["scene"]["size"])

    @property
    def legend(self) -> dict[int, str]:
        return {int(k): v for k, v in self.meta["legend"].items()}

    def fingerprint(self) -> str:
        """Content fingerprint: a hash of the scene config and, per episode, its name and the last frame of each array."""
        import hashlib

        h = hashlib.sha256(json.dumps(self.meta["scene"], sort_keys=True).encode())
        for ep in self.episodes:
            g = self._group(ep)
            h.update(ep.key.encode())
            for name in ARRAYS:
                if name in g:
                    h.update(np.ascontiguousarray(g[name][-1]).tobytes())
        return h.hexdigest()[:16]

    def close(self) -> None:
        for f in self._files.values():
            f.close()
        self._files.clear()

    def __getstate__(self):
        return {"path": self.path, "meta": self.meta, "episodes": self.episodes, "_files": {}}


def _keys(f: h5py.File, name: str) -> list[str]:
    return [k.decode() for k in f[name][()]] if name in f else []


# --- inspection --------------------------------------------------------------------------------------

def summary(path: str | os.PathLike) -> dict:
    ds = Dataset.open(path)
    frames = sum(ds.length(e) + 1 for e in ds.episodes)
    files = {e.file for e in ds.episodes} | ({Path(path)} if Path(path).is_file() else set())
    on_disk = sum(p.stat().st_size for p in files)
    for p in files:
        pd = parts_dir(p)
        if pd.is_dir():
            on_disk += sum(q.stat().st_size for q in pd.iterdir() if q.is_file())
    scene = ds.meta["scene"]
    out = {
        "kind": "dataset", "path": str(path), "format": FORMAT, "format_version": FORMAT_VERSION,
        "complete": bool(ds.meta.get("complete", False)), "episodes": len(ds.episodes),
        "episodes_total": ds.meta["episodes_total"], "frames": frames,
        "pushes": frames - len(ds.episodes),
        "splits": {s: len(ds.split(s)) for s in ("train", "valid")},
        "objects": ds.meta["legend"], "object_set": scene["object_set"], "camera": scene["camera"],
        "image_size": scene["size"], "seed": scene["seed"], "directed": scene["directed"],
        "retract": bool(scene.get("retract", False)), "shard": ds.meta.get("shard"),
        "objects_per_episode": [scene.get("min_objects", scene["objects"]), scene["objects"]],
        "ground_truth": ds.has_ground_truth, "robot_mask": ds.has("robot_mask"),
        "depth": ds.has("depth"), "source": ds.meta.get("source"),
        "versions": ds.meta.get("versions"), "size_bytes": on_disk,
    }
    ds.close()
    return out


def check(path: str | os.PathLike) -> list[str]:
    """Integrity problems of a dataset (empty when it is sound): shapes, dtypes, ranges, NaN, mask ids."""
    try:
        ds = Dataset.open(path)
    except DatasetError as exc:
        return [str(exc)]
    problems = []
    size, n_obj = ds.size, ds.meta["scene"]["objects"]
    legend_max = max(ds.legend)
    absent = () if ds.has_ground_truth else GROUND_TRUTH
    for ep in ds.episodes:
        try:
            problems += _check_episode(ds._group(ep), ep.key, size, n_obj, legend_max, absent)
        except (OSError, KeyError, RuntimeError) as exc:
            problems.append(f"{ep.key}: unreadable ({str(exc).splitlines()[0][:100]})")
    ds.close()
    return problems


def _check_episode(g: h5py.Group, key: str, size: int, n_obj: int, legend_max: int,
                   absent: tuple[str, ...] = ()) -> list[str]:
    if "actions" not in g:
        return [f"{key}: missing 'actions'"]
    t = g["actions"].shape[0]
    problems, arrays = [], {}
    for name, (dtype, shape, extra) in ARRAYS.items():
        if name in absent:
            continue
        if name not in g:
            if name not in OPTIONAL:
                problems.append(f"{key}: missing '{name}'")
            continue
        d = g[name]
        want = (t + extra, *shape(size, size, n_obj))
        if d.dtype != dtype or d.shape != want:
            problems.append(f"{key}/{name}: {d.dtype}{d.shape}, expected {np.dtype(dtype)}{want}")
            continue
        arrays[name] = a = d[()]
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            problems.append(f"{key}/{name}: contains NaN or infinity")
    if "actions" in arrays and (arrays["actions"].min() < 0 or arrays["actions"].max() > 1):
        problems.append(f"{key}/actions: values outside [0, 1]")
    if "robot_mask" in arrays and arrays["robot_mask"].max() > 1:
        problems.append(f"{key}/robot_mask: values other than 0 and 1")
    if "masks" in arrays and arrays["masks"].max() > legend_max:
        problems.append(f"{key}/masks: id {arrays['masks'].max()} not in the legend (max {legend_max})")
    return problems
