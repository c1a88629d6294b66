"""The release format of a baseline's network: ``<name>.safetensors`` (float16) + ``<name>.json`` (config, extra
statistics such as travel lengths, provenance), checked against the config's parameter shapes on load."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import numpy as np


def save_release(directory: str | Path, name: str, params: dict, cfg, extra: dict[str, Any]) -> Path:
    from safetensors.numpy import save_file

    from vidbot_jax.pretrained import flatten_params
    from vidbot_jax.train.loop import jsonable

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    flat = {k: np.asarray(v, np.float16) for k, v in flatten_params(params).items()}
    save_file(flat, str(d / f"{name}.safetensors"))
    (d / f"{name}.json").write_text(json.dumps({"config": jsonable(cfg), **extra}, indent=1))
    return d


def load_release(directory: str | Path, name: str, cfg_cls: type, init_params: Callable, hint: str
                 ) -> tuple[Any, dict, dict]:
    """-> (config, float32 params, the JSON's other entries); ``FileNotFoundError`` naming the missing file and
    how to make it (``hint``), ``ValueError`` if the shapes do not match the config."""
    from safetensors.numpy import load_file

    from vidbot_jax.pretrained import unflatten_params

    d = Path(directory)
    for f in (f"{name}.json", f"{name}.safetensors"):
        if not (d / f).is_file():
            raise FileNotFoundError(f"{d / f} is missing: {hint}")
    meta = json.loads((d / f"{name}.json").read_text())
    cfg = cfg_cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta.pop("config").items()})
    params = jax.tree.map(lambda a: np.asarray(a, np.float32),
                          unflatten_params(load_file(str(d / f"{name}.safetensors"))))
    want = jax.tree.map(lambda a: a.shape, jax.eval_shape(lambda: init_params(cfg, jax.random.key(0))))
    if want != jax.tree.map(lambda a: a.shape, params):
        raise ValueError(f"{d}: the parameter shapes of {name}.safetensors do not match its {name}.json config")
    return cfg, params, meta


def train_and_release(task, ds, out_dir: str | Path, name: str, cfg, *, steps: int, batch_size: int, seed: int,
                      learning_rate: float, warmup_steps: int, log_every: int, checkpoint_every: int,
                      time_budget_s: float | None, progress: bool, config_extra: dict[str, Any],
                      release_extra: dict[str, Any]) -> dict[str, Any]:
    """A baseline's run: the shared loop (:func:`vidbot_jax.train.loop.fit`) on ``ds``, then its EMA parameters
    as ``<out_dir>/release`` (``release_extra`` plus the provenance: steps, sample count). -> the loop's summary
    (without the state)."""
    from vidbot_jax.train.loop import fit, jsonable, train_config

    tcfg = train_config(steps=steps, batch_size=batch_size, seed=seed, learning_rate=learning_rate,
                        warmup_steps=warmup_steps, log_every=log_every, checkpoint_every=checkpoint_every)
    config = {"task": jsonable(task), "train": jsonable(tcfg), "num_samples": len(ds), **config_extra}
    result = fit(task, ds, tcfg, Path(out_dir), config, time_budget_s=time_budget_s, progress=progress)
    state = result.pop("state")
    extra = dict(release_extra)
    extra["provenance"] = {**extra.get("provenance", {}), "steps": int(state.step), "num_samples": len(ds)}
    save_release(Path(out_dir) / "release", name, jax.device_get(state.ema_params), cfg, extra)
    return result

