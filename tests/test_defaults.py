"""One source for every default: each `slotctl <command> --help` default is the library's own, so a script that
calls the library gets the model the command line gets."""

from __future__ import annotations

from dataclasses import MISSING, fields

import pytest
import typer

from slotctl.cli import _objects, _shard, app
from slotctl.eval.config import EvalConfig, RolloutConfig
from slotctl.models.config import DynamicsConfig
from slotctl.plan.config import PlanConfig, TrialConfig
from slotctl.recorded import ImportConfig
from slotctl.sim.config import CollectConfig
from slotctl.train.config import DYNAMICS_LOOP, TRANSPORT_LOOP, DynamicsRun, TransportRun

# command -> the library objects whose defaults its options must show (a class: its field defaults; an instance:
# its values), and the options whose name is the opposite of a library flag
LIBRARY = {
    "collect": [CollectConfig],
    "import": [ImportConfig],
    "train-transport": [TransportRun, TRANSPORT_LOOP],
    "train-gnn": [DynamicsRun, DYNAMICS_LOOP],
    "plan": [PlanConfig, TrialConfig],
    "serve": [PlanConfig],
    "evaluate": [EvalConfig],
    "rollout": [RolloutConfig],
}
NEGATED = {"no_transport": "transport", "no_random": "random_baseline"}  # --no-X shows not X


def defaults(obj) -> dict:
    """A dataclass's field defaults (fields without one left out), or an instance's values."""
    if isinstance(obj, type):
        return {f.name: f.default for f in fields(obj) if f.default is not MISSING}
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


def options(command: str) -> dict:
    cmd = typer.main.get_command(app).commands[command]
    return {p.name: p.default for p in cmd.params if p.param_type_name == "option"}


@pytest.mark.parametrize("command", sorted(LIBRARY))
def test_cli_defaults_are_the_library_defaults(command):
    lib = {k: v for obj in LIBRARY[command] for k, v in defaults(obj).items()}  # a later object's field wins
    if command == "plan":
        lib["seed"] = TrialConfig.seed  # plan's --seed seeds the trials; the planner keeps its own
    compared = 0
    for name, shown in options(command).items():
        if name in NEGATED:
            name, shown = NEGATED[name], not shown
        if name == "shard":
            shown = _shard(shown)
        if name == "objects" and command == "collect":  # a count or a range A-B: the most is the library's
            shown = _objects(shown)[1]
        if name == "compare":
            shown = tuple(shown or ())
        if name == "goal_pushes":  # a count or "all" on the command line: read as the library reads it
            shown = TrialConfig(goal_pushes=shown).goal_pushes
        if name in lib:
            assert shown == lib[name], f"{command} --{name.replace('_', '-')} shows {shown!r}, the library {lib[name]!r}"
            compared += 1
    least = {"import": 4, "evaluate": 5, "rollout": 7}.get(command, 8)
    assert compared >= least, f"{command}: only {compared} options compared"


def test_the_dynamics_model_shape_defaults_are_the_models():
    assert (DynamicsRun.model, DynamicsRun.rounds, DynamicsRun.hidden) == \
        (DynamicsConfig.model, DynamicsConfig.rounds, DynamicsConfig.hidden)
