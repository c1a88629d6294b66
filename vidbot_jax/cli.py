"""The `vidbot` command line: demo | infer | tasks | render | eval | train | extract | build-dataset."""

from __future__ import annotations

import typer
from rich.console import Console

app = typer.Typer(add_completion=False, no_args_is_help=True, help="VidBot in JAX: 3D affordances from human videos.")
console = Console()


def _error_exit(e: BaseException) -> typer.Exit:
    """Prints a refused input's message with where it was raised, and returns the exit (code 2) to raise.

    The place matters for the long commands: a ValueError from deep inside a build of thousands of clips is
    otherwise one line with no clue to its origin. The message is printed literally (no rich markup)."""
    import traceback
    from pathlib import Path

    from rich.markup import escape

    frames = traceback.extract_tb(e.__traceback__)
    where = f" (raised in {Path(frames[-1].filename).name}:{frames[-1].lineno}, {frames[-1].name})" if frames else ""
    console.print(f"[red]error:[/red] {escape(str(e))}[dim]{escape(where)}[/dim]")
    return typer.Exit(2)


@app.command()
def demo(
    out_dir: str = typer.Option("results/demo", help="Where the overlay PNG, the JSON files and the video go."),
    task: str = typer.Option("T06", help="Benchmark task id (see `vidbot tasks`)."),
    seed: int = typer.Option(0, help="Scene seed (an evaluation seed, disjoint from the training demonstrations)."),
    view: int = typer.Option(0, help="Evaluation viewpoint 0..2."),
    gripper: str = typer.Option("franka", help="franka | stretch | spot."),
    checkpoint: str = typer.Option(None, help="Release folder (default assets/checkpoints or $VIDBOT_CHECKPOINT)."),
    num_samples: int = typer.Option(None, help="Trajectory samples N (default and 0: the release's N, 40)."),
    collision: str = typer.Option(None, help="J_collide mode exact | field (default: field for the CPU demo; "
                                             "'release': the release's mode)."),
    key_seed: int = typer.Option(0, help="PRNG seed of the sampler."),
    video: bool = typer.Option(True, help="Write a rollout video of the best trajectory."),
) -> None:
    """Predict with the shipped checkpoint on a held-out benchmark scene, execute the best trajectory in MuJoCo
    (CPU) and write the overlay, JSON report and rollout video."""
    from rich.markup import escape

    from vidbot_jax.demo import DEMO_COLLISION, DEMO_NUM_SAMPLES, DemoConfig, DemoError, run_demo

    n = DEMO_NUM_SAMPLES if num_samples is None else (None if num_samples == 0 else num_samples)
    coll = DEMO_COLLISION if collision is None else (None if collision == "release" else collision)
    cfg = DemoConfig(task=task, seed=seed, view=view, gripper=gripper, checkpoint=checkpoint, num_samples=n,
                     collision=coll, key_seed=key_seed, video=video)
    from envs.commands import enable_compilation_cache
    from vidbot_jax.determinism import use_deterministic_gpu_ops

    use_deterministic_gpu_ops()
    enable_compilation_cache()
    console.print("[bold]vidbot demo[/bold]: learned affordances on a held-out scene, executed in MuJoCo (CPU)")
    try:
        report = run_demo(out_dir, cfg, console=console)
    except DemoError as e:
        console.print(f"[red]error:[/red] {escape(str(e))}")
        raise typer.Exit(2) from e
    b = report["execution"]["best"]
    verdict = "[green]SUCCESS[/green]" if b["success"] else "[red]FAILURE[/red]"
    console.print(f"best trajectory (J = {b['total_cost']:.3f}): {verdict}  collision: {b['collision']}  "
                  f"slip: {b['slip']}  final DoF: {b['dof_final']:.3f} (from {report['task']['dof_initial']:.3f}; "
                  f"success if {escape(report['task']['success_predicate'])})")
    top = report["execution"]["top_k"]
    console.print(f"top {len(top)}: {sum(r['success'] for r in top)} succeed")
    for k, v in report["files"].items():
        if k != "inputs":
            console.print(f"wrote {k}: {v}")
    t = report["timing_s"]
    console.print("wall times: " + ", ".join(f"{k} {v:.1f} s" for k, v in t.items()))


@app.command()
def infer(
    rgb: str = typer.Option(..., help="RGB image (PNG/JPEG)."),
    depth: str = typer.Option(..., help="Depth registered to the RGB image: 16-bit PNG in mm, or .npy in metres."),
    intrinsics: str = typer.Option(..., help='K.json: {"K": [[fx,0,cx],[0,fy,cy],[0,0,1]]} or {"fx","fy","cx","cy"}.'),
    instruction: str = typer.Option(..., help="Task, e.g. 'open the drawer'."),
    bbox: tuple[float, float, float, float] = typer.Option(None, help="Object box x0 y0 x1 y1 (pixels)."),
    mask: str = typer.Option(None, help="Object mask PNG (non-zero = object), the RGB image's size."),
    gripper: str = typer.Option("franka", help="Hand model for the collision cost: franka | stretch | spot."),
    out_dir: str = typer.Option("results/infer", help="Where affordance.json and overlay.png go."),
    checkpoint: str = typer.Option(None, help="Release folder (default assets/checkpoints)."),
    seed: int = typer.Option(0, help="PRNG seed."),
    num_samples: int = typer.Option(None, help="Trajectory samples N (default: the release's)."),
    collision: str = typer.Option(None, help="J_collide mode exact | field (default: the release's; field is "
                                             "faster on a CPU)."),
    top_k: int = typer.Option(5, help="Trajectories drawn on the overlay."),
    depth_scale: float = typer.Option(0.001, help="Metres per unit of a depth PNG."),
) -> None:
    """3D affordances for one RGB-D frame of a real camera: affordance.json (camera frame, metres) + overlay.png."""
    from rich.markup import escape

    from vidbot_jax.infer import InputError, infer_main

    if bbox is not None and all(v is None for v in bbox):
        bbox = None
    from envs.commands import enable_compilation_cache
    from vidbot_jax.determinism import use_deterministic_gpu_ops

    use_deterministic_gpu_ops()
    enable_compilation_cache()
    status = console.status("vidbot infer ...")
    try:
        with status:
            report = infer_main(rgb, depth, intrinsics, instruction, bbox=bbox, mask=mask, gripper=gripper,
                                out_dir=out_dir, checkpoint=checkpoint, seed=seed, num_samples=num_samples,
                                collision=collision, top_k=top_k, depth_scale=depth_scale,
                                progress=lambda m: status.update(m + " ..."))
    except InputError as e:
        console.print(f"[red]error:[/red] {escape(str(e))}")
        raise typer.Exit(2) from e
    best = report["trajectories"][0]
    console.print(escape(f"contact {report['contact']} m, approach {report['approach']}, goal {report['goal']} m "
                         "(camera frame)"))
    console.print(f"best of {report['num_samples']}: J = {best['total_cost']:.3f} "
                  + escape(str({k: round(v, 3) for k, v in best["costs"].items()})))
    console.print(f"wrote {report['files']['json']} and {report['files']['overlay']} "
                  f"({report['timing_s']['total']:.1f} s)")


@app.command()
def tasks() -> None:
    """List the 13 benchmark tasks (T01..T13)."""
    from envs.commands import tasks_command

    tasks_command()


@app.command()
def render(
    task: str = typer.Option(..., help="Task id, e.g. T05."),
    view: int = typer.Option(0, help="Evaluation viewpoint 0..2."),
    out: str = typer.Option("obs.png", help="Output RGB PNG (depth/seg PNGs and a JSON beside it)."),
    seed: int = typer.Option(0),
    width: int = typer.Option(448),
    height: int = typer.Option(256),
) -> None:
    """Render a task's evaluation viewpoint (RGB, depth, segmentation, K and cam_from_world)."""
    from envs.commands import render_command

    render_command(task=task, view=view, out=out, seed=seed, width=width, height=height)


@app.command("eval")
def eval_(
    policy: str = typer.Option("oracle", help="Policy name (oracle, still, line, ...)."),
    tasks: str = typer.Option("all", help="Comma-separated task ids or 'all'."),
    trials: int = typer.Option(5, help="Trajectories per viewpoint."),
    views: str = typer.Option("0,1,2", help="Comma-separated viewpoint indices."),
    seed: int = typer.Option(0),
    out_dir: str = typer.Option("results/eval"),
    gripper: str = typer.Option("franka"),
    backend: str = typer.Option("mjx", help="mjx or mujoco (CPU C MuJoCo)."),
    video: bool = typer.Option(True, help="Write a rollout video per task."),
    attach_from: str | None = typer.Option(None, help="What the grasp's attach tolerance is measured from: "
                                           "jaw_tips (the default), or grasp_point (runs recorded before "
                                           "2026-12-24)."),
    break_away: bool = typer.Option(True, "--break-away/--no-break-away",
                                    help="The grasp slips when its force passes the gripper's break force (the "
                                         "default); --no-break-away: it never does, as in the paper's environments."),
) -> None:
    """Evaluate a policy on the MJX benchmark (success, collision and slip rates per task)."""
    from envs.commands import eval_command

    try:
        eval_command(policy=policy, tasks=tasks, trials=trials, views=views, seed=seed, out_dir=out_dir,
                     gripper=gripper, backend=backend, video=video, attach_from=attach_from,
                     break_away=break_away)
    except ValueError as e:
        raise _error_exit(e) from e


# baseline -> (module, function, trains on --data, extra keyword arguments)
BASELINE_TRAINERS = {
    "vrb": ("vidbot_jax.baselines.vrb_train", "train_vrb_main", True, {}),
    "octo": ("vidbot_jax.baselines.octo_train", "train_octo_main", True, {}),
    "octo-diffusion": ("vidbot_jax.baselines.octo_train", "train_octo_main", True, {"head": "diffusion"}),
    "gapartnet": ("vidbot_jax.baselines.gapartnet_train", "train_gapartnet_main", False, {}),
    "gflow": ("vidbot_jax.baselines.gflow_train", "train_gflow_main", False, {}),
    "where2act": ("vidbot_jax.baselines.where2act_train", "train_where2act_main", False, {}),
}


@app.command()
def train(
    model: str = typer.Argument(..., help="goal | contact (the coarse predictors) | fine (trajectory diffusion) | "
                                          "vrb | gapartnet | octo | octo-diffusion | where2act | gflow (the "
                                          "baselines' networks; gapartnet, where2act and gflow simulate their "
                                          "own labels)."),
    out_dir: str = typer.Option(..., help="Run folder: checkpoints/, log.jsonl, losses.png, params_ema/."),
    data: str = typer.Option(None, help="A dataset folder from `vidbot build-dataset` (or, for goal/contact, an "
                                        ".npz in the vidbot_jax/train/batches.py layout)."),
    synthetic: int = typer.Option(0, help="goal/contact: train on N synthetic ray-cast scenes instead of --data."),
    steps: int = typer.Option(20_000),
    batch_size: int = typer.Option(64),
    seed: int = typer.Option(0),
    learning_rate: float = typer.Option(3e-4),
    warmup_steps: int = typer.Option(1000),
    log_every: int = typer.Option(50),
    checkpoint_every: int = typer.Option(1000),
    time_budget_s: float = typer.Option(None, help="Stop (with a checkpoint) after this many seconds; re-run to "
                                                   "resume."),
    small: bool = typer.Option(False, help="Tiny model (CPU smoke runs; use with a small --image-hw)."),
    size: str = typer.Option("default", help="default (the shipped sizes) | compact (CPU-scale models)."),
    image_hw: str = typer.Option("256x448", help="Synthetic image size HxW (with --synthetic)."),
    resize_hw: str = typer.Option(None, help="goal/contact: resize the dataset's images to HxW (CPU-scale runs)."),
    init_from: str = typer.Option(None, help="goal/contact/fine: start from this release folder's parameters "
                                             "(e.g. assets/checkpoints: fine-tune the shipped models on new "
                                             "data); the optimiser and schedule start afresh."),
    x0_skip: bool = typer.Option(False, help="fine: precondition the output (x0 = c_skip x_k + c_out F) so that "
                                             "x0 follows x_k at low noise and guidance acts (FineConfig."
                                             "skip_schedule_steps)."),
    cube_half_side: float = typer.Option(None, help="fine: half side of the trajectory cube in metres "
                                                    "(FineConfig.cube_half_side; default 0.65, the original's)."),
    goal_frame: str = typer.Option(None, help="fine: the goal condition's frame, camera | cube "
                                              "(FineConfig.goal_frame; default camera). A warm start from a "
                                              "release of the other frame has to relearn the goal input."),
    val_fraction: float = typer.Option(0.0, help="goal/contact/fine: hold out this share of the samples (every "
                                                 "m-th, m = 1/fraction) and score the EMA parameters on them; "
                                                 "params_best/ keeps the lowest validation loss."),
    val_every: int = typer.Option(500, help="Steps between validation scores (with --val-fraction)."),
    mirror: float = typer.Option(None, help="goal/contact/fine: share of the training samples mirrored left-right "
                                            "(image columns, principal point and camera-frame x; default 0.5, 0 "
                                            "turns it off)."),
    coordinator: str = typer.Option(None, help="Multi-host: HOST:PORT of process 0 (jax.distributed)."),
    num_processes: int = typer.Option(None, help="Multi-host: number of processes (one per host)."),
    process_id: int = typer.Option(None, help="Multi-host: this process's index 0..N-1."),
) -> None:
    """Train a model with a jitted, data-parallel step; re-running the same command resumes exactly.

    Multi-host: run the same command on every host with --coordinator/--num-processes/--process-id; the global
    batch (--batch-size) is split over all processes' devices."""
    from vidbot_jax.train.sharding import initialize_distributed

    try:
        initialize_distributed(coordinator, num_processes, process_id)
    except ValueError as e:
        raise _error_exit(e) from e
    if size not in ("default", "compact"):
        console.print(f"[red]error:[/red] size must be 'default' or 'compact'; got {size!r}")
        raise typer.Exit(2)
    models = ("goal", "contact", "fine", *BASELINE_TRAINERS)
    if model not in models:
        console.print(f"[red]error:[/red] model must be one of {', '.join(models)}; got {model!r}")
        raise typer.Exit(2)
    common = dict(out_dir=out_dir, data=data, steps=steps, batch_size=batch_size, seed=seed,
                  learning_rate=learning_rate, warmup_steps=warmup_steps, log_every=log_every,
                  checkpoint_every=checkpoint_every, small=small, time_budget_s=time_budget_s, size=size)
    try:
        if x0_skip and model != "fine":
            raise ValueError(f"--x0-skip applies to the fine model only; not to {model!r}")
        fine_model = {k: v for k, v in (("cube_half_side", cube_half_side), ("goal_frame", goal_frame))
                      if v is not None}
        if fine_model and model != "fine":
            raise ValueError(f"--cube-half-side / --goal-frame apply to the fine model only; not to {model!r}")
        if init_from is not None and model in BASELINE_TRAINERS:
            raise ValueError(f"--init-from applies to goal, contact and fine (a release of ours); not to {model!r}")
        if val_fraction and model in BASELINE_TRAINERS:
            raise ValueError(f"--val-fraction applies to goal, contact and fine; not to {model!r}")
        if mirror is not None and model in BASELINE_TRAINERS:
            raise ValueError(f"--mirror applies to goal, contact and fine; not to {model!r}")
        ours = dict(val_fraction=val_fraction, val_every=val_every)  # options of goal, contact and fine only
        if mirror is not None:
            ours["mirror_probability"] = mirror
        if model == "fine":
            from vidbot_jax.train.fine_cli import train_fine_main

            if data is None:
                raise ValueError("the fine model trains on a dataset folder: give --data")
            summary = train_fine_main(**common, init_from=init_from, x0_skip=x0_skip, model_overrides=fine_model,
                                      **ours)
        elif model in BASELINE_TRAINERS:
            import importlib

            module, fn, needs_data, extra = BASELINE_TRAINERS[model]
            if needs_data and data is None:
                raise ValueError(f"the {model} baseline trains on a dataset folder: give --data")
            summary = getattr(importlib.import_module(module), fn)(**common, **extra)
        else:
            from vidbot_jax.train.coarse_cli import train_coarse_main

            def parse_hw(text: str, name: str) -> tuple[int, int]:
                hw = tuple(int(x) for x in text.lower().split("x"))
                if len(hw) != 2:
                    raise ValueError(f"{name} must be HxW, e.g. 256x448; got {text!r}")
                return hw

            summary = train_coarse_main(model, synthetic=synthetic, image_hw=parse_hw(image_hw, "image_hw"),
                                        resize_hw=parse_hw(resize_hw, "resize_hw") if resize_hw else None,
                                        init_from=init_from, **common, **ours)
    except (ValueError, FileNotFoundError) as e:
        raise _error_exit(e) from e
    console.print(summary)


@app.command()
def extract(
    clip_dir: str = typer.Argument(..., help="A clip folder (frames, masks, depth, instruction; optional sfm/)."),
    out_dir: str = typer.Option(..., help="Where labels.json, labels.npz and overlay.png go."),
    sfm_backend: str = typer.Option("auto", help="auto | pycolmap | epic-fields | colmap"),
    sfm_path: str = typer.Option(None, help="An EPIC-Fields JSON or a COLMAP model folder."),
    seed: int = typer.Option(0),
    refine: bool = typer.Option(True, help="Run the eq. 2 pose/scale refinement (else eq. 1 only)."),
) -> None:
    """Extract a metric 3D hand trajectory, contact and goal points from one video clip (§3.2)."""
    from vidbot_jax.extraction.cli import extract_main

    try:
        summary = extract_main(clip_dir, out_dir, sfm_backend=sfm_backend, sfm_path=sfm_path, seed=seed,
                               refine=refine)
    except (ValueError, FileNotFoundError) as e:
        raise _error_exit(e) from e
    console.print(summary)


@app.command("build-dataset")
def build_dataset(
    out_dir: str = typer.Option(..., help="Dataset folder (sharded arrays + JSON metadata); resumable."),
    num_clips: int = typer.Option(..., help="Number of demonstration clips."),
    workers: int = typer.Option(0, help="Worker processes (0: all cores)."),
    seed: int = typer.Option(0),
    source: str = typer.Option("synthetic", help="Demonstration source: synthetic | analytic | demos | "
                                                 "module:function."),
    frames: int = typer.Option(40),
    height: int = typer.Option(256),
    width: int = typer.Option(448),
    pycolmap_fraction: float = typer.Option(0.05, help="Share of clips through real pycolmap (>= 0.05)."),
    depth_scale_sigma: float = typer.Option(0.10, help="Log-normal per-frame scale error of the depth stand-in."),
    optimizer: str = typer.Option("auto", help="auto | batched (the GPU optimises batches of clips) | worker."),
    batch_size: int = typer.Option(64, help="Clips per optimizer call (batched)."),
    shard_size: int = typer.Option(32, help="Clips per shard."),
    colmap_features: int = typer.Option(1024, help="SIFT features per image (pycolmap clips)."),
    colmap_first_octave: int = typer.Option(-1, help="SIFT first octave (-1 accurate, 0 about 2-4x faster)."),
    refine_iterations: int = typer.Option(100, help="eq. 2 Adam iterations."),
    time_budget_s: float = typer.Option(None, help="Stop cleanly after this many seconds (committed shards stay; "
                                                   "re-run to resume)."),
    label_trajectory: str = typer.Option("hand", help="hand: the hand centre's path (the original) | part: the held "
                                                      "part point's path under the part's tracked rigid motion."),
    inpaint: str = typer.Option("cv2", help="The hand-less observation frame: cv2 (cv2.inpaint over the hand: "
                                            "single-image, leaves a smooth patch at the contact) | clean (the "
                                            "hand-less render, a stand-in for the paper's video inpainting)."),
    min_hand_fraction: float = typer.Option(0.5, help="Quality filter: reject clips whose hand centre was found in "
                                                      "fewer of the frames (1.0: the hand in every frame)."),
    close_to_stop: bool = typer.Option(False, help="demos source: closing demonstrations push the part shut "
                                                   "against its stop (envs.demos.DemoConfig.close_to_stop)."),
) -> None:
    """Build a training dataset from human-hand demonstrations (parallel, progress bar, resumable)."""
    from vidbot_jax.data.build import build_dataset_main

    try:
        if close_to_stop and source != "demos":
            raise ValueError(f"--close-to-stop is an option of the demos source; got --source {source}")
        report = build_dataset_main(out_dir, num_clips, workers=workers, seed=seed, source=source, frames=frames,
                                    height=height, width=width, pycolmap_fraction=pycolmap_fraction,
                                    depth_scale_sigma=depth_scale_sigma, optimizer=optimizer,
                                    batch_size=batch_size, shard_size=shard_size, colmap_features=colmap_features,
                                    colmap_first_octave=colmap_first_octave, refine_iterations=refine_iterations,
                                    time_budget_s=time_budget_s, label_trajectory=label_trajectory,
                                    inpaint=inpaint, min_hand_fraction=min_hand_fraction,
                                    source_options={"close_to_stop": True} if close_to_stop else None)
    except ValueError as e:
        raise _error_exit(e) from e
    console.print({k: v for k, v in report.items() if k not in ("clips", "skipped_clips")})


if __name__ == "__main__":
    app()
