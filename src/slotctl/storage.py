"""Files written whole or not at all: built in memory, written under a temporary name, fsynced, renamed into place.

A full disk then fails one plain write call (ENOSPC) with the file as it was: HDF5 writing straight to a full disk
retries the write in its finalisers and can end the process with a segmentation fault."""

from __future__ import annotations

import errno
import os
import shutil
from pathlib import Path

NO_SPACE = (errno.ENOSPC, errno.EDQUOT)


class DiskFull(OSError):
    """No space on the disk for a file: names the file, the bytes it needed and what was free."""

    def __str__(self) -> str:
        return self.strerror


def _mb(n: int) -> str:
    return f"{n / 1e6:.1f} MB" if n >= 1e5 else f"{n / 1e3:.0f} kB"


def no_space(path: Path, needed: int) -> DiskFull:
    """The one-line error for a file that did not fit."""
    free = shutil.disk_usage(path.parent).free
    return DiskFull(errno.ENOSPC, f"no space left on the disk for {path}: it needs {_mb(needed)} and {_mb(free)} "
                                  "are free; free some and rerun with --resume (what was finished is kept)")


def write_atomic(path: Path, data: bytes | memoryview) -> None:
    """data -> path through a temporary name: written, fsynced, then os.replace; on a failed write the temporary is
    removed, path is as it was, and a full disk raises DiskFull."""
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException as exc:  # a full disk, or a second Ctrl-C mid-write: no temporary left behind
        tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno in NO_SPACE:
            raise no_space(path, len(data)) from None
        raise
    os.replace(tmp, path)
