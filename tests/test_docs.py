"""The docs cannot drift from the code: every slotctl command line in them parses with today's CLI, every link
between them lands on a file and heading that exist, architecture.md stays a design, results.md its records."""

from __future__ import annotations

import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest
import typer

from slotctl.cli import app

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
FENCE = re.compile(r"^```(\w*)\n(.*?)^```", re.S | re.M)
# click's classes, wherever this typer keeps its click (some releases vendor it): found through typer's own.
UsageError = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")
DATED = re.compile(r"\b20\d\d-\d\d-\d\d\b")


def command_lines(path: Path) -> list[str]:
    """The slotctl invocations in a doc's code blocks: `$ slotctl ...` in console blocks, `slotctl ...` (or
    `torchrun ... -m slotctl ...`) in bash and other blocks but Python's, with comments, pipes, redirections and `&&`
    tails cut off."""
    found = []
    for lang, body in FENCE.findall(path.read_text()):
        if lang == "python":  # Python examples import slotctl; they are not command lines
            continue
        for line in re.sub(r"\\\n\s*", " ", body).splitlines():  # continuation lines joined
            line = line.strip()
            if lang == "console":
                if not line.startswith("$ "):
                    continue
                line = line[2:]
            line = re.split(r"\s(?:\||>|&&|;|#)\s?", " " + line + " ")[0].strip() if "slotctl" in line else ""
            words = shlex.split(line) if line else []
            if "slotctl" in words:
                found.append(shlex.join(words[words.index("slotctl") + 1:]))
    return found


CASES = [(p.relative_to(ROOT).as_posix(), c) for p in DOCS for c in command_lines(p)]


def test_the_docs_show_commands():
    """The extraction finds the examples (a broken fence pattern would make every parse test vacuous)."""
    by_doc = {}
    for doc, _ in CASES:
        by_doc[doc] = by_doc.get(doc, 0) + 1
    assert by_doc.get("docs/cli.md", 0) >= 15 and by_doc.get("README.md", 0) >= 15, by_doc
    commands = {c.split()[0] for _, c in CASES if c}
    assert {"collect", "info", "train-transport", "train-gnn", "evaluate", "rollout", "plan", "report"} <= commands


@pytest.mark.parametrize("doc,line", CASES, ids=[f"{d}: {c[:60]}" for d, c in CASES])
def test_doc_command_parses(doc, line):
    """Each flag a doc uses exists on its subcommand and takes the value shown, the positionals fit, nothing
    required is missing: the command line parses as the CLI would parse it (paths are not looked up)."""
    group = typer.main.get_command(app)
    words = shlex.split(line)
    if not words or words[0] in ("--help", "--version"):
        return
    name, args = words[0], words[1:]
    assert name in group.commands, f"{doc}: `slotctl {name}` is not a command"
    try:
        group.commands[name].make_context(name, list(args))
    except UsageError as e:
        raise AssertionError(f"{doc}: `slotctl {line}`: {e.format_message()}")


def test_a_wrong_flag_fails_the_parse():
    """The check above can fail: an unknown flag, a bad value and an extra argument are caught."""
    for bad in ("collect --episodez 4", "train-transport data.h5 --steps many", "info a b c"):
        with pytest.raises(AssertionError):
            test_doc_command_parses("test", bad)


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation but '-' and '_' dropped, spaces to '-'."""
    return re.sub(r"[^\w\- ]", "", heading.strip().lower()).replace(" ", "-")


def anchors(path: Path) -> set[str]:
    text = FENCE.sub("", path.read_text())
    return {slug(m) for m in re.findall(r"^#+ (.+)$", text, re.M)}


def test_doc_links_resolve():
    """Every relative link in the README and docs/ names a file that exists, and its #anchor a heading in it."""
    broken = []
    for doc in DOCS:
        text = FENCE.sub("", doc.read_text())
        for target in re.findall(r"\]\(([^)\s]+)\)", text):
            if re.match(r"\w+://", target):
                continue
            file, _, anchor = target.partition("#")
            dest = (doc.parent / file).resolve() if file else doc
            if not dest.exists():
                broken.append(f"{doc.name}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in anchors(dest):
                broken.append(f"{doc.name}: {target} (no such heading)")
    assert not broken, "\n".join(broken)


def test_architecture_is_todays_design():
    """architecture.md is the design, not a lab notebook: at most 350 lines, at most 3 of them dated."""
    lines = (ROOT / "docs" / "architecture.md").read_text().splitlines()
    dated = [ln for ln in lines if DATED.search(ln)]
    assert len(lines) <= 350, f"docs/architecture.md has {len(lines)} lines; history goes to docs/experiments.md"
    assert len(dated) <= 3, f"docs/architecture.md has {len(dated)} dated lines: {dated[:5]}"


def test_results_md_is_rebuilt_from_the_records():
    """docs/results.md is exactly what benchmarks/render_results.py renders from results/bench/*.json."""
    proc = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "render_results.py"), "--check"], capture_output=True,
                          text=True)
    assert proc.returncode == 0, proc.stderr


def numbers(obj) -> list[float]:
    """Every number in a record (its machine left out)."""
    if isinstance(obj, bool):
        return []
    if isinstance(obj, (int, float)):
        return [float(obj)]
    if isinstance(obj, dict):
        return [x for k, v in obj.items() if k != "machine" for x in numbers(v)]
    if isinstance(obj, list):
        return [x for v in obj for x in numbers(v)]
    return []


def quoted(cell: str) -> list[tuple[float, int, bool]]:
    """The figures a README cell quotes, as (value, digits after the point, a percentage), code spans left out."""
    text = re.sub(r"`[^`]*`", "", cell)
    return [(float(m.group(1).replace(",", "")), len(m.group(1).partition(".")[2]), bool(m.group(2)))
            for m in re.finditer(r"(?<![\w.])(\d[\d,]*(?:\.\d+)?)(\s*%)?", text)]


def readme_rows() -> list[list[str]]:
    text = (ROOT / "README.md").read_text()
    block = text[text.index("## What works, against the paper"):]
    block = block[:block.index("\n## ", 4)]
    rows = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in block.splitlines() if ln.startswith("| ")]
    assert rows and rows[0][:3] == ["capability", "the paper", "slotctl"], rows[:1]
    return rows[1:]


def test_every_readme_figure_matches_its_record():
    """The README's first table: each slotctl figure is in the record its row names (to the digits shown), the row
    names the record's CPU, and says in words whether the paper's figure is met."""
    import json

    rows = readme_rows()
    assert len(rows) >= 6
    for capability, _paper, ours, cpu, record, verdict in rows:
        name = re.search(r"results/bench/([\w.-]+)\.json", record).group(1)
        rec = json.loads((ROOT / "results" / "bench" / f"{name}.json").read_text())
        machine = rec["machine"]
        assert machine["cpu"].split("(")[0].strip() in cpu, (capability, cpu, machine["cpu"])
        assert ("no fast bf16" in cpu) == (not machine["cpu_bf16_fast"]), (capability, cpu)
        assert "met" in verdict, (capability, verdict)
        have = numbers(rec)
        figures = quoted(ours)
        assert figures, capability
        for value, digits, percent in figures:
            scale = 100 if percent else 1
            assert any(round(v * scale, digits) == value for v in have), \
                f"README, {capability}: {value}{' %' if percent else ''} is not in results/bench/{name}.json"


def test_the_readme_check_catches_a_wrong_figure():
    assert quoted("SlotGNN 0.0077 and 85 %, `--recipe locatello2020` 3,480") == [(0.0077, 4, False),
                                                                               (85.0, 0, True), (3480.0, 0, False)]
