"""The training configuration and its defaults, one home for them: the loop, the trainers and the CLI's flags and
help all read these (no torch import here, so the command line starts fast)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from slotctl.models.config import ROBOT_CUES, DynamicsConfig, TransportConfig

# SlotTransport's schedules as fractions of the run's planned steps, and their defaults (docs/architecture.md):
# plain slot attention before the transport fades in; position in slot attention's keys before it fades out; the
# slots bind on their own before the robot cue's target fades in (taught from step 0, the default scene's slots
# split its table into regions instead: docs/experiments.md); with --slots gate, every slot in use before f_keep's
# draws begin and its cost fades in (the gate on slots that already bind, as AdaSlot trains it on a trained model).
# --slots auto: slot i is in use where taking it out changes the reconstruction by more than this MSE (on scenes of
# 2-5 primitives the count most often right on training frames, 84-86 % of held-out frames from 5e-5 to 2e-4:
# docs/experiments.md); --slots gate: f_keep, AdaSlot's gate, trained (below the rule there)
IN_USE_TAU = 1e-4
# --slots auto: ... or where it is front-most on more than this share of the pixels (4 of 64 x 64): a slot that owns
# pixels but draws what the others would there (the white arm over the white table) is in use, though its effect is
# small; an empty slot owns none (docs/experiments.md)
IN_USE_AREA = 1e-3
# --slots auto at inference (models/recount.py): a spare slot is offered the worst blob of pixels drawn with a squared
# error > SEED_ERROR, kept where the frame's MSE falls by > SEED_GAIN (an object slot attention left to the
# background's slot); a slot left out of slot attention stays off where the MSE rises by < MERGE_GAIN (one object
# split over two slots). Chosen on held-out frames of seed 2 (docs/experiments.md)
SEED_ERROR, SEED_GAIN, MERGE_GAIN = 0.05, 1e-3, 1e-4
# --slots auto training: L + MASK_SPARSITY mean_b sum_i sqrt(a_i), a_i = mean_x M^i the share of the image slot i's
# mask covers (group-sparse: one slot on an object costs less than two halves of it, an unused slot nothing), so a
# textured object is not split over two slots; chosen on held-out frames of seed 2 of both scenes (docs/experiments.md)
MASK_SPARSITY = 0.003
SLOT_RULES = ("auto", "gate")
# sparse_delay: --slots auto from scratch binds its slots without the term first, then as much to fade it in
SCHEDULES = {"transport_warmup": 0.2, "key_fade": 0.04, "cue_delay": 0.05, "keep_delay": 0.4, "sparse_delay": 0.2}

# --robot-cue auto (the default): the cue as a target where the data has the robot's silhouettes, else off. With it
# the learning rate warms up over a quarter of the usual share, as it was measured (docs/experiments.md).
CUE_AUTO = "auto"
LR_WARMUP = {"off": 0.02, "gate": 0.02, "target": 0.005}


@dataclass(frozen=True)
class LoopConfig:
    steps: int = 100_000
    time_limit: float | None = None  # minutes of training; then checkpoint and exit 0
    batch: int = 32
    lr: float = 1e-3  # peak (Adam)
    warmup: float | None = LR_WARMUP["off"]  # linear lr warm-up over this first fraction of the run; None: by the cue
    decay: float = 0.2  # then flat, then a cosine to 0 over this last fraction of the run (steps or time limit)
    clip: float = 1.0  # gradient-norm clipping
    seed: int = 0
    device: str = "auto"
    precision: str = "auto"  # auto | bf16 | fp32
    workers: int = 0  # DataLoader worker processes
    eval_every: int = 0
    ckpt_every: int = 500
    image_every: int = 500
    log_every: int = 25
    resume: bool = False
    restarts: int = 0  # fresh initialisations allowed when the task's stuck check fails
    restart_check: float = 0.2  # fraction of the planned steps after an initialisation at which that check runs,
    restart_after: int = 1000  # but never before this many steps: slots leave their early state at ~1,000-1,500
    candidates: int = 1  # fresh initialisations trained to that check, the lowest-scoring one kept (train/candidates)
    compile: bool = False  # torch.compile the training forward (eager where it cannot compile)

    def validate(self) -> None:
        for name in ("steps", "batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"--{name} must be at least 1, got {getattr(self, name)}")
        if self.lr <= 0:
            raise ValueError(f"--lr must be positive, got {self.lr}")
        if self.candidates < 1:
            raise ValueError(f"--candidates must be at least 1, got {self.candidates}")
        if self.restarts < 0 or not 0 < self.restart_check <= 0.5 or self.restart_after < 1:
            raise ValueError(f"--restarts must be >= 0, --restart-check a fraction of the run in (0, 0.5] and "
                             f"--restart-after >= 1 step, got {self.restarts}, {self.restart_check} and "
                             f"{self.restart_after}")
        for name in ("warmup", "decay"):
            if getattr(self, name) is not None and not 0 <= getattr(self, name) <= 1:
                raise ValueError(f"--{name} must be a fraction of the run in [0, 1], got {getattr(self, name)}")
        if self.time_limit is not None and self.time_limit <= 0:
            raise ValueError(f"--time-limit must be positive minutes, got {self.time_limit}")
        from slotctl import precision  # torch: only when a run is about to start

        precision.check_device(self.device)
        precision.validate(self.precision)


# Each command's loop defaults: SlotTransport takes 8 pairs a step (on 2 CPU cores more, smaller steps train further
# in the same minutes: docs/experiments.md), may restart stuck slots once and warms up as its robot cue says
# (LR_WARMUP); dynamics takes 32 windows a step.
TRANSPORT_LOOP = LoopConfig(batch=8, restarts=1, warmup=None)
DYNAMICS_LOOP = LoopConfig(batch=32)


# --recipe: the settings each recipe fixes (the sizes stay today's, so a comparison is of the method). slotctl is
# today's defaults; locatello2020 the original Slot Attention autoencoder (Locatello et al. 2020), the paper's Table I
# baseline: slots sampled per image from a learned Gaussian, position in the keys, no slot frames, no bi-level
# iterations, no transport, neither schedule, and no stuck restarts (docs/architecture.md, SlotTransport, "Recipes").
RECIPES = {
    "slotctl": {},
    "locatello2020": {"transport": False, "key_position": True, "slot_frames": False, "bilevel": False,
                      "sampled_init": True, "transport_warmup": 0.0, "key_fade": 0.0, "robot_cue": "off",
                      "cue_delay": 0.0},
}

PARENT = "the parent's own"  # Inherited.fine_tune: a fine-tune takes its --init checkpoint's value


@dataclass(frozen=True)
class Inherited:
    """A setting a run inherits where its flag is not given (inherit): the resumed run's, else with --init the
    parent's own (or `fine_tune`), else `default`. `flag` False: retired, no flag (old runs keep their value)."""

    default: object
    fine_tune: object = PARENT
    flag: bool = True


# train-transport's inherited settings; the defaults of the model's own are TransportConfig's (models/config.py)
INHERITED = {
    "dec_upsamples": Inherited(TransportConfig.dec_upsamples),
    "slot_frames": Inherited(TransportConfig.slot_frames),
    "bilevel": Inherited(TransportConfig.bilevel),
    "robot_cue": Inherited(CUE_AUTO, fine_tune=CUE_AUTO),  # by the data (resolve_cue); the cue has no weights
    "depth_target": Inherited(TransportConfig.depth_target),
    "depth_input": Inherited(TransportConfig.depth_input),
    "transport_variant": Inherited(TransportConfig.transport_variant, flag=False),
    "transport_warmup": Inherited(SCHEDULES["transport_warmup"], fine_tune=0.0),  # a fine-tune's slots already bind
    "key_fade": Inherited(SCHEDULES["key_fade"], fine_tune=0.0),
    "cue_delay": Inherited(SCHEDULES["cue_delay"], fine_tune=0.0),
    "keep_delay": Inherited(SCHEDULES["keep_delay"], fine_tune=0.0, flag=False),
    "sparse_delay": Inherited(SCHEDULES["sparse_delay"], fine_tune=0.0, flag=False),  # a fine-tune's slots bind
    "flip": Inherited(False, fine_tune=True),  # mirrored pairs: twice the scenes of a few episodes
    "max_gap": Inherited(None, fine_tune=None, flag=False),
}


def inherit(flags: dict, resumed: dict | None = None, parent: dict | None = None) -> dict:
    """Every INHERITED setting: the flag (not None), else the resumed run's, else (a fine-tune: `parent`, the
    --init checkpoint's settings) the parent's own or the rule's fine_tune value, else the default."""
    out = {}
    for name, rule in INHERITED.items():
        if flags.get(name) is not None:
            out[name] = flags[name]
        elif resumed is not None and name in resumed:
            out[name] = resumed[name]
        elif parent is not None:
            out[name] = parent.get(name, rule.default) if rule.fine_tune == PARENT else rule.fine_tune
        else:
            out[name] = rule.default
    return out


def resolve_cue(mode: str, silhouettes: bool) -> str:
    """--robot-cue auto: target where the data holds the robot's silhouettes (robot_mask), else off."""
    return ("target" if silhouettes else "off") if mode == CUE_AUTO else mode


def inherited_help(name: str, what: str) -> str:
    """A flag's help from its INHERITED rule: what it does, its default, a fine-tune's and a resumed run's value."""
    rule = INHERITED[name]

    def show(v):
        return {True: "on", False: "off", None: "none"}.get(v, v) if isinstance(v, (bool, type(None))) else f"{v:g}" \
            if isinstance(v, float) else str(v)

    tune = "the parent's own" if rule.fine_tune == PARENT else show(rule.fine_tune)
    return f"{what} (default {show(rule.default)}; with --init {tune}; with --resume the run's own)."


@dataclass(frozen=True)
class TransportRun:
    """What train-transport trains, beside its loop: the data, the model's flags and the schedules. None: inherited
    (INHERITED: the resumed run's, else the parent's, else the default)."""

    data: Path
    out: Path = Path("checkpoints/transport")
    slots: int | str | None = None  # K, "auto" (IN_USE_TAU) or "gate" (f_keep); None: the objects + 2 (table, robot)
    max_slots: int | None = None  # with slots "auto" or "gate": K; None: the most objects + 2 (auto), + 3 (gate)
    transport: bool = True  # False: the plain Slot Attention baseline
    key_position: bool = False
    dec_upsamples: int | None = None
    slot_frames: bool | None = None
    bilevel: bool | None = None
    robot_cue: str | None = None  # a slot for the robot from its silhouette: auto, off, gate or target (ROBOT_CUES)
    depth_target: bool | None = None  # f_rec draws each slot's depth too, a loss beside RGB (needs depth in the data)
    depth_input: bool | None = None  # f_enc sees the depth as a fourth channel (needs depth in the data)
    transport_warmup: float | None = None
    key_fade: float | None = None
    cue_delay: float | None = None  # fraction of the run before the robot cue's target, then as much to fade it in
    flip: bool | None = None  # mirror a random half of the pairs left-right
    init: Path | None = None  # start from this trained checkpoint's weights (same model), new optimiser state
    recipe: str = "slotctl"  # slotctl (today's defaults) or locatello2020 (the original Slot Attention, RECIPES)
    eval_data: Path | None = None  # the held-out checks on this dataset's frames (unseen seeds): a learning curve

    def flags(self) -> dict:
        """The inherited settings as given, with the recipe's fixed values (a recipe is a set of flags)."""
        given = {name: getattr(self, name, None) for name in INHERITED}
        return {**given, **{k: v for k, v in RECIPES[self.recipe].items() if k in INHERITED}}

    def validate(self) -> None:
        if isinstance(self.slots, str) and self.slots not in SLOT_RULES:
            raise ValueError(f"--slots must be a count K, auto or gate, got {self.slots!r}")
        if self.max_slots is not None and self.slots not in SLOT_RULES:
            raise ValueError("--max-slots bounds --slots auto or gate: give one of them, or --slots K alone")
        if self.max_slots is not None and self.max_slots < 2:
            raise ValueError(f"--max-slots must be at least 2, got {self.max_slots}")
        if self.recipe not in RECIPES:
            raise ValueError(f"--recipe must be one of {', '.join(RECIPES)}, got {self.recipe!r}")
        if self.robot_cue is not None and self.robot_cue not in (CUE_AUTO, *ROBOT_CUES):
            raise ValueError(f"--robot-cue must be one of {', '.join((CUE_AUTO, *ROBOT_CUES))}, got "
                             f"{self.robot_cue!r}")
        for name, want in RECIPES[self.recipe].items():  # --no-transport and --key-position only agree with it
            given = getattr(self, name, None)
            if name in INHERITED and given is not None and given != want:
                raise ValueError(f"--recipe {self.recipe} has {name.replace('_', '-')} {want}; drop that flag")
        for name in SCHEDULES:
            value = getattr(self, name, None)  # keep_delay has no flag
            if value is not None and not 0 <= value <= 0.5:
                raise ValueError(f"--{name.replace('_', '-')} must be a fraction of the run in [0, 0.5], got {value}")


@dataclass(frozen=True)
class DynamicsRun:
    """What train-gnn trains, beside its loop: the data, the frozen transport, the model's flags and the loss."""

    data: Path
    transport: Path | None = None  # the frozen SlotTransport checkpoint or run directory (gnn, mlp)
    out: Path = Path("checkpoints/gnn")
    model: str = DynamicsConfig.model
    rounds: int = DynamicsConfig.rounds
    hidden: int = DynamicsConfig.hidden
    action_frame: bool | None = None  # None: on for SlotGNN over slots that carry frames (the push in each one's frame)
    gate: bool = DynamicsConfig.gate  # SlotGNN: each slot's update times a learned gate (appearance and frame apart)
    push_frame: bool = DynamicsConfig.push_frame  # SlotGNN: the push and the centre's move in the push's own axes
    substeps: int | None = None  # SlotGNN: each push applied as this many sub-pushes, a graph step each (None: SUBSTEPS)
    rollout_steps: int = 2  # train through k-step rollouts fed their own predictions (1: the paper's single step)
    image_weight: float = 1.0  # loss = slot MSE + w x image MSE of the decoded prediction
    image_batch: int = 4  # the image MSE decodes only this many windows (x rollout_steps images) of a batch; 0: all
    frame_weight: float = 10.0  # the slots' frames [p, s] weigh this much in the slot MSE (appearance: 1)
    shift: float = 0.0  # gnn, mlp: windows moved on the table in slot space by up to this (train/dynamics.translate)
    cache_dir: Path | None = None  # slot cache folder; None: $SLOTCTL_CACHE or ~/.cache/slotctl
    keypoints: int = 6  # kinet: K
    keypoint_fraction: float = 0.5  # kinet: the first fraction of the planned steps trains the keypoints
    init: Path | None = None  # start from this trained dynamics checkpoint's weights (same model), new optimiser state

    LOSS = ("rollout_steps", "image_weight", "frame_weight", "image_batch", "shift")  # DynamicsTask's loss settings
    LEGACY_LOSS = {"frame_weight": 1.0, "image_batch": 0, "shift": 0.0}  # what a run from before a loss flag had

    def loss_flags(self) -> dict:
        return {name: getattr(self, name) for name in self.LOSS}

    SUBSTEPS = 2  # SlotGNN's default sub-pushes a push (docs/experiments.md, "A push in two halves"); SlotMLP: 1

    def substeps_for(self) -> int:
        """--substeps as given, else SUBSTEPS for SlotGNN and 1 for SlotMLP (it has no per-step graph to repeat)."""
        return self.substeps if self.substeps is not None else self.SUBSTEPS if self.model == "gnn" else 1

    def action_frame_for(self, slot_frames: bool) -> bool:
        """--action-frame as given, else on for SlotGNN whenever the slots carry the centre it is taken from."""
        return self.action_frame if self.action_frame is not None else self.model == "gnn" and slot_frames

    def validate(self) -> None:
        from slotctl.models.config import BASELINES, MODEL_NAMES

        if self.model not in MODEL_NAMES:
            raise ValueError(f"--model must be gnn or mlp (SlotGNN, SlotMLP), or forwgnn or kinet (Table II's "
                             f"baselines), got {self.model!r}")
        if self.model in BASELINES and self.transport is not None:
            raise ValueError(f"--transport is for --model gnn and mlp; {self.model} learns its own perception from "
                             "the frames")
        if self.model not in BASELINES and self.transport is None:
            raise ValueError(f"--model {self.model} predicts the slots of a SlotTransport: pass --transport")
        if not 0 < self.keypoint_fraction < 1:
            raise ValueError(f"--keypoint-fraction must be in (0, 1), got {self.keypoint_fraction}")
        if self.rollout_steps < 1:
            raise ValueError(f"--rollout-steps must be at least 1, got {self.rollout_steps}")
        if self.image_weight < 0:
            raise ValueError(f"--image-weight must be >= 0, got {self.image_weight}")
        if self.frame_weight < 0:
            raise ValueError(f"--frame-weight must be >= 0, got {self.frame_weight}")
        if not 0 <= self.shift <= 1 or (self.shift and self.model in BASELINES):
            raise ValueError(f"--shift must be in [0, 1] (of the image's half-width) and is for gnn and mlp, got "
                             f"{self.shift} with --model {self.model}")
        if self.image_batch < 0:
            raise ValueError(f"--image-batch must be >= 0 (0: every window), got {self.image_batch}")
