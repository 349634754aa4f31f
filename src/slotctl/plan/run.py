"""The entry point `slotctl plan` calls: one replanning step from images, or closed-loop trials in simulation."""

from __future__ import annotations

from pathlib import Path

from slotctl.plan.config import PlanConfig, TrialConfig


def plan(ckpt: Path, cfg: PlanConfig, image: Path | None = None, goal: Path | None = None, sim: bool = False,
         trials: TrialConfig = TrialConfig(), compare: list[Path] | None = None, out: Path | None = None,
         device: str = "auto", precision_choice: str = "auto", progress=None, warn=None) -> dict:
    """With sim, the trials for ckpt and every `compare` checkpoint (and random pushes); else the next push from
    `image` toward `goal`. The result's `trials` key tells the two apart. Sets the process's precision."""
    from slotctl import precision

    precision.use(precision_choice)
    device = precision.pick_device(device)
    cfg.validate()
    if sim:
        from slotctl.plan.closed_loop import simulate

        if image is not None or goal is not None:
            raise ValueError("--sim makes its own scenes and goals; drop --image/--goal")
        return simulate([ckpt, *(compare or [])], cfg, trials, out=out, device=device, progress=progress)
    from slotctl.plan.step import plan_images

    if image is None or goal is None:
        raise ValueError("give --image CURRENT.png and --goal GOAL.png, or --sim for closed-loop trials")
    if compare:
        raise ValueError("--compare is for --sim")
    return plan_images(ckpt, image, goal, cfg, device=device, out=(out / "plan.png") if out else None, warn=warn)
