"""``vidbot train gflow``: the GFlow baseline's flow network on simulator flow labels, and its release.

Data (GFlow's privileged signal: ground-truth depth, camera and object poses from the simulator): for each of the
13 tasks and training scene seed ``GFLOW_SEED_OFFSET + seed * 100_000 + i`` (instances never used by the
evaluation, the demonstrations, GAPartNet or Where2Act), seeded random views rendered at the model's input size.
A view's sampled points (:func:`vidbot_jax.baselines.gflow.featurize`, the object mask = the task part's
segmentation, as at evaluation) get their flow over the task's motion from ``q0`` to the goal
(:func:`flow_labels`): the task part's points move rigidly with its body (the joint driven through the
interpolated DoF by forward kinematics; a free object lifted straight up by the goal height, as the oracle does),
every other point stays (zero flow). The release is ``gflow.safetensors`` + ``gflow.json``.
"""

from __future__ import annotations

import dataclasses
import time
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from vidbot_jax import coarse
from vidbot_jax.baselines import gflow, release
from vidbot_jax.baselines.samples import ArraySamples

RELEASE_NAME = "gflow"
GFLOW_SEED_OFFSET = 4_000_000  # evaluation: small seeds; demos 1e6+; GAPartNet 2e6+; Where2Act 3e6+


@dataclasses.dataclass(frozen=True)
class GFlowTask:
    cfg: gflow.GFlowConfig = gflow.GFlowConfig()
    kind: str = "gflow"

    def init_params(self, key: jax.Array) -> dict:
        return gflow.init_params(self.cfg, key)

    def loss(self, params: dict, batch: dict, rng: jax.Array | None) -> tuple[jax.Array, dict]:
        return gflow.loss_fn(params, batch, self.cfg)


def motion_dofs(instance, keyframes: int) -> np.ndarray:
    """(T,) DoF values of the task's motion, uniform in progress from ``q0`` to the goal (rad / m; free objects:
    the lift height)."""
    return instance.q0 + (instance.spec.goal - instance.q0) * np.linspace(0.0, 1.0, keyframes)


def flow_labels(instance, cam_from_world, points: np.ndarray, moving: np.ndarray, keyframes: int) -> np.ndarray:
    """Ground-truth flow (N, T, 3) (camera frame, metres, flow[:, 0] = 0) of camera-frame ``points`` (N, 3) over
    the task motion; ``moving`` (N,) bool marks the points on the task part / object, the others stay."""
    T = np.asarray(cam_from_world, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    p_w = (np.asarray(points, np.float64) - t) @ R  # world
    R0, t0 = instance.part_pose()
    local = (p_w - t0) @ R0  # part body frame
    out = np.zeros((len(p_w), keyframes, 3))
    for k, q in enumerate(motion_dofs(instance, keyframes)):
        Rk, tk = instance.part_pose(q)
        out[:, k] = ((local @ Rk.T + tk) - p_w) @ R.T
    out[~np.asarray(moving, bool)] = 0.0
    out[:, 0] = 0.0
    return out.astype(np.float32)


@partial(jax.jit, static_argnames=("cfg",))
def _featurize(obs: coarse.Observation, key: jax.Array, cfg: gflow.GFlowConfig) -> dict:
    return gflow.featurize(obs, key, cfg)


def view_sample(instance, view, text: np.ndarray, key: jax.Array, cfg: gflow.GFlowConfig,
                min_pixels: int = 20) -> dict[str, np.ndarray] | None:
    """One rendered view (a ``CameraView`` or an evaluation view index) -> its sample (feats (N, 7), valid (N,),
    text (384,), flow (N, T, 3), plus points (N, 3) camera frame and the observation), or None when the task
    part shows fewer than ``min_pixels`` pixels."""
    from envs.cameras import observe
    from envs.scene import SEG_PART

    h, w = coarse.GOAL_INPUT_HW
    o = observe(instance, view, width=w, height=h)
    mask = np.asarray(o.seg) == SEG_PART
    if mask.sum() < min_pixels:
        return None
    obs = coarse.Observation(rgb=jnp.asarray(o.rgb), depth=jnp.asarray(o.depth), K=jnp.asarray(o.K),
                             mask=jnp.asarray(mask), bbox=jnp.asarray(coarse.mask_bbox(mask)),
                             text=jnp.asarray(text, jnp.float32))
    f = jax.device_get(_featurize(obs, key, cfg))
    flow = flow_labels(instance, o.cam_from_world, f["points"], f["on_object"], cfg.keyframes)
    flow[~f["valid"]] = 0.0
    return {"feats": f["feats"], "valid": f["valid"], "text": np.asarray(text, np.float32), "flow": flow,
            "points": f["points"], "on_object": f["on_object"], "observation": o}


def simulate_samples(num_scenes: int, views_per_scene: int, cfg: gflow.GFlowConfig, seed: int = 0, tasks=None,
                     text_encoder=None, progress: bool = True) -> tuple[ArraySamples, dict[str, Any]]:
    """Renders ``num_scenes`` training instances per task x ``views_per_scene`` random views -> (samples feats
    (M, N, 7), valid (M, N), text (M, 384), flow (M, N, T, 3); statistics: counts, seconds per view, median
    end-point flow of the moving points per task)."""
    from envs.cameras import random_view
    from envs.instance import build_task
    from envs.tasks import TASK_IDS, get_task

    tasks = tuple(tasks or TASK_IDS)
    if text_encoder is None:
        from vidbot_jax.text import get_text_encoder

        text_encoder = get_text_encoder()
    texts = dict(zip(tasks, np.asarray(text_encoder([get_task(t).instruction for t in tasks]), np.float32),
                     strict=True))
    keep = ("feats", "valid", "text", "flow")
    rows: dict[str, list] = {k: [] for k in keep}
    travel: dict[str, list[float]] = {t: [] for t in tasks}
    skipped = 0
    t0 = time.perf_counter()
    jobs = [(t, i) for i in range(num_scenes) for t in tasks]
    for tid, i in tqdm(jobs, desc="gflow data", disable=not progress):
        inst = build_task(tid, GFLOW_SEED_OFFSET + seed * 100_000 + i)
        rng = np.random.default_rng([int(tid[1:]), seed, i, 11])
        for _ in range(views_per_scene):
            key = jax.random.key(int(rng.integers(2**31)))
            s = view_sample(inst, random_view(inst.scene, rng), texts[tid], key, cfg)
            if s is None:
                skipped += 1  # the part is (nearly) out of view: no label to learn from
                continue
            for k in keep:
                rows[k].append(s[k])
            mv = s["on_object"] & s["valid"]
            travel[tid].append(float(np.median(np.linalg.norm(s["flow"][mv, -1], axis=-1))))
    if not rows["feats"]:
        raise ValueError("no training view showed the task part")
    arrays = {k: np.stack(v) for k, v in rows.items()}
    n = len(arrays["feats"])
    stats = {"num_samples": n, "skipped_views": skipped, "seconds_per_view": (time.perf_counter() - t0) / max(
        n + skipped, 1), "median_end_flow_m": {t: float(np.median(v)) for t, v in travel.items() if v}}
    return ArraySamples(arrays), stats


def small_config() -> gflow.GFlowConfig:
    return gflow.GFlowConfig(num_points=128, keyframes=8, point_hidden=(32, 64), knn=8, local_dim=32, global_dim=64,
                             head_hidden=(64,))


def train_gflow_main(*, out_dir: str | Path, steps: int = 2000, batch_size: int = 32, seed: int = 0,
                     learning_rate: float = 3e-4, warmup_steps: int = 100, log_every: int = 50,
                     checkpoint_every: int = 1000, small: bool = False, time_budget_s: float | None = None,
                     num_scenes: int = 24, views_per_scene: int = 4, tasks=None, text_encoder=None,
                     progress: bool = True, **_unused) -> dict[str, Any]:
    """Simulates the flow labels, trains the flow network, writes the run folder and ``release/``. -> the loop's
    summary + ``data`` statistics."""
    cfg = small_config() if small else gflow.GFlowConfig()
    ds, stats = simulate_samples(num_scenes, views_per_scene, cfg, seed, tasks, text_encoder, progress)
    prov = {"num_scenes": num_scenes, "views_per_scene": views_per_scene, "seed": seed,
            "seed_offset": GFLOW_SEED_OFFSET, "tasks": list(tasks) if tasks else "all"}
    result = release.train_and_release(
        GFlowTask(cfg), ds, out_dir, RELEASE_NAME, cfg, steps=steps, batch_size=min(batch_size, len(ds)),
        seed=seed, learning_rate=learning_rate, warmup_steps=warmup_steps, log_every=log_every,
        checkpoint_every=checkpoint_every, time_budget_s=time_budget_s, progress=progress,
        config_extra={**prov, "data": stats}, release_extra={"provenance": prov, "data": stats})
    return {"kind": "gflow", **result, "data": stats}


def load_release(directory: str | Path) -> tuple[gflow.GFlowConfig, dict]:
    """-> (config, params) of a ``gflow`` release folder."""
    cfg, params, _ = release.load_release(
        directory, RELEASE_NAME, gflow.GFlowConfig, gflow.init_params,
        "train it with `vidbot train gflow --out-dir RUN` and copy RUN/release here")
    return cfg, params
