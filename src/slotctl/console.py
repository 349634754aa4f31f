"""Terminal conventions: human output on stderr, one JSON object on stdout, errors as one line with exit 2."""

from __future__ import annotations

import json
import os
import sys
import traceback
from contextlib import contextmanager

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from slotctl.signals import Terminated, terminate_as_interrupt
from slotctl.storage import NO_SPACE, DiskFull

err = Console(stderr=True, highlight=False)

EXIT_INTERNAL, EXIT_USAGE, EXIT_NO_SPACE, EXIT_INTERRUPTED, EXIT_TERMINATED = 1, 2, 74, 130, 143  # 74: EX_IOERR


def emit_json(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj, default=str) + "\n")
    sys.stdout.flush()


def fail(message: str, code: int = EXIT_USAGE) -> None:
    from rich.markup import escape

    err.print(f"[bold red]error:[/] {escape(message)}", soft_wrap=True, markup=True)
    raise SystemExit(code)


@contextmanager
def guarded(resumable: bool = False):
    """Map exceptions to the CLI contract: bad input -> exit 2, Ctrl-C -> 130, SIGTERM (handled as Ctrl-C) -> 143,
    a full disk -> 74, anything else -> exit 1. resumable: the command has --resume (collect, train-*), and the
    stop's message says to use it; the others say to run them again."""
    then = ("what was finished is saved; rerun with --resume to continue" if resumable
            else "this command has no --resume; run it again")
    try:
        with terminate_as_interrupt():
            yield
    except Terminated:
        err.print(f"[yellow]terminated[/] (SIGTERM): {then}")
        raise SystemExit(EXIT_TERMINATED)
    except KeyboardInterrupt:
        err.print(f"[yellow]interrupted[/]: {then}")
        raise SystemExit(EXIT_INTERRUPTED)
    except (ValueError, FileNotFoundError, PermissionError, FileExistsError, IsADirectoryError) as exc:
        fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
    except SystemExit:
        raise
    except Exception as exc:  # an internal failure: say so; the traceback only on request
        if isinstance(exc, OSError) and exc.errno in NO_SPACE:  # storage's DiskFull, or a write outside it (a log)
            fail(str(exc) if isinstance(exc, DiskFull) else f"no space left on the disk for {exc.filename or 'a file'}"
                 "; free some and rerun with --resume", EXIT_NO_SPACE)
        if os.environ.get("SLOTCTL_DEBUG"):
            traceback.print_exc()
        fail(f"internal error: {type(exc).__name__}: {exc} (set SLOTCTL_DEBUG=1 for a traceback)", EXIT_INTERNAL)


class EpisodeProgress:
    """rich progress bar for collection: episodes done, pushes/s and ETA, on stderr."""

    def __init__(self, label: str = "collect", enabled: bool = True, unit: str = "episodes"):
        self.label, self.enabled, self.unit = label, enabled, unit
        self.bar: Progress | None = None

    def start(self, total: int, completed: int, steps: int) -> None:
        import time

        self.steps, self.t0, self.base = steps, time.perf_counter(), completed
        if not self.enabled:
            return
        self.bar = Progress(TextColumn(f"[bold]{self.label}[/]"), BarColumn(), MofNCompleteColumn(),
                            TextColumn(self.unit), TextColumn("{task.fields[rate]}"), TimeElapsedColumn(),
                            TextColumn("ETA"), TimeRemainingColumn(), console=err, transient=False)
        self.bar.start()
        self.task = self.bar.add_task(self.label, total=total, completed=completed, rate="")

    def advance(self, new: int, pushes: int | None = None) -> None:
        """`new` episodes done since start; `pushes` among them where episodes differ in length (else new x steps)."""
        import time

        if self.bar is None:
            return
        rate = (new * self.steps if pushes is None else pushes) / max(time.perf_counter() - self.t0, 1e-9)
        self.bar.update(self.task, completed=self.base + new, rate=f"{rate:.1f} pushes/s")

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None


class TrainProgress:
    """rich progress for training: steps (or minutes under --time-limit), loss, img/s, ETA, on stderr."""

    def __init__(self, label: str, enabled: bool = True, unit: str = "img/s"):
        self.label, self.enabled, self.bar, self.unit = label, enabled, None, unit

    def start(self, total: int | None, limit: float | None) -> None:
        if not self.enabled:
            return
        self.limit = limit
        self.bar = Progress(TextColumn(f"[bold]{self.label}[/]"), BarColumn(), TextColumn("{task.fields[info]}"),
                            TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(), console=err)
        self.bar.start()
        self.task = self.bar.add_task(self.label, total=limit if limit else total, info="starting")

    def update(self, steps: int, elapsed: float, last: dict) -> None:
        if self.bar is None:
            return
        rate = f"{last['img_per_s']:.0f} {self.unit}" if last.get("img_per_s") else ""
        self.bar.update(self.task, completed=min(elapsed, self.limit) if self.limit else steps,
                        info=f"step {last['step']} loss {last['loss']:.5f} {rate}")

    def note(self, message: str) -> None:
        if self.bar is not None:
            self.bar.console.print(message)
        elif self.enabled:
            err.print(message)

    # what the loop says along the way
    def compiling(self) -> None:
        self.note("compiling the training step (torch.compile: up to a minute on a CPU)")

    def planned(self, steps: int, minutes: float) -> None:
        self.note(f"planned {steps:,} steps in {minutes:g} min at the measured rate; schedules placed as fractions "
                  "of them")

    def evaluated(self, step: int, ev: dict) -> None:
        self.note(f"step {step}: " + ", ".join(f"{k} {v:.3f}" for k, v in ev.items() if isinstance(v, float)))

    def stuck_kept(self, step: int, why: str) -> None:
        self.note(f"step {step}: {why}; past half of the run, so no restart (a fresh initialisation would get less "
                  "of the budget than this one had)")

    def candidate(self, step: int, n: int, score: float, why: str | None, chosen: int | None) -> None:
        said = f"step {step}: candidate {n} scores {score:.5f} (held-out reconstruction MSE{'; ' + why if why else ''})"
        self.note(said + (f"; candidate {n + 1} from a fresh initialisation" if chosen is None else
                          f"; candidate {chosen} goes on"))

    def restarted(self, step: int, n: int, why: str) -> None:
        self.note(f"step {step}: {why}; restart {n} from a fresh initialisation")

    def stop(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None
