"""Evaluation of a checkpoint of either kind on a dataset split."""

from __future__ import annotations

from pathlib import Path

from slotctl.eval.config import EvalConfig


def evaluate(ckpt: Path, data: Path, cfg: EvalConfig = EvalConfig()) -> dict:
    """A transport checkpoint's slot metrics, or a dynamics checkpoint's (and every `cfg.compare` one's) prediction
    metrics; the picture or plot goes to `cfg.out` (default: beside the checkpoint). The result's `kind` says which."""
    from slotctl import checkpoint, precision

    cfg.validate()
    precision.use(cfg.precision)
    device = precision.pick_device(cfg.device)
    kind = checkpoint.load(ckpt).kind
    base = Path(ckpt) if Path(ckpt).is_dir() else Path(ckpt).parent
    if kind == "dynamics":
        from slotctl.eval.dynamics import evaluate as run

        return run([ckpt, *cfg.compare], data, split=cfg.split, device=device, horizon=cfg.horizon,
                   plot=cfg.out or base / f"rollout_error_{cfg.split}.png")
    from slotctl.eval.transport import evaluate as run

    if cfg.compare:
        raise ValueError("--compare is for dynamics checkpoints; evaluate transport checkpoints one by one")
    return run(ckpt, data, split=cfg.split, device=device, picture=cfg.out or base / f"eval_{cfg.split}.png")
