"""The affordance dataset format: sharded arrays + JSON metadata, written atomically.

Layout of a dataset folder::

    dataset.json                 schema version, field specs, image size, the build config (incl. seeds)
    shards/shard-00000.npz       arrays of the kept samples of chunk 0, stacked on a leading sample axis
    shards/shard-00000.json      per-sample metadata + per-clip skip records of chunk 0 (the commit marker)
    report.json                  build summary: counts, skips by reason, SfM backends, timing

A *chunk* is a fixed, contiguous range of clip indices (``shard_size`` of them); chunk j always becomes shard j,
so a restarted build knows exactly what is done and never duplicates a clip. Every file is written to a
temporary name in the same folder and moved into place with ``os.replace`` (atomic on POSIX): a killed build
leaves at most stray ``*.tmp-*`` files (removed on restart), never a half-written shard. The ``.json`` is written
after the ``.npz`` and is what marks a shard complete.

Per-sample arrays (frame 0 = the observation frame, camera frame, OpenCV axes, metres):

=============  ===============  =========================================================================
rgb            (H, W, 3) uint8  hand-less (inpainted) frame 0
depth          (H, W) float16   the hand-less frame 0's metric depth (stand-in or the user's model), / ds_0
K              (3, 3) float32   intrinsics, integer pixel centres
object_box     (4,) float32     u0, v0, u1, v1 of object_mask (pixel edges, +-0.5)
object_mask    (H, W) bool      object mask of the hand-less frame 0 (no hole where the hand was)
trajectory     (80, 3) float32  hand trajectory tau (H waypoints)
contact        (100, 3) float32 contact points c
goal           (100, 3) float32 goal points g
quality        () float32       eq. 2 final RMS residual, cm (lower is better)
=============  ===============  =========================================================================

Per-sample JSON: ``clip_id``, ``instruction``, ``task``, ``seeds`` (clip / stand-ins / SfM), ``sfm_backend``,
``quality`` (the filter's measures), ``extraction`` (s_g, reference frame, ds, residuals), ``source``.
"""

from __future__ import annotations

import glob
import json
import os
from typing import Any

import numpy as np

# 2: depth / object_mask are the hand-less frame's (version 1 held frame 0's, with the hand's depth and a
# hand-shaped hole in the mask: inputs a model can cheat with, see vidbot_jax.extraction.noise).
SCHEMA_VERSION = 2
HORIZON, NUM_CONTACT, NUM_GOAL = 80, 100, 100


def field_specs(height: int, width: int) -> dict[str, tuple[str, tuple[int, ...]]]:
    """name -> (numpy dtype, per-sample shape)."""
    return {
        "rgb": ("uint8", (height, width, 3)),
        "depth": ("float16", (height, width)),
        "K": ("float32", (3, 3)),
        "object_box": ("float32", (4,)),
        "object_mask": ("bool", (height, width)),
        "trajectory": ("float32", (HORIZON, 3)),
        "contact": ("float32", (NUM_CONTACT, 3)),
        "goal": ("float32", (NUM_GOAL, 3)),
        "quality": ("float32", ()),
    }


def shard_paths(root: str, index: int) -> tuple[str, str]:
    base = os.path.join(root, "shards", f"shard-{index:05d}")
    return base + ".npz", base + ".json"


def _tmp(path: str) -> str:
    return f"{path}.tmp-{os.getpid()}"


def atomic_write_bytes(path: str, data: bytes) -> None:
    tmp = _tmp(path)
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def atomic_write_json(path: str, obj: Any) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=1).encode())


def atomic_save_npz(path: str, arrays: dict[str, np.ndarray]) -> None:
    tmp = _tmp(path)
    with open(tmp, "wb") as f:
        np.savez(f, **arrays)  # uncompressed: shards are read far more often than written
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def stack_samples(samples: list[dict[str, np.ndarray]], specs: dict) -> dict[str, np.ndarray]:
    """List of per-sample dicts -> dict of stacked arrays with the schema's dtypes (empty list -> 0-length)."""
    out = {}
    for name, (dtype, shape) in specs.items():
        if samples:
            arr = np.stack([np.asarray(s[name]).astype(dtype) for s in samples])
            if arr.shape[1:] != shape:
                raise ValueError(f"field {name!r}: expected per-sample shape {shape}, got {arr.shape[1:]}")
        else:
            arr = np.zeros((0,) + shape, dtype)
        out[name] = arr
    return out


def write_shard(root: str, index: int, samples: list[dict[str, np.ndarray]], sample_meta: list[dict],
                skipped: list[dict], clip_ids: list[int], specs: dict, extra: dict | None = None) -> None:
    """Writes shard ``index`` atomically: the arrays first, then the JSON that commits it."""
    if len(samples) != len(sample_meta):
        raise ValueError("one metadata record per sample")
    npz, js = shard_paths(root, index)
    os.makedirs(os.path.dirname(npz), exist_ok=True)
    atomic_save_npz(npz, stack_samples(samples, specs))
    meta = {"schema_version": SCHEMA_VERSION, "shard": index, "clip_ids": list(map(int, clip_ids)),
            "num_samples": len(samples), "samples": sample_meta, "skipped": skipped}
    meta.update(extra or {})
    atomic_write_json(js, meta)


def completed_shards(root: str) -> dict[int, dict]:
    """{shard index: its JSON} for every committed shard (its .json parses and its .npz exists)."""
    out = {}
    for js in sorted(glob.glob(os.path.join(root, "shards", "shard-*.json"))):
        try:
            with open(js) as f:
                meta = json.load(f)
        except (OSError, json.JSONDecodeError):
            continue
        npz = js[:-5] + ".npz"
        if os.path.exists(npz):
            out[int(meta["shard"])] = meta
    return out


def remove_stale_temporaries(root: str) -> list[str]:
    """Deletes ``*.tmp-*`` files left by a killed build; returns their paths."""
    stale = glob.glob(os.path.join(root, "**", "*.tmp-*"), recursive=True)
    for p in stale:
        try:
            os.remove(p)
        except OSError:
            pass
    return stale
