"""The slotctl command line: parse, call one function per command, print. No logic lives here."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Optional

import typer

from slotctl import __version__
from slotctl.console import EXIT_USAGE, EpisodeProgress, TrainProgress, emit_json, err, fail, guarded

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


@app.command("train-transport")
def train_transport(
    data: Path = typer.Argument(..., help="Dataset (.h5 file or folder of shards)."),
    out: Path = typer.Option(Path("checkpoints/transport"), "--out", help="Run directory."),
    slots: Optional[int] = typer.Option(None, help="Slots K (default: objects + 2, for table and robot)."),
    steps: int = typer.Option(100_000, help="Training steps (a time limit may stop it first)."),
    time_limit: Optional[float] = typer.Option(None, "--time-limit", help="Stop after this many minutes, checkpoint, exit 0."),
    batch: int = typer.Option(32, help="Pairs per step (each pair is two images)."),
    lr: float = typer.Option(1e-3, help="Peak learning rate (Adam)."),
    warmup: int = typer.Option(300, help="Linear learning-rate warm-up steps."),
    seed: int = typer.Option(0, help="Seed for initialisation and batches."),
    device: str = typer.Option("auto", help="auto, cpu or cuda."),
    precision: str = typer.Option("auto", help="auto (bf16 where fast), bf16 or fp32."),
    no_transport: bool = typer.Option(False, "--no-transport", help="Plain Slot Attention baseline."),
    resume: bool = typer.Option(False, help="Continue the run in --out from its latest checkpoint."),
    max_gap: Optional[int] = typer.Option(None, help="Most frames between source and target (default: any)."),
    eval_every: int = typer.Option(0, help="Held-out MSE and mIoU every N steps (0: never)."),
    ckpt_every: int = typer.Option(500, help="Checkpoint every N steps."),
    workers: int = typer.Option(0, help="DataLoader worker processes (0 reads in the training process)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON summary on stdout."),
):
    """Train SlotTransport (or, with --no-transport, plain Slot Attention) on a dataset, no labels used."""
    with guarded():
        from slotctl.train.run import train_transport as run

        progress = TrainProgress("train-transport")
        result = run(data=data, out=out, slots=slots, steps=steps, time_limit=time_limit, batch=batch, lr=lr,
                     warmup=warmup, seed=seed, device=device, precision=precision, transport=not no_transport,
                     resume=resume, max_gap=max_gap, eval_every=eval_every, ckpt_every=ckpt_every,
                     workers=workers, progress=progress)
        if result.get("rank", 0) == 0:
            if result["new_steps"] == 0:
                err.print(f"nothing to train: {out} is already at step {result['steps']} -> {result['checkpoint']}")
            else:
                err.print(f"[green]trained[/] to step {result['steps']} in {result['seconds']:.0f} s "
                          f"({result['img_per_s']} img/s), loss {result['final_loss']} -> {result['checkpoint']}")
            if json_out:
                emit_json(result)


@app.command()
def evaluate(
    ckpt: Path = typer.Argument(..., help="Checkpoint file or run directory."),
    data: Path = typer.Argument(..., help="Dataset to evaluate on (ideally scenes from unseen seeds)."),
    split: str = typer.Option("valid", help="train, valid or all."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
    out: Optional[Path] = typer.Option(None, "--out", help="Where to write the picture (default: next to CKPT)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
):
    """Evaluate a checkpoint: MSE, LPIPS, mIoU and consistent mIoU of its slots."""
    with guarded():
        from slotctl.eval.transport import evaluate as run
        from slotctl.report import print_eval

        if device == "cuda":
            import torch

            if not torch.cuda.is_available():
                raise ValueError("--device cuda: no CUDA device is visible to torch here; use --device cpu")
        picture = out or (Path(ckpt) if Path(ckpt).is_dir() else Path(ckpt).parent) / f"eval_{split}.png"
        result = run(ckpt, data, split=split, device=device, picture=picture)
        print_eval(result)
        if json_out:
            emit_json(result)


@app.command()
def info(
    path: Path = typer.Argument(..., help="A dataset (.h5 file or folder of shards), a checkpoint or a run directory."),
    check: bool = typer.Option(False, "--check", help="Verify a dataset's integrity; exit 1 naming the first problems."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
):
    """Summarise a dataset or a checkpoint; with --check, verify a dataset."""
    with guarded():
        from slotctl import episodes
        from slotctl.report import print_checkpoint, print_dataset_summary

        if _is_checkpoint(path):
            from slotctl import checkpoint

            summary = checkpoint.summary(path)
            emit_json(summary) if json_out else print_checkpoint(summary)
            return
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


def _is_checkpoint(path: Path) -> bool:
    return path.suffix == ".pt" or (path.is_dir() and (path / "latest").exists())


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
