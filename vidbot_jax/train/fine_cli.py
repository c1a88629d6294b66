"""The fine-model training run behind ``vidbot train fine`` (eq. 10 on a dataset built by ``vidbot build-dataset``).

    from vidbot_jax.train.fine_cli import train_fine_main
    train_fine_main(data="data/demos", out_dir="runs/fine", steps=20000)

Each dataset sample becomes a :class:`~vidbot_jax.train.fine_step.FineBatch` row: the trajectory label, the
network TSDF (``unknown_free=True``) fused from the sample's frame-0 metric depth, the object crop, the
instruction embedding, and the conditions contact = trajectory start, goal = trajectory end (the labels'
hand centre in the first and last frame; :class:`~vidbot_jax.train.fine_step.FineTask` perturbs and drops the
goal as inference will). The same loop, checkpoints and outputs as the coarse runs (:mod:`vidbot_jax.train.loop`).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vidbot_jax import coarse, fine, tsdf
from vidbot_jax.train.batches import ArraySamples
from vidbot_jax.train.fine_step import FineBatch, FineTask
from vidbot_jax.train.loop import fit, jsonable, run_params_dir, split_samples, train_config
from vidbot_jax.train.optim import OptimConfig
from vidbot_jax.train.warm_start import release_params


class FineSamples(ArraySamples):
    """Host arrays of N fine-model samples (the fields of :class:`FineBatch`, leading axis N)."""

    def batch(self, indices: np.ndarray) -> FineBatch:
        return FineBatch(**super().batch(indices))


@partial(jax.jit, static_argnames=("resolution", "crop"))
def _features(depth, K, rgb, bbox, *, resolution: int, crop: int):
    """Per-sample network TSDF and object crop, vmapped: depth (B, h, w), K (B, 3, 3), rgb (B, h, w, 3) uint8."""
    from vidbot_jax.affordance import object_crop

    def one(d, k, im, box):
        vol = tsdf.tsdf_from_depth(d, k, resolution, unknown_free=True)
        obs = coarse.Observation(rgb=im, depth=d, K=k, mask=jnp.zeros(d.shape, bool), bbox=box,
                                 text=jnp.zeros((1,)))
        return vol.values, vol.origin, vol.voxel_size, object_crop(obs, crop)

    return jax.vmap(one)(depth, K, rgb, bbox)


def _stack(items: list[dict], key: str, dtype) -> np.ndarray:
    return np.stack([np.asarray(it[key], dtype) for it in items])


def fine_samples_from_dataset(data: str | Path, config: fine.FineConfig, text_encoder=None,
                              chunk: int = 64, min_quality_cm: float | None = None) -> FineSamples:
    """Converts a built dataset into :class:`FineSamples` (features computed in jitted chunks)."""
    from vidbot_jax.data.loader import AffordanceDataset

    ds = AffordanceDataset(str(data), min_quality_cm=min_quality_cm)
    if len(ds) == 0:
        raise ValueError(f"{data}: no samples to train on")
    if text_encoder is None:
        from vidbot_jax.text import get_text_encoder

        text_encoder = get_text_encoder()
    out: dict[str, list] = {k: [] for k in ("traj", "tsdf_values", "tsdf_origin", "tsdf_voxel_size",
                                            "object_crop", "text_emb", "goal", "contact")}
    for start in range(0, len(ds), chunk):
        items = [ds[i] for i in range(start, min(start + chunk, len(ds)))]
        padded = items + items[:1] * (chunk - len(items))  # fixed chunk shape: one compilation
        vals, origin, voxel, crops = _features(_stack(padded, "depth", np.float32), _stack(padded, "K", np.float32),
                                               _stack(padded, "rgb", np.uint8),
                                               _stack(padded, "object_box", np.float32),
                                               resolution=config.tsdf_resolution, crop=config.object_crop)
        n = len(items)
        traj = np.stack([it["trajectory"] for it in items]).astype(np.float32)
        out["traj"].append(traj)
        out["tsdf_values"].append(np.asarray(vals[:n], np.float32))
        out["tsdf_origin"].append(np.asarray(origin[:n], np.float32))
        out["tsdf_voxel_size"].append(np.asarray(voxel[:n], np.float32))
        out["object_crop"].append(np.asarray(crops[:n], np.float32))
        out["text_emb"].append(np.asarray(text_encoder([it["instruction"] for it in items]), np.float32))
        out["goal"].append(traj[:, -1])
        out["contact"].append(traj[:, 0])
    return FineSamples({k: np.concatenate(v) for k, v in out.items()})


def small_fine_config() -> fine.FineConfig:
    """A small fine model for CPU smoke runs."""
    return fine.FineConfig(tsdf_unet_features=(8, 16, 16), feature_dim=16, unet_base=8, unet_mults=(1, 2),
                           object_crop=32, vit_dim=32, vit_depth=1, vit_heads=2, cond_dim=64, time_dim=16,
                           cond_heads=2)


def compact_fine_config() -> fine.FineConfig:
    """A ~0.8 M-parameter fine model for CPU-scale training (the default's structure, fewer channels)."""
    return fine.FineConfig(tsdf_unet_features=(8, 16, 32), feature_dim=16, unet_base=16, unet_mults=(2, 4, 8),
                           object_crop=32, vit_dim=64, vit_depth=2, vit_heads=2, vit_patch=8, cond_dim=128,
                           cond_heads=2)


def train_fine_main(
    *,
    out_dir: str | Path,
    data: str,
    steps: int = 20_000,
    batch_size: int = 64,
    seed: int = 0,
    learning_rate: float = OptimConfig.learning_rate,
    warmup_steps: int = OptimConfig.warmup_steps,
    log_every: int = 50,
    checkpoint_every: int = 1000,
    resume: bool = True,
    small: bool = False,
    num_steps: int = 100,
    text_encoder=None,
    stop_after: int | None = None,
    time_budget_s: float | None = None,
    progress: bool = True,
    size: str = "default",
    init_from: str | Path | None = None,
    x0_skip: bool = False,
    val_fraction: float = 0.0,
    val_every: int = 500,
    mirror_probability: float = FineTask.mirror_probability,
    model_overrides: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """Trains the fine model on the dataset folder ``data``; returns a summary (as the coarse runs).
    ``init_from``: a release folder whose fine-model parameters start a fresh run (warm start). ``x0_skip``:
    the preconditioned output (``FineConfig.skip_schedule_steps = num_steps``). ``val_fraction`` /
    ``val_every``: held-out clips scored every ``val_every`` steps, ``params_best/`` the best
    (``vidbot_jax.train.loop``). ``mirror_probability``: share of the training samples mirrored left-right
    (``vidbot_jax.train.augment``). ``model_overrides``: FineConfig fields set on top of the size's config
    (e.g. ``{"cube_half_side": 0.9, "goal_frame": "cube"}``)."""
    model_cfg = (small_fine_config() if small else compact_fine_config() if size == "compact"
                 else fine.FineConfig())
    if x0_skip:
        model_cfg = dataclasses.replace(model_cfg, skip_schedule_steps=num_steps)
    if model_overrides:
        model_cfg = dataclasses.replace(model_cfg, **model_overrides)
    task = FineTask(model=model_cfg, num_steps=num_steps, mirror_probability=mirror_probability)
    ds = fine_samples_from_dataset(data, model_cfg, text_encoder)
    ds, val, split = split_samples(ds, val_fraction)
    cfg = train_config(steps=steps, batch_size=batch_size, seed=seed, learning_rate=learning_rate,
                       warmup_steps=warmup_steps, log_every=log_every, checkpoint_every=checkpoint_every)
    config = {"task": jsonable(task), "train": jsonable(cfg), "data": {"data": str(data), "format": "dataset"},
              "num_samples": len(ds), "devices": [str(d) for d in jax.devices()]}
    if val is not None:
        config["validation"] = split
    init = release_params(init_from, "fine", model_cfg) if init_from is not None else None
    config["init_from"] = None if init_from is None else str(init_from)
    result = fit(task, ds, cfg, Path(out_dir), config, resume=resume, stop_after=stop_after,
                 time_budget_s=time_budget_s, progress=progress, init_params=init, val=val, val_every=val_every)
    state = result.pop("state")
    return {"kind": "fine", "param_count": coarse.param_count(state.params), **result}


def load_trained_fine(run_dir: str | Path, select: str = "best") -> tuple[fine.FineConfig, dict]:
    """-> (model config, EMA parameters) of a finished :func:`train_fine_main` run folder; ``select`` as
    :func:`vidbot_jax.train.loop.run_params_dir`."""
    import json

    from vidbot_jax.train import checkpoint

    run = Path(run_dir)
    config = json.loads((run / "config.json").read_text())
    if config["task"]["kind"] != "fine":
        raise ValueError(f"{run} trained a {config['task']['kind']} model, not the fine model")
    d = config["task"]["model"]
    names = {f for f in fine.FineConfig.__dataclass_fields__}
    cfg = fine.FineConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names})
    return cfg, checkpoint.load_params(run_params_dir(run, select))
