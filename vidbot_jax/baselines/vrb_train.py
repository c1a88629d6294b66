"""``vidbot train vrb``: the VRB direction network on a dataset built by ``vidbot build-dataset``, and its release.

Samples: the masked object crop of the first frame (the contact predictor's window), the instruction embedding
and the label direction (the hand's post-contact motion projected into the first frame,
:func:`vidbot_jax.baselines.vrb.label_direction`). The same loop, checkpoints and outputs as the other models
(:mod:`vidbot_jax.train.loop`). The release is ``vrb.safetensors`` (float16) plus ``vrb.json`` (config, the
median label displacement used as the line length, provenance).
"""

from __future__ import annotations

import dataclasses
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vidbot_jax import coarse
from vidbot_jax.baselines import release, vrb
from vidbot_jax.baselines.samples import ArraySamples, map_dataset

RELEASE_NAME = "vrb"  # vrb.safetensors + vrb.json


@dataclasses.dataclass(frozen=True)
class VrbTask:
    """The training task (``init_params`` / ``loss`` protocol of the shared loop; hashable)."""

    cfg: vrb.VrbConfig = vrb.VrbConfig()
    kind: str = "vrb"

    def init_params(self, key: jax.Array) -> dict:
        return vrb.init_params(self.cfg, key)

    def loss(self, params: dict, batch: dict, rng: jax.Array | None) -> tuple[jax.Array, dict]:
        return vrb.direction_loss(params, batch["crop"], batch["text"], batch["direction"], batch["valid"],
                                  self.cfg)


class VrbSamples(ArraySamples):
    """crop (N, S, S, 3), text (N, 384), direction (N, 2), valid (N,); the training set's median line length."""

    def __init__(self, arrays: dict[str, np.ndarray], line_length_m: float) -> None:
        super().__init__(arrays)
        self.line_length_m = line_length_m


@partial(jax.jit, static_argnames=("cfg",))
def _features(rgb, depth, K, mask, bbox, traj, *, cfg: vrb.VrbConfig):
    def one(im, d, k, m, box, tr):
        obs = coarse.Observation(rgb=im, depth=d, K=k, mask=m, bbox=box, text=jnp.zeros((1,)))
        direction, valid = vrb.label_direction(tr, k, cfg)
        return {"crop": vrb.crop_input(obs, cfg), "direction": direction, "valid": valid}

    return jax.vmap(one)(rgb, depth, K, mask, bbox, traj)


def samples_from_dataset(data: str | Path, cfg: vrb.VrbConfig, text_encoder=None, chunk: int = 64) -> VrbSamples:
    """A built dataset -> :class:`VrbSamples`."""
    arrays, trajs = map_dataset(data, partial(_features, cfg=cfg), text_encoder, chunk)
    return VrbSamples(arrays, vrb.median_line_length(trajs))


def small_config() -> vrb.VrbConfig:
    """A tiny direction network for tests and CPU smoke runs."""
    return vrb.VrbConfig(crop_size=32, channels=(8, 16, 16), text_dim=16, hidden=(16,))


def train_vrb_main(*, out_dir: str | Path, data: str, steps: int = 2000, batch_size: int = 64, seed: int = 0,
                   learning_rate: float = 3e-4, warmup_steps: int = 100, log_every: int = 50,
                   checkpoint_every: int = 1000, small: bool = False, time_budget_s: float | None = None,
                   text_encoder=None, progress: bool = True, **_unused) -> dict[str, Any]:
    """Trains the VRB direction network; writes the run folder and ``release/`` (see the module docstring)."""
    cfg = small_config() if small else vrb.VrbConfig()
    ds = samples_from_dataset(data, cfg, text_encoder)
    result = release.train_and_release(
        VrbTask(cfg), ds, out_dir, RELEASE_NAME, cfg, steps=steps, batch_size=batch_size, seed=seed,
        learning_rate=learning_rate,
        warmup_steps=warmup_steps, log_every=log_every, checkpoint_every=checkpoint_every,
        time_budget_s=time_budget_s, progress=progress,
        config_extra={"data": str(data), "valid_directions": int(ds.arrays["valid"].sum()),
                      "line_length_m": ds.line_length_m},
        release_extra={"line_length_m": ds.line_length_m, "provenance": {"data": str(data)}})
    return {"kind": "vrb", **result, "line_length_m": ds.line_length_m}


def save_release(directory: str | Path, params: dict, cfg: vrb.VrbConfig, line_length_m: float,
                 provenance: dict) -> Path:
    """float16 safetensors + vrb.json (:mod:`vidbot_jax.baselines.release`)."""
    return release.save_release(directory, RELEASE_NAME, params, cfg,
                                {"line_length_m": float(line_length_m), "provenance": provenance})


def load_release(directory: str | Path) -> tuple[vrb.VrbConfig, dict, float]:
    """-> (config, float32 params, line length in metres); ``FileNotFoundError`` naming what is missing."""
    cfg, params, meta = release.load_release(
        directory, RELEASE_NAME, vrb.VrbConfig, vrb.init_params,
        "train the VRB baseline with `vidbot train vrb --data DATASET --out-dir RUN` and copy RUN/release here")
    return cfg, params, float(meta["line_length_m"])
