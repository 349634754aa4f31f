"""`--help` a person can scan: every option in a named group, the retired options gone; and the one resolver of
inherited settings (flag, else the resumed run's, else the parent's, else the default)."""

from __future__ import annotations

import pytest
import typer

from slotctl.cli import app
from slotctl.train.config import INHERITED, PARENT, inherit, inherited_help

from conftest import in_process, slotctl

RETIRED = {"train-transport": ["--transport-variant", "refine", "--max-gap", "3"], "plan": ["--clear-start"]}


def commands() -> dict:
    return typer.main.get_command(app).commands


@pytest.mark.parametrize("name", sorted(commands()))
def test_every_option_sits_in_a_named_help_group(name):
    cmd = commands()[name]
    loose = [p.name for p in cmd.params if p.param_type_name == "option" and not getattr(p, "rich_help_panel", None)]
    assert not loose, f"slotctl {name}: options without a help group: {loose}"
    groups = {p.rich_help_panel for p in cmd.params if p.param_type_name == "option"}
    assert len(groups) >= (3 if name in ("train-transport", "train-gnn", "plan") else 1), groups


def test_help_shows_the_groups_and_keeps_brackets():
    proc = slotctl("rollout", "--help")
    assert "Hardware" in proc.stdout and "[u0, v0, u1, v1]" in proc.stdout, proc.stdout
    proc = slotctl("plan", "--help")
    assert "Simulation trials (with --sim)" in proc.stdout and "Planner tuning" in proc.stdout


@pytest.mark.parametrize("command", sorted(RETIRED))
def test_retired_options_are_refused(command, tmp_path):
    words = RETIRED[command]
    helped = in_process(command, "--help").stdout
    for i, word in enumerate(words):
        if not word.startswith("--"):
            continue
        value = [words[i + 1]] if i + 1 < len(words) and not words[i + 1].startswith("--") else []
        args = (command, tmp_path / "x", word, *value)
        proc = in_process(*args) if i else slotctl(*args, check=False)
        assert proc.returncode == 2 and "No such option" in proc.stderr, (word, proc.stderr)
        assert word not in helped


def test_every_device_default_is_auto():
    for name, cmd in commands().items():
        for p in cmd.params:
            if p.name == "device":
                assert p.default == "auto", name


def test_inherit_takes_the_flag_then_the_resumed_run_then_the_parent_then_the_default():
    flags = {"dec_upsamples": 1, "flip": None, "transport_warmup": None}
    resumed = {"dec_upsamples": 3, "flip": True, "key_fade": 0.3, "transport_warmup": 0.1}
    parent = {"dec_upsamples": 0, "slot_frames": False, "bilevel": False, "key_fade": 0.5}
    got = inherit(flags, resumed, parent)
    assert got["dec_upsamples"] == 1  # the flag wins over all
    assert got["flip"] is True and got["key_fade"] == 0.3 and got["transport_warmup"] == 0.1  # the resumed run's
    assert got["slot_frames"] is False and got["bilevel"] is False  # not in the resumed run: the parent's own
    got = inherit({}, None, parent)  # a fine-tune: the parent's own, or the rule's fine-tune value
    assert got["slot_frames"] is False and got["dec_upsamples"] == 0
    assert got["flip"] is True and got["transport_warmup"] == 0.0 and got["key_fade"] == 0.0
    got = inherit({}, None, None)  # a fresh run: the defaults
    assert got == {name: rule.default for name, rule in INHERITED.items()}


def test_help_of_an_inherited_flag_is_written_from_its_rule():
    for name, rule in INHERITED.items():
        text = inherited_help(name, "What it does")
        assert "with --resume the run's own" in text
        assert ("with --init the parent's own" in text) == (rule.fine_tune == PARENT)


def test_a_stop_points_to_resume_only_where_the_command_has_it(capsys):
    """Ctrl-C (and SIGTERM, handled as it) ends in one line: collect and train-* say to rerun with --resume, the
    others (plan, evaluate, serve ...), which have no --resume, say to run them again."""
    from slotctl.console import guarded

    for resumable, hint in ((True, "rerun with --resume to continue"), (False, "this command has no --resume")):
        with pytest.raises(SystemExit) as stop:
            with guarded(resumable):
                raise KeyboardInterrupt
        said = capsys.readouterr().err
        assert stop.value.code == 130 and hint in said and len(said.strip().splitlines()) == 1, said
