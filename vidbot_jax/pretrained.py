"""The shipped checkpoints: trained goal, contact and fine models as float16 safetensors.

Layout of a release folder (default ``<assets>/checkpoints``, ``<assets>`` as in :func:`vidbot_jax.text.assets_dir`)::

    release.json                      model configs, file list, training provenance (data, steps, device, seeds)
    goal-00001-of-00001.safetensors   parameters of pi_c^goal, flattened as "a/b/c" keys
    contact-00001-of-00001.safetensors
    fine-00001-of-00002.safetensors   one model may span several files, each <= ``MAX_FILE_BYTES``
    ...

Parameters are stored in float16 (half the bytes; the models compute in float32, and the round trip changes a
prediction far less than the sampling noise) and cast back to float32 on load. No pickle anywhere.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np

from vidbot_jax import coarse, diffusion, fine
from vidbot_jax.affordance import AffordanceConfig, AffordanceParams

RELEASE_SUBDIR = "checkpoints"
RELEASE_FILE = "release.json"
MODELS = ("goal", "contact", "fine")
MAX_FILE_BYTES = 15 * 2**20  # below the 16 MB per-file limit of the repo and the device transfers
FORMAT_VERSION = 1


def default_release_dir() -> Path:
    from vidbot_jax.text import assets_dir

    return assets_dir() / RELEASE_SUBDIR


def has_release(directory: str | Path | None = None) -> bool:
    d = Path(directory) if directory is not None else default_release_dir()
    return (d / RELEASE_FILE).is_file()


def flatten_params(params: dict, prefix: str = "") -> dict[str, np.ndarray]:
    """Nested dict -> {"a/b/c": array}."""
    out: dict[str, np.ndarray] = {}
    for k, v in params.items():
        name = f"{prefix}/{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten_params(v, name))
        else:
            out[name] = v if isinstance(v, jax.ShapeDtypeStruct) else np.asarray(v)
    return out


def unflatten_params(flat: dict[str, np.ndarray]) -> dict:
    out: dict = {}
    for name, v in flat.items():
        node = out
        *path, leaf = name.split("/")
        for p in path:
            node = node.setdefault(p, {})
        node[leaf] = v
    return out


def _config_dict(cfg) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def _config_from_dict(cls, d: dict):
    names = {f.name for f in dataclasses.fields(cls)}
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items() if k in names})


def model_configs(config: AffordanceConfig) -> dict[str, Any]:
    return {"goal": config.goal, "contact": config.contact, "fine": config.fine}


def init_params(config: AffordanceConfig, key: jax.Array) -> AffordanceParams:
    """Randomly initialised parameters of the three models (tests, CPU smoke runs)."""
    kg, kc, kf = jax.random.split(key, 3)
    from vidbot_jax.train.fine_step import FineTask

    return AffordanceParams(goal=coarse.init_goal(config.goal, kg), contact=coarse.init_contact(config.contact, kc),
                            fine=FineTask(model=config.fine).init_params(kf))


def save_release(directory: str | Path, params: AffordanceParams, config: AffordanceConfig,
                 info: dict[str, Any] | None = None, dtype: str = "float16",
                 sampler: dict[str, Any] | None = None,
                 affordance: dict[str, Any] | None = None) -> dict[str, Any]:
    """Writes the three models' parameters (``dtype``) and ``release.json``; returns the manifest.

    ``sampler``: settings of :class:`vidbot_jax.diffusion.SamplerConfig` that belong to these weights (e.g.
    ``{"smooth_sigma": 2.0}``), applied by :func:`load_release` on top of the caller's sampler.
    ``affordance``: likewise for the ``RELEASE_AFFORDANCE_FIELDS`` of :class:`AffordanceConfig` (e.g.
    ``{"normal_window": 31, "normal_radius": 0.05, "readout": {"contact_depth": "front"}}``)."""
    from safetensors.numpy import save_file

    sampler = check_sampler_overrides(sampler or {})
    affordance = check_affordance_overrides(affordance or {})
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    for old in d.glob("*.safetensors"):
        old.unlink()
    files: dict[str, list[str]] = {}
    for name in MODELS:
        flat = {k: np.ascontiguousarray(np.asarray(jax.device_get(v), np.float32).astype(dtype))
                for k, v in flatten_params(getattr(params, name)).items()}
        chunks: list[dict[str, np.ndarray]] = [{}]
        size = 0
        for k in sorted(flat):
            nbytes = flat[k].nbytes
            if nbytes > MAX_FILE_BYTES:
                raise ValueError(f"{name}/{k}: one tensor of {nbytes} bytes exceeds {MAX_FILE_BYTES}")
            if size + nbytes > MAX_FILE_BYTES:
                chunks.append({})
                size = 0
            chunks[-1][k] = flat[k]
            size += nbytes
        files[name] = []
        for i, chunk in enumerate(chunks):
            fname = f"{name}-{i + 1:05d}-of-{len(chunks):05d}.safetensors"
            save_file(chunk, str(d / fname))
            files[name].append(fname)
    manifest = {
        "format_version": FORMAT_VERSION, "dtype": dtype, "files": files,
        "configs": {k: _config_dict(v) for k, v in model_configs(config).items()},
        "param_counts": {k: coarse.param_count(getattr(params, k)) for k in MODELS},
        "info": info or {},
    }
    if sampler:
        manifest["sampler"] = sampler
    if affordance:
        manifest["affordance"] = affordance
    (d / RELEASE_FILE).write_text(json.dumps(manifest, indent=1))
    return manifest


# guidance.CostOptions fields a release's sampler section may set under "cost_options"
RELEASE_COST_OPTION_FIELDS = ("normal_sign", "normal_soften", "collision_margin_m")


def check_sampler_overrides(overrides: dict[str, Any]) -> dict[str, Any]:
    """A release's sampler settings: scalar fields of ``SamplerConfig``, and ``cost_options`` a dict of
    ``RELEASE_COST_OPTION_FIELDS`` (validated by building a config)."""
    scalar = {f.name for f in dataclasses.fields(diffusion.SamplerConfig)
              if f.type in ("int", "float", "bool", "str", int, float, bool, str)}
    unknown = sorted(set(overrides) - scalar - {"cost_options"})
    if unknown:
        raise ValueError(f"release sampler settings {unknown} are not scalar SamplerConfig fields or "
                         f"'cost_options' (known: {sorted(scalar)})")
    out = _checked_nested(overrides, "cost_options", RELEASE_COST_OPTION_FIELDS, "sampler", "cost options")
    _apply_sampler_overrides(diffusion.SamplerConfig(), out)  # raises on a bad value
    return out


def _checked_nested(overrides: dict[str, Any], key: str, fields: tuple[str, ...], section: str,
                    what: str) -> dict[str, Any]:
    """A copy of a release section's ``overrides`` whose nested ``key`` (if present) is a dict of ``fields``
    only; ValueError otherwise (``section`` and ``what`` name the two in the message)."""
    out = dict(overrides)
    if key in out:
        if not isinstance(out[key], dict):
            raise ValueError(f"release {section} setting {key!r} must be a dict of {list(fields)}; "
                             f"got {out[key]!r}")
        bad = sorted(set(out[key]) - set(fields))
        if bad:
            raise ValueError(f"release {what} {bad} are not supported (known: {list(fields)})")
        out[key] = dict(out[key])
    return out


def _replace_nested(config, overrides: dict[str, Any], key: str):
    """``dataclasses.replace(config, **overrides)`` with ``overrides[key]`` (a dict) replacing fields of
    ``config.<key>`` rather than the whole field."""
    flat = {k: v for k, v in overrides.items() if k != key}
    if key in overrides:
        flat[key] = dataclasses.replace(getattr(config, key), **overrides[key])
    return dataclasses.replace(config, **flat)


def _apply_sampler_overrides(config: diffusion.SamplerConfig, overrides: dict[str, Any]) -> diffusion.SamplerConfig:
    return _replace_nested(config, overrides, "cost_options")


# AffordanceConfig fields a release may set (its "affordance" section): inference settings outside the sampler;
# "readout" holds the coarse.ReadoutConfig fields of RELEASE_READOUT_FIELDS.
RELEASE_AFFORDANCE_FIELDS = ("normal_window", "normal_radius", "readout", "goal_weight_scale", "collide_weight_scale",
                             "normal_weight_scale", "ranking", "ranking_pool")
RELEASE_READOUT_FIELDS = ("contact_depth",)


def check_affordance_overrides(overrides: dict[str, Any]) -> dict[str, Any]:
    """A release's inference settings: ``RELEASE_AFFORDANCE_FIELDS`` only, ``readout`` a dict of
    ``RELEASE_READOUT_FIELDS`` (validated by building a config)."""
    unknown = sorted(set(overrides) - set(RELEASE_AFFORDANCE_FIELDS))
    if unknown:
        raise ValueError(f"release affordance settings {unknown} are not supported (known: "
                         f"{list(RELEASE_AFFORDANCE_FIELDS)})")
    out = _checked_nested(overrides, "readout", RELEASE_READOUT_FIELDS, "affordance", "readout settings")
    _apply_affordance_overrides(AffordanceConfig(), out)  # raises on a bad value
    return out


def _apply_affordance_overrides(config: AffordanceConfig, overrides: dict[str, Any]) -> AffordanceConfig:
    return _replace_nested(config, overrides, "readout")


def _release_section(manifest: dict, name: str, check: Callable[[dict], dict], path: Path) -> dict[str, Any]:
    """A manifest section's settings through ``check`` (``{}`` where absent); a bad one -> ValueError naming
    the file."""
    if not manifest.get(name):
        return {}
    try:
        return check(manifest[name])
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: bad {name!r} settings: {e}") from e


def load_release(directory: str | Path | None = None,
                 base: AffordanceConfig = AffordanceConfig()) -> tuple[AffordanceConfig, AffordanceParams, dict]:
    """-> (config with the release's model configs, and its sampler and affordance settings if it has any, on
    top of ``base``; float32 parameters; manifest)."""
    from safetensors.numpy import load_file

    d = Path(directory) if directory is not None else default_release_dir()
    path = d / RELEASE_FILE
    if not path.is_file():
        raise FileNotFoundError(
            f"no trained checkpoint at {d} ({RELEASE_FILE} missing). Train one (experiments/README.md) or pass "
            "the folder of a release written by vidbot_jax.pretrained.save_release.")
    manifest = json.loads(path.read_text())
    if manifest.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format version {manifest.get('format_version')} != {FORMAT_VERSION}")
    cfgs = manifest["configs"]
    config = dataclasses.replace(
        base, goal=_config_from_dict(coarse.GoalConfig, cfgs["goal"]),
        contact=_config_from_dict(coarse.ContactConfig, cfgs["contact"]),
        fine=_config_from_dict(fine.FineConfig, cfgs["fine"]))
    sampler = _release_section(manifest, "sampler", check_sampler_overrides, path)
    config = dataclasses.replace(config, sampler=_apply_sampler_overrides(config.sampler, sampler))
    config = _apply_affordance_overrides(
        config, _release_section(manifest, "affordance", check_affordance_overrides, path))
    trees = {}
    for name, files in _model_files(d, manifest, path).items():
        flat: dict[str, np.ndarray] = {}
        for fpath in files:
            flat.update(load_file(str(fpath)))
        trees[name] = unflatten_params({k: v.astype(np.float32) for k, v in flat.items()})
    params = AffordanceParams(**trees)
    _check_shapes(params, config)
    return config, params, manifest


# manifest sections that change what a release predicts (the rest is training provenance and notes)
RELEASE_DIGEST_SECTIONS = ("configs", "sampler", "affordance")


def release_digest(directory: str | Path | None = None) -> str:
    """SHA-256 (hex) of what a release predicts with: its weight files' bytes and the manifest's
    ``RELEASE_DIGEST_SECTIONS``, not its provenance. Two folders with the same digest give the same predictions,
    so benchmark runs made with either measure the same thing (``experiments/pool_runs.py``)."""
    import hashlib

    d = Path(directory) if directory is not None else default_release_dir()
    path = d / RELEASE_FILE
    if not path.is_file():
        raise FileNotFoundError(f"no release at {d} ({RELEASE_FILE} missing)")
    manifest = json.loads(path.read_text())
    what = {k: manifest.get(k) for k in RELEASE_DIGEST_SECTIONS}
    what["files"] = {name: [hashlib.sha256(f.read_bytes()).hexdigest() for f in files]
                     for name, files in _model_files(d, manifest, path).items()}
    return hashlib.sha256(json.dumps(what, sort_keys=True).encode()).hexdigest()


def _model_files(d: Path, manifest: dict, path: Path) -> dict[str, list[Path]]:
    """{model: its weight files in the release folder ``d``}, as ``manifest`` (read from ``path``) lists them;
    FileNotFoundError naming a missing one."""
    out = {}
    for name in MODELS:
        out[name] = [d / fname for fname in manifest["files"][name]]
        for fpath in out[name]:
            if not fpath.is_file():
                raise FileNotFoundError(f"{fpath} listed in {path} is missing")
    return out


def _check_shapes(params: AffordanceParams, config: AffordanceConfig) -> None:
    """The loaded trees must match the configs' parameter shapes exactly (catches a stale or mixed release)."""
    expected = jax.eval_shape(lambda k: init_params(config, k), jax.random.key(0))
    for name in MODELS:
        exp = {k: v.shape for k, v in flatten_params(getattr(expected, name)).items()}
        got = {k: v.shape for k, v in flatten_params(getattr(params, name)).items()}
        if exp != got:
            missing = sorted(set(exp) - set(got))[:3]
            extra = sorted(set(got) - set(exp))[:3]
            bad = sorted(k for k in set(exp) & set(got) if exp[k] != got[k])[:3]
            raise ValueError(f"checkpoint {name!r} does not match its config: missing {missing}, unexpected "
                             f"{extra}, wrong shapes {bad}")
