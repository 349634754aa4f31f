"""One push primitive, a = (u0, v0, u1, v1): the robot really drives its pusher along a straight line on the table.

Pixel -> table point by ray-plane intersection; Cartesian waypoints -> joint waypoints by damped least-squares IK;
joint targets streamed to the arm's position servos while MuJoCo steps the physics. Objects are never moved by hand.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from slotctl.sim.camera import Camera
from slotctl.sim.config import SceneConfig
from slotctl.sim.scene import Scene
from slotctl.sim.workspace import TABLE_TOP, WORKSPACE_X, WORKSPACE_Y

PUSHER_RADIUS = 0.015
TIP_DOWN = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # pusher tip frame: z points down


@dataclass(frozen=True)
class PushParams:
    """Timing and geometry of one push (metres, seconds)."""

    push_height: float = 0.008  # pusher tip above the table while pushing
    clearance: float = 0.06  # transit height above the tallest object
    speed_transit: float = 0.6
    speed_vertical: float = 0.4
    speed_push: float = 0.2
    settle: float = 0.35  # hold still after lifting, so I_{t+1} shows a settled scene
    ctrl_every: int = 5  # physics steps between two servo-target updates
    waypoint_spacing: float = 0.02  # Cartesian spacing of IK waypoints on straight segments
    retract: bool = False  # after the lift, travel back to the rest pose (the arm out of the top camera's view)


class Pusher:
    """Executes normalised push actions on a Scene."""

    def __init__(self, scene: Scene, params: PushParams = PushParams()):
        self.scene, self.p = scene, params
        self.camera = Camera.from_mujoco(scene.model, scene.data, scene.cam_id, scene.cfg.size)
        self._ik_data = mujoco.MjData(scene.model)
        heights = [2 * abs(o.bottom_offset[2]) if abs(o.bottom_offset[2]) > 0 else 0.1 for o in scene.env.objects]
        self.transit_z = TABLE_TOP + max(heights) + params.clearance
        self.push_z = TABLE_TOP + params.push_height
        self.rest = scene.data.site_xpos[scene.eef_site].copy()  # the tip of the initial pose, where --retract ends
        self.physics_steps = 0
        self.trace: list[np.ndarray] | None = None  # set to [] to record servo targets (benchmarks replay them)

    # --- geometry ------------------------------------------------------------------------------------
    def action_to_table(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(u0, v0, u1, v1) -> start and end points (x, y) on the table surface."""
        pts = self.camera.unproject_to_plane(np.asarray(action, dtype=np.float64).reshape(2, 2), TABLE_TOP)
        return pts[0, :2], pts[1, :2]

    def table_to_action(self, start_xy, end_xy) -> np.ndarray:
        pts = np.array([[*start_xy, TABLE_TOP], [*end_xy, TABLE_TOP]])
        return self.camera.project(pts).reshape(4).astype(np.float32)

    # --- inverse kinematics --------------------------------------------------------------------------
    def ik(self, target: np.ndarray, q0: np.ndarray, iters: int = 60, tol: float = 1e-4) -> np.ndarray:
        """Joint angles placing the pusher tip at target, pointing down: dq = J^T (J J^T + lambda I)^-1 e.

        The linear algebra is MuJoCo's own (mju_*), not BLAS: results do not depend on BLAS threads."""
        s, d = self.scene, self._ik_data
        q = q0.copy()
        jp, jr = np.zeros((3, s.model.nv)), np.zeros((3, s.model.nv))
        j, jjt, x, dq = np.zeros((6, 6)), np.zeros((6, 6)), np.zeros(6), np.zeros(6)
        cols = s.arm_dof_adr
        for _ in range(iters):
            d.qpos[s.arm_qpos_adr] = q
            mujoco.mj_kinematics(s.model, d)
            mujoco.mj_comPos(s.model, d)
            r = d.site_xmat[s.eef_site].reshape(3, 3)
            err = np.concatenate([target - d.site_xpos[s.eef_site],
                                  0.5 * (np.cross(r[:, 0], TIP_DOWN[:, 0]) + np.cross(r[:, 1], TIP_DOWN[:, 1])
                                         + np.cross(r[:, 2], TIP_DOWN[:, 2]))])
            if np.abs(err).max() < tol:
                break
            mujoco.mj_jacSite(s.model, d, jp, jr, s.eef_site)
            j[:3], j[3:] = jp[:, cols], jr[:, cols]
            mujoco.mju_mulMatMatT(jjt, j, j)
            jjt[np.diag_indices(6)] += 1e-4
            mujoco.mju_cholFactor(jjt, 0.0)
            mujoco.mju_cholSolve(x, jjt, err)
            mujoco.mju_mulMatTVec(dq, j, x)
            q = q + dq
        return q

    # --- execution -----------------------------------------------------------------------------------
    def _segment(self, a: np.ndarray, b: np.ndarray, speed: float):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / self.p.waypoint_spacing)))
        pts = a + (b - a) * (np.arange(1, n + 1) / n)[:, None]
        return pts, max(np.linalg.norm(b - a) / speed, 0.05)

    def execute(self, action: np.ndarray) -> None:
        """Rise, travel above the start, lower, push in a straight line to the end, lift above it (with
        retract: travel back above the rest point and rise or lower to it), settle."""
        s, p = self.scene, self.p
        start, end = self.action_to_table(action)
        tip = s.data.site_xpos[s.eef_site].copy()
        legs = [((tip[0], tip[1], self.transit_z), p.speed_vertical),
                ((start[0], start[1], self.transit_z), p.speed_transit),
                ((start[0], start[1], self.push_z), p.speed_vertical),
                ((end[0], end[1], self.push_z), p.speed_push),
                ((end[0], end[1], self.transit_z), p.speed_vertical)]
        if p.retract:
            legs += [((self.rest[0], self.rest[1], self.transit_z), p.speed_transit), (self.rest, p.speed_vertical)]
        times, targets = [0.0], [s.data.qpos[s.arm_qpos_adr].copy()]
        here = tip
        for goal, speed in legs:
            goal = np.array(goal, dtype=np.float64)
            pts, duration = self._segment(here, goal, speed)
            for pt in pts:
                targets.append(self.ik(pt, targets[-1]))
                times.append(times[-1] + duration / len(pts))
            here = goal
        self._track(np.array(times), np.array(targets), hold=p.settle)

    def _track(self, times: np.ndarray, targets: np.ndarray, hold: float) -> None:
        """Stream linearly interpolated joint targets to the servos, then hold the last one for `hold` seconds."""
        s = self.scene
        dt = s.model.opt.timestep * self.p.ctrl_every
        ticks = np.arange(dt, times[-1] + hold + 1e-9, dt)
        q = np.stack([np.interp(ticks, times, targets[:, j]) for j in range(targets.shape[1])], axis=1)
        ctrl, acts, n = s.data.ctrl, s.arm_act_ids, self.p.ctrl_every
        if self.trace is not None:
            self.trace.append(q)
        for qk in q:
            ctrl[acts] = qk
            mujoco.mj_step(s.model, s.data, nstep=n)
        self.physics_steps += len(q) * n


def in_workspace(xy: np.ndarray) -> bool:
    return WORKSPACE_X[0] <= xy[0] <= WORKSPACE_X[1] and WORKSPACE_Y[0] <= xy[1] <= WORKSPACE_Y[1]


class PushSampler:
    """Mixture of object-directed pushes (prob. `directed`) and uniform pushes inside the workspace."""

    def __init__(self, scene: Scene, pusher: Pusher, directed: float = 0.8,
                 length: tuple[float, float] = (0.03, 0.15)):
        self.scene, self.pusher, self.directed, self.length = scene, pusher, directed, length
        self.radii = np.array([o.horizontal_radius for o in scene.env.objects])
        self.present = np.arange(len(self.radii))  # the objects a directed push may aim at (collect sets it)

    def sample(self, rng: np.random.Generator, target: int | None = None) -> np.ndarray:
        """A valid action (float32, 4); both push ends inside the workspace and the image. target: a push aimed at
        that object."""
        while True:
            theta = rng.uniform(0, 2 * np.pi)
            direction = np.array([np.cos(theta), np.sin(theta)])
            length = rng.uniform(*self.length)
            if target is not None or rng.uniform() < self.directed:
                k = self.present[rng.integers(len(self.present))] if target is None else target
                centre = self.scene.data.xpos[self.scene.object_body_ids[k], :2]
                back_off = self.radii[k] + PUSHER_RADIUS + 0.01
                start = centre - back_off * direction
                end = start + (0.01 + length) * direction  # 1 cm of air, then `length` in contact
            else:
                start = rng.uniform((WORKSPACE_X[0], WORKSPACE_Y[0]), (WORKSPACE_X[1], WORKSPACE_Y[1]))
                end = start + length * direction
            if in_workspace(start) and in_workspace(end):
                action = self.pusher.table_to_action(start, end)
                if np.all((action >= 0) & (action <= 1)):
                    return action


def rig(scene_meta: dict) -> tuple[Scene, Pusher]:
    """The scene and pusher a dataset's `scene` attribute describes: collect's workers and `plan --sim` push alike."""
    scene = Scene(SceneConfig(scene_meta["objects"], scene_meta["object_set"], scene_meta["camera"], scene_meta["size"]))
    return scene, Pusher(scene, PushParams(retract=scene_meta.get("retract", False)))
