"""The slotctl command line: parse, call one function per command, print. No logic lives here."""

from __future__ import annotations

import sys
from dataclasses import fields, replace
from pathlib import Path
from typing import Optional

import typer

from slotctl import __version__
from slotctl.console import EXIT_USAGE, EpisodeProgress, TrainProgress, emit_json, err, fail, guarded
from slotctl.eval.config import EvalConfig, RolloutConfig
from slotctl.plan.config import PlanConfig, TrialConfig
from slotctl.recorded import ImportConfig
from slotctl.sim.config import CollectConfig
from slotctl.train.config import DYNAMICS_LOOP, TRANSPORT_LOOP, DynamicsRun, LoopConfig, TransportRun, inherited_help

# click's UsageError, wherever this typer keeps its click (some releases vendor it).
UsageError = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")

app = typer.Typer(add_completion=False, no_args_is_help=True, rich_markup_mode="rich", pretty_exceptions_enable=False,
                  help="Unsupervised object slots, slot dynamics and push planning from RGB (SlotTransport/SlotGNN).")


def _version(value: bool):
    if value:
        print(f"slotctl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_version, is_eager=True,
                                       help="Print the version and exit.")):
    pass


def from_flags(base, flags: dict):
    """A library config from a command's flags: `base` (a dataclass, or an instance whose values are the command's
    defaults) with every field that a flag of the same name sets."""
    given = {k: v for k, v in flags.items() if k in {f.name for f in fields(base)}}
    return base(**given) if isinstance(base, type) else replace(base, **given)


def _shard(text: str) -> tuple[int, int]:
    try:
        i, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ValueError(f"--shard must look like I/N (for example 0/4), got {text!r}")
    return i, n


def _objects(text: str) -> tuple[int, int]:
    """--objects N or A-B: the fewest and most objects an episode holds."""
    try:
        lo, _, hi = text.partition("-")
        lo, hi = int(lo), int(hi or lo)
    except ValueError:
        raise ValueError(f"--objects must be a count N or a range A-B (for example 2-5), got {text!r}")
    if lo > hi:
        raise ValueError(f"--objects range {text!r} runs backwards: write the fewer first (for example 2-5)")
    return lo, hi


def _slot_count(text: str | None) -> int | str | None:
    """--slots K, auto or gate."""
    if text is None or text in ("auto", "gate"):
        return text
    try:
        return int(text)
    except ValueError:
        raise ValueError(f"--slots must be a count K, auto or gate, got {text!r}")


# Help groups, in the order `--help` shows them: what a user needs first, tuning knobs and ablations last.
DATA, BUDGET, MODEL, SCHEDULE, LOSS, ABLATIONS, TUNING, HARDWARE = (
    "Data and output", "Budget", "Model", "Schedule", "Loss", "Ablations (the paper's and ours)", "Tuning",
    "Hardware")
SCENE, IMAGES, SIM, PLANNER, PLANNER_TUNING = (
    "Scene", "Images and output", "Simulation trials (with --sim)", "Planner", "Planner tuning")


def opt(default, *names, group: str, help: str, **kw):
    """A typer option in its help group; the help is plain text (brackets are not rich markup)."""
    from rich.markup import escape

    return typer.Option(default, *names, help=escape(help), rich_help_panel=group, **kw)


def arg(default, help: str):
    from rich.markup import escape

    return typer.Argument(default, help=escape(help))


# Flags shared by several commands (the same meaning everywhere).
_STEPS = opt(LoopConfig.steps, group=BUDGET, help="Training steps (a time limit may stop it first).")
_TIME_LIMIT = opt(None, "--time-limit", group=BUDGET, help="Stop after this many minutes, checkpoint, exit 0.")
_CKPT_EVERY = opt(LoopConfig.ckpt_every, group=BUDGET, help="Checkpoint every N steps.")
_LR = opt(LoopConfig.lr, group=SCHEDULE, help="Peak learning rate (Adam).")
_WARMUP = opt(LoopConfig.warmup, group=SCHEDULE, help="Linear learning-rate warm-up over this first fraction of the "
              "run (of --steps, or of --time-limit's minutes).")
_DECAY = opt(LoopConfig.decay, group=SCHEDULE, help="Learning rate flat after warm-up, then a cosine to 0 over this "
             "last fraction of --steps (or of --time-limit, whichever ends the run first).")
_SEED = opt(LoopConfig.seed, group=SCHEDULE, help="Seed for initialisation and batches.")
_DEVICE = opt(LoopConfig.device, group=HARDWARE, help="auto (cuda where torch sees a GPU, else cpu), cpu or cuda.")
_PRECISION = opt(LoopConfig.precision, group=HARDWARE, help="auto (bf16 where the hardware runs it fast: "
                 "AVX512-BF16/AMX CPUs, bf16 GPUs; fp32 elsewhere), bf16 or fp32.")
_RESUME = opt(False, group=DATA, help="Continue the run in --out from its latest checkpoint.")
_JSON = opt(False, "--json", group=DATA, help="Print one JSON summary on stdout.")
_INIT = opt(None, "--init", metavar="<ckpt>", group=DATA, help="Start from this trained checkpoint's weights (the "
            "same model; a fine-tune, e.g. on imported recordings), with a fresh optimiser; recorded in the run.")
_OUT_RUN = "Run directory."


def _trained(result: dict, out: Path, what: str, unit: str, json_out: bool) -> None:
    """The closing line of a training command (rank 0 only) and its --json summary."""
    if result.get("rank", 0) != 0:
        return
    if result["new_steps"] == 0:
        err.print(f"nothing to train: {out} is already at step {result['steps']} -> {result['checkpoint']}")
    else:
        rate = f"{result['img_per_s']} {unit}" if result["img_per_s"] else f"{unit}: too few steps to time"
        err.print(f"[green]trained[/] {what}to step {result['steps']} in {result['seconds']:.0f} s "
                  f"({rate}), loss {result['final_loss']} -> {result['checkpoint']}")
    if json_out:
        emit_json(result)


@app.command()
def collect(
    out: Path = opt(Path("datasets/default.h5"), "--out", group=DATA, help="Dataset file to write (.h5)."),
    episodes: int = opt(CollectConfig.episodes, group=DATA, help="Episodes to collect (the paper: ~750)."),
    steps: int = opt(CollectConfig.steps, group=DATA, help="Pushes per episode."),
    seed: int = opt(CollectConfig.seed, group=DATA, help="Run seed; episode i uses a seed derived from (seed, i)."),
    workers: int = opt(CollectConfig.workers, group=DATA, help="Parallel simulator processes."),
    shard: str = opt("0/1", group=DATA, help="Write shard I of N (episodes i with i % N == I)."),
    resume: bool = opt(CollectConfig.resume, group=DATA, help="Continue an interrupted or smaller dataset at --out."),
    overwrite: bool = opt(CollectConfig.overwrite, group=DATA, help="Replace an existing dataset at --out."),
    json_out: bool = _JSON,
    objects: str = opt(str(CollectConfig.objects), group=SCENE, help="Objects on the table (1 to 6), or a range A-B: "
                       "each episode then draws how many, and which, from its seed (the rest wait off camera)."),
    object_set: str = opt(CollectConfig.object_set, group=SCENE,
                          help="primitives (coloured boxes/cylinders) or household."),
    camera: str = opt(CollectConfig.camera, group=SCENE, help="angled (oblique, the paper's dynamics view) or top."),
    size: int = opt(CollectConfig.size, group=SCENE, help="Image side in pixels (32 to 256)."),
    directed: float = opt(CollectConfig.directed, group=SCENE, help="Share of pushes aimed through an object's centre."),
    retract: bool = opt(CollectConfig.retract, group=SCENE, help="Return the arm to its rest pose (out of view) "
                        "after each push, so frames show the objects unoccluded and no robot."),
    depth: bool = opt(CollectConfig.depth, group=SCENE, help="Record each frame's depth too (millimetres along "
                      "the camera's axis, as an RGB-D camera gives it): train-transport --depth-target learns from it."),
):
    """Collect robosuite pushing episodes (I_t, a_t, I_t+1) into an HDF5 dataset."""
    flags = dict(locals())
    with guarded(resumable=True):
        from slotctl.sim.collect import collect as run

        progress = EpisodeProgress("collect")
        try:
            fewest, most = _objects(objects)
            result = run(from_flags(CollectConfig, {**flags, "shard": _shard(shard), "objects": most,
                                                    "min_objects": fewest if fewest < most else None}), progress)
        finally:
            progress.stop()
        err.print(f"[green]collected[/] {result['episodes']} episodes ({result['new_episodes']} new, "
                  f"{result['pushes_per_s']} pushes/s) -> {result['path']}")
        if json_out:
            emit_json(result)


@app.command("import")
def import_(
    src: Path = arg(..., help="Folder of recorded episodes: SRC/<episode>/frame_0000.png ... (or episode.mp4) beside "
                    "SRC/<episode>/actions.csv (header u0,v0,u1,v1)."),
    out: Path = opt(..., "--out", group=DATA, help="Dataset file to write (.h5)."),
    size: Optional[int] = opt(ImportConfig.size, group=DATA, help="Resize frames to SIZE x SIZE (area "
                              "interpolation); needed when they are not square."),
    objects: Optional[int] = opt(ImportConfig.objects, group=DATA, help="Objects in the recorded scene "
                                 "(train-transport's default K is this + 2); leave it out where it varies or is not "
                                 "known: train-transport then defaults to --slots auto."),
    seed: int = opt(ImportConfig.seed, group=DATA, help="Seed of the train/valid split, as collect's."),
    overwrite: bool = opt(ImportConfig.overwrite, group=DATA, help="Replace an existing file at --out."),
    json_out: bool = _JSON,
):
    """Import recorded episodes (a real robot's) into an episode file without ground truth, for training and plan."""
    flags = dict(locals())
    with guarded():
        from slotctl.recorded import import_episodes

        progress = EpisodeProgress("import", unit="episodes")

        def tick(done: int, total: int, pushes: int) -> None:
            if done == 0:
                progress.start(total=total, completed=0, steps=0)
            else:
                progress.advance(done, pushes)

        try:
            result = import_episodes(from_flags(ImportConfig, flags), tick)
        finally:
            progress.stop()
        for note in result["notes"]:
            err.print(f"note: {note}")
        err.print(f"[green]imported[/] {result['episodes']} episodes ({result['pushes']} pushes, "
                  f"{result['image_size']}px, no ground truth) -> {result['path']}")
        if json_out:
            emit_json(result)


_EVAL_DATA = opt(TransportRun.eval_data, "--eval-data", group=BUDGET, help="The held-out checks on this dataset "
                 "(unseen seeds) with each entity's IoU: a learning curve.")
_ROBOT_CUE = opt(TransportRun.robot_cue, "--robot-cue", group=MODEL, help=inherited_help(
    "robot_cue", "A slot for the robot from its own silhouette, which the robot knows from its joints and the "
    "camera (robot_mask in the episodes; no object labels): auto, target where the episodes have it, else off; "
    "off; target, the slot nearest the silhouette learns it in training (after --cue-delay) and the model then "
    "needs RGB alone; gate, slot 0 may take only the silhouette's pixels, so every image it encodes needs one (no "
    "train-gnn, no goal images)"))
_EVAL_EVERY = opt(TRANSPORT_LOOP.eval_every, group=BUDGET, help="Held-out MSE and mIoU every N steps (0: never).")
_SLOTS = opt(TransportRun.slots, group=MODEL, help="Slots K (default: objects + 2, for table and robot; a resumed or "
             "--init run's own; auto where the data's count is not known); auto: --max-slots slots trained, and in "
             "each frame those in use whose removal would change the reconstruction; gate: a learned keep gate "
             "decides (AdaSlot; it counts right less often).")
_MAX_SLOTS = opt(TransportRun.max_slots, group=MODEL, help="With --slots auto or gate: the most slots a frame may use "
                 "(default: the most objects an episode holds + 2; + 3 with gate).")
_CUE_DELAY = opt(TransportRun.cue_delay, group=SCHEDULE, help=inherited_help(
    "cue_delay", "With the robot cue as a target: fraction of the run the slots bind without it, then as much to fade "
    "it in"))
_CUE_WARMUP = opt(TRANSPORT_LOOP.warmup, show_default=False, group=SCHEDULE, help="Linear learning-rate warm-up "
                  "over this first fraction of the run (default 0.02; 0.005 with the robot cue as a target, as it "
                  "was measured).")
_DEPTH_TARGET = opt(TransportRun.depth_target, "--depth-target/--no-depth-target", group=MODEL, help=inherited_help(
    "depth_target", "f_rec draws each slot's depth beside its colour and training reconstructs both (depth in the "
    "episodes: collect --depth, or an RGB-D camera's depth_NNNN.png); the model still encodes RGB alone"))
_DEPTH_INPUT = opt(TransportRun.depth_input, "--depth-input/--no-depth-input", group=MODEL, help=inherited_help(
    "depth_input", "f_enc sees each frame's depth as a fourth channel (RGB-D in; depth in the episodes as for "
    "--depth-target); every encode then needs depth, so train-gnn and plan refuse such a model"))

# a new initialisation: when the slots are stuck (--restarts), or one of several tried (--candidates)
_RESTARTS = opt(TRANSPORT_LOOP.restarts, group=TUNING, help="Fresh initialisations allowed when the slot masks are "
                "stuck (under 8% of the colour variance) at --restart-check (0: never; --init: 0).")
_RESTART_CHECK = opt(TRANSPORT_LOOP.restart_check, group=TUNING, help="Fraction of the run after an initialisation "
                     "at which the stuck check runs ...")
_RESTART_AFTER = opt(TRANSPORT_LOOP.restart_after, group=TUNING, help="... but never before this many steps after "
                     "it (slots leave their early state after ~1,000-1,500 steps).")
_CANDIDATES = opt(TRANSPORT_LOOP.candidates, group=TUNING, help="Fresh initialisations, each trained to that check; "
                  "the one with the lowest held-out reconstruction error goes on (--init: 1).")


@app.command("train-transport")
def train_transport(
    data: Path = arg(..., help="Dataset (.h5 file or folder of shards)."),
    out: Path = opt(TransportRun.out, "--out", group=DATA, help=_OUT_RUN),
    resume: bool = _RESUME,
    init: Optional[Path] = _INIT,
    json_out: bool = _JSON,
    steps: int = _STEPS,
    time_limit: Optional[float] = _TIME_LIMIT,
    eval_every: int = _EVAL_EVERY,
    ckpt_every: int = _CKPT_EVERY,
    eval_data: Optional[Path] = _EVAL_DATA,
    slots: Optional[str] = _SLOTS,
    max_slots: Optional[int] = _MAX_SLOTS,
    recipe: str = opt(TransportRun.recipe, group=MODEL, help="slotctl (today's defaults) or locatello2020: the "
                      "original Slot Attention autoencoder, the paper's Table I baseline (sampled initial slots, "
                      "position in the keys, no slot frames, no bi-level iterations, no transport)."),
    robot_cue: Optional[str] = _ROBOT_CUE,
    depth_target: Optional[bool] = _DEPTH_TARGET,
    depth_input: Optional[bool] = _DEPTH_INPUT,
    batch: int = opt(TRANSPORT_LOOP.batch, group=SCHEDULE, help="Pairs per step (each pair is two images)."),
    lr: float = _LR,
    warmup: Optional[float] = _CUE_WARMUP,
    decay: float = _DECAY,
    seed: int = _SEED,
    transport_warmup: Optional[float] = opt(TransportRun.transport_warmup, group=SCHEDULE, help=inherited_help(
        "transport_warmup", "Fraction of the run trained without the transport (plain slot attention), then as much "
        "to fade it in")),
    key_fade: Optional[float] = opt(TransportRun.key_fade, group=SCHEDULE, help=inherited_help(
        "key_fade", "Fraction of the run whose slot-attention keys see the position (it breaks the slots' "
        "symmetry), then as much to fade it out; 0: never")),
    cue_delay: Optional[float] = _CUE_DELAY,
    flip: Optional[bool] = opt(TransportRun.flip, "--flip/--no-flip", show_default=False, group=SCHEDULE,
                               help=inherited_help("flip", "Mirror a random half of the pairs left-right, both "
                                                   "images alike: twice the scenes from few episodes")),
    no_transport: bool = opt(not TransportRun.transport, "--no-transport", group=ABLATIONS,
                             help="Plain Slot Attention (the paper's baseline: no transport)."),
    key_position: bool = opt(TransportRun.key_position, "--key-position", group=ABLATIONS, help="Slot attention's "
                             "keys see the position embedding too (the usual recipe; slots then bind by place)."),
    dec_upsamples: Optional[int] = opt(TransportRun.dec_upsamples, group=ABLATIONS, help=inherited_help(
        "dec_upsamples", "2x upsampling stages in f_dec, 0-3: its broadcast grid is the image size / 2^N")),
    slot_frames: Optional[bool] = opt(TransportRun.slot_frames, "--slot-frames/--no-slot-frames", group=ABLATIONS,
                                      help=inherited_help("slot_frames", "Each slot carries its position and spread "
                                                          "and f_dec draws it in that frame")),
    bilevel: Optional[bool] = opt(TransportRun.bilevel, "--bilevel/--no-bilevel", group=ABLATIONS, help=inherited_help(
        "bilevel", "Train only slot attention's last iteration, whose gradient goes straight to the learned slot "
        "init (BO-QSA)")),
    restarts: int = _RESTARTS,
    restart_check: float = _RESTART_CHECK,
    restart_after: int = _RESTART_AFTER,
    candidates: int = _CANDIDATES,
    workers: int = opt(TRANSPORT_LOOP.workers, group=TUNING, help="DataLoader worker processes (0 reads in the "
                       "training process)."),
    compile: bool = opt(TRANSPORT_LOOP.compile, "--compile/--no-compile", group=TUNING, help="torch.compile the "
                        "training forward: 4-8 % more steps a minute after 20-50 s of compiling."),
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Train SlotTransport (or, with --no-transport, plain Slot Attention) on a dataset, no labels used.

    Schedules are fractions of the run, so a run has the same shape on any CPU: with --steps, of the steps; with
    --time-limit, of the steps the measured rate fits into the minutes (timed from step 5 to 15, then fixed and
    stored, so --resume keeps them). The learning-rate warm-up and decay follow the clock."""
    flags = {**locals(), "transport": not no_transport}
    with guarded(resumable=True):
        from slotctl.train.run import train_transport as run

        flags["slots"] = _slot_count(slots)
        result = run(from_flags(TransportRun, flags), from_flags(TRANSPORT_LOOP, flags),
                     TrainProgress("train-transport"))
        _trained(result, out, "", "img/s", json_out)


@app.command("train-gnn")
def train_gnn(
    data: Path = arg(..., help="Dataset (.h5 file or folder of shards)."),
    transport: Optional[Path] = opt(None, "--transport", show_default=False, group=DATA, help="Trained "
                                    "SlotTransport checkpoint or run directory (frozen): what gnn and mlp predict "
                                    "the slots of (forwgnn and kinet take none)."),
    out: Path = opt(DynamicsRun.out, "--out", group=DATA, help=_OUT_RUN),
    resume: bool = _RESUME,
    init: Optional[Path] = _INIT,
    cache_dir: Optional[Path] = opt(DynamicsRun.cache_dir, "--cache-dir", group=DATA, help="Slot cache folder "
                                    "(default $SLOTCTL_CACHE or ~/.cache/slotctl)."),
    json_out: bool = _JSON,
    steps: int = _STEPS,
    time_limit: Optional[float] = _TIME_LIMIT,
    eval_every: int = opt(DYNAMICS_LOOP.eval_every, group=BUDGET, help="Held-out single-step MSE every N steps (0: "
                          "never)."),
    ckpt_every: int = _CKPT_EVERY,
    model: str = opt(DynamicsRun.model, group=MODEL, help="gnn (SlotGNN), mlp (SlotMLP ablation), or Table II's "
                     "baselines: forwgnn (ForwGNN: nodes from each object's ground-truth mask and pose, needed in the "
                     "dataset for training and at every evaluated frame), kinet (KINet: unsupervised keypoints, then "
                     "their dynamics)."),
    rounds: int = opt(DynamicsRun.rounds, group=MODEL, help="Message-passing rounds (gnn)."),
    hidden: int = opt(DynamicsRun.hidden, group=MODEL, help="Width of f_edge/f_node (and of SlotMLP, x4)."),
    action_frame: Optional[bool] = opt(DynamicsRun.action_frame, "--action-frame/--no-action-frame",
                                       show_default=False, group=MODEL, help="SlotGNN: each node also gets the push "
                                       "relative to its slot's centre, so it sees whether the push passes through "
                                       "its object (default: on for SlotGNN over slots that carry frames)."),
    gate: bool = opt(DynamicsRun.gate, "--gate/--no-gate", group=MODEL, help="SlotGNN: each slot's update times a "
                     "learned gate in (0, 1), one for its appearance and one for its frame, so a slot the push does "
                     "not reach can stay itself."),
    push_frame: bool = opt(DynamicsRun.push_frame, "--push-frame/--no-push-frame", group=MODEL, help="SlotGNN: "
                           "the push relative to each slot's centre is given along and across the push, and the "
                           "centre's predicted move is made in those axes, so a push learned in one direction "
                           "holds in every other."),
    substeps: Optional[int] = opt(DynamicsRun.substeps, group=MODEL, show_default=False, help="SlotGNN: apply each "
                                  "push as this many equal sub-pushes along its path, one graph step each (a local "
                                  f"rule, integrated; default {DynamicsRun.SUBSTEPS} for SlotGNN, 1 for SlotMLP)."),
    keypoints: int = opt(DynamicsRun.keypoints, group=MODEL, help="kinet: keypoints K."),
    batch: int = opt(DYNAMICS_LOOP.batch, group=SCHEDULE, help="Windows per step."),
    lr: float = _LR,
    warmup: float = _WARMUP,
    decay: float = _DECAY,
    seed: int = _SEED,
    keypoint_fraction: float = opt(DynamicsRun.keypoint_fraction, "--keypoint-fraction", group=SCHEDULE,
                                   help="kinet: this first fraction of the run's planned steps trains the keypoint "
                                   "detector and renderer; the rest, with them fixed, the graph network."),
    rollout_steps: int = opt(DynamicsRun.rollout_steps, "--rollout-steps", group=LOSS, help="Train through k-step "
                             "rollouts fed their own predictions (1: the paper's single step)."),
    image_weight: float = opt(DynamicsRun.image_weight, "--image-weight", group=LOSS, help="Weight of the image MSE "
                              "beside the slot MSE."),
    frame_weight: float = opt(DynamicsRun.frame_weight, "--frame-weight", group=LOSS, help="Weight of the slots' "
                              "frames (position and spread) in the slot MSE, beside 1 for the rest."),
    image_batch: int = opt(DynamicsRun.image_batch, "--image-batch", group=LOSS, help="Decode only this many "
                           "windows of each batch (each one --rollout-steps images) for the image MSE: the decoder is "
                           "most of a step; 0: all of them."),
    shift: float = opt(DynamicsRun.shift, "--shift", group=LOSS, help="gnn, mlp: move the scene of each window "
                       "past --image-batch on the table, in slot space, by up to this much of the image's half-width "
                       "(the slots' centres and the push alike), so the model learns pushing anywhere; 0: never."),
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Train SlotGNN (or SlotMLP) on slots of a frozen SlotTransport: predict z_t+1 from z_t and the push a_t.
    With --model forwgnn or kinet, Table II's baselines, trained from the frames alone (no --transport)."""
    flags = dict(locals())
    with guarded(resumable=True):
        from slotctl.train.run import train_gnn as run

        result = run(from_flags(DynamicsRun, flags), from_flags(DYNAMICS_LOOP, flags),
                     TrainProgress("train-gnn", unit="samples/s"))
        _trained(result, out, f"{model} ", "samples/s", json_out)


@app.command()
def evaluate(
    ckpt: Path = arg(..., help="Checkpoint file or run directory (transport or dynamics)."),
    data: Path = arg(..., help="Dataset to evaluate on (ideally scenes from unseen seeds)."),
    split: str = opt(EvalConfig.split, group=DATA, help="train, valid or all."),
    compare: Optional[list[Path]] = opt(None, "--compare", metavar="<ckpt>", group=DATA, help="Another dynamics "
                                        "checkpoint for the same table and plot; repeat the flag for more (--compare "
                                        "A --compare B)."),
    horizon: int = opt(EvalConfig.horizon, group=DATA, help="Rollout horizon H for dynamics (capped by episode "
                       "length)."),
    out: Optional[Path] = opt(EvalConfig.out, "--out", group=DATA, help="Where to write the picture (default: next "
                              "to CKPT)."),
    json_out: bool = _JSON,
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Evaluate a checkpoint: slots (MSE, LPIPS, mIoU, consistent mIoU) or dynamics (1-step and rollout errors)."""
    flags = {**locals(), "compare": tuple(compare or ())}
    with guarded():
        from slotctl.eval import evaluate as run
        from slotctl.tables import print_dynamics_eval, print_eval

        result = run(ckpt, data, from_flags(EvalConfig, flags))
        print_dynamics_eval(result) if result["kind"] == "dynamics" else print_eval(result)
        if json_out:
            emit_json(result)


@app.command()
def rollout(
    ckpt: Path = arg(..., help="Dynamics checkpoint file or run directory."),
    data: Optional[Path] = opt(RolloutConfig.data, "--data", group=DATA, help="Dataset to take the first frame and "
                               "pushes from."),
    episode: int = opt(RolloutConfig.episode, group=DATA, help="Episode index in --data."),
    image: Optional[Path] = opt(RolloutConfig.image, "--image", group=DATA, help="First frame I_0 (PNG) instead of "
                                "--data."),
    actions: Optional[Path] = opt(RolloutConfig.actions, "--actions", group=DATA, help="JSON list of pushes [u0, "
                                  "v0, u1, v1] in [0, 1]."),
    horizon: Optional[int] = opt(RolloutConfig.horizon, group=DATA, help="Use only the first N pushes."),
    out: Path = opt(RolloutConfig.out, "--out", group=DATA, help="Folder for frames, strip, GIF, rollout.json."),
    json_out: bool = _JSON,
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Predict future frames from one image and a push sequence by rolling the dynamics forward."""
    flags = dict(locals())
    with guarded():
        from slotctl.rollout import rollout as run

        result = run(ckpt, from_flags(RolloutConfig, flags))
        mse = f", mean MSE {sum(result['mse']) / len(result['mse']):.5f}" if result.get("mse") else ""
        err.print(f"[green]rolled out[/] {result['horizon']} pushes{mse} -> {result['strip']}, {result['gif']}")
        if json_out:
            emit_json(result)


# The planner's flags, shared by plan and serve.
_HORIZON = opt(PlanConfig.horizon, group=PLANNER, help="Pushes per planned sequence (1 to 3 is sensible).")
_SAMPLES = opt(PlanConfig.samples, group=PLANNER, help="Sampled sequences per optimiser iteration.")
_ITERS = opt(PlanConfig.iters, group=PLANNER, help="Optimiser iterations per replanning step.")
_OPTIMIZER = opt(PlanConfig.optimizer, group=PLANNER, help="cem, icem or mppi (sampling), or grad (the pushes "
                 "moved down the cost's gradient through the model from several starts).")
_COST = opt(PlanConfig.cost, group=PLANNER, help="frames: the distance of the object slots' centres to the goal's "
            "(slots without frames: slots); slots: L_slot over every slot but the arm's (the paper's).")
_PROPOSALS = opt(PlanConfig.proposals, group=PLANNER_TUNING, help="Share of the first iteration's samples whose first "
                 "push is aimed at an object slot, from behind it toward its goal position (0: none).")
_MAX_LENGTH = opt(PlanConfig.max_length, "--max-length", group=PLANNER_TUNING, help="Longest push (normalised): the "
                  "collection's pushes reach 0.33, and a model is not to be trusted beyond what it saw.")
_REACH = opt(PlanConfig.reach, "--reach/--no-reach", group=PLANNER_TUNING, help="Let pushes start beyond the "
             "workspace where the robot reaches (16 cm toward it, 6 cm to each side), to push back an object that "
             "went past its edge; the pushes still end inside it.")
_AVOID_FUTILE = opt(PlanConfig.avoid_futile, "--avoid-futile/--repeat-futile", group=PLANNER_TUNING, help="In a loop "
                    "of pushes (plan --sim, serve, slotctl.Planner), leave out a push after which nothing but the arm "
                    "moved until something moves, so a push the model wrongly trusts is not made again and again.")
_ARM_SLOT = opt(PlanConfig.arm_slot, "--arm-slot", group=PLANNER_TUNING, help="Slot left out of the cost: auto (the "
                "one a push moves most: the robot's, which no goal image can place), none, or a slot index.")


@app.command()
def plan(
    ckpt: Path = arg(..., help="Dynamics checkpoint file or run directory."),
    image: Optional[Path] = opt(None, "--image", group=IMAGES, help="Current camera image (PNG): plan the next push."),
    goal: Optional[Path] = opt(None, "--goal", group=IMAGES, help="Goal image (PNG) of the arrangement to reach."),
    out: Optional[Path] = opt(None, "--out", group=IMAGES, help="Folder for pictures (plan strip, per-trial strips)."),
    json_out: bool = opt(False, "--json", group=IMAGES, help="Print one JSON object on stdout."),
    sim: bool = opt(False, "--sim", group=SIM, help="Closed loop in simulation on seeded scenes instead of images."),
    trials: int = opt(TrialConfig.trials, group=SIM, help="Number of trials (scenes)."),
    max_steps: int = opt(TrialConfig.max_steps, "--max-steps", group=SIM, help="Most pushes per trial."),
    goal_pushes: str = opt(str(TrialConfig.goal_pushes), "--goal-pushes", metavar="N|all", group=SIM, help="Object-"
                           "directed pushes that make the goal; all: one aimed at each object, every object moved."),
    success_cm: float = opt(TrialConfig.success_cm, "--success-cm", group=SIM, help="Success when the mean object "
                            "error is below this."),
    seed: int = opt(TrialConfig.seed, group=SIM, help="Trial seeds derive from this (keep it away from training "
                    "seeds)."),
    compare: Optional[list[Path]] = opt(None, "--compare", metavar="<ckpt>", group=SIM, help="Another dynamics "
                                        "checkpoint on the same trials; repeat the flag for more."),
    no_random: bool = opt(not TrialConfig.random_baseline, "--no-random", group=SIM, help="Skip the random-push "
                          "baseline."),
    oracle: bool = opt(TrialConfig.oracle, "--oracle", group=SIM, help="Also plan with the simulator as the model "
                       "(each candidate executed from the current state): the task's ceiling."),
    oracle_samples: int = opt(TrialConfig.oracle_samples, "--oracle-samples", group=SIM, help="Sequences per "
                              "iteration for --oracle (each one simulated, about 0.1 s a push)."),
    disturb: int = opt(TrialConfig.disturb, "--disturb", metavar="K", group=SIM, help="K times a trial, after a push "
                       "in the budget's first half, an object is slid 5-10 cm by something not the robot; success "
                       "counts after the last."),
    stop_when_stuck: bool = opt(TrialConfig.stop_when_stuck, "--stop-when-stuck", group=SIM, help="End a trial "
                                "once no push is predicted to bring the goal nearer (a failure); by default the best "
                                "push is made anyway, which moves the arm off what it may hide."),
    min_start: float = opt(TrialConfig.min_start, "--min-start", group=SIM, help="Goals whose objects lie closer to "
                           "the start than this times --success-cm are drawn again."),
    horizon: int = _HORIZON,
    samples: int = _SAMPLES,
    iters: int = _ITERS,
    optimizer: str = _OPTIMIZER,
    cost: str = _COST,
    proposals: float = _PROPOSALS,
    max_length: float = _MAX_LENGTH,
    reach: bool = _REACH,
    avoid_futile: bool = _AVOID_FUTILE,
    arm_slot: str = _ARM_SLOT,
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Plan pushes toward a goal image by MPC in slot space: one step from images, or closed loop with --sim."""
    flags = {**locals(), "random_baseline": not no_random}
    with guarded():
        from slotctl.plan.run import plan as run
        from slotctl.tables import print_plan, print_sim

        progress = EpisodeProgress("plan --sim", unit="trials x methods") if sim else None
        try:
            planner = from_flags(PlanConfig, {k: v for k, v in flags.items() if k != "seed"})  # --seed: the trials'
            result = run(ckpt, planner, image=image, goal=goal, sim=sim, trials=from_flags(TrialConfig, flags),
                         compare=compare, out=out, device=device, precision_choice=precision, progress=progress,
                         warn=lambda m: err.print(f"[yellow]warning:[/] {m}"))
        finally:
            if progress is not None:
                progress.stop()
        print_sim(result) if sim else print_plan(result)
        if json_out:
            emit_json(result)


@app.command()
def serve(
    ckpt: Path = arg(..., help="Dynamics checkpoint file or run directory."),
    goal: Optional[Path] = opt(None, "--goal", group=IMAGES, help="Goal image (PNG) to start with; a request may set "
                               "another."),
    horizon: int = _HORIZON,
    samples: int = _SAMPLES,
    iters: int = _ITERS,
    optimizer: str = _OPTIMIZER,
    cost: str = _COST,
    proposals: float = _PROPOSALS,
    max_length: float = _MAX_LENGTH,
    reach: bool = _REACH,
    avoid_futile: bool = _AVOID_FUTILE,
    arm_slot: str = _ARM_SLOT,
    seed: int = opt(PlanConfig.seed, group=PLANNER_TUNING, help="The planner's seed (the first push after a goal or a "
                    "reset uses it, as plan --image does)."),
    device: str = _DEVICE,
    precision: str = _PRECISION,
):
    """Plan pushes for a robot stack in one process: one JSON request per line on stdin, one JSON answer per line on
    stdout.

    Requests: {"goal": "goal.png"} sets the goal; {"image": "now.png"} asks for the next push (both in one request
    allowed); goal_b64 / image_b64 carry the PNG's bytes in base64; {"reset": true} forgets the warm start; an "id" is
    echoed. Answers: to an image the push, with at least "action" (u0, v0, u1, v1, normalised), "action_px" and
    "replan_ms"; to a goal alone {"ok": true}; to a bad request {"error": "..."}, and the process keeps serving.
    The end of the input ends it (exit 0). The protocol in full: docs/cli.md."""
    options = from_flags(PlanConfig, locals()).to_dict()
    with guarded():
        from slotctl.plan.api import Planner
        from slotctl.plan.serve import serve as run

        planner = Planner.load(ckpt, device=device, precision=precision,
                               warn=lambda m: err.print(f"[yellow]warning:[/] {m}"), **options)
        if goal is not None:
            planner.set_goal(goal)
        err.print(f"serving {planner.checkpoint}: one JSON request per line on stdin (protocol: docs/cli.md)")
        run(planner)


@app.command()
def report(
    folder: Path = arg(Path("results/demo"), help="Results folder holding the stages' JSON outputs."),
    out: Optional[Path] = opt(None, "--out", group=DATA, help="Markdown report to write (default FOLDER/report.md)."),
    json_out: bool = _JSON,
):
    """Put a results folder's measured numbers beside the paper's: one table, and a Markdown report with pictures."""
    with guarded():
        from slotctl.report import gather, write_markdown
        from slotctl.tables import print_results

        g = gather(folder)
        path = write_markdown(g, out or folder / "report.md")
        print_results(g)
        err.print(f"report with pictures: {path}")
        if json_out:
            emit_json({"report": str(path), "rows": g["rows"], "times": g["times"], "total_s": g["total_s"]})


@app.command()
def info(
    path: Path = arg(..., help="A dataset (.h5 file or folder of shards), a checkpoint or a run directory."),
    check: bool = opt(False, "--check", group=DATA, help="Verify a dataset's integrity; exit 1 naming the first "
                      "problems."),
    json_out: bool = _JSON,
):
    """Summarise a dataset or a checkpoint; with --check, verify a dataset."""
    with guarded():
        from slotctl import episodes
        from slotctl.tables import print_checkpoint, print_dataset_summary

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
    """A .pt file or a run directory (it has a `latest` pointer): read by checkpoint.py, which loads torch."""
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
