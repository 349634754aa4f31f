"""Evaluation of a checkpoint of either kind on a dataset split."""

from __future__ import annotations

from pathlib import Path


def evaluate(ckpt: Path, data: Path, split: str = "valid", device: str = "cpu", compare: list[Path] | None = None,
             horizon: int = 10, out: Path | None = None, precision_choice: str = "auto") -> dict:
    """A transport checkpoint's slot metrics, or a dynamics checkpoint's (and every `compare` one's) prediction
    metrics; the picture or plot goes to `out` (default: beside the checkpoint). The result's `kind` says which."""
    from slotctl import checkpoint, precision

    precision.check_device(device)
    kind = checkpoint.load(ckpt).kind
    base = Path(ckpt) if Path(ckpt).is_dir() else Path(ckpt).parent
    if kind == "dynamics":
        from slotctl.eval.dynamics import evaluate as run

        if horizon < 1:
            raise ValueError(f"--horizon must be at least 1, got {horizon}")
        return run([ckpt, *(compare or [])], data, split=split, device=device, horizon=horizon,
                   plot=out or base / f"rollout_error_{split}.png", precision_choice=precision_choice)
    from slotctl.eval.transport import evaluate as run

    if compare:
        raise ValueError("--compare is for dynamics checkpoints; evaluate transport checkpoints one by one")
    return run(ckpt, data, split=split, device=device, picture=out or base / f"eval_{split}.png",
               precision_choice=precision_choice)
