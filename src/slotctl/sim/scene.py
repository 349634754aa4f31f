"""One simulator: the env's raw MuJoCo handles, its renderer and the entity masks."""

from __future__ import annotations

import numpy as np

import mujoco

from slotctl.sim.config import SceneConfig
from slotctl.sim.render import low_poly_arm, make_renderer

PARK_Y = 3.0  # metres from the table's centre line: where objects absent from an episode wait, on the floor


class Scene:
    """One simulator: the env plus raw MuJoCo model/data, a renderer, and the entity ids of every geom."""

    def __init__(self, cfg: SceneConfig):
        cfg.validate()
        self.cfg = cfg
        from slotctl.sim.env import PushEnv  # robosuite: imported when a scene is built, not with its config

        self.env = PushEnv(cfg)
        self.model: mujoco.MjModel = self.env.sim.model._model
        self.data: mujoco.MjData = self.env.sim.data._data
        self.camera = f"slotctl_{cfg.camera}"
        self.cam_id = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera)
        self.object_names = cfg.object_names()
        self.object_body_ids = np.array([self.model.body(o.root_body).id for o in self.env.objects])
        self.arm_joint_ids = np.array([self.model.joint(n).id for n in self.env.robots[0].robot_joints])
        self.arm_qpos_adr = self.model.jnt_qposadr[self.arm_joint_ids]
        self.arm_dof_adr = self.model.jnt_dofadr[self.arm_joint_ids]
        self.arm_act_ids = np.array([self.model.actuator(f"robot0_torq_j{i + 1}").id for i in range(6)])
        self.eef_site = self.model.site("gripper0_right_grip_site").id
        self.geom_entity = self._geom_entities()
        self.vis_opt = low_poly_arm(self.model, self._robot_geoms())  # the mount too: drawn as before
        self._renderer: mujoco.Renderer | None = None

    # --- entities -------------------------------------------------------------------------------------
    def legend(self) -> dict[int, str]:
        """Mask ids: 0 background/table, 1 robot, 2.. objects in scene order."""
        return {0: "background", 1: "robot", **{i + 2: n for i, n in enumerate(self.object_names)}}

    def _robot_geoms(self) -> np.ndarray:
        """(ngeom,) bool: every geom of the robot's kinematic tree, its fixed mount included."""
        m = self.model
        return m.body_rootid[m.geom_bodyid] == m.body_rootid[m.body("robot0_base").id]

    def _geom_entities(self) -> np.ndarray:
        """Entity id of every geom: objects by their root body; robot (1) = arm and pusher. The robot's fixed mount
        (pedestal, torso, controller box) never moves, so it is scenery: background (0), as the legend documents."""
        m = self.model
        ent = np.zeros(m.ngeom, dtype=np.uint8)
        mount = self.env.robots[0].robot_model.base.naming_prefix
        on_mount = np.array([m.body(b).name.startswith(mount) for b in m.geom_bodyid])
        ent[self._robot_geoms() & ~on_mount] = 1
        roots = m.body_rootid[m.geom_bodyid]
        for k, b in enumerate(self.object_body_ids):
            ent[roots == m.body_rootid[b]] = k + 2
        return ent

    # --- rendering -----------------------------------------------------------------------------------
    @property
    def renderer(self) -> mujoco.Renderer:
        if self._renderer is None:
            self._renderer = make_renderer(self.model, self.cfg.size)
        return self._renderer

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB uint8 (H, W, 3) and entity mask uint8 (H, W) from the recording camera."""
        r = self.renderer
        r.update_scene(self.data, camera=self.cam_id, scene_option=self.vis_opt)
        rgb = r.render().copy()
        r.enable_segmentation_rendering()
        r.update_scene(self.data, camera=self.cam_id, scene_option=self.vis_opt)
        seg = r.render()
        r.disable_segmentation_rendering()
        ids, kinds = seg[..., 0], seg[..., 1]
        geom = (kinds == mujoco.mjtObj.mjOBJ_GEOM) & (ids >= 0)
        mask = np.where(geom, self.geom_entity[np.clip(ids, 0, None)], 0).astype(np.uint8)
        return rgb, mask

    def robot_silhouette(self) -> np.ndarray:
        """uint8 (H, W): 1 where the robot's own geoms (arm and pusher, as drawn) fall in the recording camera, the
        objects and the table left out: what a robot knows of its image from its kinematics and calibration alone."""
        r = self.renderer
        robot_only = mujoco.MjvOption()
        robot_only.geomgroup[:] = (0, 0, 1, 0, 0, 0)  # low_poly_arm draws the arm's geoms in group 2, nothing else
        r.enable_segmentation_rendering()
        r.update_scene(self.data, camera=self.cam_id, scene_option=robot_only)
        seg = r.render()
        r.disable_segmentation_rendering()
        ids, kinds = seg[..., 0], seg[..., 1]
        geom = (kinds == mujoco.mjtObj.mjOBJ_GEOM) & (ids >= 0)
        return (geom & (self.geom_entity[np.clip(ids, 0, None)] == 1)).astype(np.uint8)

    def depth(self) -> np.ndarray:
        """uint16 (H, W): each pixel's distance along the camera's axis in millimetres (an RGB-D camera's format),
        of the scene as drawn (0 where nothing is, beyond 65.5 m)."""
        r = self.renderer
        r.enable_depth_rendering()
        r.update_scene(self.data, camera=self.cam_id, scene_option=self.vis_opt)
        metres = r.render()
        r.disable_depth_rendering()
        mm = np.round(metres * 1000.0)
        return np.where((mm > 0) & (mm < 65536), mm, 0).astype(np.uint16)

    # --- state ---------------------------------------------------------------------------------------
    def object_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions (N, 3) and quaternions wxyz (N, 4) of the objects."""
        return (self.data.xpos[self.object_body_ids].astype(np.float32),
                self.data.xquat[self.object_body_ids].astype(np.float32))

    def eef_pos(self) -> np.ndarray:
        return self.data.site_xpos[self.eef_site].astype(np.float32)

    def get_state(self) -> np.ndarray:
        """The full integration state (time, qpos, qvel, act, ctrl, warm start, ...): set_state restores it exactly."""
        spec = mujoco.mjtState.mjSTATE_INTEGRATION
        state = np.empty(mujoco.mj_stateSize(self.model, spec))
        mujoco.mj_getState(self.model, self.data, state, spec)
        return state

    def set_state(self, state: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
        mujoco.mj_forward(self.model, self.data)

    def truth(self) -> dict[str, np.ndarray]:
        """What the camera sees now, as the episode format stores it: entity masks, object poses, the eef position."""
        pos, quat = self.object_pose()
        return {"masks": self.render()[1], "object_pos": pos, "object_quat": quat, "eef_pos": self.eef_pos()}

    def render_with_arm_of(self, state: np.ndarray, truth: bool = False):
        """RGB of the scene as it is, but with the arm posed as in `state` (no physics step: nothing else moves);
        with `truth`, (RGB, the truth of that view)."""
        now = self.get_state()
        self.set_state(state)
        arm_q = self.data.qpos[self.arm_qpos_adr].copy()
        self.set_state(now)
        self.data.qpos[self.arm_qpos_adr] = arm_q
        mujoco.mj_forward(self.model, self.data)
        rgb = self.render()[0]
        gt = self.truth() if truth else None
        self.set_state(now)
        return (rgb, gt) if truth else rgb

    def displace(self, k: int, delta_xy: np.ndarray, seconds: float = 0.4, settle: float = 0.3) -> None:
        """Slide object k by delta_xy (m) in the table plane, as a hand with a stick would and not the robot: its
        free joint moved a physics step at a time (what it meets is pushed aside), then it settles."""
        j = self.model.body_jntadr[self.object_body_ids[k]]
        qa, da, dt = self.model.jnt_qposadr[j], self.model.jnt_dofadr[j], self.model.opt.timestep
        n = max(1, int(round(seconds / dt)))
        step = np.asarray(delta_xy, dtype=np.float64) / n
        for _ in range(n):  # physics steps, as the pusher's servo loop
            self.data.qpos[qa:qa + 2] += step
            self.data.qvel[da:da + 6] = 0.0  # moved by its pose alone: a velocity would move it again
            mujoco.mj_step(self.model, self.data)
        self.data.qvel[da:da + 6] = 0.0
        mujoco.mj_step(self.model, self.data, nstep=max(1, int(round(settle / dt))))

    def park(self, absent) -> None:
        """Objects `absent` (indices) off the table: each at rest on the floor PARK_Y metres beside it, out of every
        camera's view and the arm's reach, so an episode holds fewer objects than the scene."""
        for k in absent:
            o, j = self.env.objects[k], self.model.body_jntadr[self.object_body_ids[k]]
            qa, da = self.model.jnt_qposadr[j], self.model.jnt_dofadr[j]
            self.data.qpos[qa:qa + 7] = (0.3 * k, PARK_Y, 0.002 - o.bottom_offset[2], 1.0, 0.0, 0.0, 0.0)
            self.data.qvel[da:da + 6] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def reset(self, rng: np.random.Generator) -> None:
        self.env.place_objects(rng)
        self.data.ctrl[self.arm_act_ids] = self.data.qpos[self.arm_qpos_adr]
        mujoco.mj_forward(self.model, self.data)

    def close(self) -> None:
        self._renderer = None  # its GL context stays alive in _RENDERERS (see make_renderer)
        self.env.close()


def versions() -> dict[str, str]:
    import slotctl.sim._robosuite  # noqa: F401
    import robosuite

    return {"robosuite": robosuite.__version__, "mujoco": mujoco.__version__}
