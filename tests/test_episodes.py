"""The episode format refuses what it cannot read, with one clear line."""

from __future__ import annotations

import shutil

import h5py
import pytest

from conftest import slotctl
from slotctl.episodes import Dataset, DatasetError, check


def _copy(src, dst):
    shutil.copy(src, dst)
    return dst


def test_wrong_format_version_names_both(small_dataset, tmp_path):
    path = _copy(small_dataset[0], tmp_path / "future.h5")
    with h5py.File(path, "a") as f:
        f.attrs["format_version"] = 7
    with pytest.raises(DatasetError, match=r"format_version 7 .* format_version 1"):
        Dataset.open(path)
    proc = slotctl("info", path, check=False)
    assert proc.returncode == 2 and "format_version 7" in proc.stderr and "Traceback" not in proc.stderr


def test_not_a_dataset(tmp_path):
    path = tmp_path / "other.h5"
    with h5py.File(path, "w") as f:
        f["x"] = [1, 2, 3]
    with pytest.raises(DatasetError, match="not a slotctl dataset"):
        Dataset.open(path)
    text = tmp_path / "notes.h5"
    text.write_text("hello")
    proc = slotctl("info", text, check=False)
    assert proc.returncode == 2 and "not a readable HDF5 file" in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1


def test_truncated_file(small_dataset, tmp_path):
    path = tmp_path / "truncated.h5"
    data = small_dataset[0].read_bytes()
    path.write_bytes(data[: len(data) // 2])
    proc = slotctl("info", path, "--check", check=False)
    assert proc.returncode in (1, 2) and "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("error:")


def test_corrupted_chunk_is_reported(small_dataset, tmp_path):
    path = _copy(small_dataset[0], tmp_path / "corrupt.h5")
    with h5py.File(path, "r") as f:
        offset = f["data/demo_0/images"].id.get_chunk_info(1).byte_offset
    raw = bytearray(path.read_bytes())
    raw[offset: offset + 64] = bytes(64)
    path.write_bytes(bytes(raw))
    problems = check(path)
    assert problems and "demo_0" in problems[0]
    proc = slotctl("info", path, "--check", check=False)
    assert proc.returncode == 1 and "problem" in proc.stderr and "Traceback" not in proc.stderr


def test_check_finds_bad_values(small_dataset, tmp_path):
    path = _copy(small_dataset[0], tmp_path / "bad.h5")
    with h5py.File(path, "a") as f:
        f["data/demo_1/object_pos"][0, 0, 0] = float("nan")
        f["data/demo_1/masks"][0, 0, 0] = 200
    problems = check(path)
    assert any("NaN" in p for p in problems) and any("legend" in p for p in problems)
