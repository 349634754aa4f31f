"""The robosuite tabletop: a UR5e with a cylindrical pusher, N objects, fixed cameras, and its MuJoCo handles."""

from __future__ import annotations

import atexit
import logging
import os
import re
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

import mujoco  # noqa: E402

logging.disable(logging.WARNING)  # robosuite warns at import about optional extras slotctl does not use
import robosuite  # noqa: E402
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv  # noqa: E402
from robosuite.models.arenas import TableArena  # noqa: E402
from robosuite.models.grippers import register_gripper  # noqa: E402
from robosuite.models.grippers.gripper_model import GripperModel  # noqa: E402
from robosuite.models.objects import (  # noqa: E402
    BottleObject,
    BoxObject,
    BreadObject,
    CanObject,
    CerealObject,
    CylinderObject,
    LemonObject,
    MilkObject,
)
from robosuite.models.tasks import ManipulationTask  # noqa: E402
from robosuite.utils.placement_samplers import UniformRandomSampler  # noqa: E402

from slotctl.sim.camera import look_at_quat  # noqa: E402
from slotctl.sim.workspace import TABLE_TOP  # noqa: E402

logging.disable(logging.NOTSET)
logging.getLogger("robosuite_logs").setLevel(logging.ERROR)

ASSETS = Path(__file__).parent / "assets"
TABLE_SIZE = (0.8, 0.8, 0.05)
PLACE_X, PLACE_Y = (-0.12, 0.14), (-0.16, 0.16)  # object placement region, metres, table frame
MAX_OBJECTS = 6
CAMERAS = {
    # name: (eye, target, fovy degrees)
    "angled": ((0.5, 0.0, 1.3), (0.0, 0.0, TABLE_TOP), 42.0),
    "top": ((0.02, 0.0, 1.5), (0.02, 0.0, TABLE_TOP), 36.0),
}
OBJECT_SETS = ("primitives", "household")
PRIMITIVES = (  # name, shape, rgba, half-size (box) or (radius, half-height) (cylinder)
    ("red_box", "box", (0.9, 0.1, 0.1, 1), (0.03, 0.03, 0.03)),
    ("green_cylinder", "cylinder", (0.1, 0.8, 0.15, 1), (0.03, 0.03)),
    ("blue_box", "box", (0.1, 0.25, 0.95, 1), (0.036, 0.025, 0.03)),
    ("yellow_cylinder", "cylinder", (0.95, 0.85, 0.1, 1), (0.026, 0.035)),
    ("magenta_box", "box", (0.9, 0.1, 0.85, 1), (0.025, 0.036, 0.03)),
    ("cyan_cylinder", "cylinder", (0.1, 0.85, 0.9, 1), (0.033, 0.026)),
)
HOUSEHOLD = (("can", CanObject), ("milk", MilkObject), ("cereal", CerealObject),
             ("bread", BreadObject), ("lemon", LemonObject), ("bottle", BottleObject))
# Joint-space PD of the arm, run by MuJoCo's own position actuators (kp N*m/rad, kv N*m*s/rad).
ARM_KP = (3000.0, 3000.0, 2000.0, 600.0, 600.0, 300.0)
ARM_KV = (300.0, 300.0, 200.0, 40.0, 40.0, 20.0)
ARM_RGBA = (0.55, 0.6, 0.68, 1.0)


@dataclass(frozen=True)
class SceneConfig:
    """What defines a scene: the objects, the camera and the image size."""

    objects: int = 3
    object_set: str = "primitives"
    camera: str = "angled"
    size: int = 64

    def validate(self) -> None:
        if not 1 <= self.objects <= MAX_OBJECTS:
            raise ValueError(f"--objects must be between 1 and {MAX_OBJECTS}, got {self.objects}")
        if self.object_set not in OBJECT_SETS:
            raise ValueError(f"unknown object set {self.object_set!r}; choose one of {', '.join(OBJECT_SETS)}")
        if self.camera not in CAMERAS:
            raise ValueError(f"unknown camera {self.camera!r}; choose one of {', '.join(CAMERAS)}")
        if not 32 <= self.size <= 256:
            raise ValueError(f"--size must be between 32 and 256, got {self.size}")

    def object_names(self) -> list[str]:
        table = PRIMITIVES if self.object_set == "primitives" else HOUSEHOLD
        return [row[0] for row in table[: self.objects]]

    def to_dict(self) -> dict:
        return asdict(self)


@register_gripper
class PusherGripper(GripperModel):
    """A rigid cylinder on the flange: nothing to actuate, it only pushes."""

    def __init__(self, idn=0):
        super().__init__(str(ASSETS / "pusher.xml"), idn=idn)

    def format_action(self, action):
        return action

    @property
    def init_qpos(self):
        return None

    @property
    def _important_geoms(self):
        return {"left_finger": [], "right_finger": [], "left_fingerpad": [], "right_fingerpad": []}


def _make_objects(cfg: SceneConfig):
    objs = []
    if cfg.object_set == "primitives":
        for name, shape, rgba, size in PRIMITIVES[: cfg.objects]:
            cls = BoxObject if shape == "box" else CylinderObject
            objs.append(cls(name=name, size=size, rgba=rgba, density=400.0, friction=(0.6, 0.005, 0.0001),
                            solref=(0.01, 1.0)))
    else:
        objs = [cls(name=name) for name, cls in HOUSEHOLD[: cfg.objects]]
    return objs


class PushEnv(ManipulationEnv):
    """UR5e + PusherGripper at a TableArena with N objects placed by a non-overlapping uniform sampler."""

    def __init__(self, cfg: SceneConfig):
        self.cfg = cfg
        super().__init__(
            robots="UR5e", gripper_types="PusherGripper", initialization_noise=None, use_camera_obs=False,
            has_renderer=False, has_offscreen_renderer=False, hard_reset=False, ignore_done=True,
            horizon=10**9, renderer="mujoco",
        )

    def _load_model(self):
        super()._load_model()
        robot = self.robots[0].robot_model
        robot.set_base_xpos(robot.base_xpos_offset["table"](TABLE_SIZE[0]))
        arena = TableArena(table_full_size=TABLE_SIZE, table_friction=(0.5, 0.005, 0.0001),
                           table_offset=(0, 0, TABLE_TOP))
        arena.set_origin([0, 0, 0])
        for name, (eye, target, fovy) in CAMERAS.items():
            arena.set_camera(f"slotctl_{name}", eye, look_at_quat(eye, target), camera_attribs={"fovy": str(fovy)})
        self.objects = _make_objects(self.cfg)
        self.placement_initializer = UniformRandomSampler(
            name="ObjectSampler", mujoco_objects=self.objects, x_range=PLACE_X, y_range=PLACE_Y, rotation=None,
            ensure_object_boundary_in_range=False, ensure_valid_placement=True,
            reference_pos=(0, 0, TABLE_TOP), z_offset=0.002, rng=np.random.default_rng(0),
        )
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[robot], mujoco_objects=self.objects)

    def _initialize_sim(self, xml_string=None):
        super()._initialize_sim(xml_string=_position_servo_xml(xml_string or self.model.get_xml()))

    def place_objects(self, rng: np.random.Generator) -> None:
        """Reset physics and the arm, then sample a fresh non-overlapping object layout from rng."""
        self.placement_initializer.rng = rng
        self.reset()
        for pos, quat, obj in self.placement_initializer.sample().values():
            self.sim.data.set_joint_qpos(obj.joints[0], np.concatenate([np.array(pos), np.array(quat)]))
        self.sim.forward()

    def reward(self, action=None):
        return 0.0

    def _check_success(self):
        return False


def _position_servo_xml(xml: str) -> str:
    """Swap the arm's torque motors for MuJoCo position servos and gravity-compensate the arm.

    The joint PD then runs inside mj_step (C), so one push costs physics, not Python, time."""
    def servo(match: re.Match) -> str:
        attrs = dict(re.findall(r'(\w+)="([^"]*)"', match.group(1)))
        j = int(re.search(r"torq_j(\d)", attrs["name"]).group(1)) - 1
        lo, hi = attrs.get("ctrlrange", "-150 150").split()
        return (f'<position name="{attrs["name"]}" joint="{attrs["joint"]}" kp="{ARM_KP[j]}" kv="{ARM_KV[j]}" '
                f'ctrllimited="false" forcelimited="true" forcerange="{lo} {hi}"/>')

    xml = re.sub(r"<motor ([^>]*name=\"robot0_torq_j\d\"[^>]*)/>", servo, xml)
    xml = re.sub(r'<body name="(robot0_|gripper0_)', r'<body gravcomp="1" name="\1', xml)
    if "integrator=" not in xml:
        xml = xml.replace("<option ", '<option integrator="implicitfast" ', 1)
    return xml


class Scene:
    """One simulator: the env plus raw MuJoCo model/data, a renderer, and the entity ids of every geom."""

    def __init__(self, cfg: SceneConfig):
        cfg.validate()
        self.cfg = cfg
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
        self.vis_opt = self._low_poly_arm()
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
    def _low_poly_arm(self) -> mujoco.MjvOption:
        """Draw the arm with its collision meshes (~8k faces, not ~130k): 10x faster on a software GL.

        Arm visual geoms move to hidden group 4, arm collision geoms to drawn group 2 in UR5e colours; every other
        collision geom stays in hidden group 0."""
        m = self.model
        arm = self._robot_geoms()  # the mount too: drawn as before, whatever its label
        visual = (m.geom_contype == 0) & (m.geom_conaffinity == 0)
        m.geom_group[arm & visual] = 4
        collide = arm & ~visual
        m.geom_group[collide] = 2
        m.geom_rgba[collide] = ARM_RGBA
        m.geom_matid[collide] = -1
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = (0, 1, 1, 0, 0, 0)
        return opt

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

    def render_with_arm_of(self, state: np.ndarray) -> np.ndarray:
        """RGB of the scene as it is, but with the arm posed as in `state` (no physics step: nothing else moves)."""
        now = self.get_state()
        self.set_state(state)
        arm_q = self.data.qpos[self.arm_qpos_adr].copy()
        self.set_state(now)
        self.data.qpos[self.arm_qpos_adr] = arm_q
        mujoco.mj_forward(self.model, self.data)
        rgb = self.render()[0]
        self.set_state(now)
        return rgb

    def reset(self, rng: np.random.Generator) -> None:
        self.env.place_objects(rng)
        self.data.ctrl[self.arm_act_ids] = self.data.qpos[self.arm_qpos_adr]
        mujoco.mj_forward(self.model, self.data)

    def close(self) -> None:
        self._renderer = None  # its GL context stays alive in _RENDERERS (see make_renderer)
        self.env.close()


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


def versions() -> dict[str, str]:
    return {"robosuite": robosuite.__version__, "mujoco": mujoco.__version__}
