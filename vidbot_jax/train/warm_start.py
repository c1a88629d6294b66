"""Warm starts: a fresh training run that begins from given parameters (e.g. a shipped release's) instead of a
random initialisation. The optimiser state, step counter and schedule restart; the data stream and PRNG stream are
those of the run's seed, so a warm-started run is as reproducible (and as resumable) as a cold one."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vidbot_jax.train import sharding
from vidbot_jax.train.coarse_step import TrainConfig, as_transformation
from vidbot_jax.train.state import TrainState


def release_params(directory: str | Path, kind: str, model_config: Any = None) -> dict:
    """The float32 parameters of model ``kind`` ("goal" | "contact" | "fine") in a release folder (warm starts).
    ValueError if the folder holds no release, or if ``model_config`` (the run's config of that model) differs
    from the release's in a field that changes what the parameters compute without changing their shapes
    (the fine model's output preconditioning, ``skip_schedule_steps``: warm-starting a preconditioned release
    without ``--x0-skip`` would train it as a different function)."""
    from vidbot_jax import pretrained

    try:
        config, params, _ = pretrained.load_release(directory)
    except (FileNotFoundError, ValueError) as e:
        raise ValueError(f"--init-from {directory}: {e}") from None
    if kind == "fine" and model_config is not None:
        want, got = model_config.skip_schedule_steps, config.fine.skip_schedule_steps
        if want != got:
            hint = "pass --x0-skip" if got else "drop --x0-skip"
            raise ValueError(f"--init-from {directory}: its fine model has skip_schedule_steps={got}, this run "
                             f"{want} (the output preconditioning); {hint}")
    return getattr(params, kind)


def warm_start(state: TrainState, params: Any, cfg: TrainConfig, mesh) -> TrainState:
    """A fresh ``state`` (step 0) whose parameters and EMA are ``params`` (float32, replicated on ``mesh``); the
    optimiser state restarts. ValueError naming the first mismatching leaf if the tree differs from the task's."""
    want = {jax.tree_util.keystr(k): tuple(v.shape) for k, v in jax.tree_util.tree_leaves_with_path(state.params)}
    got = {jax.tree_util.keystr(k): tuple(np.shape(v)) for k, v in jax.tree_util.tree_leaves_with_path(params)}
    if set(want) != set(got):
        missing, extra = sorted(set(want) - set(got))[:3], sorted(set(got) - set(want))[:3]
        raise ValueError(f"init_params do not match the model: missing {missing}, unexpected {extra}")
    bad = [k for k in want if want[k] != got[k]][:3]
    if bad:
        raise ValueError(f"init_params do not match the model's shapes at {bad}: "
                         f"expected {[want[k] for k in bad]}, got {[got[k] for k in bad]}")
    params = jax.tree.map(lambda p, ref: jnp.asarray(p, ref.dtype), params, state.params)
    fresh = TrainState.create(params, as_transformation(cfg.optim), state.rng)
    return jax.device_put(fresh, sharding.replicated(mesh))
