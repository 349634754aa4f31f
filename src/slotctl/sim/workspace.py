"""Where pushes may go: the table plane and the workspace box, and that box seen in a recorded camera's image."""

from __future__ import annotations

import numpy as np

TABLE_TOP = 0.8  # z of the table surface (robosuite's TableArena offset)
WORKSPACE_X, WORKSPACE_Y = (-0.17, 0.19), (-0.21, 0.21)  # every push point stays inside this box (table frame, m)
# where a push may start when planning: the workspace widened 16 cm toward the robot and 6 cm to each side, all of it
# reached with the pusher down (IK within 0.1 mm) and pushed from as from inside, so an object pushed past the
# workspace's back edge can be pushed back
REACH_X, REACH_Y = (-0.33, 0.19), (-0.27, 0.27)


def box_corners(xs, ys) -> np.ndarray:
    """The box xs x ys's 4 corners (x, y) on the table, in order around it: (4, 2)."""
    return np.array([(xs[0], ys[0]), (xs[1], ys[0]), (xs[1], ys[1]), (xs[0], ys[1])], dtype=np.float64)


def workspace_uv(camera: dict, xs=WORKSPACE_X, ys=WORKSPACE_Y) -> list[list[float]]:
    """The workspace's (or box xs x ys's) 4 corners on the table, in normalised image coordinates of a dataset's
    `camera` attribute (intrinsics in pixels, extrinsics world-from-camera, MuJoCo camera frame), in order around."""
    corners = np.concatenate([box_corners(xs, ys), np.full((4, 1), TABLE_TOP)], axis=1)
    ext, k = np.asarray(camera["extrinsics"]), np.asarray(camera["intrinsics"])
    p = (corners - ext[:3, 3]) @ ext[:3, :3]  # camera frame: x right, y up, looking along -z
    depth = -p[:, 2]
    px = k[0, 0] * p[:, 0] / depth + k[0, 2]
    py = -k[1, 1] * p[:, 1] / depth + k[1, 2]
    return (np.stack([px, py], axis=1) / camera["size"]).round(6).tolist()


def table_homography(workspace: list[list[float]]) -> np.ndarray:
    """H (3, 3) with (u, v, 1) ~ H (x, y, 1): the table plane (metres) into the image whose workspace corners
    (workspace_uv's order) are given, fixed by those 4 correspondences (no camera needed)."""
    dst = np.asarray(workspace, dtype=np.float64)
    rows = [r for (x, y), (u, v) in zip(box_corners(WORKSPACE_X, WORKSPACE_Y), dst)
            for r in ([x, y, 1, 0, 0, 0, -u * x, -u * y, -u], [0, 0, 0, x, y, 1, -v * x, -v * y, -v])]
    return np.linalg.svd(np.array(rows))[2][-1].reshape(3, 3)  # the null vector of the 8 x 9 system


def image_to_table(workspace: list[list[float]]) -> np.ndarray:
    """The inverse of table_homography: (x, y, 1) in metres ~ H^-1 (u, v, 1), (3, 3)."""
    return np.linalg.inv(table_homography(workspace))


def reach_uv(workspace: list[list[float]]) -> list[list[float]]:
    """The REACH box's 4 corners in the image whose workspace corners (workspace_uv's order) are given."""
    h = table_homography(workspace)
    corners = np.concatenate([box_corners(REACH_X, REACH_Y), np.ones((4, 1))], axis=1) @ h.T
    return (corners[:, :2] / corners[:, 2:]).round(6).tolist()
