"""The paper's evaluation protocol (§4.1): tasks x 3 views x 5 trials, success / collision / slip rates.

``evaluate`` renders each task's evaluation views, asks the policy for one affordance per (view, trial) with its
own PRNG key (root key from ``seed``, folded with the task's place among all 13 (T01 = 0, whichever tasks run),
the view and the trial), executes all rollouts of a
template in one batched MJX call (or on plain MuJoCo) and aggregates. Every seed and key is recorded.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import numpy as np

from envs.cameras import observe, render
from envs.executor import (
    Affordance,
    ExecConfig,
    RolloutResult,
    execute_cpu,
    execute_mjx,
    grasp_quat,
    make_template_batch,
    to_world,
    validate_affordance,
)
from envs.instance import build_task
from envs.policies import get_policy
from envs.tasks import TASK_IDS, parse_tasks
from vidbot_jax.determinism import xla_flags_config

BACKENDS = ("mjx", "cpu", "mujoco")  # "mujoco" = "cpu": plain C MuJoCo


@dataclasses.dataclass
class Trial:
    task_id: str
    view: int
    trial: int
    key: list
    instance: object
    aff: Affordance
    cam_from_world: np.ndarray


def parse_views(views: str | list | tuple) -> list[int]:
    if isinstance(views, str):
        vals = [v for v in views.split(",") if v.strip()]
        try:
            out = [int(v) for v in vals]
        except ValueError as e:
            raise ValueError(f"views must be a comma-separated list of 0..2; got {views!r}") from e
    else:
        out = [int(v) for v in views]
    if not out or any(not 0 <= v <= 2 for v in out):
        raise ValueError(f"views must be a comma-separated list of 0..2; got {views!r}")
    return out


def blank_observation(instance, view: int):
    """An Observation with the camera of an evaluation view and empty (zero) images, for privileged policies
    (oracle/still/line) when no renderer is available or rendering is not wanted (benchmarks)."""
    from envs.cameras import Observation

    cam = instance.views[view]
    return Observation(rgb=np.zeros((cam.height, cam.width, 3), np.uint8), depth=np.zeros((cam.height, cam.width),
                       np.float32), seg=np.zeros((cam.height, cam.width), np.int32), K=cam.K,
                       cam_from_world=cam.cam_from_world, object_bbox=-np.ones(4, np.float32),
                       task_id=instance.spec.task_id, instruction=instance.spec.instruction, view=view)


def paper_view_key(root, task_id: str, view: int):
    """The paper protocol's key of a view (its trial k draws with ``fold_in(key, k)``): the task's place among all
    13 (T01 = 0), whichever tasks run, folded into ``root``, then the view."""
    return jax.random.fold_in(jax.random.fold_in(root, TASK_IDS.index(task_id)), view)


def collect_trials(policy: str, tasks: str = "all", trials: int = 5, views="0,1,2", seed: int = 0,
                   gripper: str = "franka", render: bool = True) -> list[Trial]:
    """Renders the observations and queries the policy (first = best-ranked affordance of each call).

    ``render=False`` passes blank images (camera parameters only) to the policy.
    """
    if trials < 1:
        raise ValueError(f"trials must be >= 1; got {trials}")
    pol = get_policy(policy)
    specs = parse_tasks(tasks)
    vlist = parse_views(views)
    root = jax.random.PRNGKey(seed)
    out = []
    from tqdm.auto import tqdm

    bar = tqdm(total=len(specs) * len(vlist), desc=f"observe + {policy}", unit="view", mininterval=2.0)
    for spec in specs:
        inst = build_task(spec.task_id, seed, gripper)
        for v in vlist:
            bar.update(1)
            obs = observe(inst, v) if render else blank_observation(inst, v)
            # not the task's place in this run's list: a run of some tasks draws the full table's keys (runs of a
            # task subset recorded before 2026-12-24 drew by their list position)
            view_key = paper_view_key(root, spec.task_id, v)
            if getattr(pol, "batched_trials", False):
                # one call answers all trials of the view; trial k draws with fold_in(view_key, k) inside
                affs = validate_affordance(pol(obs, inst, view_key, trials=trials), obs.K, obs.shape)
                for k in range(trials):
                    key = jax.random.fold_in(view_key, k)
                    out.append(Trial(spec.task_id, v, k, [int(x) for x in np.asarray(key).ravel()], inst,
                                     affs[k:k + 1], np.asarray(obs.cam_from_world)))
                continue
            for k in range(trials):
                key = jax.random.fold_in(view_key, k)
                aff = validate_affordance(pol(obs, inst, key), obs.K, obs.shape)[0:1]
                out.append(Trial(spec.task_id, v, k, [int(x) for x in np.asarray(key).ravel()], inst, aff,
                                 np.asarray(obs.cam_from_world)))
    bar.close()
    return out


def run_trials(trials: list[Trial], backend: str = "mjx", cfg: ExecConfig = ExecConfig(),
               parallel: bool = True, mesh=None) -> list[dict]:
    """Executes trials; MJX groups them by template (one compiled program each, compiled concurrently).

    ``mesh`` (MJX): split each template's rollouts (every task, view and trajectory of the sweep) over this 1-D
    device mesh (``vidbot_jax.train.sharding.data_mesh()``: all devices of this host); None: one device."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    results: list[dict | None] = [None] * len(trials)

    def put(i, r: RolloutResult, j):
        results[i] = {k: (bool(v[j]) if v.dtype == bool else float(v[j])) for k, v in
                      ((f.name, np.asarray(getattr(r, f.name))) for f in dataclasses.fields(r) if f.name != "qpos")}

    if backend in ("cpu", "mujoco"):
        for i, t in enumerate(trials):
            put(i, execute_cpu(t.instance, t.aff, t.cam_from_world, cfg), 0)
    else:
        groups: dict[str, list[int]] = {}
        for i, t in enumerate(trials):
            groups.setdefault(t.instance.template, []).append(i)

        def run_group(idxs):
            insts, tix = [], []
            for i in idxs:
                inst = trials[i].instance
                if inst not in insts:
                    insts.append(inst)
                tix.append(insts.index(inst))
            batch = make_template_batch(insts)
            aff = Affordance(*[np.concatenate([getattr(trials[i].aff, f) for i in idxs])
                               for f in ("contact", "approach", "trajectory")])
            cams = np.stack([trials[i].cam_from_world for i in idxs])
            return idxs, execute_mjx(batch, np.asarray(tix), aff, cams, cfg, mesh=mesh).to_numpy()

        # templates compile independently: compile them concurrently (XLA releases the GIL while compiling)
        if parallel and len(groups) > 1:
            from concurrent.futures import ThreadPoolExecutor

            with ThreadPoolExecutor(max_workers=len(groups)) as ex:
                outs = list(ex.map(run_group, groups.values()))
        else:
            outs = [run_group(g) for g in groups.values()]
        for idxs, r in outs:
            for j, i in enumerate(idxs):
                put(i, r, j)
    return results


def summarize(trials: list[Trial], results: list[dict]) -> dict:
    per: dict[str, dict] = {}
    for t, r in zip(trials, results, strict=True):
        p = per.setdefault(t.task_id, {"n": 0, "success": 0, "collision": 0, "slip": 0, "attached": 0, "dof": []})
        p["n"] += 1
        for k in ("success", "collision", "slip", "attached"):
            p[k] += int(r[k])
        p["dof"].append(r["dof_final"])
    out = {}
    for tid, p in per.items():
        n = p["n"]
        out[tid] = {"n": n, "success_rate": p["success"] / n, "collision_rate": p["collision"] / n,
                    "slip_rate": p["slip"] / n, "attach_rate": p["attached"] / n,
                    "dof_final_mean": float(np.mean(p["dof"]))}
    return out


def write_video(instance, trial: Trial, path: str, cfg: ExecConfig = ExecConfig(), every: int = 3,
                fps: int | None = None) -> str:
    """Re-runs one trial on plain MuJoCo with recording and writes an MP4 (or a GIF if no MP4 encoder).

    Returns the written path (the suffix may change to .gif).
    """
    r = execute_cpu(instance, trial.aff, trial.cam_from_world, cfg, record=True)
    q = r.qpos[0][::every]
    c, a, _ = to_world(np.asarray(trial.aff.contact[0], np.float64), np.asarray(trial.aff.approach[0], np.float64),
                       np.asarray(trial.aff.trajectory[0], np.float64), np.asarray(trial.cam_from_world, np.float64),
                       xp=np)
    view = instance.views[trial.view]
    gq = grasp_quat(a)
    frames = [render(instance, view, qpos=qi, grip_quat=gq, show_gripper=True, depth=False, seg=False)["rgb"]
              for qi in q]
    from envs.scene import TIMESTEP

    fps = fps or max(1, int(round(1.0 / (TIMESTEP * every))))
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    if path.endswith(".mp4"):
        import cv2

        h, w = frames[0].shape[:2]
        vw = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if vw.isOpened():
            for f in frames:
                vw.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
            vw.release()
            if os.path.getsize(path) > 0:
                return path
        path = path[:-4] + ".gif"
    import imageio.v2 as imageio

    imageio.mimsave(path, frames[::2], duration=2.0 / fps, loop=0)
    return path


def evaluate(policy: str, tasks: str = "all", trials: int = 5, views="0,1,2", seed: int = 0,
             gripper: str = "franka", backend: str = "mjx", out_dir: str | None = "results/eval",
             video: bool = True, cfg: ExecConfig = ExecConfig(), render: bool = True) -> dict:
    """Runs the protocol and (if ``out_dir``) writes ``<out_dir>/<timestamp>/{config,metrics}.json`` + videos.

    Returns the metrics dict: {"config", "tasks": {id: rates}, "mean_success", "trials": [...], "files"}.
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; valid: {', '.join(BACKENDS)}")
    t0 = time.time()
    tr = collect_trials(policy, tasks, trials, views, seed, gripper, render=render)
    t1 = time.time()
    res = run_trials(tr, backend, cfg)
    t2 = time.time()
    per = summarize(tr, res)
    config = {"policy": policy, "tasks": tasks, "trials": trials, "views": parse_views(views), "seed": seed,
              "gripper": gripper, "backend": backend, "exec": dataclasses.asdict(cfg), **xla_flags_config()}
    metrics = {
        "config": config,
        "tasks": per,
        "mean_success": float(np.mean([p["success_rate"] for p in per.values()])),
        "timing_s": {"observe_and_policy": t1 - t0, "execute": t2 - t1},
        "trials": [{"task_id": t.task_id, "view": t.view, "trial": t.trial, "key": t.key,
                    "scene_seed": t.instance.seed, **r} for t, r in zip(tr, res, strict=True)],
        "scenes": {t.task_id: t.instance.to_json() for t in tr},
        "files": [],
    }
    if out_dir:
        stamp = time.strftime("%Y%m%d-%H%M%S")
        run_dir = os.path.join(out_dir, stamp)
        os.makedirs(run_dir, exist_ok=True)
        if video:
            done = set()
            for t in tr:
                if t.task_id in done:
                    continue
                done.add(t.task_id)
                p = write_video(t.instance, t, os.path.join(run_dir, f"{t.task_id}_{policy}.mp4"), cfg)
                metrics["files"].append(p)
        with open(os.path.join(run_dir, "config.json"), "w") as f:
            json.dump(config, f, indent=2)
        metrics["files"] += [os.path.join(run_dir, "config.json"), os.path.join(run_dir, "metrics.json")]
        metrics["out_dir"] = run_dir
        with open(os.path.join(run_dir, "metrics.json"), "w") as f:
            json.dump(metrics, f, indent=2)
    return metrics
