"""`vidbot demo`: the learned model end to end on a held-out benchmark scene, on the CPU.

Steps (each timed and reported): build a task instance with an evaluation scene seed (default T06 "pull the
drawer", seed 0, view 0; evaluation seeds are disjoint from the training demonstrations' seeds), render its RGB-D
observation, predict ranked affordances with the shipped checkpoint (``assets/checkpoints``; the object mask is
the task part's segmentation and the instruction the task's, as for the ``vidbot`` policy of ``envs.learned``),
write the overlay (top 5 by cost, darker = lower) and the affordance JSON (``vidbot_jax.infer`` format), execute
the best-ranked trajectory (and the other top-k ones) in MuJoCo on the CPU (``envs.executor.execute_cpu``) and
report success / collision / slip and the final DoF, and write a rollout video of the best one.

To fit a few CPU minutes from a fresh install (no compile cache) the demo's defaults reduce the work through
documented settings only, and say so in their output: N = ``num_samples`` trajectory samples (the release's
default is 40) and J_collide through the precomputed collision field (``guidance.CostOptions(collision="field")``,
an interpolation of the exact per-point cost). ``num_samples=None, collision=None`` runs the release's settings.

The rendered inputs are also written (``inputs/rgb.png``, ``depth.png`` in mm, ``K.json``, ``mask.png``), so
``vidbot infer`` can be run on exactly what the demo saw.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import time
from pathlib import Path

import numpy as np

DEMO_NUM_SAMPLES = None  # the release's N (40): with 8, the shipped release's drawer was not pulled
DEMO_COLLISION = "field"


class DemoError(ValueError):
    """A bad option or a missing checkpoint (the CLI prints it and exits with code 2)."""


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    task: str = "T06"
    seed: int = 0  # scene seed: an evaluation seed (training demonstrations use seeds >= 1e6)
    view: int = 0  # evaluation viewpoint 0..2
    gripper: str = "franka"
    checkpoint: str | None = None  # release folder; default assets/checkpoints ($VIDBOT_CHECKPOINT)
    num_samples: int | None = DEMO_NUM_SAMPLES  # None: the release's N
    collision: str | None = DEMO_COLLISION  # None: the release's J_collide mode
    top_k: int = 5
    key_seed: int = 0  # PRNG seed of the sampler
    video: bool = True
    video_format: str = "mp4"  # mp4 (falls back to gif without an encoder) or gif


class _Stages:
    """Runs named stages with a rich status line and records their wall times."""

    def __init__(self, console=None):
        self.console = console
        self.times: dict[str, float] = {}

    @contextlib.contextmanager
    def __call__(self, key: str, message: str):
        t = time.time()
        status = self.console.status(message + " ...") if self.console is not None else contextlib.nullcontext()
        with status:
            yield
        self.times[key] = time.time() - t
        if self.console is not None:
            self.console.print(f"  [green]done[/green] {message} [dim]({self.times[key]:.1f} s)[/dim]")


def _checkpoint_dir(checkpoint) -> Path:
    import os

    from vidbot_jax import pretrained

    # $VIDBOT_CHECKPOINT as in envs.learned.CHECKPOINT_ENV (not imported here: it pulls in MJX)
    d = Path(checkpoint or os.environ.get("VIDBOT_CHECKPOINT") or pretrained.default_release_dir())
    if not pretrained.has_release(d):
        raise DemoError(f"no trained checkpoint at {d} ({pretrained.RELEASE_FILE} missing): the demo runs the "
                        "shipped release. Put a release into assets/checkpoints (experiments/README.md) or pass "
                        "--checkpoint DIR (or set $VIDBOT_CHECKPOINT).")
    return d


def check_config(config: DemoConfig) -> None:
    """Validates the options before anything expensive (DemoError naming the option)."""
    from envs.grippers import GRIPPERS
    from envs.tasks import get_task

    try:
        get_task(config.task)
    except ValueError as e:
        raise DemoError(f"--task: {e}") from None
    if not 0 <= config.view <= 2:
        raise DemoError(f"--view must be an evaluation viewpoint 0..2; got {config.view}")
    if config.gripper not in GRIPPERS:
        raise DemoError(f"--gripper: unknown gripper {config.gripper!r}; valid grippers: {', '.join(GRIPPERS)}")
    if config.num_samples is not None and config.num_samples < 1:
        raise DemoError(f"--num-samples must be >= 1; got {config.num_samples}")
    if config.collision not in (None, "exact", "field"):
        raise DemoError(f"--collision must be 'exact' or 'field'; got {config.collision!r}")
    if config.top_k < 1:
        raise DemoError(f"--top-k must be >= 1; got {config.top_k}")
    if config.video_format not in ("mp4", "gif"):
        raise DemoError(f"--video-format must be mp4 or gif; got {config.video_format!r}")


def write_inputs(obs, mask: np.ndarray, folder: Path) -> dict:
    """The rendered observation as `vidbot infer` inputs: rgb.png, depth.png (uint16 mm), K.json, mask.png."""
    import cv2

    from vidbot_jax import viz

    folder.mkdir(parents=True, exist_ok=True)
    viz.save_png(folder / "rgb.png", obs.rgb)
    mm = np.clip(np.round(np.asarray(obs.depth, np.float64) * 1000.0), 0, 65535).astype(np.uint16)
    cv2.imwrite(str(folder / "depth.png"), mm)
    cv2.imwrite(str(folder / "mask.png"), mask.astype(np.uint8) * 255)
    h, w = obs.depth.shape
    (folder / "K.json").write_text(json.dumps({"K": np.asarray(obs.K, np.float64).tolist(), "width": w,
                                               "height": h}, indent=1))
    return {k: str(folder / f) for k, f in (("rgb", "rgb.png"), ("depth", "depth.png"), ("intrinsics", "K.json"),
                                            ("mask", "mask.png"))}


def run_demo(out_dir: str | Path = "results/demo", config: DemoConfig = DemoConfig(), console=None) -> dict:
    """Runs the demo; returns the report (also written to ``out_dir/report.json``). ``console``: a rich Console
    for progress (None: silent). Raises :class:`DemoError` for bad options or a missing checkpoint."""
    t_start = time.time()
    check_config(config)
    ckpt = _checkpoint_dir(config.checkpoint)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stage = _Stages(console)

    reductions = []
    with stage("import", "loading JAX, MuJoCo and the checkpoint"):
        import jax

        from envs.cameras import observe
        from envs.evaluate import Trial, write_video
        from envs.executor import ExecConfig, execute_cpu, validate_affordance
        from envs.instance import build_task
        from envs.learned import load_model, predict_observation, to_env_affordance
        from envs.scene import SEG_PART
        from vidbot_jax import infer, viz

        rel_cfg, _, manifest = load_model(str(ckpt))
        cfg = infer.reduced_config(rel_cfg, num_samples=config.num_samples, collision=config.collision)
    if cfg.sampler.num_samples != rel_cfg.sampler.num_samples:
        reductions.append(f"N = {cfg.sampler.num_samples} trajectory samples (the release's default is "
                          f"{rel_cfg.sampler.num_samples})")
    if cfg.sampler.cost_options.collision != rel_cfg.sampler.cost_options.collision:
        reductions.append(f"J_collide mode '{cfg.sampler.cost_options.collision}' (precomputed collision field, "
                          f"an interpolation of the exact cost; the release's default is "
                          f"'{rel_cfg.sampler.cost_options.collision}')")
    if console is not None:
        sizes = ", ".join(f"{k} {v / 1e6:.2f} M" for k, v in manifest.get("param_counts", {}).items())
        console.print(f"checkpoint [bold]{ckpt}[/bold] ({sizes} parameters)")
        if reductions:
            console.print("[yellow]reduced for a CPU demo:[/yellow] " + "; ".join(reductions))

    with stage("scene", f"building {config.task} (scene seed {config.seed}) and rendering view {config.view}"):
        inst = build_task(config.task, config.seed, config.gripper)
        obs = observe(inst, config.view)
        mask = np.asarray(obs.seg) == SEG_PART
        if not mask.any():
            raise DemoError(f"{config.task} view {config.view}: the task part is not visible; try another --view")
        files = {"inputs": write_inputs(obs, mask, out / "inputs")}
    instruction = obs.instruction
    if console is not None:
        console.print(f"task [bold]{config.task}[/bold]: \"{instruction}\" ({inst.spec.name}, success if "
                      f"{inst.spec.success_text})")

    key = jax.random.key(config.key_seed)
    base = dataclasses.replace(rel_cfg, sampler=cfg.sampler)
    with stage("predict", f"predicting with the learned model (N={cfg.sampler.num_samples}, {cfg.num_steps} "
                          "denoising steps; includes XLA compilation)"):
        aff = jax.block_until_ready(predict_observation(obs, key, trials=1, gripper=config.gripper,
                                                        checkpoint=str(ckpt), base_config=base))
    cfg_used, weights = infer.inference_config(base, instruction)
    ref_cfg, _ = infer.inference_config(rel_cfg, instruction)

    with stage("overlay", "writing the overlay and the affordance JSON"):
        ys, xs = np.nonzero(mask)
        bbox = np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5])
        viz.save_png(out / "overlay.png", infer.overlay_image(obs.rgb, obs.K, aff, config.top_k, bbox))
        aff_report = infer.affordance_report(
            aff, instruction, cfg=cfg_used, weights=weights, checkpoint_dir=ckpt, manifest=manifest,
            top_k=config.top_k, reference_cfg=ref_cfg,
            extra={"inputs": {**files["inputs"], "image_wh": [obs.depth.shape[1], obs.depth.shape[0]],
                              "K": np.round(np.asarray(obs.K, np.float64), 4).tolist(), "gripper": config.gripper,
                              "seed": config.key_seed, "object": "mask = the task part's segmentation"}})
        (out / "affordance.json").write_text(infer.dumps(aff_report))
        files.update(overlay=str(out / "overlay.png"), affordance=str(out / "affordance.json"))

    exec_cfg = ExecConfig()
    k = min(config.top_k, int(aff.trajectories.shape[1]))
    with stage("execute", f"executing the top {k} trajectories in MuJoCo (CPU)"):
        env_aff = validate_affordance(to_env_affordance(aff, top_k=k), obs.K, obs.shape)
        res = execute_cpu(inst, env_aff, obs.cam_from_world, exec_cfg)
    rollouts = [{"rank": i + 1, "success": bool(res.success[i]), "collision": bool(res.collision[i]),
                 "slip": bool(res.slip[i]), "attached": bool(res.attached[i]), "dof_final": float(res.dof_final[i]),
                 "dof_min": float(res.dof_min[i]), "dof_max": float(res.dof_max[i]),
                 "max_force_n": float(res.max_force[i]), "total_cost": float(aff.total_cost[0, i])}
                for i in range(k)]

    if config.video:
        with stage("video", "rendering the rollout video of the best trajectory"):
            trial = Trial(config.task, config.view, 0, [int(x) for x in np.asarray(jax.random.key_data(key)).ravel()],
                          inst, env_aff[0:1], np.asarray(obs.cam_from_world))
            files["video"] = write_video(inst, trial, str(out / f"rollout_{config.task}.{config.video_format}"),
                                         exec_cfg)

    best = rollouts[0]
    report = {
        "what": "vidbot demo: the learned coarse + fine models (shipped checkpoint) on a held-out benchmark scene, "
                "best trajectory executed in MuJoCo (CPU)",
        "task": {"id": config.task, "name": inst.spec.name, "instruction": instruction, "scene_seed": config.seed,
                 "view": config.view, "gripper": config.gripper, "success_predicate": inst.spec.success_text,
                 "dof_initial": float(inst.dof_of(np.asarray(inst.qpos_init)))},
        "checkpoint": {"path": str(ckpt.resolve()), "param_counts": manifest.get("param_counts", {}),
                       "info": manifest.get("info", {})},
        "config": {**dataclasses.asdict(config), "checkpoint": str(ckpt)},
        "reduced_for_cpu": reductions,
        "prediction": {"contact": aff_report["contact"], "approach": aff_report["approach"],
                       "goal": aff_report["goal"], "frame": aff_report["frame"],
                       "top_costs": [t["total_cost"] for t in aff_report["trajectories"][:k]]},
        "execution": {"best": best, "top_k": rollouts, "exec_config": dataclasses.asdict(exec_cfg)},
        "files": files,
        "timing_s": {**stage.times, "total": time.time() - t_start},
        "infer_command": (f"vidbot infer --rgb {files['inputs']['rgb']} --depth {files['inputs']['depth']} "
                          f"--intrinsics {files['inputs']['intrinsics']} --mask {files['inputs']['mask']} "
                          f"--instruction \"{instruction}\" --checkpoint {ckpt} --gripper {config.gripper}"),
    }
    (out / "report.json").write_text(infer.dumps(report))
    files["report"] = str(out / "report.json")
    return report
