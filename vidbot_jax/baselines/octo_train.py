"""``vidbot train octo``: the Octo-style regression policy on a dataset built by ``vidbot build-dataset``.

Samples: the first frame's object crop + point map relative to the object's centroid, the instruction
embedding, and the label's waypoints relative to the same centroid (the first one is the hand's first contact).
``--head regression`` (default) or ``--head diffusion`` picks Octo's action head. The release is
``octo.safetensors`` + ``octo.json`` (:mod:`vidbot_jax.baselines.release`); the diffusion variant ships as
``assets/baselines/octo_diffusion``.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from vidbot_jax import coarse
from vidbot_jax.baselines import octo, release
from vidbot_jax.baselines.samples import ArraySamples, map_dataset

RELEASE_NAME = "octo"


@dataclasses.dataclass(frozen=True)
class OctoTask:
    cfg: octo.OctoConfig = octo.OctoConfig()
    kind: str = "octo"

    def init_params(self, key: jax.Array) -> dict:
        return octo.init_params(self.cfg, key)

    def loss(self, params: dict, batch: dict, rng: jax.Array | None) -> tuple[jax.Array, dict]:
        return octo.loss_fn(params, batch, rng, self.cfg)


@partial(jax.jit, static_argnames=("cfg",))
def _features(rgb, depth, K, mask, bbox, traj, *, cfg: octo.OctoConfig):
    def one(im, d, k, m, box, tr):
        obs = coarse.Observation(rgb=im, depth=d, K=k, mask=m, bbox=box, text=jnp.zeros((1,)))
        x, centroid = octo.net_input(obs, cfg)
        return {"x": x, "target": octo.targets(tr, centroid, cfg)}

    return jax.vmap(one)(rgb, depth, K, mask, bbox, traj)


def samples_from_dataset(data: str | Path, cfg: octo.OctoConfig, text_encoder=None, chunk: int = 64
                         ) -> ArraySamples:
    """A built dataset -> samples x (N, S, S, 6), target (N, W, 3) metres from the centroid, text (N, 384)."""
    arrays, _ = map_dataset(data, partial(_features, cfg=cfg), text_encoder, chunk)
    return ArraySamples(arrays)


def small_config(head: str = "regression") -> octo.OctoConfig:
    return octo.OctoConfig(crop_size=32, channels=(8, 16, 16), token_dim=16, num_layers=1, num_heads=2,
                           waypoints=8, head=head, head_hidden=(32,), diffusion_steps=4)


def train_octo_main(*, out_dir: str | Path, data: str, steps: int = 2000, batch_size: int = 64, seed: int = 0,
                    learning_rate: float = 3e-4, warmup_steps: int = 100, log_every: int = 50,
                    checkpoint_every: int = 1000, small: bool = False, time_budget_s: float | None = None,
                    text_encoder=None, progress: bool = True, head: str = "regression", **_unused
                    ) -> dict[str, Any]:
    cfg = small_config(head) if small else octo.OctoConfig(head=head)
    ds = samples_from_dataset(data, cfg, text_encoder)
    result = release.train_and_release(
        OctoTask(cfg), ds, out_dir, RELEASE_NAME, cfg, steps=steps, batch_size=batch_size, seed=seed,
        learning_rate=learning_rate,
        warmup_steps=warmup_steps, log_every=log_every, checkpoint_every=checkpoint_every,
        time_budget_s=time_budget_s, progress=progress,
        config_extra={"data": str(data)}, release_extra={"provenance": {"data": str(data)}})
    return {"kind": "octo", "head": head, **result}


def load_release(directory: str | Path) -> tuple[octo.OctoConfig, dict]:
    cfg, params, _ = release.load_release(
        directory, RELEASE_NAME, octo.OctoConfig, octo.init_params,
        "train it with `vidbot train octo --data DATASET --out-dir RUN` and copy RUN/release here")
    return cfg, params
