"""The robot loop in one process: the Planner API (load once, goal once, a push per frame) and `slotctl serve`."""

from __future__ import annotations

import base64
import json
import subprocess
import sys

import numpy as np
import pytest
from PIL import Image

from conftest import slotctl_json
from slotctl import Planner, Push, episodes, precision

FAST = {"samples": 64, "iters": 2}
FAST_FLAGS = ["--samples", "64", "--iters", "2", "--precision", "fp32"]


@pytest.fixture(scope="module")
def frames(small_dataset, tmp_path_factory):
    ds = episodes.Dataset.open(small_dataset[0])
    images = ds.read(ds.episodes[0], "images")
    root = tmp_path_factory.mktemp("frames")
    for name, img in (("now.png", images[0]), ("goal.png", images[-1]), ("next.png", images[1])):
        Image.fromarray(img).save(root / name)
    return root, images


@pytest.fixture
def planner_precision():
    """Planner.load sets the process's precision, as every command does; the tests after this one get it back."""
    was = precision._choice
    yield
    precision.use(was)


def test_the_apis_push_is_plan_images_push(dyn, frames, planner_precision):
    root, images = frames
    cli = slotctl_json("plan", dyn[0] / "gnn", "--image", root / "now.png", "--goal", root / "goal.png", *FAST_FLAGS)
    planner = Planner.load(dyn[0] / "gnn", device="cpu", precision="fp32", **FAST)
    planner.set_goal(root / "goal.png")
    push = planner.next_push(images[0])  # the frame as an array, the goal from its file
    assert isinstance(push, Push)
    assert np.allclose(push.action, cli["action"], atol=1e-4) and np.allclose(push.action_px, cli["action_px"], atol=0.01)
    assert push.predicted_cost == pytest.approx(cli["predicted_cost"], abs=1e-5)
    planner.next_push(images[1])  # warm-started from the last plan
    planner.reset()
    again = planner.next_push((root / "now.png").read_bytes())  # PNG bytes; after reset, as from scratch
    assert np.allclose(again.action, push.action, atol=1e-4)
    with pytest.raises(ValueError, match="RGB uint8"):
        planner.next_push(np.zeros((64, 64), np.float32))


def _serve(dyn, lines: list[str], *flags) -> tuple[list[dict], subprocess.CompletedProcess]:
    proc = subprocess.run([sys.executable, "-m", "slotctl", "serve", str(dyn[0] / "gnn"), *FAST_FLAGS, *flags],
                          input="".join(line + "\n" for line in lines), capture_output=True, text=True, timeout=300)
    return [json.loads(x) for x in proc.stdout.splitlines()], proc


def test_serve_answers_each_request_and_keeps_serving(dyn, frames, tmp_path):
    root, _ = frames
    (tmp_path / "junk.png").write_text("not an image")
    now_b64 = base64.b64encode((root / "now.png").read_bytes()).decode()
    requests = [
        json.dumps({"image": str(root / "now.png")}),  # no goal yet
        json.dumps({"goal": str(root / "goal.png")}),
        json.dumps({"image": str(root / "now.png"), "id": 7}),
        "{not json",
        json.dumps({"image": str(tmp_path / "junk.png")}),
        json.dumps({"image_b64": "@@@"}),
        json.dumps({"picture": "x.png"}),
        "",
        json.dumps({"goal_b64": base64.b64encode((root / "goal.png").read_bytes()).decode(), "image_b64": now_b64}),
        json.dumps({"reset": True}),
    ]
    answers, proc = _serve(dyn, requests)
    assert proc.returncode == 0 and len(answers) == len(requests) - 1, proc.stderr  # the blank line has no answer
    assert "goal" in answers[0]["error"]
    assert answers[1] == {"ok": True}
    push = answers[2]
    assert push["id"] == 7 and len(push["action"]) == 4 and len(push["action_px"]) == 4 and push["replan_ms"] > 0
    assert "not JSON" in answers[3]["error"] and "not a readable image" in answers[4]["error"]
    assert "base64" in answers[5]["error"] and "unknown key 'picture'" in answers[6]["error"]
    assert np.allclose(answers[7]["action"], push["action"], atol=1e-4)  # the same goal and frame, both in base64
    assert answers[8] == {"ok": True}


def test_serve_takes_its_first_goal_from_the_command_line(dyn, frames):
    root, _ = frames
    answers, proc = _serve(dyn, [json.dumps({"image": str(root / "now.png")})], "--goal", str(root / "goal.png"))
    assert proc.returncode == 0 and "action" in answers[0]
    _, bad = _serve(dyn, [], "--goal", str(root / "missing.png"))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1 and "no such image" in bad.stderr
