"""Pinhole camera maths: normalised image coordinates <-> points on the table plane.

Convention: (u, v) in [0, 1]; u grows to the right, v grows downward; (0, 0) is the top-left corner of the
image and (1, 1) the bottom-right corner, so pixel column j, row i has its centre at ((j + .5) / W, (i + .5) / H).
MuJoCo cameras look along their local -z with +y up; the image row axis therefore runs along the camera's -y.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from slotctl.sim.workspace import TABLE_TOP

CAMERAS = {  # name: (eye, target, fovy degrees), metres in the world frame
    "angled": ((0.5, 0.0, 1.3), (0.0, 0.0, TABLE_TOP), 42.0),
    "top": ((0.02, 0.0, 1.5), (0.02, 0.0, TABLE_TOP), 36.0),
}


def look_at_quat(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """wxyz quaternion of a MuJoCo camera at eye looking at target (camera -z toward target, +y toward up)."""
    eye, target, up = (np.asarray(a, dtype=np.float64) for a in (eye, target, up))
    back = eye - target
    back /= np.linalg.norm(back)
    if abs(np.dot(back, up)) > 0.999:  # looking straight down: image-up toward the robot (-x), as in the angled view
        up = np.array([-1.0, 0.0, 0.0])
    right = np.cross(up, back)
    right /= np.linalg.norm(right)
    cam_up = np.cross(back, right)
    return _mat2quat(np.stack([right, cam_up, back], axis=1))


def _mat2quat(r: np.ndarray) -> np.ndarray:
    w = np.sqrt(max(0.0, 1.0 + r[0, 0] + r[1, 1] + r[2, 2])) / 2
    x = np.copysign(np.sqrt(max(0.0, 1.0 + r[0, 0] - r[1, 1] - r[2, 2])) / 2, r[2, 1] - r[1, 2])
    y = np.copysign(np.sqrt(max(0.0, 1.0 - r[0, 0] + r[1, 1] - r[2, 2])) / 2, r[0, 2] - r[2, 0])
    z = np.copysign(np.sqrt(max(0.0, 1.0 - r[0, 0] - r[1, 1] + r[2, 2])) / 2, r[1, 0] - r[0, 1])
    q = np.array([w, x, y, z])
    return q / np.linalg.norm(q)


def _rotate(v: np.ndarray, r: np.ndarray) -> np.ndarray:
    """r @ v for every vector in v (..., 3), by broadcasting rather than BLAS, so results never depend on threads."""
    return (v[..., None, :] * r).sum(-1)


@dataclass(frozen=True)
class Camera:
    """Intrinsics K (pixels, for a size x size image) and extrinsics: position and rotation (columns = camera axes)."""

    size: int
    fovy_deg: float
    pos: np.ndarray  # (3,) world
    rot: np.ndarray  # (3, 3) world-from-camera

    @classmethod
    def from_mujoco(cls, model, data, cam_id: int, size: int) -> "Camera":
        return cls(size, float(model.cam_fovy[cam_id]), np.array(data.cam_xpos[cam_id], dtype=np.float64),
                   np.array(data.cam_xmat[cam_id], dtype=np.float64).reshape(3, 3))

    @property
    def focal(self) -> float:
        return 0.5 * self.size / np.tan(np.deg2rad(self.fovy_deg) / 2)

    @property
    def intrinsics(self) -> np.ndarray:
        f, c = self.focal, self.size / 2
        return np.array([[f, 0, c], [0, f, c], [0, 0, 1]])

    @property
    def extrinsics(self) -> np.ndarray:
        """4x4 world-from-camera transform (MuJoCo camera frame: x right, y up, looking along -z)."""
        t = np.eye(4)
        t[:3, :3], t[:3, 3] = self.rot, self.pos
        return t

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> normalised (u, v) (..., 2)."""
        p = _rotate(np.asarray(points, dtype=np.float64) - self.pos, self.rot.T)  # camera frame
        depth = -p[..., 2]
        px = self.focal * p[..., 0] / depth + self.size / 2
        py = -self.focal * p[..., 1] / depth + self.size / 2
        return np.stack([px, py], axis=-1) / self.size

    def unproject_to_plane(self, uv: np.ndarray, z: float) -> np.ndarray:
        """Normalised (u, v) (..., 2) -> the world point (..., 3) where its ray meets the plane at height z."""
        uv = np.asarray(uv, dtype=np.float64) * self.size
        d_cam = np.stack([(uv[..., 0] - self.size / 2) / self.focal,
                          -(uv[..., 1] - self.size / 2) / self.focal,
                          -np.ones(uv.shape[:-1])], axis=-1)
        d = _rotate(d_cam, self.rot)
        s = (z - self.pos[2]) / d[..., 2]
        return self.pos + s[..., None] * d

    def to_dict(self) -> dict:
        return {"size": self.size, "fovy_deg": self.fovy_deg, "intrinsics": self.intrinsics.tolist(),
                "extrinsics": self.extrinsics.tolist()}
