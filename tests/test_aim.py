"""Pushes aimed on the table: the calibration of where a slot's object stands and how far a push carries it."""

import torch

from slotctl.plan.aim import aimed_on_table, calibrate, calibrate_episodes, on_plane, to_image, to_table

# an image-to-table homography of a camera looking down at an angle: (u, v) -> (x, y) in metres
H = torch.tensor([[0.0, -0.5, 0.3], [0.45, 0.0, -0.2], [0.0, 0.6, 1.0]])


def _slot_at(xy_cm: torch.Tensor, spread: float = 0.05) -> torch.Tensor:
    """Slots (..., 8) whose centre p lies over the table point xy (cm): 4 appearance entries, [p_y, p_x, s_y, s_x]."""
    uv = to_image(xy_cm, H)
    z = torch.zeros(*xy_cm.shape[:-1], 8)
    z[..., 4:6] = (2 * uv - 1).flip(-1)
    z[..., 6:] = spread
    return z


def test_table_points_go_into_the_image_and_back():
    xy = torch.tensor([[-10.0, 5.0], [12.0, -15.0]])
    assert torch.allclose(to_table(to_image(xy, H), H), xy, atol=1e-3)
    assert torch.allclose(on_plane(_slot_at(xy), H), xy, atol=1e-3)


def _pushes(n: int, delta: torch.Tensor, reach: float, g: torch.Generator):
    """n pushes, each carrying object slot 1 (its centre seen delta cm beyond its footprint) to rest `reach` past
    the push's end; slot 0 the arm (to the push's end, whatever its direction), slot 2 the wide background."""
    b = (torch.rand(n, 2, generator=g) - 0.5) * 20  # footprints, cm
    th = torch.rand(n, generator=g) * 6.283
    u = torch.stack([th.cos(), th.sin()], -1)
    length = 4 + 6 * torch.rand(n, 1, generator=g)
    start, end = b - (reach + 2) * u, b + length * u
    after = end + reach * u
    arm_before = (torch.rand(n, 2, generator=g) - 0.5) * 20
    z = torch.stack([torch.stack([_slot_at(arm_before), _slot_at(b + delta), _slot_at(torch.zeros(n, 2), 0.5)], 1),
                     torch.stack([_slot_at(end + 3), _slot_at(after + delta), _slot_at(torch.zeros(n, 2), 0.5)], 1)],
                    1)  # (n, 2, K, 8)
    actions = torch.cat([to_image(start, H), to_image(end, H)], -1)
    return z, actions


def test_calibrate_finds_the_offset_and_the_reach_without_labels():
    g = torch.Generator().manual_seed(0)
    delta, reach = torch.tensor([-6.0, 1.5]), 4.5
    z, actions = _pushes(60, delta, reach, g)
    z[:5, 1, 1, 4:6] += 0.3  # a few slots jump (a bad frame): left out by the refit
    fit = calibrate(z, actions, H, torch.tensor([False, True, False]))
    assert abs(fit["offset_cm"][0] - delta[0]) < 0.05 and abs(fit["offset_cm"][1] - delta[1]) < 0.05, fit
    assert abs(fit["reach_cm"] - reach) < 0.05 and fit["pushes"] >= 55, fit
    assert calibrate(z[:10], actions[:10], H, torch.tensor([False, True, False])) is None  # too few pushes


def test_calibrate_episodes_tells_the_arm_and_the_background_from_objects():
    """Episodes back to back: the arm (moved by every push) and the background (the widest) are found from the
    slots alone, and give the same fit as the object slot told."""
    g = torch.Generator().manual_seed(1)
    z, actions = _pushes(40, torch.tensor([-5.0, 0.0]), 4.0, g)
    told = calibrate(z, actions, H, torch.tensor([False, True, False]))
    frames = torch.stack([z[:, 0], z[:, 1]], 1).reshape(-1, 3, 8)  # 40 episodes of one push: 2 frames each
    found = calibrate_episodes(frames, [2] * 40, actions, H)
    assert found == told


def test_an_aimed_push_ends_one_reach_short_of_the_goal_behind_the_footprint():
    aim = {"offset_cm": [-6.0, 0.0], "reach_cm": 4.5}
    z = _slot_at(torch.tensor([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0]]))
    z[1] = _slot_at(torch.tensor([0.0, 0.0]) + torch.tensor([-6.0, 0.0]))  # object 1's footprint at the origin
    goal = z.clone()
    goal[1] = _slot_at(torch.tensor([0.0, 10.0]) + torch.tensor([-6.0, 0.0]))  # its goal 10 cm along +y
    push = aimed_on_table(z, goal, torch.tensor([0.0, 1.0, 0.0]), H, aim)
    ends = to_table(push.reshape(-1, 2, 2), H)
    assert push.shape == (1, 4)
    assert torch.allclose(ends[0], torch.tensor([[0.0, -6.5], [0.0, 5.5]]), atol=1e-3), ends
