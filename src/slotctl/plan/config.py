"""The planner's and the simulated trials' settings and their defaults (torch-free: the command line reads them)."""

from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class PlanConfig:
    optimizer: str = "cem"  # cem | icem | mppi | grad
    horizon: int = 1  # pushes per planned sequence
    samples: int = 512  # sequences per iteration
    iters: int = 1  # one: the model picks among the aimed pushes (refits toward its own errors reached fewer goals)
    elite_frac: float = 0.1  # CEM: the best 10% refit the sampling distribution
    temperature: float = 0.1  # MPPI: weights exp(-(cost - min) / (temperature * cost spread))
    init_std: float = 0.25  # initial std of each push coordinate (the mean starts at the image centre)
    min_std: float = 0.02
    min_length: float = 0.03  # pushes shorter than this (normalised) are not worth a robot motion
    max_length: float = 0.3  # nor longer than the collection's pushes (3-15 cm in contact: 0.05-0.33 of the image)
    arm_slot: str = "auto"  # the slot left out of the cost: auto (the one the push moves most), none, or an index
    arm_probes: int = 64  # auto: random pushes whose one-step predictions find the arm's slot (256 chose the same)
    cost: str = "frames"  # slots: L_slot over every slot but the arm's; frames: the object slots' centres p_i only
    reach: bool = True  # pushes may start beyond the workspace where the robot reaches (sim.workspace.REACH_X, _Y)
    avoid_futile: bool = True  # a push after which nothing but the arm moved is not tried again until something moves
    proposals: float = 0.99  # share of the first iteration's samples whose first push is aimed at an object slot
    seed: int = 0

    def validate(self) -> None:
        if self.optimizer not in ("cem", "icem", "mppi", "grad"):
            raise ValueError(f"--optimizer must be cem, icem, mppi or grad, got {self.optimizer!r}")
        for name in ("horizon", "samples", "iters"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be at least 1, got {getattr(self, name)}")
        if not 0 < self.elite_frac <= 1:
            raise ValueError(f"elite fraction must be in (0, 1], got {self.elite_frac}")
        if self.cost not in ("slots", "frames"):
            raise ValueError(f"--cost must be slots or frames, got {self.cost!r}")
        if not 0 <= self.proposals < 1:
            raise ValueError(f"--proposals must be in [0, 1), got {self.proposals}")
        if self.arm_slot not in ("auto", "none") and not self.arm_slot.isdigit():
            raise ValueError(f"--arm-slot must be auto, none or a slot index, got {self.arm_slot!r}")

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class TrialConfig:
    trials: int = 10
    max_steps: int = 10
    goal_pushes: int | str = 2  # object-directed pushes that make the goal, or "all": one aimed at each object
    success_cm: float = 2.0  # success: mean object error below this
    seed: int = 1_000  # trial i uses a seed derived from (seed, i); training data used seeds 0 and 1
    random_baseline: bool = True
    min_start: float = 2.0  # a goal whose objects lie closer to the start than this x success_cm is drawn again
    oracle: bool = False  # also plan with the simulator as the model: the task's and the optimiser's ceiling
    oracle_samples: int = 32  # the oracle's sequences per iteration (each one is simulated: ~0.1 s a push)
    disturb: int = 0  # objects slid by something not the robot during a trial, after pushes in the budget's first half
    stop_when_stuck: bool = False  # end a trial once no push is predicted to help (else push the best one anyway)

    def __post_init__(self) -> None:
        if isinstance(self.goal_pushes, str) and self.goal_pushes.strip().isdigit():  # the command line's "4"
            object.__setattr__(self, "goal_pushes", int(self.goal_pushes))

    def validate(self) -> None:
        if self.goal_pushes != "all" and (not isinstance(self.goal_pushes, int) or self.goal_pushes < 1):
            raise ValueError(f"--goal-pushes must be a count of at least 1 or all, got {self.goal_pushes!r}")
        for name in ("trials", "max_steps", "oracle_samples"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name.replace('_', '-')} must be at least 1, got {getattr(self, name)}")
        if self.success_cm <= 0:
            raise ValueError(f"--success-cm must be positive, got {self.success_cm}")
        if self.disturb < 0:
            raise ValueError(f"--disturb must be >= 0, got {self.disturb}")
        if self.min_start < 0:
            raise ValueError(f"--min-start must be >= 0, got {self.min_start}")
