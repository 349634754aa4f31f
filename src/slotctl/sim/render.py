"""Offscreen rendering: the low-poly arm, and renderers whose GL contexts live for the process."""

from __future__ import annotations

import atexit
import os

import numpy as np

import mujoco

ARM_RGBA = (0.55, 0.6, 0.68, 1.0)


def low_poly_arm(model: mujoco.MjModel, arm: np.ndarray) -> mujoco.MjvOption:
    """Draw the arm geoms `arm` (ngeom bool) with their collision meshes (~8k faces, not ~130k): 10x faster on a
    software GL.

    Arm visual geoms move to hidden group 4, arm collision geoms to drawn group 2 in UR5e colours; every other
    collision geom stays in hidden group 0."""
    visual = (model.geom_contype == 0) & (model.geom_conaffinity == 0)
    model.geom_group[arm & visual] = 4
    collide = arm & ~visual
    model.geom_group[collide] = 2
    model.geom_rgba[collide] = ARM_RGBA
    model.geom_matid[collide] = -1
    opt = mujoco.MjvOption()
    opt.geomgroup[:] = (0, 1, 1, 0, 0, 0)
    return opt


# On Mesa's EGL, destroying a context leaves the process unable to create another one, and the destructors raise
# at exit. So contexts are never destroyed: renderers are kept here, and at exit their handles are dropped unfreed.
_RENDERERS: list[mujoco.Renderer] = []


@atexit.register
def _drop_gl_contexts() -> None:
    for r in _RENDERERS:
        if getattr(r._gl_context, "_context", None) is not None:
            r._gl_context._context = None  # GLContext.free() then does nothing
        r._gl_context = r._mjr_context = None


def make_renderer(model: mujoco.MjModel, size: int) -> mujoco.Renderer:
    """An offscreen renderer; says which system libraries to install when EGL cannot start."""
    try:
        _RENDERERS.append(mujoco.Renderer(model, size, size))
        return _RENDERERS[-1]
    except Exception as exc:  # the GL stack is missing or unusable
        raise RuntimeError(
            f"cannot start offscreen rendering with MUJOCO_GL={os.environ.get('MUJOCO_GL')} ({exc}); on Debian/Ubuntu "
            "install the Mesa EGL stack: apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri") from exc
