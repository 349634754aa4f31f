"""`slotctl import`: recorded episodes (frame folders or videos, with actions.csv) into a v1 episode file.

SRC/<episode>/frame_0000.png .. frame_T.png (or .jpg), or SRC/<episode>/episode.mp4, beside SRC/<episode>/actions.csv
with the header u0,v0,u1,v1 and T rows: the push from I_t to I_t+1 in normalised image coordinates
(docs/episode-format.md). Optionally robot_0000.png .. robot_T.png: the robot's own silhouette in each frame (non-zero
where it draws itself), in every episode or in none. Episodes are taken in name order. Every problem is a one-line
RecordingError naming the file.
"""

from __future__ import annotations

import csv
import re
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from slotctl import __version__

if TYPE_CHECKING:
    import numpy as np

# numpy, OpenCV and h5py load inside the functions: the command line imports ImportConfig for its defaults

HEADER = ["u0", "v0", "u1", "v1"]
VIDEO = "episode.mp4"
FRAME = re.compile(r"^frame_(\d+)\.(png|jpe?g)$", re.IGNORECASE)
SILHOUETTE = re.compile(r"^robot_(\d+)\.png$", re.IGNORECASE)
DEPTH = re.compile(r"^depth_(\d+)\.png$", re.IGNORECASE)
SIZES = (32, 256)  # the image sides the models take, as collect's --size


class RecordingError(ValueError):
    """A recording that cannot be imported; the message is one line naming the file."""


MAX_OBJECTS = 6  # the most objects a recorded scene may declare


@dataclass(frozen=True)
class ImportConfig:
    src: Path
    out: Path
    size: int | None = None  # resize frames to size x size (area interpolation); None: keep them (square only)
    objects: int | None = None  # objects in the recorded scene (train-transport's default K is objects + 2); None:
    # not known, train-transport's default is then --slots auto (MAX_OBJECTS + 2 slots at most)
    seed: int = 0  # seeds the train/valid split, as collect's --seed does
    overwrite: bool = False

    def validate(self) -> None:
        if self.size is not None and not SIZES[0] <= self.size <= SIZES[1]:
            raise RecordingError(f"--size must be in {SIZES[0]}..{SIZES[1]}, got {self.size}")
        if self.objects is not None and not 1 <= self.objects <= MAX_OBJECTS:
            raise RecordingError(f"--objects must be in 1..{MAX_OBJECTS}, got {self.objects}")
        if not self.src.is_dir():
            raise RecordingError(f"{self.src}: no such folder of recorded episodes")
        if self.out.exists() and not self.overwrite:
            raise RecordingError(f"{self.out} already exists; pass --overwrite to replace it or choose another --out")


def episode_dirs(src: Path) -> list[Path]:
    """Sub-folders of src that hold an actions.csv, in name order."""
    dirs = sorted(p for p in src.iterdir() if p.is_dir() and (p / "actions.csv").is_file())
    if not dirs:
        raise RecordingError(f"{src}: holds no episode folders (each needs an actions.csv beside its frames)")
    return dirs


def read_actions(path: Path) -> np.ndarray:
    """(T, 4) float32 from a CSV with the header u0,v0,u1,v1; values in [0, 1]."""
    import numpy as np

    try:
        with open(path, newline="") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as exc:
        raise RecordingError(f"{path}: unreadable ({exc})")
    if not rows or [c.strip() for c in rows[0]] != HEADER:
        raise RecordingError(f"{path}: the first line must be the header {','.join(HEADER)}")
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    if not body:
        raise RecordingError(f"{path}: no pushes (one row per push after the header)")
    try:
        a = np.array([[float(c) for c in r] for r in body], dtype=np.float32)
    except ValueError:
        raise RecordingError(f"{path}: every row must be four numbers u0,v0,u1,v1")
    if a.ndim != 2 or a.shape[1] != 4:
        raise RecordingError(f"{path}: every row must be four numbers u0,v0,u1,v1")
    bad = ~np.isfinite(a) | (a < 0) | (a > 1)
    if bad.any():
        row = int(np.argwhere(bad)[0][0])
        raise RecordingError(f"{path}: row {row + 1} ({', '.join(f'{v:g}' for v in a[row])}) has values outside "
                             "[0, 1]; pushes are in normalised image coordinates")
    return a


def _frame_files(folder: Path, pattern: re.Pattern = FRAME, name: str = "frame") -> list[Path]:
    found = sorted(((int(m.group(1)), p) for p in folder.iterdir() if (m := pattern.match(p.name))))
    for want, (got, p) in enumerate(found):
        if got != want:
            raise RecordingError(f"{folder}: {name}_{want:04d} is missing (they run from {name}_0000 without gaps)")
    return [p for _, p in found]


def _read_image(path: Path) -> np.ndarray:
    import cv2

    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise RecordingError(f"{path}: unreadable image")
    return img[:, :, ::-1]  # BGR -> RGB


def _read_video(path: Path) -> list[np.ndarray]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    frames = []
    while cap.isOpened():
        ok, img = cap.read()
        if not ok:
            break
        frames.append(img[:, :, ::-1])
    cap.release()
    if not frames:
        raise RecordingError(f"{path}: unreadable video (no frames decoded)")
    return frames


def read_frames(folder: Path) -> tuple[list[np.ndarray], Path]:
    """The episode's RGB frames in order, and the file they came from (the folder, or its video)."""
    files, video = _frame_files(folder), folder / VIDEO
    if files and video.exists():
        raise RecordingError(f"{folder}: holds both frame images and {VIDEO}; keep one")
    if video.exists():
        return _read_video(video), video
    if not files:
        raise RecordingError(f"{folder}: no frames (frame_0000.png ... or {VIDEO})")
    return [_read_image(p) for p in files], folder


def _fit(frames: list[np.ndarray], where: Path, size: int | None) -> np.ndarray:
    """(T+1, S, S, 3) uint8: one size for all, square, resized to size with area interpolation when asked."""
    import cv2
    import numpy as np

    shapes = {f.shape for f in frames}
    if len(shapes) > 1:
        raise RecordingError(f"{where}: frames differ in size ({', '.join(f'{w}x{h}' for h, w, _ in sorted(shapes))})")
    h, w, _ = frames[0].shape
    if size is None:
        if h != w:
            raise RecordingError(f"{where}: frames are {w}x{h}; the format holds square frames: pass --size N")
        if not SIZES[0] <= h <= SIZES[1]:
            raise RecordingError(f"{where}: frames are {w}x{h}; pass --size N (N in {SIZES[0]}..{SIZES[1]})")
    if size is None or (h, w) == (size, size):
        return np.stack(frames).astype(np.uint8)
    return np.stack([cv2.resize(np.ascontiguousarray(f), (size, size), interpolation=cv2.INTER_AREA)
                     for f in frames]).astype(np.uint8)


def _frame_maps(folder: Path, pattern: re.Pattern, name: str, what: str, n: int, size: int,
                read) -> np.ndarray | None:
    """(T+1, S, S): one map per frame from the folder's NAME_NNNN.png files, each read (and checked) by read(path),
    resized nearest to size; None if the folder has none."""
    import cv2
    import numpy as np

    files = _frame_files(folder, pattern, name)
    if not files:
        return None
    if len(files) != n:
        raise RecordingError(f"{folder}: {len(files)} {name}_NNNN.png {what} for {n} frames (one per frame)")
    return np.stack([cv2.resize(read(p), (size, size), interpolation=cv2.INTER_NEAREST) for p in files])


def read_silhouettes(folder: Path, n: int, shape: tuple[int, int], size: int) -> np.ndarray | None:
    """(T+1, S, S) uint8 robot silhouettes (1 where non-zero) from robot_NNNN.png, resized nearest; None if none."""
    import cv2
    import numpy as np

    def read(p: Path) -> np.ndarray:
        m = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
        if m is None or m.shape != shape:
            raise RecordingError(f"{p}: {'unreadable' if m is None else f'{m.shape[1]}x{m.shape[0]}'}; a silhouette "
                                 f"is a grey or black-and-white PNG the size of its frame ({shape[1]}x{shape[0]})")
        return (m > 0).astype(np.uint8)

    return _frame_maps(folder, SILHOUETTE, "robot", "silhouettes", n, size, read)


def read_depths(folder: Path, n: int, shape: tuple[int, int], size: int) -> np.ndarray | None:
    """(T+1, S, S) uint16 depth in millimetres from 16-bit depth_NNNN.png (0: no reading), resized nearest; None if
    none."""
    import cv2
    import numpy as np

    def read(p: Path) -> np.ndarray:
        d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
        if d is None or d.dtype != np.uint16 or d.shape != shape:
            got = "unreadable" if d is None else f"{d.shape[1]}x{d.shape[0]} {d.dtype}" + ("" if d.ndim == 2 else
                                                                                           f" x{d.shape[2]}")
            raise RecordingError(f"{p}: {got}; a depth image is a one-channel 16-bit PNG of millimetres the size of "
                                 f"its frame ({shape[1]}x{shape[0]})")
        return d

    return _frame_maps(folder, DEPTH, "depth", "images", n, size, read)


def read_episode(folder: Path, size: int | None) -> tuple[dict, tuple[int, int]]:
    """({images (T+1, S, S, 3) uint8, actions (T, 4) float32[, robot_mask (T+1, S, S) uint8][, depth (T+1, S, S)
    uint16]}, the recorded (width, height)) of one episode folder."""
    actions = read_actions(folder / "actions.csv")
    frames, where = read_frames(folder)
    if len(frames) != len(actions) + 1:
        raise RecordingError(f"{where}: {len(frames)} frames for {len(actions)} pushes in {folder / 'actions.csv'} "
                             f"(an episode of T pushes has T + 1 frames)")
    h, w, _ = frames[0].shape
    images = _fit(frames, where, size)
    arrays = {"images": images, "actions": actions}
    robot = read_silhouettes(folder, len(frames), (h, w), images.shape[1])
    if robot is not None:
        arrays["robot_mask"] = robot
    depth = read_depths(folder, len(frames), (h, w), images.shape[1])
    if depth is not None:
        arrays["depth"] = depth
    return arrays, (w, h)


def scene_meta(cfg: ImportConfig, size: int, n_episodes: int) -> dict:
    """Root metadata of an imported file: no camera calibration, no simulator, no ground truth."""
    legend = {"0": "background", "1": "robot", **{str(i + 2): f"object_{i + 1}" for i in range(cfg.objects or 0)}}
    return {"scene": {"objects": cfg.objects, "object_set": "recorded", "camera": "recorded", "size": size,
                      "seed": cfg.seed, "directed": None, "steps": None},
            "legend": legend, "episodes_total": n_episodes, "shard": "0/1", "source": str(cfg.src),
            "slotctl_version": __version__, "versions": {"slotctl": __version__}}


def import_episodes(cfg: ImportConfig, progress=None) -> dict:
    """Read every episode folder of cfg.src and write cfg.out (atomic: a refusal anywhere writes nothing)."""
    from slotctl import episodes

    cfg.validate()
    dirs = episode_dirs(cfg.src)
    first = read_episode(dirs[0], cfg.size)
    size, (w, h) = first[0]["images"].shape[1], first[1]
    with_robot, with_depth = "robot_mask" in first[0], "depth" in first[0]
    notes = []
    if cfg.size is not None and (w, h) != (size, size):
        notes.append(f"resized {w}x{h} -> {size}x{size} (area interpolation"
                     f"{'; the aspect ratio changed, pushes keep their normalised coordinates' if w != h else ''})")
    counts = {"pushes": 0, "frames": 0}

    def each():
        if progress is not None:
            progress(0, len(dirs), 0)
        for i, d in enumerate(dirs):
            arrays, recorded = first if i == 0 else read_episode(d, cfg.size)
            images, actions = arrays["images"], arrays["actions"]
            if ("robot_mask" in arrays) != with_robot:
                raise RecordingError(f"{d}: {'has' if not with_robot else 'lacks'} robot_NNNN.png silhouettes and "
                                     f"{dirs[0].name} {'lacks' if not with_robot else 'has'} them; give them in every "
                                     "episode or in none")
            if ("depth" in arrays) != with_depth:
                raise RecordingError(f"{d}: {'has' if not with_depth else 'lacks'} depth_NNNN.png images and "
                                     f"{dirs[0].name} {'lacks' if not with_depth else 'has'} them; give them in every "
                                     "episode or in none")
            if images.shape[1] != size:
                raise RecordingError(f"{d}: frames are {recorded[0]}x{recorded[1]}, the first episode's {w}x{h}; "
                                     "every episode needs one size (pass --size N to resize them all)")
            counts["pushes"] += len(actions)
            counts["frames"] += len(images)
            if progress is not None:
                progress(i + 1, len(dirs), counts["pushes"])
            yield arrays, {"source": d.name, "recorded_size": list(recorded)}

    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    n = episodes.write_recorded(cfg.out, scene_meta(cfg, size, len(dirs)), each())
    ds = episodes.Dataset.open(cfg.out)
    splits = {s: len(ds.split(s)) for s in ("train", "valid")}
    ds.close()
    return {"path": str(cfg.out), "episodes": n, "pushes": counts["pushes"], "frames": counts["frames"],
            "image_size": size, "splits": splits, "ground_truth": False, "robot_mask": with_robot, "depth": with_depth,
            "notes": notes}
