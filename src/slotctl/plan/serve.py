"""`slotctl serve`: the Planner behind newline-delimited JSON on stdin/stdout, for robot stacks that are not Python.

One JSON object per line in, one per line out. {"goal": "goal.png"} sets the goal, {"image": "now.png"} asks for the
next push (both in one request allowed: the goal is set first); goal_b64 / image_b64 carry the image file's bytes in
base64; {"reset": true} forgets the warm start; an "id" is echoed in the answer. An image is answered with the push
(Push's fields: action, action_px, replan_ms, ...), a goal alone with {"ok": true}, and a bad request with
{"error": "..."}; the process keeps serving after each, and ends (exit 0) at the end of its input."""

from __future__ import annotations

import base64
import binascii
import json
import sys
from pathlib import Path
from typing import IO

from slotctl.plan.api import Planner

KEYS = ("goal", "goal_b64", "image", "image_b64", "reset", "id")


def _image(req: dict, name: str):
    """The request's `name` image: a path (name) or base64 image bytes (name_b64), or None."""
    path, b64 = req.get(name), req.get(f"{name}_b64")
    if path is not None and b64 is not None:
        raise ValueError(f"give {name} or {name}_b64, not both")
    if b64 is not None:
        if not isinstance(b64, str):
            raise ValueError(f"{name}_b64 must be a base64 string")
        try:
            return base64.b64decode(b64, validate=True)
        except binascii.Error as exc:
            raise ValueError(f"{name}_b64 is not base64 ({exc})") from None
    if path is not None and not isinstance(path, str):
        raise ValueError(f"{name} must be an image file's path")
    return None if path is None else Path(path)


def _handle(planner: Planner, req: dict) -> dict:
    unknown = sorted(set(req) - set(KEYS))
    if unknown:
        raise ValueError(f"unknown key {unknown[0]!r}: a request has {', '.join(KEYS)}")
    goal, image = _image(req, "goal"), _image(req, "image")
    if goal is None and image is None and not req.get("reset"):
        raise ValueError("a request sets a goal (goal / goal_b64), asks for a push (image / image_b64) or resets")
    if goal is not None:
        planner.set_goal(goal)
    if req.get("reset"):
        planner.reset()
    return {"ok": True} if image is None else planner.next_push(image).to_dict()


def answer(planner: Planner, line: str) -> dict | None:
    """One request line -> its answer (None for a blank line); every failure is an {"error": ...} answer."""
    if not line.strip():
        return None
    try:
        req = json.loads(line)
    except json.JSONDecodeError as exc:
        return {"error": f"not JSON: {exc.msg} (column {exc.colno})"}
    if not isinstance(req, dict):
        return {"error": "a request is one JSON object per line"}
    ids = {"id": req["id"]} if "id" in req else {}
    try:
        return {**_handle(planner, req), **ids}
    except ValueError as exc:
        return {"error": str(exc).splitlines()[0] if str(exc) else "bad request", **ids}
    except Exception as exc:  # the request failed inside the planner: say so, keep serving
        return {"error": f"internal error: {type(exc).__name__}: {exc}", **ids}


def serve(planner: Planner, inp: IO[str] = sys.stdin, out: IO[str] = sys.stdout) -> int:
    """Answer every line of inp on out, one line each, flushed; returns the number of requests answered."""
    n = 0
    for line in iter(inp.readline, ""):
        reply = answer(planner, line)
        if reply is not None:
            out.write(json.dumps(reply) + "\n")
            out.flush()
            n += 1
    return n
