"""The slotctl command line: parse, call one function per command, print. No logic lives here."""

from __future__ import annotations

import sys
from dataclasses import fields, replace
from pathlib import Path
from typing import Optional

import typer

from slotctl import __version__
from slotctl.console import EXIT_USAGE, EpisodeProgress, TrainProgress, emit_json, err, fail, guarded
from slotctl.models.config import TransportConfig
from slotctl.plan.config import PlanConfig, TrialConfig
from slotctl.recorded import ImportConfig
from slotctl.sim.config import CollectConfig
from slotctl.train.config import DYNAMICS_LOOP, SCHEDULES, TRANSPORT_LOOP, DynamicsRun, LoopConfig, TransportRun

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


# Flags shared by several commands (the same meaning everywhere).
_STEPS = typer.Option(LoopConfig.steps, help="Training steps (a time limit may stop it first).")
_TIME_LIMIT = typer.Option(None, "--time-limit", help="Stop after this many minutes, checkpoint, exit 0.")
_LR = typer.Option(LoopConfig.lr, help="Peak learning rate (Adam).")
_WARMUP = typer.Option(LoopConfig.warmup, help="Linear learning-rate warm-up over this first fraction of the run "
                                                "(of --steps, or of --time-limit's minutes).")
_DECAY = typer.Option(LoopConfig.decay, help="Learning rate flat after warm-up, then a cosine to 0 over this last "
                                             "fraction of --steps (or of --time-limit, whichever ends the run first).")
_SEED = typer.Option(LoopConfig.seed, help="Seed for initialisation and batches.")
_TRAIN_DEVICE = typer.Option(LoopConfig.device, help="auto, cpu or cuda.")
_PRECISION = typer.Option(LoopConfig.precision, help="auto (bf16 where the hardware runs it fast: AVX512-BF16/AMX CPUs, "
                                       "bf16 GPUs; fp32 elsewhere), bf16 or fp32.")
_RESUME = typer.Option(False, help="Continue the run in --out from its latest checkpoint.")
_CKPT_EVERY = typer.Option(LoopConfig.ckpt_every, help="Checkpoint every N steps.")
_JSON = typer.Option(False, "--json", help="Print one JSON summary on stdout.")
_INIT = typer.Option(None, "--init", metavar="<ckpt>", help="Start from this trained checkpoint's weights (the same "
                     "model; a fine-tune, e.g. on imported recordings), with a fresh optimiser; recorded in the run.")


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
    out: Path = typer.Option(Path("datasets/default.h5"), "--out", help="Dataset file to write (.h5)."),
    episodes: int = typer.Option(CollectConfig.episodes, help="Episodes to collect (the paper: ~750)."),
    steps: int = typer.Option(CollectConfig.steps, help="Pushes per episode."),
    objects: int = typer.Option(CollectConfig.objects, help="Objects on the table (1 to 6)."),
    object_set: str = typer.Option(
        CollectConfig.object_set, help="primitives (coloured boxes/cylinders) or household."),
    camera: str = typer.Option(CollectConfig.camera, help="angled (oblique, the paper's dynamics view) or top."),
    size: int = typer.Option(CollectConfig.size, help="Image side in pixels (32 to 256)."),
    seed: int = typer.Option(CollectConfig.seed, help="Run seed; episode i uses a seed derived from (seed, i)."),
    directed: float = typer.Option(CollectConfig.directed, help="Share of pushes aimed through an object's centre."),
    retract: bool = typer.Option(
        CollectConfig.retract, help="Return the arm to its rest pose (out of view) after each push, so frames show "
        "the objects unoccluded and no robot."),
    workers: int = typer.Option(CollectConfig.workers, help="Parallel simulator processes."),
    shard: str = typer.Option("0/1", help="Write shard I of N (episodes i with i % N == I)."),
    resume: bool = typer.Option(CollectConfig.resume, help="Continue an interrupted or smaller dataset at --out."),
    overwrite: bool = typer.Option(CollectConfig.overwrite, help="Replace an existing dataset at --out."),
    json_out: bool = _JSON,
):
    """Collect robosuite pushing episodes (I_t, a_t, I_t+1) into an HDF5 dataset."""
    flags = dict(locals())
    with guarded():
        from slotctl.sim.collect import collect as run

        progress = EpisodeProgress("collect")
        try:
            result = run(from_flags(CollectConfig, {**flags, "shard": _shard(shard)}), progress)
        finally:
            progress.stop()
        err.print(f"[green]collected[/] {result['episodes']} episodes ({result['new_episodes']} new, "
                  f"{result['pushes_per_s']} pushes/s) -> {result['path']}")
        if json_out:
            emit_json(result)


@app.command("import")
def import_(
    src: Path = typer.Argument(..., help="Folder of recorded episodes: SRC/<episode>/frame_0000.png ... (or "
                               "episode.mp4) beside SRC/<episode>/actions.csv (header u0,v0,u1,v1)."),
    out: Path = typer.Option(..., "--out", help="Dataset file to write (.h5)."),
    size: Optional[int] = typer.Option(ImportConfig.size, help="Resize frames to SIZE x SIZE (area interpolation); "
                                       "needed when they are not square."),
    objects: int = typer.Option(ImportConfig.objects, help="Objects in the recorded scene (train-transport's "
                                "default K is this + 2)."),
    seed: int = typer.Option(ImportConfig.seed, help="Seed of the train/valid split, as collect's."),
    overwrite: bool = typer.Option(ImportConfig.overwrite, help="Replace an existing file at --out."),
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


@app.command("train-transport")
def train_transport(
    data: Path = typer.Argument(..., help="Dataset (.h5 file or folder of shards)."),
    out: Path = typer.Option(TransportRun.out, "--out", help="Run directory."),
    slots: Optional[int] = typer.Option(
        TransportRun.slots, help="Slots K (default: objects + 2, for table and robot)."),
    steps: int = _STEPS,
    time_limit: Optional[float] = _TIME_LIMIT,
    batch: int = typer.Option(TRANSPORT_LOOP.batch, help="Pairs per step (each pair is two images)."),
    lr: float = _LR,
    warmup: float = _WARMUP,
    decay: float = _DECAY,
    seed: int = _SEED,
    device: str = _TRAIN_DEVICE,
    precision: str = _PRECISION,
    recipe: str = typer.Option(TransportRun.recipe, help="slotctl (today's defaults) or locatello2020: the original "
                               "Slot Attention autoencoder, the paper's Table I baseline (sampled initial slots, "
                               "position in the keys, no slot frames, no bi-level iterations, no transport)."),
    no_transport: bool = typer.Option(
        not TransportRun.transport, "--no-transport", help="Plain Slot Attention baseline."),
    key_position: bool = typer.Option(TransportRun.key_position, "--key-position", help="Slot attention's keys see the "
                                      "position embedding too (the usual recipe; slots then bind by place, not by "
                                      "look)."),
    dec_upsamples: Optional[int] = typer.Option(
        TransportRun.dec_upsamples, help="2x upsampling stages in f_dec, 0-3: its broadcast grid is the image size "
        f"/ 2^N (default {TransportConfig.dec_upsamples}; with --resume, the run's own)."),
    slot_frames: Optional[bool] = typer.Option(
        TransportRun.slot_frames, "--slot-frames/--no-slot-frames", help="Each slot carries its position and spread "
        "(from its attention) and f_dec draws it in that frame, so a shape is learned once wherever the object is "
        f"(default {'on' if TransportConfig.slot_frames else 'off'}; with --resume, the run's own)."),
    bilevel: Optional[bool] = typer.Option(
        TransportRun.bilevel, "--bilevel/--no-bilevel", help="Train only slot attention's last iteration, whose "
        "gradient goes straight to the learned slot init (BO-QSA; default "
        f"{'on' if TransportConfig.bilevel else 'off'}; with --resume, the run's own)."),
    transport_variant: Optional[str] = typer.Option(
        TransportRun.transport_variant, help="How the target is rebuilt from the transported maps: target-masks "
        "(sum_i M_T^i f_rec(Phi^i)), source-masks (sum_i M_S^i f_rec(Phi^i)) or refine (one f_rec over "
        f"sum_i M_T^i Phi^i) (default {TransportConfig.transport_variant}; with --resume or --init, the run's own)."),
    transport_warmup: Optional[float] = typer.Option(
        TransportRun.transport_warmup, help="Fraction of the run trained without the transport (plain slot "
        f"attention), then as much to fade it in (default {SCHEDULES['transport_warmup']}; with --init 0; with "
        "--resume, the run's own)."),
    key_fade: Optional[float] = typer.Option(
        TransportRun.key_fade, help="Fraction of the run whose slot-attention keys see the position (it breaks the "
        f"slots' symmetry), then as much to fade it out (default {SCHEDULES['key_fade']}; 0: never; with --init 0; "
        "with --resume, the run's own)."),
    resume: bool = _RESUME,
    init: Optional[Path] = _INIT,
    max_gap: Optional[int] = typer.Option(
        TransportRun.max_gap, help="Most frames between source and target (default: any)."),
    flip: Optional[bool] = typer.Option(
        TransportRun.flip, "--flip/--no-flip", show_default=False, help="Mirror a random half of the pairs "
        "left-right, both images alike: twice the scenes from few episodes (default off; with --init on; with "
        "--resume, the run's own)."),
    eval_every: int = typer.Option(TRANSPORT_LOOP.eval_every, help="Held-out MSE and mIoU every N steps (0: never)."),
    ckpt_every: int = _CKPT_EVERY,
    workers: int = typer.Option(
        TRANSPORT_LOOP.workers, help="DataLoader worker processes (0 reads in the training process)."),
    restarts: int = typer.Option(
        TRANSPORT_LOOP.restarts, help="Fresh initialisations (new seed) allowed when the slot masks are still stuck "
        "(explain under 8% of the images' colour variance) at --restart-check (0: never; with --init always 0)."),
    restart_check: float = typer.Option(
        TRANSPORT_LOOP.restart_check, help="Fraction of the run after an initialisation at which the stuck check "
        "runs ..."),
    restart_after: int = typer.Option(
        TRANSPORT_LOOP.restart_after, help="... but never before this many steps after it (slots leave their early "
        "state after ~1,000-1,500 steps)."),
    compile: bool = typer.Option(
        TRANSPORT_LOOP.compile, "--compile/--no-compile", help="torch.compile the training step's forward: 4-8 % "
        "more steps per minute on a 2-core CPU after 20-50 s of compiling (eager where it cannot compile)."),
    json_out: bool = _JSON,
):
    """Train SlotTransport (or, with --no-transport, plain Slot Attention) on a dataset, no labels used.

    Schedules are fractions of the run, so a run has the same shape on any CPU: with --steps, of the steps; with
    --time-limit, of the steps the measured rate fits into the minutes (timed from step 5 to 15, then fixed and
    stored, so --resume keeps them). The learning-rate warm-up and decay follow the clock."""
    flags = {**locals(), "transport": not no_transport}
    with guarded():
        from slotctl.train.run import train_transport as run

        result = run(from_flags(TransportRun, flags), from_flags(TRANSPORT_LOOP, flags),
                     TrainProgress("train-transport"))
        _trained(result, out, "", "img/s", json_out)


@app.command("train-gnn")
def train_gnn(
    data: Path = typer.Argument(..., help="Dataset (.h5 file or folder of shards)."),
    transport: Optional[Path] = typer.Option(
        None, "--transport", show_default=False, help="Trained SlotTransport checkpoint or run directory (frozen): "
        "what gnn and mlp predict the slots of (forwgnn and kinet take none)."),
    out: Path = typer.Option(DynamicsRun.out, "--out", help="Run directory."),
    model: str = typer.Option(DynamicsRun.model, help="gnn (SlotGNN), mlp (SlotMLP ablation), or Table II's "
                              "baselines: forwgnn (ForwGNN: nodes from each object's ground-truth mask and pose, "
                              "needed in the dataset for training and at every evaluated frame), kinet (KINet: "
                              "unsupervised keypoints, then their dynamics)."),
    rounds: int = typer.Option(DynamicsRun.rounds, help="Message-passing rounds (gnn)."),
    hidden: int = typer.Option(DynamicsRun.hidden, help="Width of f_edge/f_node (and of SlotMLP, x4)."),
    action_frame: Optional[bool] = typer.Option(
        DynamicsRun.action_frame, "--action-frame/--no-action-frame", show_default=False, help="SlotGNN: each node "
        "also gets the push relative to its slot's centre, so it sees whether the push passes through its object "
        "(default: on for SlotGNN over slots that carry frames)."),
    steps: int = _STEPS,
    time_limit: Optional[float] = _TIME_LIMIT,
    batch: int = typer.Option(DYNAMICS_LOOP.batch, help="Windows per step."),
    lr: float = _LR,
    warmup: float = _WARMUP,
    decay: float = _DECAY,
    seed: int = _SEED,
    device: str = _TRAIN_DEVICE,
    precision: str = _PRECISION,
    resume: bool = _RESUME,
    init: Optional[Path] = _INIT,
    rollout_steps: int = typer.Option(
        DynamicsRun.rollout_steps, "--rollout-steps", help="Train through k-step rollouts fed their own "
        "predictions (1: the paper's single step)."),
    image_weight: float = typer.Option(
        DynamicsRun.image_weight, "--image-weight", help="Weight of the image MSE beside the slot MSE."),
    frame_weight: float = typer.Option(DynamicsRun.frame_weight, "--frame-weight", help="Weight of the slots' "
                                       "frames (position and spread) in the slot MSE, beside 1 for the rest."),
    image_batch: int = typer.Option(
        DynamicsRun.image_batch, "--image-batch", help="Decode only this many windows of each batch (each one "
        "--rollout-steps images) for the image MSE: the decoder is most of a step; 0: all of them."),
    eval_every: int = typer.Option(DYNAMICS_LOOP.eval_every, help="Held-out single-step MSE every N steps (0: never)."),
    ckpt_every: int = _CKPT_EVERY,
    cache_dir: Optional[Path] = typer.Option(DynamicsRun.cache_dir, "--cache-dir", help="Slot cache folder (default "
                                             "$SLOTCTL_CACHE or ~/.cache/slotctl)."),
    keypoints: int = typer.Option(DynamicsRun.keypoints, help="kinet: keypoints K."),
    keypoint_fraction: float = typer.Option(
        DynamicsRun.keypoint_fraction, "--keypoint-fraction", help="kinet: this first fraction of the run's planned "
        "steps trains the keypoint detector and renderer; the rest, with them fixed, the graph network."),
    json_out: bool = _JSON,
):
    """Train SlotGNN (or SlotMLP) on slots of a frozen SlotTransport: predict z_t+1 from z_t and the push a_t.
    With --model forwgnn or kinet, Table II's baselines, trained from the frames alone (no --transport)."""
    flags = dict(locals())
    with guarded():
        from slotctl.train.run import train_gnn as run

        result = run(from_flags(DynamicsRun, flags), from_flags(DYNAMICS_LOOP, flags),
                     TrainProgress("train-gnn", unit="samples/s"))
        _trained(result, out, f"{model} ", "samples/s", json_out)


@app.command()
def evaluate(
    ckpt: Path = typer.Argument(..., help="Checkpoint file or run directory (transport or dynamics)."),
    data: Path = typer.Argument(..., help="Dataset to evaluate on (ideally scenes from unseen seeds)."),
    split: str = typer.Option("valid", help="train, valid or all."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
    compare: Optional[list[Path]] = typer.Option(
        None, "--compare", metavar="<ckpt>", help="Another dynamics checkpoint for the same table and plot; repeat "
        "the flag for more (--compare A --compare B)."),
    horizon: int = typer.Option(10, help="Rollout horizon H for dynamics (capped by episode length)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Where to write the picture (default: next to CKPT)."),
    precision: str = _PRECISION,
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
):
    """Evaluate a checkpoint: slots (MSE, LPIPS, mIoU, consistent mIoU) or dynamics (1-step and rollout errors)."""
    with guarded():
        from slotctl.eval import evaluate as run
        from slotctl.tables import print_dynamics_eval, print_eval

        result = run(ckpt, data, split=split, device=device, compare=compare, horizon=horizon, out=out,
                     precision_choice=precision)
        print_dynamics_eval(result) if result["kind"] == "dynamics" else print_eval(result)
        if json_out:
            emit_json(result)


@app.command()
def rollout(
    ckpt: Path = typer.Argument(..., help="Dynamics checkpoint file or run directory."),
    out: Path = typer.Option(Path("results/rollout"), "--out", help="Folder for frames, strip, GIF, rollout.json."),
    data: Optional[Path] = typer.Option(None, "--data", help="Dataset to take the first frame and pushes from."),
    episode: int = typer.Option(0, help="Episode index in --data."),
    image: Optional[Path] = typer.Option(None, "--image", help="First frame I_0 (PNG) instead of --data."),
    actions: Optional[Path] = typer.Option(None, "--actions", help="JSON list of pushes [u0, v0, u1, v1] in [0, 1]."),
    horizon: Optional[int] = typer.Option(None, help="Use only the first N pushes."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
    precision: str = _PRECISION,
    json_out: bool = _JSON,
):
    """Predict future frames from one image and a push sequence by rolling the dynamics forward."""
    with guarded():
        from slotctl.rollout import rollout as run

        result = run(ckpt, out, data=data, episode=episode, image=image, actions=actions, horizon=horizon,
                     device=device, precision_choice=precision)
        mse = f", mean MSE {sum(result['mse']) / len(result['mse']):.5f}" if result.get("mse") else ""
        err.print(f"[green]rolled out[/] {result['horizon']} pushes{mse} -> {result['strip']}, {result['gif']}")
        if json_out:
            emit_json(result)


@app.command()
def plan(
    ckpt: Path = typer.Argument(..., help="Dynamics checkpoint file or run directory."),
    image: Optional[Path] = typer.Option(None, "--image", help="Current camera image (PNG): plan the next push."),
    goal: Optional[Path] = typer.Option(None, "--goal", help="Goal image (PNG) of the arrangement to reach."),
    sim: bool = typer.Option(False, "--sim", help="Closed loop in simulation on seeded scenes instead of images."),
    trials: int = typer.Option(TrialConfig.trials, help="--sim: number of trials (scenes)."),
    max_steps: int = typer.Option(TrialConfig.max_steps, "--max-steps", help="--sim: most pushes per trial."),
    goal_pushes: int = typer.Option(
        TrialConfig.goal_pushes, "--goal-pushes", help="--sim: object-directed pushes that make the goal."),
    success_cm: float = typer.Option(
        TrialConfig.success_cm, "--success-cm", help="--sim: success when the mean object error is below this."),
    seed: int = typer.Option(
        TrialConfig.seed, help="--sim: trial seeds derive from this (keep it away from training seeds)."),
    compare: Optional[list[Path]] = typer.Option(
        None, "--compare", metavar="<ckpt>", help="--sim: another dynamics checkpoint on the same trials; repeat the "
        "flag for more."),
    no_random: bool = typer.Option(not TrialConfig.random_baseline, "--no-random", help="--sim: skip the random-push "
                                   "baseline."),
    oracle: bool = typer.Option(TrialConfig.oracle, "--oracle", help="--sim: also plan with the simulator as the "
                                "model (each candidate executed from the current state): the task's ceiling."),
    oracle_samples: int = typer.Option(
        TrialConfig.oracle_samples, "--oracle-samples", help="--sim --oracle: sequences per iteration for the oracle "
        "(each one simulated, about 0.1 s a push)."),
    min_start: float = typer.Option(
        TrialConfig.min_start, "--min-start", help="--sim: goals whose objects lie closer to the start than this "
        "times --success-cm are drawn again."),
    horizon: int = typer.Option(PlanConfig.horizon, help="Pushes per planned sequence (1 to 3 is sensible)."),
    samples: int = typer.Option(PlanConfig.samples, help="Sampled sequences per optimiser iteration."),
    iters: int = typer.Option(PlanConfig.iters, help="Optimiser iterations per replanning step."),
    optimizer: str = typer.Option(PlanConfig.optimizer, help="cem or mppi."),
    cost: str = typer.Option(PlanConfig.cost, help="frames: the distance of the object slots' centres to the goal's "
                             "(slots without frames: slots); slots: L_slot over every slot but the arm's (the paper's)."),
    proposals: float = typer.Option(
        PlanConfig.proposals, help="Share of the first iteration's samples whose first push is aimed at an object "
        "slot, from behind it toward its goal position (0: none)."),
    max_length: float = typer.Option(
        PlanConfig.max_length, "--max-length", help="Longest push (normalised): the collection's pushes reach 0.33, "
        "and a model is not to be trusted beyond what it saw."),
    clear_start: bool = typer.Option(
        PlanConfig.clear_start, "--clear-start/--no-clear-start", help="A first push may not start on an object slot "
        "(the pusher would land on it)."),
    arm_slot: str = typer.Option(
        PlanConfig.arm_slot, "--arm-slot", help="Slot left out of the cost: auto (the one a push moves most: the "
        "robot's, which no goal image can place), none, or a slot index."),
    device: str = typer.Option("cpu", help="cpu or cuda."),
    precision: str = _PRECISION,
    out: Optional[Path] = typer.Option(None, "--out", help="Folder for pictures (plan strip, per-trial strips)."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
):
    """Plan pushes toward a goal image by MPC in slot space: one step from images, or closed loop with --sim."""
    flags = {**locals(), "random_baseline": not no_random}
    with guarded():
        from slotctl.plan.run import plan as run
        from slotctl.tables import print_plan, print_sim

        progress = EpisodeProgress("plan --sim", unit="trials x methods") if sim else None
        try:
            planner = from_flags(PlanConfig, {k: v for k, v in flags.items() if k != "seed"})  # --seed: the trials'
            result = run(ckpt, planner, image=image, goal=goal, sim=sim,
                         trials=from_flags(TrialConfig, flags), compare=compare, out=out, device=device,
                         precision_choice=precision, progress=progress,
                         warn=lambda m: err.print(f"[yellow]warning:[/] {m}"))
        finally:
            if progress is not None:
                progress.stop()
        print_sim(result) if sim else print_plan(result)
        if json_out:
            emit_json(result)


@app.command()
def report(
    folder: Path = typer.Argument(Path("results/demo"), help="Results folder holding the stages' JSON outputs."),
    out: Optional[Path] = typer.Option(None, "--out", help="Markdown report to write (default FOLDER/report.md)."),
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
    path: Path = typer.Argument(..., help="A dataset (.h5 file or folder of shards), a checkpoint or a run directory."),
    check: bool = typer.Option(
        False, "--check", help="Verify a dataset's integrity; exit 1 naming the first problems."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object on stdout."),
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
