"""The coarse training loop behind ``vidbot train coarse`` (the CLI itself belongs to ``vidbot_jax.cli``).

    from vidbot_jax.train.coarse_cli import train_coarse_main
    train_coarse_main("goal", data="samples.npz", out_dir="runs/goal", steps=20000)

Writes under ``out_dir``: ``checkpoints/<step>/`` (Orbax, the full TrainState: resumable), ``log.jsonl`` (one
JSON line of metrics per ``log_every`` steps), ``config.json``, ``losses.png`` and ``params_ema/`` (the EMA
parameters only: what ships). Re-running the same command resumes from the latest checkpoint (same step,
optimiser state, EMA, data position and PRNG stream), so an interrupted run ends with the parameters an
uninterrupted one would have had.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any

import jax
import numpy as np

from vidbot_jax import coarse
from vidbot_jax.train import batches, checkpoint
from vidbot_jax.train.coarse_step import CoarseTask
from vidbot_jax.train.loop import fit, jsonable, run_params_dir, split_samples, train_config
from vidbot_jax.train.optim import OptimConfig
from vidbot_jax.train.warm_start import release_params


def make_task(kind: str, image_hw: tuple[int, int], small: bool = False, size: str = "default",
              mirror_probability: float = CoarseTask.mirror_probability) -> CoarseTask:
    """The task for a dataset of (H, W) images: default configs at that size (``size="compact"``: the CPU-scale
    ones; ``small``: tiny ones for tests)."""
    h, w = image_hw
    if size == "compact":
        goal, contact = coarse.compact_goal_config(h, w), coarse.compact_contact_config()
    elif small:
        goal, contact = coarse.tiny_goal_config(h, w), coarse.tiny_contact_config()
    else:
        goal, contact = coarse.GoalConfig(height=h, width=w), coarse.ContactConfig()
    return CoarseTask(kind, goal, contact, mirror_probability=mirror_probability)


def model_config_from_dict(kind: str, d: dict) -> coarse.GoalConfig | coarse.ContactConfig:
    """Rebuilds a model config from its JSON form (lists back to tuples)."""
    cls = coarse.GoalConfig if kind == "goal" else coarse.ContactConfig
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names})


def load_trained(run_dir: str | Path, kind: str, select: str = "best"):
    """-> (model config, EMA parameters) of a finished ``train_coarse_main`` run folder; ``select`` (see
    :func:`vidbot_jax.train.loop.run_params_dir`): "best" = the lowest validation loss where the run held
    samples out, else the last; "last" = the last."""
    run = Path(run_dir)
    config = json.loads((run / "config.json").read_text())
    if config["task"]["kind"] != kind:
        raise ValueError(f"{run} trained a {config['task']['kind']} predictor, not {kind}")
    cfg = model_config_from_dict(kind, config["task"][kind])
    return cfg, checkpoint.load_params(run_params_dir(run, select))


def resize_samples(arrays: dict[str, np.ndarray], height: int, width: int) -> dict[str, np.ndarray]:
    """Resizes every sample's rgb / depth / mask to (height, width), scaling K and the boxes (pixel edges);
    the 3D labels do not change."""
    out = dict(arrays)
    rgb, depth, K, mask = [], [], [], []
    for i in range(arrays["rgb"].shape[0]):
        r, d, k, m = coarse.resize_observation(arrays["rgb"][i], arrays["depth"][i], arrays["K"][i], height, width,
                                               arrays["mask"][i])
        rgb.append(r)
        depth.append(d)
        K.append(k)
        mask.append(m)
    h0, w0 = arrays["rgb"].shape[1:3]
    out.update(rgb=np.stack(rgb), depth=np.stack(depth), K=np.stack(K), mask=np.stack(mask))
    if "bbox" in arrays:
        s = np.asarray([width / w0, height / h0, width / w0, height / h0], np.float32)
        out["bbox"] = ((arrays["bbox"] + 0.5) * s - 0.5).astype(np.float32)
    return out


def load_dataset(data: str | None, synthetic: int, seed: int, image_hw: tuple[int, int], text_encoder=None,
                 resize_hw: tuple[int, int] | None = None):
    """An ``.npz`` of samples (``batches`` layout), a dataset folder, or ``synthetic`` ray-cast samples of size
    ``image_hw``. ``resize_hw``: resize the loaded samples' images to this (H, W) (CPU-scale runs)."""
    if data is not None:
        if Path(data).is_dir():
            from vidbot_jax.data.loader import AffordanceDataset, to_coarse_arrays

            arrays, instructions = to_coarse_arrays(AffordanceDataset(str(data)))
            if resize_hw is not None and tuple(resize_hw) != arrays["rgb"].shape[1:3]:
                arrays = resize_samples(arrays, *resize_hw)
            return batches.complete_arrays(dict(arrays, instruction=np.asarray(instructions)), text_encoder), {
                "data": str(data), "format": "dataset", "resize_hw": resize_hw}
        ds = batches.load_npz(data, text_encoder)
        if resize_hw is not None and tuple(resize_hw) != ds.image_hw:
            ds = batches.CoarseDataset(resize_samples(ds.arrays, *resize_hw), ds.instructions)
        return ds, {"data": str(data), "resize_hw": resize_hw}
    if synthetic <= 0:
        raise ValueError("give data (an .npz of samples) or synthetic > 0")
    from vidbot_jax.train import synthetic_coarse

    cfg = synthetic_coarse.SyntheticConfig(height=image_hw[0], width=image_hw[1])
    ds, meta = synthetic_coarse.make_samples(synthetic, seed, cfg, text_encoder)
    return ds, {"synthetic": synthetic, "synthetic_seed": seed}


def train_coarse_main(
    kind: str,
    *,
    out_dir: str | Path,
    data: str | None = None,
    synthetic: int = 0,
    steps: int = 20_000,
    batch_size: int = 64,
    seed: int = 0,
    learning_rate: float = OptimConfig.learning_rate,
    warmup_steps: int = OptimConfig.warmup_steps,
    log_every: int = 50,
    checkpoint_every: int = 1000,
    resume: bool = True,
    small: bool = False,
    image_hw: tuple[int, int] = coarse.GOAL_INPUT_HW,
    text_encoder=None,
    stop_after: int | None = None,
    time_budget_s: float | None = None,
    progress: bool = True,
    size: str = "default",
    init_from: str | Path | None = None,
    resize_hw: tuple[int, int] | None = None,
    val_fraction: float = 0.0,
    val_every: int = 500,
    mirror_probability: float = CoarseTask.mirror_probability,
) -> dict[str, Any]:
    """Trains the ``kind`` ("goal" | "contact") predictor; returns a summary (final metrics, paths, timings).

    ``stop_after``: stop (with a checkpoint) once this many steps are done, as if the run were killed there;
    the schedule still spans ``steps``. ``time_budget_s``: likewise stop (with a checkpoint) once the loop has
    run this long; a re-run resumes. ``image_hw`` only applies to synthetic data (a dataset brings its own size).
    ``data``: an ``.npz`` of samples (``batches`` layout) or a folder built by ``vidbot build-dataset``.
    ``init_from``: a release folder (``pretrained.save_release``) whose ``kind`` parameters start a fresh run
    (fine-tuning the shipped checkpoint on new data); the optimiser and the schedule start afresh.
    ``val_fraction``: hold out this share of the samples (``loop.holdout_split``) and score the EMA parameters
    on them every ``val_every`` steps; ``params_best/`` keeps the best (``vidbot_jax.train.loop``).
    ``mirror_probability``: share of the training samples mirrored left-right (``vidbot_jax.train.augment``).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ds, data_meta = load_dataset(data, synthetic, seed, image_hw, text_encoder, resize_hw)
    task = make_task(kind, ds.image_hw, small, size, mirror_probability)
    ds, val, split = split_samples(ds, val_fraction)
    cfg = train_config(steps=steps, batch_size=batch_size, seed=seed, learning_rate=learning_rate,
                       warmup_steps=warmup_steps, log_every=log_every, checkpoint_every=checkpoint_every)
    config = {"task": jsonable(task), "train": jsonable(cfg), "data": data_meta, "num_samples": len(ds),
              "devices": [str(d) for d in jax.devices()]}
    if val is not None:
        config["validation"] = split
    init = release_params(init_from, kind) if init_from is not None else None
    config["init_from"] = None if init_from is None else str(init_from)
    result = fit(task, ds, cfg, out, config, resume=resume, stop_after=stop_after, time_budget_s=time_budget_s,
                 progress=progress, init_params=init, val=val, val_every=val_every)
    state = result.pop("state")
    return {
        "kind": kind,
        "param_count": coarse.param_count(state.params),
        **result,
    }
