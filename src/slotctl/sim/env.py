"""The robosuite environment: a UR5e with a rigid pusher at a TableArena with N objects, and the XML rewrite that
runs its joint PD inside MuJoCo."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

import slotctl.sim._robosuite  # noqa: F401  (first: robosuite imported quietly)
from robosuite.environments.manipulation.manipulation_env import ManipulationEnv
from robosuite.models.arenas import TableArena
from robosuite.models.grippers import register_gripper
from robosuite.models.grippers.gripper_model import GripperModel
from robosuite.models.tasks import ManipulationTask
from robosuite.utils.placement_samplers import UniformRandomSampler

from slotctl.sim.camera import CAMERAS, look_at_quat
from slotctl.sim.objects import make_objects
from slotctl.sim.workspace import TABLE_TOP

ASSETS = Path(__file__).parent / "assets"
TABLE_SIZE = (0.8, 0.8, 0.05)
PLACE_X, PLACE_Y = (-0.12, 0.14), (-0.16, 0.16)  # object placement region, metres, table frame
# Joint-space PD of the arm, run by MuJoCo's own position actuators (kp N*m/rad, kv N*m*s/rad).
ARM_KP = (3000.0, 3000.0, 2000.0, 600.0, 600.0, 300.0)
ARM_KV = (300.0, 300.0, 200.0, 40.0, 40.0, 20.0)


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


class PushEnv(ManipulationEnv):
    """UR5e + PusherGripper at a TableArena with N objects placed by a non-overlapping uniform sampler."""

    def __init__(self, cfg):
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
        self.objects = make_objects(self.cfg.object_set, self.cfg.objects)
        self.placement_initializer = UniformRandomSampler(
            name="ObjectSampler", mujoco_objects=self.objects, x_range=PLACE_X, y_range=PLACE_Y, rotation=None,
            ensure_object_boundary_in_range=False, ensure_valid_placement=True,
            reference_pos=(0, 0, TABLE_TOP), z_offset=0.002, rng=np.random.default_rng(0),
        )
        self.model = ManipulationTask(mujoco_arena=arena, mujoco_robots=[robot], mujoco_objects=self.objects)

    def _initialize_sim(self, xml_string=None):
        super()._initialize_sim(xml_string=position_servo_xml(xml_string or self.model.get_xml()))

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


def position_servo_xml(xml: str) -> str:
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
