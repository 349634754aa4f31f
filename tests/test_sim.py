"""The simulator: pushes really move objects, camera maths round-trips, masks name every visible object."""

from __future__ import annotations

import numpy as np
import pytest

from slotctl.sim.collect import run_episode
from slotctl.sim.push import Pusher, PushParams, PushSampler
from slotctl.sim.config import SceneConfig
from slotctl.sim.scene import Scene
from slotctl.sim.workspace import TABLE_TOP, WORKSPACE_X, WORKSPACE_Y


@pytest.fixture(scope="module")
def world():
    scene = Scene(SceneConfig())
    pusher = Pusher(scene)
    yield scene, pusher
    scene.close()


def test_directed_pushes_move_their_object(world):
    scene, pusher = world
    sampler = PushSampler(scene, pusher, directed=1.0)
    rng = np.random.default_rng(3)
    scene.reset(rng)
    moved, changed = [], []
    for _ in range(8):
        before_pos = scene.object_pose()[0].copy()
        before_img, _ = scene.render()
        action = sampler.sample(rng)
        start, end = pusher.action_to_table(action)
        k = int(np.argmin(np.linalg.norm(before_pos[:, :2] - (start + 0.03 * (end - start) / np.linalg.norm(end - start)), axis=1)))
        pusher.execute(action)
        after_img, _ = scene.render()
        moved.append(np.linalg.norm(scene.object_pose()[0][k, :2] - before_pos[k, :2]) > 0.01)
        changed.append(np.abs(after_img.astype(int) - before_img.astype(int)).sum() > 0)
    assert np.mean(moved) >= 0.75, moved
    assert all(changed)


def test_pusher_follows_the_commanded_line(world):
    scene, pusher = world
    scene.reset(np.random.default_rng(0))
    action = pusher.table_to_action((0.1, -0.1), (0.1, 0.1))
    pusher.execute(action)
    tip = scene.eef_pos()
    assert np.allclose(tip[:2], (0.1, 0.1), atol=0.01)  # rests above the push end
    assert abs(tip[2] - pusher.transit_z) < 0.01


def test_pixel_world_pixel_round_trip(world):
    scene, pusher = world
    cam, size = pusher.camera, scene.cfg.size
    rng = np.random.default_rng(1)
    uv = rng.uniform(0.05, 0.95, size=(200, 2))
    world_pts = cam.unproject_to_plane(uv, TABLE_TOP)
    assert np.allclose(world_pts[:, 2], TABLE_TOP)
    assert np.abs(cam.project(world_pts) - uv).max() * size < 1.0
    xy = rng.uniform((WORKSPACE_X[0], WORKSPACE_Y[0]), (WORKSPACE_X[1], WORKSPACE_Y[1]), size=(200, 2))
    start, end = xy[:100], xy[100:]
    for s, e in zip(start[:20], end[:20]):
        a = pusher.table_to_action(s, e)
        s2, e2 = pusher.action_to_table(a)
        assert np.abs(cam.project(np.array([[*s2, TABLE_TOP]])) - a[:2]).max() * size < 1.0
        assert np.linalg.norm(s2 - s) < 0.005 and np.linalg.norm(e2 - e) < 0.005


def test_projection_matches_the_renderer(world):
    """An object's projected centre lands on pixels the renderer labels with that object's id."""
    scene, pusher = world
    scene.reset(np.random.default_rng(5))
    _, mask = scene.render()
    pos, _ = scene.object_pose()
    uv = pusher.camera.project(pos)
    for k, (u, v) in enumerate(uv):
        r, c = int(v * scene.cfg.size), int(u * scene.cfg.size)
        patch = mask[max(r - 1, 0): r + 2, max(c - 1, 0): c + 2]
        assert (patch == k + 2).any(), (k, u, v)


def test_every_visible_object_is_in_its_mask(world):
    scene, pusher = world
    arrays, _ = run_episode(scene, pusher, PushSampler(scene, pusher), seed=11, steps=3)
    masks = arrays["masks"]
    assert set(np.unique(masks)) <= {0, 1, 2, 3, 4}
    assert (masks == 0).mean() > 0.5  # table and background dominate
    for t in range(len(masks)):
        present = set(np.unique(masks[t]).tolist())
        assert {2, 3, 4} <= present, (t, present)  # no object falls off or hides entirely in this episode
    assert arrays["images"].dtype == np.uint8 and arrays["images"].shape == (4, 64, 64, 3)


def test_robot_mask_is_the_arm_not_its_fixed_mount(world):
    """Entity 1 is what moves (arm, pusher); the pedestal the arm stands on is scenery, labelled background."""
    scene, _ = world
    m = scene.model
    body = np.array([m.body(b).name for b in m.geom_bodyid])
    mount = np.char.startswith(body, scene.env.robots[0].robot_model.base.naming_prefix)
    arm = np.char.startswith(body, "robot0_") | np.char.startswith(body, "gripper0_")
    assert mount.any() and arm.any()
    assert (scene.geom_entity[mount] == 0).all()
    assert (scene.geom_entity[arm] == 1).all()


@pytest.mark.parametrize("cfg", [SceneConfig(objects=5, camera="top"), SceneConfig(objects=2, object_set="household")])
def test_other_scenes_render(cfg):
    scene = Scene(cfg)
    pusher = Pusher(scene)
    arrays, _ = run_episode(scene, pusher, PushSampler(scene, pusher), seed=2, steps=1)
    ids = set(np.unique(arrays["masks"]).tolist())
    assert ids <= set(range(cfg.objects + 2)) and len(ids & set(range(2, cfg.objects + 2))) >= 1
    scene.close()


def test_retract_leaves_the_arm_out_of_view_after_each_push():
    """--retract: the pushes still move objects, and every recorded frame shows them without the robot."""
    scene = Scene(SceneConfig(objects=3, camera="top"))
    pusher = Pusher(scene, PushParams(retract=True))
    arrays, _ = run_episode(scene, pusher, PushSampler(scene, pusher, directed=1.0), seed=4, steps=3)
    assert not (arrays["masks"] == 1).any()
    assert set(np.unique(arrays["masks"][0]).tolist()) == {0, 2, 3, 4}  # the table and all three objects
    moved = np.linalg.norm(arrays["object_pos"][1:, :, :2] - arrays["object_pos"][:-1, :, :2], axis=-1).max(1)
    assert (moved > 0.01).sum() >= 2, moved
    assert np.allclose(arrays["eef_pos"][1:], pusher.rest, atol=0.01)
    scene.close()
