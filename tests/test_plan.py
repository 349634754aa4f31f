"""Planning: CEM/MPPI on known costs, workspace constraints, the planner on a dynamics model, `slotctl plan`."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from PIL import Image

from conftest import in_process, slotctl, slotctl_json
from slotctl.models.config import DynamicsConfig, TransportConfig
from slotctl.models.dynamics import WorldModel
from slotctl.models.transport import SlotTransport
from slotctl.plan.config import PlanConfig
from slotctl.plan.mpc import SlotPlanner, aimed_pushes, draw, feasible, inside, optimise

TARGET = torch.tensor([[0.2, 0.7, 0.6, 0.3], [0.8, 0.4, 0.3, 0.5]])


@pytest.mark.parametrize("optimizer", ["cem", "icem", "mppi", "grad"])
def test_optimiser_finds_the_optimum_of_a_known_cost(optimizer):
    cfg = PlanConfig(optimizer=optimizer, horizon=2, samples=512, iters=8, min_length=0.0, max_length=2.0)
    out = optimise(lambda a: ((a - TARGET) ** 2).sum(dim=(1, 2)), cfg)
    assert out["actions"].shape == (2, 4)
    assert (out["actions"] - TARGET).abs().max() < 0.06, out["actions"]
    assert out["history"][-1] <= out["history"][0]


def test_icems_coloured_noise_drifts_along_the_horizon():
    """1/f^2 noise: neighbouring pushes of a sequence move together (white noise: they do not), unit variance."""
    from slotctl.plan.mpc import coloured_noise

    g = torch.Generator().manual_seed(0)
    lag1 = lambda x: float((x[:, 1:] * x[:, :-1]).mean() / (x ** 2).mean())  # noqa: E731
    pink, white = coloured_noise(4000, 10, 2.0, g), coloured_noise(4000, 10, 0.0, g)
    assert pink.shape == (4000, 10, 4) and abs(float(pink.var()) - 1) < 0.05
    assert lag1(pink) > 0.5 and abs(lag1(white)) < 0.05


def test_the_gradient_optimiser_lowers_a_one_object_cost_from_a_bad_start():
    """--optimizer grad on a hand-made one-object world: a push carries the object by its length when it starts
    near it (a smooth contact), the cost is the object's distance to its goal. From an aimed proposal that falls
    short, and a mean that misses the object, the gradient finds a push that brings it nearer than either."""
    obj, goal = torch.tensor([0.4, 0.5]), torch.tensor([0.62, 0.58])

    def cost(a):  # (N, 1, 4) -> (N,)
        a0, a1 = a[:, 0, :2], a[:, 0, 2:]
        contact = torch.exp(-((a0 - obj) ** 2).sum(-1, keepdim=True) / 0.01)
        return ((obj + contact * (a1 - a0) - goal) ** 2).sum(-1)

    short = torch.tensor([[0.36, 0.48, 0.45, 0.51]])  # aimed, but short of the goal and a little off the object
    bad = torch.tensor([[0.9, 0.1, 0.95, 0.15]])  # misses the object: no change
    cfg = PlanConfig(optimizer="grad", horizon=1, samples=64, iters=3)
    out = optimise(cost, cfg, init_mean=bad, proposals=short)
    start = float(cost(bad[None])[0])
    assert out["cost"] < 0.2 * float(cost(short[None])[0]) and out["cost"] < 0.05 * start, out
    assert feasible(out["actions"], None, cfg.min_length, cfg.max_length).all()


def test_pushes_stay_inside_the_workspace_and_the_image():
    square = torch.tensor([[0.25, 0.25], [0.75, 0.25], [0.75, 0.75], [0.25, 0.75]])
    pts = torch.tensor([[0.5, 0.5], [0.1, 0.5], [0.74, 0.26], [0.8, 0.8]])
    assert inside(pts, square).tolist() == [True, False, True, False]
    assert inside(pts, square.flip(0)).tolist() == [True, False, True, False]  # either orientation
    acts = torch.tensor([[0.3, 0.3, 0.6, 0.6], [0.3, 0.3, 0.9, 0.6], [0.3, 0.3, 0.31, 0.3]])
    assert feasible(acts, square, 0.03).tolist() == [True, False, False]  # one end outside; too short
    assert feasible(acts, square, 0.03, max_length=0.4).tolist() == [False, False, False]  # too long
    # the optimum of this cost lies outside the square: the planner returns the best push inside it
    cfg = PlanConfig(horizon=1, samples=256, iters=4)
    out = optimise(lambda a: ((a - 0.95) ** 2).sum(dim=(1, 2)), cfg, workspace=square)
    assert feasible(out["actions"], square, cfg.min_length).all()


def test_one_iteration_whose_samples_are_all_infeasible_draws_again_until_one_is_feasible():
    """--iters 1 with every sample but the mean an aimed push outside the workspace (and the mean, off the image
    centre, infeasible too): the planner draws again, wider, rather than fail, and returns a feasible push."""
    cfg = PlanConfig(horizon=1, samples=8, iters=1, proposals=0.99)
    outside = torch.tensor([[0.05, 0.05, 0.1, 0.05]])
    out = optimise(lambda a: ((a - 0.5) ** 2).sum(dim=(1, 2)), cfg, workspace=SQUARE, proposals=outside,
                   init_mean=outside[None].clone())
    assert feasible(out["actions"], SQUARE, cfg.min_length).all() and len(out["history"]) > 1


SQUARE = torch.tensor([[0.25, 0.25], [0.75, 0.25], [0.75, 0.75], [0.25, 0.75]])


def test_samples_are_drawn_inside_the_workspace():
    """Drawn plainly around the centre with std 0.25, four in five pushes leave this square; draw keeps the
    feasible ones, and the mean stays the first candidate."""
    g = torch.Generator().manual_seed(0)
    mean, std = torch.full((1, 4), 0.5), torch.full((1, 4), 0.25)
    plain = (mean + std * torch.randn(256, 1, 4, generator=g)).clamp(0, 1)
    assert feasible(plain, SQUARE, 0.03).all(-1).float().mean() < 0.3
    x, ok = draw(mean, std, 256, g, SQUARE, 0.03)
    assert x.shape == (256, 1, 4) and ok[1:].all() and torch.equal(x[0], mean)
    assert torch.equal(ok, feasible(x, SQUARE, 0.03).all(-1))


def _framed(centres_yx, spreads) -> torch.Tensor:
    """Slots (K, 8): 4 appearance entries and the frame [p_y, p_x, s_y, s_x]."""
    z = torch.zeros(len(centres_yx), 8)
    z[:, 4:6] = torch.tensor(centres_yx, dtype=torch.float32)
    z[:, 6:] = torch.tensor(spreads, dtype=torch.float32)[:, None]
    return z


def test_aimed_pushes_start_behind_each_object_and_end_short_of_its_goal():
    z = _framed([[0.0, 0.0], [0.5, 0.5], [-0.4, 0.2]], [0.05, 0.05, 0.6])
    z_goal = _framed([[0.0, 0.4], [0.5, 0.5], [0.4, 0.2]], [0.05, 0.05, 0.6])
    pushes = aimed_pushes(z, z_goal, torch.tensor([1.0, 1.0, 0.0]))  # slot 1 stays, slot 2 is left out
    r = 1.5 * 0.05
    # slot 0 from (u, v) = (0.5, 0.5) to (0.7, 0.5): start r + 2 cm behind it, end r short of the goal
    assert torch.allclose(pushes, torch.tensor([[0.5 - r - 0.02, 0.5, 0.7 - r, 0.5]]), atol=1e-6), pushes


class _FrameDynamics(torch.nn.Module):
    """A known dynamics over framed slots: slot 1's centre moves by the push (start to end), slot 2 (the arm) goes
    to the push's end; slot 0 is the background (widest spread)."""

    def forward(self, z, a):
        out = z.clone()
        out[:, 1, 4:6] = z[:, 1, 4:6] + 2 * (a[:, 2:] - a[:, :2]).flip(-1)  # (u, v) in (0, 1) -> [y, x] in (-1, 1)
        out[:, 2, 4:6] = (2 * a[:, 2:] - 1).flip(-1)
        return out


def test_the_frame_cost_with_proposals_finds_the_push_and_stays_in_the_workspace():
    world = _random_world()
    world.dynamics = _FrameDynamics()
    z = _framed([[0.0, 0.0], [0.0, -0.2], [0.0, 0.0], [0.3, 0.3]], [0.6, 0.05, 0.05, 0.05])
    z_goal = z.clone()
    z_goal[1, 4:6] = torch.tensor([0.0, 0.2])  # slot 1 goes 0.2 right in (u, v); the rest stays
    # proposals only, one iteration: the aimed push is what gets there
    cfg = PlanConfig(horizon=1, samples=64, iters=1, init_std=0.01, cost="frames", proposals=0.5, arm_slot="2")
    res = SlotPlanner(world, cfg, workspace_uv=SQUARE.tolist()).plan(z, z_goal)
    assert res["cost"] < 0.05 * res["start_cost"], res
    assert feasible(res["actions"], SQUARE, cfg.min_length).all()
    # a goal far outside the square: the aimed pushes leave it, and are never chosen
    z_goal[1, 4:6] = torch.tensor([0.0, 0.95])
    cfg = PlanConfig(horizon=1, samples=64, iters=2, cost="frames", proposals=0.5, arm_slot="2")
    res = SlotPlanner(world, cfg, workspace_uv=SQUARE.tolist()).plan(z, z_goal)
    assert feasible(res["actions"], SQUARE, cfg.min_length).all()
    with pytest.raises(ValueError, match="--cost"):
        PlanConfig(cost="pixels").validate()


class _ContactDynamics(_FrameDynamics):
    """_FrameDynamics, but slot 1 moves only when the push starts within 0.1 of its centre (u, v): a contact."""

    def forward(self, z, a):
        out = super().forward(z, a)
        near = ((a[:, :2] - ((z[:, 1, 4:6] + 1) / 2).flip(-1)).norm(dim=-1) < 0.1)[:, None]
        out[:, 1] = torch.where(near, out[:, 1], z[:, 1])
        return out


def test_an_object_past_the_workspace_edge_is_pushed_back_from_the_reach_beyond_it():
    """Slot 1 lies just left of the square, its goal inside: every push that brings it back starts left of the
    square. Without a reach no feasible push moves it; with one (start in the wider box, end in the square) the
    planner finds it, and every push still ends inside the square."""
    world = _random_world()
    world.dynamics = _ContactDynamics()
    z = _framed([[0.0, 0.0], [0.0, -0.55], [0.0, 0.0], [0.3, 0.3]], [0.6, 0.03, 0.05, 0.05])  # u = 0.225
    z_goal = z.clone()
    z_goal[1, 4:6] = torch.tensor([0.0, -0.2])  # u = 0.4, inside
    reach = [[0.05, 0.25], [0.75, 0.25], [0.75, 0.75], [0.05, 0.75]]
    cfg = PlanConfig(horizon=1, samples=128, iters=3, cost="frames", proposals=0.5, arm_slot="2")
    boxed = SlotPlanner(world, cfg, workspace_uv=SQUARE.tolist()).plan(z, z_goal)
    reached = SlotPlanner(world, cfg, workspace_uv=SQUARE.tolist(), reach_uv=reach).plan(z, z_goal)
    assert boxed["cost"] > 0.5 * boxed["start_cost"] and reached["cost"] < 0.1 * reached["start_cost"]
    a = reached["actions"][0]
    assert a[0] < 0.25 and bool(inside(a[2:], SQUARE)), a  # started beyond the edge, ended inside


def test_a_push_that_moved_nothing_but_the_arm_is_left_out_until_something_moves():
    """Futile: the views' slots in any order; after a push that moved only the arm (the largest move) that push is
    banned, after one that moved an object the bans are dropped; optimise never returns a banned first push, even
    where the cost's optimum is one."""
    from slotctl.plan.mpc import FUTILE_NEAR, Futile, moved

    before = _framed([[0.0, 0.0], [0.3, -0.2], [-0.4, 0.5]], [0.6, 0.05, 0.05])  # background, an object, the arm
    arm_moved = _framed([[-0.1, 0.6], [0.0, 0.0], [0.3, -0.2]], [0.05, 0.6, 0.05])  # the arm 0.2 away; reordered
    box_moved = _framed([[0.0, 0.0], [0.3, 0.1], [0.2, 0.2]], [0.6, 0.05, 0.05])
    assert moved(before, arm_moved) < 1e-6 and moved(arm_moved, box_moved) > 0.2
    memory, push = Futile(), torch.tensor([0.3, 0.4, 0.5, 0.4])
    assert memory.observe(before) is None
    memory.made(push)
    assert torch.equal(memory.observe(arm_moved), push[None])  # only the arm moved: that push is left out
    memory.made(push + 0.1)
    assert memory.observe(box_moved) is None  # an object moved: nothing is left out any more
    cfg = PlanConfig(horizon=1, samples=256, iters=4)
    out = optimise(lambda a: ((a - push) ** 2).sum(dim=(1, 2)), cfg, banned=push[None])
    assert (out["actions"][0] - push).abs().max() >= FUTILE_NEAR - 1e-6, out["actions"]
    assert (out["actions"][0] - push).abs().max() < 0.1  # the nearest push it may try


def test_the_reach_maps_into_the_image_as_the_camera_projects_it():
    """reach_uv from the workspace's 4 image corners (a homography of the table plane) is where the camera
    itself projects the REACH box's corners."""
    import slotctl.sim.workspace as ws

    cam = {"size": 64, "intrinsics": [[80.0, 0, 32], [0, 80.0, 32], [0, 0, 1]],
           "extrinsics": [[0, -0.7071, 0.7071, 0.5], [1, 0, 0, 0], [0, 0.7071, 0.7071, 1.3], [0, 0, 0, 1]]}
    box = ws.workspace_uv(cam)
    direct = ws.workspace_uv(cam, ws.REACH_X, ws.REACH_Y)
    assert np.allclose(ws.reach_uv(box), direct, atol=1e-4), (ws.reach_uv(box), direct)


def test_the_oracle_reaches_a_one_push_goal_made_by_a_known_push():
    """The simulator as the model: a known push's sequence costs nothing, scoring leaves the scene as it was, and the
    optimiser's choice, executed, reaches the goal."""
    from slotctl.plan.closed_loop import object_error_cm, simulated_cost
    from slotctl.plan.config import TrialConfig
    from slotctl.sim.config import SceneConfig
    from slotctl.sim.push import Pusher, PushSampler
    from slotctl.sim.scene import Scene

    scene = Scene(SceneConfig(size=64))
    pusher = Pusher(scene)
    rng = np.random.default_rng(3)
    scene.reset(rng)
    start = scene.get_state()
    known = PushSampler(scene, pusher, directed=1.0).sample(rng)
    pusher.execute(known)
    goal_xy = scene.object_pose()[0][:, :2].copy()
    scene.set_state(start)
    before = scene.object_pose()[0].copy()
    assert object_error_cm(scene, goal_xy) > 0.3  # the push moved an object
    cost = simulated_cost(scene, pusher, goal_xy)
    assert float(cost(torch.from_numpy(known)[None, None])[0]) < 1e-3
    assert np.array_equal(scene.object_pose()[0], before)  # scored, then restored
    res = optimise(cost, PlanConfig(horizon=1, samples=8, iters=2), init_mean=torch.from_numpy(known)[None])
    pusher.execute(res["actions"][0].numpy())
    assert object_error_cm(scene, goal_xy) < TrialConfig.success_cm
    scene.close()


def test_a_goal_of_every_object_moves_every_object_and_keeps_the_start_rule():
    """--goal-pushes all: one push aimed at each object; every object ends at least success_cm from where it began,
    the mean at least min_start x success_cm (the rule every goal keeps), and the scene is left in the goal state."""
    from slotctl.plan.closed_loop import draw_goal
    from slotctl.plan.config import TrialConfig
    from slotctl.sim.config import SceneConfig
    from slotctl.sim.push import Pusher, PushSampler
    from slotctl.sim.scene import Scene

    scene = Scene(SceneConfig(size=64))
    pusher = Pusher(scene)
    sampler = PushSampler(scene, pusher, directed=1.0)
    tcfg = TrialConfig(goal_pushes="all")
    for seed in (0, 1):
        rng = np.random.default_rng(seed)
        scene.reset(rng)
        start = scene.get_state()
        start_xy = scene.object_pose()[0][:, :2].copy()
        goal_xy, img, redraws, _ = draw_goal(scene, pusher, sampler, rng, start, tcfg)
        moved = 100 * np.linalg.norm(goal_xy - start_xy, axis=1)
        assert redraws < 49 and moved.min() >= tcfg.success_cm and moved.mean() >= tcfg.min_start * tcfg.success_cm
        assert np.allclose(scene.object_pose()[0][:, :2], goal_xy) and img.shape == (64, 64, 3)
    assert TrialConfig(goal_pushes="4").goal_pushes == 4  # the command line's count
    for bad in ("0", "some", -1):
        with pytest.raises(ValueError, match="--goal-pushes must be a count of at least 1 or all"):
            TrialConfig(goal_pushes=bad).validate()
    scene.close()


def test_a_disturbance_moves_an_object_between_two_planning_steps_and_is_recorded():
    """--disturb: after the push it was drawn for, an object is slid by something not the robot (the planner sees it
    in its next frame), the trial records it, and success waits for the last disturbance."""
    from slotctl.plan.closed_loop import _run, draw_disturbances
    from slotctl.plan.config import TrialConfig
    from slotctl.sim.config import SceneConfig
    from slotctl.sim.push import Pusher, PushSampler
    from slotctl.sim.scene import Scene

    scene = Scene(SceneConfig(size=64))
    pusher = Pusher(scene)
    rng = np.random.default_rng(5)
    scene.reset(rng)
    goal_xy = scene.object_pose()[0][:, :2].copy()  # the start is the goal: reached before any push
    tcfg = TrialConfig(max_steps=4, disturb=1, success_cm=0.5)  # a slid object leaves the mean error above it
    shocks = draw_disturbances(np.random.default_rng(0), len(goal_xy), tcfg)
    assert len(shocks) == 1 and 1 <= shocks[0]["after_push"] <= 2 and 5 <= shocks[0]["cm"] <= 10
    seen = []
    far = PushSampler(scene, pusher, directed=0.0).sample(np.random.default_rng(1))

    def choose(rgb, step):
        seen.append((step, scene.object_pose()[0][:, :2].copy()))
        return far, None, 0.0, None, True

    run = _run(scene, pusher, choose, goal_xy, tcfg, shocks)
    d = run["disturbances"][0]
    assert d["after_push"] == 0 and d["object"] == shocks[0]["object"]  # the goal held at the start: it came at once
    assert d["moved_cm"] > 3.0 and d["error_cm"] > tcfg.success_cm  # the object slid, and the scene is off its goal
    moved = np.linalg.norm(seen[0][1] - goal_xy, axis=1) * 100
    assert moved[d["object"]] > 3.0  # the planner's first frame already shows it
    assert run["success"] == (run["final_error_cm"] < tcfg.success_cm) and len(run["errors_cm"]) == run["pushes"] + 1
    assert TrialConfig(disturb=0).disturb == 0
    with pytest.raises(ValueError, match="--disturb must be >= 0"):
        TrialConfig(disturb=-1).validate()
    scene.close()


def test_a_push_predicted_not_to_help_is_made_unless_the_trial_stops_when_stuck():
    """A planner that never predicts a gain: by default each of its pushes is made (the arm moves, the next view
    changes) and counted as a stall; with stop_when_stuck the trial ends before the first, stopped."""
    from slotctl.plan.closed_loop import _run
    from slotctl.plan.config import TrialConfig
    from slotctl.sim.config import SceneConfig
    from slotctl.sim.push import Pusher, PushSampler
    from slotctl.sim.scene import Scene

    scene = Scene(SceneConfig(size=64))
    pusher = Pusher(scene)
    scene.reset(np.random.default_rng(2))
    start, goal_xy = scene.get_state(), scene.object_pose()[0][:, :2] + 0.05  # every object 7 cm off its goal
    push = PushSampler(scene, pusher, directed=0.0).sample(np.random.default_rng(1))
    choose = lambda rgb, step: (push, None, 0.0, None, False)  # noqa: E731
    kept = _run(scene, pusher, choose, goal_xy, TrialConfig(max_steps=2))
    scene.set_state(start)
    stuck = _run(scene, pusher, choose, goal_xy, TrialConfig(max_steps=2, stop_when_stuck=True))
    assert kept["pushes"] == 2 and kept["stalls"] == 2 and not kept["stopped"]
    assert stuck["pushes"] == 0 and stuck["stalls"] == 1 and stuck["stopped"] and not stuck["success"]
    scene.close()


def _random_world(seed=0):
    torch.manual_seed(seed)
    world = WorldModel(SlotTransport(TransportConfig(num_slots=4)), DynamicsConfig(num_slots=4, slot_dim=68))
    with torch.no_grad():
        for p in world.dynamics.parameters():
            if not p.any():
                p.normal_(0, 0.2)
    return world.eval()


def test_the_chosen_push_moves_the_predicted_slots_toward_the_goal():
    """Goal = the model's own prediction for a hidden push: the planner's push gets most of the way there."""
    world = _random_world()
    z = torch.randn(4, 68)  # slot_dim 64 and the slot's frame [p, s]
    z[:, 66:] = 0.05 * z[:, 66:].abs()  # a spread is positive, an object's small
    hidden = torch.tensor([[0.3, 0.6, 0.7, 0.4]])
    with torch.no_grad():
        z_goal = world.dynamics(z[None], hidden)[0]
    planner = SlotPlanner(world, PlanConfig(horizon=1, samples=256, iters=4))
    res = planner.plan(z, z_goal)
    assert res["cost"] < 0.25 * res["start_cost"], res
    s = planner.setup(z, z_goal, planner.cfg)  # the opposite push, costed as the planner costs its own
    other = s["cost"](planner.predict(z, torch.tensor([[[0.7, 0.4, 0.3, 0.6]]])), z_goal, s["w"])
    assert res["cost"] < float(other)


class _ArmDynamics(torch.nn.Module):
    """A known dynamics: the push puts slot 2 (the arm) where the push ends; slot 1 (an object) moves by the push."""

    def __init__(self):
        super().__init__()
        g = torch.Generator().manual_seed(0)
        self.arm = torch.randn(2, 8, generator=g)
        self.obj = torch.randn(2, 8, generator=g)

    def forward(self, z, a):
        out = z.clone()
        out[:, 2] = a[:, 2:] @ self.arm
        out[:, 1] = z[:, 1] + 0.5 * (a[:, 2:] - a[:, :2]) @ self.obj
        return out


def test_the_arms_slot_is_found_and_left_out_of_the_cost():
    """The goal shows the object moved and no arm: charging the arm's slot makes every push look worse than none."""
    world = _random_world()
    world.dynamics = _ArmDynamics()
    z = torch.randn(4, 8)
    z[:, 6:] = 0.05  # the slots' spreads (their last 4 entries are a frame [p, s])
    hidden = torch.tensor([[0.4, 0.6, 0.6, 0.4]])  # within the planner's --max-length
    with torch.no_grad():
        z_goal = world.dynamics(z[None], hidden)[0]
    z_goal[2] = z[2]  # the goal image's arm is where it rests now, not where the push leaves it
    auto = SlotPlanner(world, PlanConfig(horizon=1, samples=256, iters=4))
    assert auto.arm_slot(z) == 2
    res = auto.plan(z, z_goal)
    assert res["arm_slot"] == 2 and res["cost"] < 0.1 * res["start_cost"], res
    moved = res["actions"][0, 2:] - res["actions"][0, :2]
    assert (moved - (hidden[0, 2:] - hidden[0, :2])).abs().max() < 0.1, res["actions"]
    charged = SlotPlanner(world, PlanConfig(horizon=1, samples=256, iters=4, arm_slot="none")).plan(z, z_goal)
    assert charged["arm_slot"] is None and charged["cost"] >= charged["start_cost"]  # the closed loop would stop
    assert SlotPlanner(world, PlanConfig(arm_slot="1")).plan(z, z_goal)["arm_slot"] == 1
    with pytest.raises(ValueError, match="--arm-slot"):
        PlanConfig(arm_slot="robot").validate()
    with pytest.raises(ValueError, match="4 slots"):
        SlotPlanner(world, PlanConfig(arm_slot="7")).plan(z, z_goal)


def test_plan_from_images(dyn, small_dataset, tmp_path):
    from slotctl import episodes

    ds = episodes.Dataset.open(small_dataset[0])
    frames = ds.read(ds.episodes[0], "images")
    Image.fromarray(frames[0]).save(tmp_path / "now.png")
    Image.fromarray(frames[-1]).save(tmp_path / "goal.png")
    out = slotctl_json("plan", dyn[0] / "gnn", "--image", tmp_path / "now.png", "--goal", tmp_path / "goal.png",
                       "--samples", "64", "--iters", "2", "--out", tmp_path / "p")
    for key in ("action", "action_px", "plan", "predicted_cost", "replan_ms", "arm_slot"):
        assert key in out
    assert len(out["action"]) == 4 and all(0 <= x <= 1 for x in out["action"])
    assert len(out["plan"]) == PlanConfig.horizon
    assert np.allclose(np.array(out["action"]) * 64, out["action_px"], atol=0.01)
    assert (tmp_path / "p" / "plan.png").stat().st_size > 0
    Image.fromarray(frames[0]).resize((96, 96)).save(tmp_path / "big.png")
    proc = slotctl("plan", dyn[0] / "gnn", "--image", tmp_path / "big.png", "--goal", tmp_path / "goal.png",
                   "--samples", "32", "--iters", "1", "--json")
    assert "resized" in proc.stderr and proc.returncode == 0


def test_bad_plan_input_is_refused(dyn, trained, tmp_path):
    (tmp_path / "junk.png").write_text("not an image")
    Image.fromarray(np.zeros((64, 64, 3), np.uint8)).save(tmp_path / "ok.png")
    gnn = dyn[0] / "gnn"
    cases = [
        (["plan", gnn, "--image", tmp_path / "junk.png", "--goal", tmp_path / "ok.png"], "not a readable image"),
        (["plan", gnn, "--image", tmp_path / "missing.png", "--goal", tmp_path / "ok.png"], "no such image"),
        (["plan", trained[0], "--image", tmp_path / "ok.png", "--goal", tmp_path / "ok.png"], "dynamics checkpoint"),
        (["plan", gnn, "--image", tmp_path / "ok.png"], "--goal"),
        (["plan", gnn, "--image", tmp_path / "ok.png", "--goal", tmp_path / "ok.png", "--optimizer", "adam"], "cem, icem, mppi or grad"),
        (["plan", gnn, "--image", tmp_path / "ok.png", "--goal", tmp_path / "ok.png", "--arm-slot", "9"], "slots (0 to"),
        (["plan", gnn, "--sim", "--trials", "0"], "--trials"),
        (["plan", gnn, "--sim", "--goal-pushes", "most"], "--goal-pushes"),
        (["plan", gnn, "--sim", "--disturb", "-1"], "--disturb"),
    ]
    for i, (args, words) in enumerate(cases):
        proc = in_process(*args) if i else slotctl(*args, check=False)
        lines = proc.stderr.strip().splitlines()
        assert proc.returncode == 2 and len(lines) == 1 and words in lines[0], (args, proc.stderr)


def test_closed_loop_with_the_gradient_optimiser(dyn):
    """grad through the whole command, simulator and renderer loaded (torch.optim's compiler stack crashed the
    process there: grad's Adam is written out); icem shares cem's path, tested on known costs."""
    out = slotctl_json("plan", dyn[0] / "gnn", "--sim", "--trials", "1", "--max-steps", "1", "--samples", "64",
                       "--iters", "1", "--no-random", "--optimizer", "grad")
    assert out["plan"]["optimizer"] == "grad" and out["n_trials"] == 1
    assert out["trials"][0]["pushes"] == 1 or out["trials"][0]["stopped"]


def test_closed_loop_in_simulation(dyn, tmp_path):
    out = slotctl_json("plan", dyn[0] / "gnn", "--sim", "--trials", "1", "--max-steps", "2", "--goal-pushes", "2",
                       "--samples", "64", "--iters", "2", "--compare", dyn[0] / "mlp", "--out", tmp_path / "sim",
                       "--oracle", "--oracle-samples", "4", "--disturb", "1")
    for key in ("success_rate", "mean_final_error_cm", "replan_ms_mean", "baseline_random", "trials", "stopped",
                "stalls", "start_error_cm", "goal_redraws", "oracle"):
        assert key in out
    trial = out["trials"][0]
    assert trial["pushes"] <= 2 and len(trial["errors_cm"]) == trial["pushes"] + 1
    assert trial["pushes"] >= 1 or trial["stopped"]  # it pushes, or says it predicts no push gets closer
    assert len(trial["arm_slots"]) >= 1 and all(0 <= k < 5 for k in trial["arm_slots"])  # one per replanning
    assert out["random_trials"][0]["pushes"] >= 1
    assert len(out["random_trials"][0]["disturbances"]) == 1 and out["trial_config"]["disturb"] == 1  # after push 1
    assert (tmp_path / "sim" / "error_over_time.png").stat().st_size > 0
    assert trial["start_error_cm"] >= 2 * 2.0 or out["goal_redraws"][0] == 49  # a goal that needs a push
    assert out["start_error_cm"] == [trial["start_error_cm"]]
    assert len(out["success_by_budget"]) == 2 and out["oracle"]["samples"] == 4
    lo, hi = out["success_ci95"]  # one trial: the Wilson interval of 0 or 1 of 1
    assert out["n_trials"] == 1 and (lo, hi) == ((0.0, 0.7935) if out["success_rate"] == 0 else (0.2065, 1.0))
    assert len(out["success_by_budget_ci95"]) == 2 and "success_ci95" in out["baseline_random"]
    assert out["oracle_trials"][0]["start_error_cm"] == trial["start_error_cm"]
    assert (tmp_path / "sim" / "success_by_budget.png").stat().st_size > 0
    assert out["random_trials"][0]["start_error_cm"] == trial["start_error_cm"]  # same start, same goal
    assert [c["model"] for c in out["compare"]] == ["gnn", "mlp"]
    assert set(out["baseline_random"]) >= {"success_rate", "mean_final_error_cm"}
    assert (tmp_path / "sim" / "trial_000_gnn.png").stat().st_size > 0


def test_train_gnn_records_the_push_calibration_and_older_checkpoints_fit_it_from_their_data(dyn, small_dataset,
                                                                                            monkeypatch, tmp_path):
    """train-gnn stores plan.aim's fit in the checkpoint (None here: 6 pushes are fewer than it needs); a checkpoint
    from before it is fitted when loaded from its training data's pushes and slots, as calibrate_episodes fits them
    (the thresholds opened so that 6 pushes give a fit)."""
    import slotctl.plan.aim as aim
    from slotctl import checkpoint, episodes
    from slotctl.loaders import load_world
    from slotctl.plan.api import push_calibration
    from slotctl.slotcache import encode_frames

    world, ck = load_world(dyn[0] / "gnn")
    assert "aim" in ck.meta and ck.meta["aim"] is None
    monkeypatch.setenv("SLOTCTL_CACHE", str(tmp_path / "cache"))
    for name, value in (("MIN_PUSHES", 1), ("MIN_MOVE_CM", 0.0), ("MIN_ALIGN", -1.0), ("OUTLIER_CM", 1e9)):
        monkeypatch.setattr(aim, name, value)
    plane = torch.tensor([[0.0, -0.5, 0.3], [0.45, 0.0, -0.2], [0.0, 0.6, 1.0]])
    older = checkpoint.Checkpoint(**{**ck.__dict__, "meta": {k: v for k, v in ck.meta.items() if k != "aim"}})
    fitted = push_calibration(older, world, plane.tolist())
    ds = episodes.Dataset.open(small_dataset[0])
    eps = ds.split("all")
    z = torch.cat([encode_frames(world.transport, torch.from_numpy(ds.read(e, "images")), "cpu") for e in eps])
    a = torch.from_numpy(np.concatenate([ds.read(e, "actions") for e in eps])).float()
    direct = aim.calibrate_episodes(z, [ds.length(e) + 1 for e in eps], a, plane)
    assert fitted is not None and fitted == direct, (fitted, direct)
