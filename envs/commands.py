"""Functions behind ``vidbot tasks | render | eval`` (the typer app in ``vidbot_jax/cli.py`` calls these)."""

from __future__ import annotations

import json
import os

import numpy as np


def enable_compilation_cache() -> str | None:
    """Turns on JAX's persistent compilation cache (``$VIDBOT_JAX_CACHE``, default ``~/.cache/vidbot_jax/xla``;
    ``off`` disables) unless one is configured already; the MJX executor then also exports its traced program
    there (``envs.executor.export_dir``), so a second ``vidbot eval`` skips compiling and tracing."""
    import jax

    if jax.config.jax_compilation_cache_dir:
        return jax.config.jax_compilation_cache_dir
    d = os.environ.get("VIDBOT_JAX_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "vidbot_jax", "xla"))
    if d.lower() in ("off", "0", "false", "none", ""):
        return None
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)
    return d


def tasks_command() -> None:
    """Prints the T01..T13 registry as a table."""
    from rich.console import Console
    from rich.table import Table

    from envs.tasks import TASKS

    t = Table(title="VidBot benchmark tasks (§4.1)")
    for col in ("id", "name", "instruction", "family", "DoF", "initial", "success", "verb", "template"):
        t.add_column(col)
    for s in TASKS.values():
        lo, hi = s.q0_range
        init = f"{lo:g}" if lo == hi else f"U({lo:g}, {hi:g})"
        t.add_row(s.task_id, s.name, s.instruction, s.family, s.dof_kind, init, s.success_text, s.verb, s.template)
    Console().print(t)


def render_command(task: str, view: int, out: str, seed: int = 0, width: int = 448, height: int = 256) -> None:
    """Renders the evaluation view ``view`` (0..2) of a task.

    Writes ``out`` (RGB PNG), ``<stem>_depth.png`` (uint16, millimetres), ``<stem>_seg.png`` (uint8 labels, see
    ``envs.cameras``) and ``<stem>.json`` (K, cam_from_world, view, label names, scene metadata).
    """
    import cv2
    from rich.console import Console

    from envs.cameras import observe
    from envs.instance import build_task
    from envs.scene import SEG_NAMES

    if width < 16 or height < 16 or width > 1024 or height > 1024:
        raise ValueError(f"width/height must be in 16..1024; got {width}x{height}")
    inst = build_task(task, seed)
    obs = observe(inst, view, width=width, height=height)
    stem, ext = os.path.splitext(out)
    if not ext:
        ext, out = ".png", out + ".png"
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    cv2.imwrite(out, cv2.cvtColor(obs.rgb, cv2.COLOR_RGB2BGR))
    depth_mm = np.clip(np.round(obs.depth * 1000.0), 0, 65535).astype(np.uint16)
    cv2.imwrite(stem + "_depth.png", depth_mm)
    cv2.imwrite(stem + "_seg.png", obs.seg.astype(np.uint8))
    meta = {"task_id": inst.spec.task_id, "instruction": inst.spec.instruction, "seed": seed, "view": view,
            "width": width, "height": height, "K": np.asarray(obs.K).tolist(),
            "cam_from_world": np.asarray(obs.cam_from_world).tolist(), "depth_png_scale_m": 0.001,
            "seg_labels": {str(k): v for k, v in SEG_NAMES.items()}, "object_bbox": obs.object_bbox.tolist(),
            "scene": inst.to_json()}
    with open(stem + ".json", "w") as f:
        json.dump(meta, f, indent=2)
    Console().print(f"[green]wrote[/green] {out}, {stem}_depth.png, {stem}_seg.png, {stem}.json")


def eval_command(policy: str, tasks: str = "all", trials: int = 5, views: str = "0,1,2", seed: int = 0,
                 out_dir: str = "results/eval", gripper: str = "franka", backend: str = "mjx",
                 video: bool = True, attach_from: str | None = None, break_away: bool = True) -> dict:
    """Runs the evaluation protocol for a registered policy and prints a per-task table.

    Writes ``<out_dir>/<timestamp>/metrics.json`` (every trial with its key and scene seed), ``config.json``
    and one rollout video per task. ``attach_from`` sets the executor's ``ExecConfig.attach_from``
    (None: its default, "jaw_tips"; "grasp_point" reproduces runs recorded before 2026-12-24), ``break_away``
    its ``ExecConfig.break_away`` (False: the grasp never slips, as in the paper's environments). Unknown
    policy/task/gripper/backend or attach reference -> ValueError with the valid names.
    """
    from rich.console import Console
    from rich.table import Table

    from envs.evaluate import evaluate
    from envs.executor import ExecConfig
    from envs.grippers import get_gripper
    from envs.policies import get_policy
    from envs.tasks import parse_tasks
    from vidbot_jax.determinism import use_deterministic_gpu_ops

    use_deterministic_gpu_ops()  # before the first array operation starts JAX's backends
    get_policy(policy)
    parse_tasks(tasks)
    get_gripper(gripper)
    cfg = ExecConfig(break_away=break_away, **({} if attach_from is None else {"attach_from": attach_from}))
    if backend == "mjx":
        enable_compilation_cache()
    metrics = evaluate(policy, tasks=tasks, trials=trials, views=views, seed=seed, gripper=gripper,
                       backend=backend, out_dir=out_dir, video=video, cfg=cfg)
    t = Table(title=f"eval policy={policy} gripper={gripper} backend={backend} seed={seed}")
    for col in ("task", "n", "success", "collision", "slip", "attached", "final DoF"):
        t.add_column(col, justify="right")
    for tid, p in metrics["tasks"].items():
        t.add_row(tid, str(p["n"]), f"{100 * p['success_rate']:.1f}%", f"{100 * p['collision_rate']:.1f}%",
                  f"{100 * p['slip_rate']:.1f}%", f"{100 * p['attach_rate']:.1f}%", f"{p['dof_final_mean']:.3f}")
    t.add_row("mean", "", f"{100 * metrics['mean_success']:.1f}%", "", "", "", "")
    con = Console()
    con.print(t)
    if metrics.get("out_dir"):
        con.print(f"[green]wrote[/green] {metrics['out_dir']}")
    return metrics
