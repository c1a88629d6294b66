"""``vidbot train octo``: the Octo-style regression policy on a dataset built by ``vidbot build-dataset``.

Samples: the first frame's object crop + point map relative to the label's start (the hand's first contact),
the instruction embedding, and the label's waypoint displacements. The release is ``octo.safetensors`` +
``octo.json`` (:mod:`vidbot_jax.baselines.release`).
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
from vidbot_jax.baselines import octo, release
from vidbot_jax.train.loop import fit, jsonable, train_config

RELEASE_NAME = "octo"


@dataclasses.dataclass(frozen=True)
class OctoTask:
    cfg: octo.OctoConfig = octo.OctoConfig()
    kind: str = "octo"

    def init_params(self, key: jax.Array) -> dict:
        return octo.init_params(self.cfg, key)

    def loss(self, params: dict, batch: dict, rng: jax.Array | None) -> tuple[jax.Array, dict]:
        return octo.loss_fn(params, batch, self.cfg)


class OctoSamples:
    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        self.arrays = arrays

    def __len__(self) -> int:
        return int(self.arrays["x"].shape[0])

    def batch(self, indices: np.ndarray) -> dict:
        return {k: v[indices] for k, v in self.arrays.items()}


@partial(jax.jit, static_argnames=("cfg",))
def _features(rgb, depth, K, mask, bbox, traj, *, cfg: octo.OctoConfig):
    def one(im, d, k, m, box, tr):
        obs = coarse.Observation(rgb=im, depth=d, K=k, mask=m, bbox=box, text=jnp.zeros((1,)))
        return octo.net_input(obs, tr[0], cfg), octo.targets(tr, cfg)

    return jax.vmap(one)(rgb, depth, K, mask, bbox, traj)


def samples_from_dataset(data: str | Path, cfg: octo.OctoConfig, text_encoder=None, chunk: int = 64) -> OctoSamples:
    from vidbot_jax.data.loader import AffordanceDataset

    ds = AffordanceDataset(str(data))
    if len(ds) == 0:
        raise ValueError(f"{data}: no samples to train on")
    if text_encoder is None:
        from vidbot_jax.text import get_text_encoder

        text_encoder = get_text_encoder()
    out: dict[str, list] = {"x": [], "target": [], "text": []}
    for start in range(0, len(ds), chunk):
        items = [ds[i] for i in range(start, min(start + chunk, len(ds)))]
        padded = items + items[:1] * (chunk - len(items))

        def stack(key, dtype, rows=padded):
            return np.stack([np.asarray(it[key], dtype) for it in rows])

        x, tgt = _features(stack("rgb", np.uint8), stack("depth", np.float32), stack("K", np.float32),
                           stack("object_mask", bool), stack("object_box", np.float32),
                           stack("trajectory", np.float32), cfg=cfg)
        n = len(items)
        out["x"].append(np.asarray(x[:n], np.float32))
        out["target"].append(np.asarray(tgt[:n], np.float32))
        out["text"].append(np.asarray(text_encoder([it["instruction"] for it in items]), np.float32))
    return OctoSamples({k: np.concatenate(v) for k, v in out.items()})


def small_config() -> octo.OctoConfig:
    return octo.OctoConfig(crop_size=32, channels=(8, 16, 16), token_dim=16, num_layers=1, num_heads=2,
                           waypoints=8)


def train_octo_main(*, out_dir: str | Path, data: str, steps: int = 2000, batch_size: int = 64, seed: int = 0,
                    learning_rate: float = 3e-4, warmup_steps: int = 100, log_every: int = 50,
                    checkpoint_every: int = 1000, small: bool = False, time_budget_s: float | None = None,
                    text_encoder=None, progress: bool = True, **_unused) -> dict[str, Any]:
    cfg = small_config() if small else octo.OctoConfig()
    ds = samples_from_dataset(data, cfg, text_encoder)
    task = OctoTask(cfg)
    tcfg = train_config(steps=steps, batch_size=batch_size, seed=seed, learning_rate=learning_rate,
                        warmup_steps=warmup_steps, log_every=log_every, checkpoint_every=checkpoint_every)
    config = {"task": jsonable(task), "train": jsonable(tcfg), "data": str(data), "num_samples": len(ds)}
    result = fit(task, ds, tcfg, Path(out_dir), config, time_budget_s=time_budget_s, progress=progress)
    state = result.pop("state")
    release.save_release(Path(out_dir) / "release", RELEASE_NAME, jax.device_get(state.ema_params), cfg,
                         {"provenance": {"data": str(data), "steps": int(state.step), "num_samples": len(ds)}})
    return {"kind": "octo", **result}


def load_release(directory: str | Path) -> tuple[octo.OctoConfig, dict]:
    cfg, params, _ = release.load_release(
        directory, RELEASE_NAME, octo.OctoConfig, octo.init_params,
        "train it with `vidbot train octo --data DATASET --out-dir RUN` and copy RUN/release here")
    return cfg, params
