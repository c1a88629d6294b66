"""``vidbot train gapartnet``: the GAPartNet baseline's part-pose estimator on simulator labels, and its release.

Data (GAPartNet's privileged signal, :mod:`envs.part_labels`): for each articulated task and training scene seed
``PART_SEED_OFFSET + i`` (object instances never used by the evaluation), renders of seeded random views with
the joint type, axis and pivot in the camera frame. The release (``gapartnet.safetensors`` + ``gapartnet.json``)
also stores the median travel per joint type (metres for slides, radians for hinges) used by the heuristics.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from tqdm.auto import tqdm

from vidbot_jax import coarse
from vidbot_jax.baselines import gapartnet, release
from vidbot_jax.baselines.samples import ArraySamples

RELEASE_NAME = "gapartnet"


@dataclasses.dataclass(frozen=True)
class GAPartNetTask:
    cfg: gapartnet.GAPartNetConfig = gapartnet.GAPartNetConfig()
    kind: str = "gapartnet"

    def init_params(self, key: jax.Array) -> dict:
        return gapartnet.init_params(self.cfg, key)

    def loss(self, params: dict, batch: dict, rng: jax.Array | None) -> tuple[jax.Array, dict]:
        return gapartnet.loss_fn(params, batch, self.cfg)


class PartSamples(ArraySamples):
    """x (N, S, S, 6), joint_type (N,), axis (N, 3), pivot_offset, handle_offset (N, 3); median travel per joint
    type."""

    def __init__(self, arrays: dict[str, np.ndarray], travel: dict[str, float]) -> None:
        super().__init__(arrays)
        self.travel = travel


@partial(jax.jit, static_argnames=("cfg",))
def _inputs(obs: coarse.Observation, cfg: gapartnet.GAPartNetConfig):
    return jax.vmap(lambda o: gapartnet.net_input(o, cfg))(obs)


def simulate_samples(num_scenes: int, views_per_scene: int, cfg: gapartnet.GAPartNetConfig, seed: int = 0,
                     tasks=None, progress: bool = True) -> PartSamples:
    """Renders ``num_scenes`` training instances per articulated task x ``views_per_scene`` random views."""
    from envs.cameras import observe, random_view
    from envs.instance import build_task
    from envs.part_labels import ARTICULATED_TASKS, JOINT_TYPES, PART_SEED_OFFSET, part_label
    from envs.scene import SEG_PART

    tasks = tasks or ARTICULATED_TASKS
    rows: dict[str, list] = {k: [] for k in ("x", "joint_type", "axis", "pivot_offset", "handle_offset")}
    travel: dict[int, list[float]] = {0: [], 1: []}
    jobs = [(t, i) for i in range(num_scenes) for t in tasks]
    for tid, i in tqdm(jobs, desc="gapartnet data", disable=not progress):
        inst = build_task(tid, PART_SEED_OFFSET + seed * 100_000 + i)
        rng = np.random.default_rng([int(tid[1:]), seed, i, 7])
        for _ in range(views_per_scene):
            cam = random_view(inst.scene, rng)
            o = observe(inst, cam)
            mask = np.asarray(o.seg) == SEG_PART
            if mask.sum() < 20:
                continue  # the part is (nearly) out of view: no label to learn from
            lab = part_label(inst, o.cam_from_world)
            h, w = mask.shape
            rgb, depth, K, mask = coarse.resize_observation(o.rgb, o.depth, o.K, h // 2, w // 2, mask)
            ys, xs = np.nonzero(mask)
            box = np.array([xs.min() - 0.5, ys.min() - 0.5, xs.max() + 0.5, ys.max() + 0.5], np.float32)
            obs = coarse.Observation(rgb=jnp.asarray(rgb)[None], depth=jnp.asarray(depth)[None],
                                     K=jnp.asarray(K)[None], mask=jnp.asarray(mask)[None], bbox=jnp.asarray(box)[None],
                                     text=jnp.zeros((1, 1)))
            x, centroid = _inputs(obs, cfg)
            rows["x"].append(np.asarray(x[0], np.float32))
            rows["joint_type"].append(lab.joint_type)
            rows["axis"].append(lab.axis)
            rows["pivot_offset"].append(lab.pivot - np.asarray(centroid[0]))
            rows["handle_offset"].append(lab.handle - np.asarray(centroid[0]))
            travel[lab.joint_type].append(lab.travel)
    if not rows["x"]:
        raise ValueError("no training view showed the task part")
    arrays = {k: np.stack(v).astype(np.int32 if k == "joint_type" else np.float32) for k, v in rows.items()}
    med = {JOINT_TYPES[k]: float(np.median(v)) if v else 0.0 for k, v in travel.items()}
    return PartSamples(arrays, med)


def small_config() -> gapartnet.GAPartNetConfig:
    return gapartnet.GAPartNetConfig(crop_size=32, channels=(8, 16, 16), hidden=(16,))


def train_gapartnet_main(*, out_dir: str | Path, steps: int = 2000, batch_size: int = 64, seed: int = 0,
                         learning_rate: float = 3e-4, warmup_steps: int = 100, log_every: int = 50,
                         checkpoint_every: int = 1000, small: bool = False, time_budget_s: float | None = None,
                         num_scenes: int = 24, views_per_scene: int = 4, tasks=None, progress: bool = True,
                         **_unused) -> dict[str, Any]:
    """Simulates the labels, trains the estimator, writes the run folder and ``release/``."""
    cfg = small_config() if small else gapartnet.GAPartNetConfig()
    ds = simulate_samples(num_scenes, views_per_scene, cfg, seed, tasks, progress)
    result = release.train_and_release(
        GAPartNetTask(cfg), ds, out_dir, RELEASE_NAME, cfg, steps=steps, batch_size=batch_size, seed=seed,
        learning_rate=learning_rate,
        warmup_steps=warmup_steps, log_every=log_every, checkpoint_every=checkpoint_every,
        time_budget_s=time_budget_s, progress=progress,
        config_extra={"travel": ds.travel, "num_scenes": num_scenes, "views_per_scene": views_per_scene},
        release_extra={"travel": ds.travel, "provenance": {"num_scenes": num_scenes, "seed": seed}})
    return {"kind": "gapartnet", **result, "travel": ds.travel}


def load_release(directory: str | Path) -> tuple[gapartnet.GAPartNetConfig, dict, dict[str, float]]:
    """-> (config, params, {"hinge": rad, "slide": m} median travels)."""
    cfg, params, meta = release.load_release(
        directory, RELEASE_NAME, gapartnet.GAPartNetConfig, gapartnet.init_params,
        "train it with `vidbot train gapartnet --out-dir RUN` and copy RUN/release here")
    return cfg, params, meta["travel"]
