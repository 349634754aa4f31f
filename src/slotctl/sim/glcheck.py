"""`python -m slotctl.sim.glcheck`: can MuJoCo render offscreen here? Says what to install when it cannot."""

from __future__ import annotations

import ctypes
import os
import sys

NEEDED = {"egl": ["libEGL.so.1"], "osmesa": ["libOSMesa.so.8", "libOSMesa.so"], "glfw": ["libGL.so.1"]}
APT = {"egl": "apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "apt-get install libosmesa6",
       "glfw": "apt-get install libgl1 libglfw3"}


def missing(backend: str) -> list[str]:
    """The shared libraries of the chosen MuJoCo GL backend that cannot be loaded."""
    out = []
    for group in [NEEDED.get(backend, [])]:
        if group and not any(_loads(name) for name in group):
            out.append(group[0])
    return out


def _loads(name: str) -> bool:
    try:
        ctypes.CDLL(name)
        return True
    except OSError:
        return False


def main() -> int:
    backend = os.environ.get("MUJOCO_GL", "egl")
    gone = missing(backend)
    if gone:
        print(f"slotctl: MuJoCo offscreen rendering (MUJOCO_GL={backend}) needs {', '.join(gone)}, which is not "
              f"installed; on Debian/Ubuntu run: {APT.get(backend, 'install an OpenGL stack')}", file=sys.stderr)
        return 1
    print(f"slotctl: offscreen rendering libraries for MUJOCO_GL={backend} found", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
