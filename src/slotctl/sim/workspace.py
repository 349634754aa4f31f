"""Where pushes may go: the table plane and the workspace box, and that box seen in a recorded camera's image."""

from __future__ import annotations

import numpy as np

TABLE_TOP = 0.8  # z of the table surface (robosuite's TableArena offset)
WORKSPACE_X, WORKSPACE_Y = (-0.17, 0.19), (-0.21, 0.21)  # every push point stays inside this box (table frame, m)


def workspace_uv(camera: dict) -> list[list[float]]:
    """The workspace's 4 corners on the table, in normalised image coordinates of a dataset's `camera` attribute
    (intrinsics in pixels, extrinsics world-from-camera, MuJoCo camera frame), in order around the box."""
    corners = np.array([[x, y, TABLE_TOP] for x, y in ((WORKSPACE_X[0], WORKSPACE_Y[0]), (WORKSPACE_X[1], WORKSPACE_Y[0]),
                                                       (WORKSPACE_X[1], WORKSPACE_Y[1]), (WORKSPACE_X[0], WORKSPACE_Y[1]))])
    ext, k = np.asarray(camera["extrinsics"]), np.asarray(camera["intrinsics"])
    p = (corners - ext[:3, 3]) @ ext[:3, :3]  # camera frame: x right, y up, looking along -z
    depth = -p[:, 2]
    px = k[0, 0] * p[:, 0] / depth + k[0, 2]
    py = -k[1, 1] * p[:, 1] / depth + k[1, 2]
    return (np.stack([px, py], axis=1) / camera["size"]).round(6).tolist()
