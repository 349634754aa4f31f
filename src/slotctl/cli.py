"""The slotctl command line: parse, call one function per command, print. No logic lives here."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from slotctl import __version__
from slotctl.console import EXIT_USAGE, EpisodeProgress, emit_json, err, fail, guarded

# click's UsageError, wherever this typer keeps its click (some releases vendor it).
UsageError = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode=None, pretty_exceptions_enable=False,
                  help="Unsupervised object slots, slot dynamics and push planning from RGB (SlotTransport/SlotGNN).")


def _version(value: bool):
    if value:
        print(f"slotctl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")):
    pass


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like I/N (for example 0/4), got {text!r}")
    return i, n


@app.command()
def collect(
    out: Path = typer.Option(Path("datasets/default.h5"), "--out", help="Dataset file to write (.h5)."),
    episodes: int = typer.Option(750, help="Episodes to collect (the paper: ~750)."),
    steps: int = typer.Option(20, help="Pushes per episode."),
    objects: int = typer.Option(3, help="Objects on the table (1 to 6)."),
    object_set: str = typer.Option("primitives", help="primitives (coloured boxes/cylinders) or household."),
    camera: str = typer.Option("angled", help="angled (oblique, the paper's dynamics view) or top."),
    size: int = typer.Option(64, help="Image side in pixels (32 to 256)."),
    seed: int = typer.Option(0, help="Run seed; episode i uses a seed derived from (seed, i)."),
    directed: float = typer.Option(0.8, help="Share of pushes aimed through an object's centre."),
    workers: int = typer.Option(1, help="Parallel simulator processes."),
    shard: str = typer.Option("0/1", help="Write shard I of N (episodes i with i % N == I)."),
    resume: bool = typer.Option(False, help="Continue an interrupted or smaller dataset at --out."),
    overwrite: bool = typer.Option(False, help="Replace an existing dataset at --out."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON summary on stdout."),
):
    """Collect robosuite pushing episodes (I_t, a_t, I_t+1) into an HDF5 dataset."""
    with guarded():
        from slotctl.sim.collect import CollectConfig
        from slotctl.sim.collect import collect as run

        cfg = CollectConfig(out=out, episodes=episodes, steps=steps, objects=objects, object_set=object_set,
                            camera=camera, size=size, seed=seed, directed=directed, workers=workers,
                            shard=_shard(shard), resume=resume, overwrite=overwrite)
        progress = EpisodeProgress("collect")
        try:
            result = run(cfg, progress)
        finally:
            progress.stop()
        err.print(f"[green]collected[/] {result['episodes']} episodes ({result['new_episodes']} new, "
                  f"{result['pushes_per_s']} pushes/s) -> {result['path']}")
        if json_out:
            emit_json(result)


@app.command()
def info(
    path: Path = typer.Argument(..., help="A dataset (.h5 file or folder of shards)."),
    check: bool = typer.Option(False, "--check", help="Verify integrity; exit 1 naming the first problems."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
):
    """Summarise a dataset; with --check, verify it."""
    with guarded():
        from slotctl import episodes
        from slotctl.report import print_dataset_summary

        summary = episodes.summary(path)
        problems = episodes.check(path) if check else []
        if check:
            summary["check"] = {"ok": not problems, "problems": problems}
        if json_out:
            emit_json(summary)
        else:
            print_dataset_summary(summary)
        if problems:
            fail(f"{path}: {len(problems)} problem(s): " + "; ".join(problems[:3]), code=1)


def main() -> None:
    """Entry point: click's usage errors become one line and exit 2."""
    try:
        rc = app(standalone_mode=False)
    except UsageError as exc:
        cmd = exc.ctx.command_path if exc.ctx else "slotctl"
        err.print(f"[bold red]error:[/] {exc.format_message()} (see {cmd} --help)", soft_wrap=True)
        sys.exit(EXIT_USAGE)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.Abort:
        sys.exit(130)
    sys.exit(rc if isinstance(rc, int) else 0)


if __name__ == "__main__":
    main()
