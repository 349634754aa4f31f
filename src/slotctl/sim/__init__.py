"""The robosuite pushing world. Knows nothing of models.

Importing this package picks MuJoCo's headless GL backend before mujoco loads: EGL unless MUJOCO_GL says otherwise.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")
if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
    os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])
os.environ.setdefault("LP_NUM_THREADS", "1")  # llvmpipe: one thread per simulator process; workers give parallelism
