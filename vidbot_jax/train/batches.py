"""In-memory coarse training samples and a deterministic epoch sampler.

Sample format (also the ``.npz`` layout read by :func:`load_npz`; arrays share a leading sample axis N and every
image has the goal predictor's input size H x W):

==================  ===================  ====================================================================
key                 shape, dtype         meaning
==================  ===================  ====================================================================
rgb                 (N, H, W, 3) uint8   first frame of the clip
depth               (N, H, W) float32    z-depth, metres, 0 = missing
K                   (N, 3, 3) float32    intrinsics of that H x W image
mask                (N, H, W) bool       object mask
bbox                (N, 4) float32       optional; object box (u0, v0, u1, v1), pixel edges; default: the mask's
instruction         (N,) str             the task, e.g. "open the drawer"
text                (N, 384) float32     optional; sentence embeddings of ``instruction`` (computed if absent)
contact_points      (N, Pc, 3) float32   contact labels, camera frame, metres (hand points in the first frame)
contact_valid       (N, Pc) bool         optional; which rows are real (labels are padded to Pc)
goal_points         (N, Pg, 3) float32   goal labels, camera frame, metres (hand points in the last frame)
goal_valid          (N, Pg) bool         optional
==================  ===================  ====================================================================

This is the minimal format coarse training needs until ``vidbot_jax.data`` provides the extracted dataset;
converting that dataset into these arrays is all the coarse trainer requires.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vidbot_jax.coarse import Observation, mask_bbox

Array = jax.Array

REQUIRED_KEYS = ("rgb", "depth", "K", "mask", "instruction", "contact_points", "goal_points")
ARRAY_KEYS = ("rgb", "depth", "K", "mask", "bbox", "text", "contact_points", "contact_valid", "goal_points",
              "goal_valid")


@struct.dataclass
class CoarseBatch:
    """A batch (leading axis B) of observations with their labels (camera frame, metres)."""

    obs: Observation
    contact_points: Array
    contact_valid: Array
    goal_points: Array
    goal_valid: Array


class CoarseDataset:
    """Numpy arrays of N samples (the table in the module docstring) plus the instruction strings."""

    def __init__(self, arrays: dict[str, np.ndarray], instructions: list[str]) -> None:
        missing = [k for k in ARRAY_KEYS if k not in arrays]
        if missing:
            raise ValueError(f"dataset is missing arrays {missing}")
        n = arrays["rgb"].shape[0]
        for k in ARRAY_KEYS:
            if arrays[k].shape[0] != n:
                raise ValueError(f"{k} has {arrays[k].shape[0]} samples, rgb has {n}")
        if len(instructions) != n:
            raise ValueError(f"{len(instructions)} instructions for {n} samples")
        self.arrays = arrays
        self.instructions = list(instructions)

    def __len__(self) -> int:
        return int(self.arrays["rgb"].shape[0])

    @property
    def image_hw(self) -> tuple[int, int]:
        return tuple(self.arrays["rgb"].shape[1:3])

    def batch(self, indices: np.ndarray) -> CoarseBatch:
        """Host batch (numpy leaves) of the given sample indices."""
        a = {k: v[indices] for k, v in self.arrays.items()}
        obs = Observation(rgb=a["rgb"], depth=a["depth"], K=a["K"], mask=a["mask"], bbox=a["bbox"], text=a["text"])
        return CoarseBatch(obs=obs, contact_points=a["contact_points"], contact_valid=a["contact_valid"],
                           goal_points=a["goal_points"], goal_valid=a["goal_valid"])

    def subset(self, indices: np.ndarray) -> CoarseDataset:
        return CoarseDataset({k: v[indices] for k, v in self.arrays.items()},
                             [self.instructions[int(i)] for i in indices])


def complete_arrays(raw: dict[str, np.ndarray], text_encoder: Callable | None = None) -> CoarseDataset:
    """Fills the optional keys (bbox from masks, valid flags, text embeddings) and casts dtypes."""
    missing = [k for k in REQUIRED_KEYS if k not in raw]
    if missing:
        raise ValueError(f"samples are missing required arrays {missing} (see vidbot_jax.train.batches)")
    a = {
        "rgb": np.asarray(raw["rgb"], np.uint8),
        "depth": np.asarray(raw["depth"], np.float32),
        "K": np.asarray(raw["K"], np.float32),
        "mask": np.asarray(raw["mask"]).astype(bool),
        "contact_points": np.asarray(raw["contact_points"], np.float32),
        "goal_points": np.asarray(raw["goal_points"], np.float32),
    }
    n = a["rgb"].shape[0]
    a["bbox"] = (np.asarray(raw["bbox"], np.float32) if "bbox" in raw
                 else np.stack([mask_bbox(m) for m in a["mask"]]) if n else np.zeros((0, 4), np.float32))
    for kind in ("contact", "goal"):
        key = f"{kind}_valid"
        pts = a[f"{kind}_points"]
        a[key] = np.asarray(raw[key]).astype(bool) if key in raw else np.ones(pts.shape[:2], bool)
    instructions = [str(s) for s in np.asarray(raw["instruction"]).reshape(-1)]
    if "text" in raw:
        a["text"] = np.asarray(raw["text"], np.float32)
    else:
        if text_encoder is None:
            from vidbot_jax.text import get_text_encoder

            text_encoder = get_text_encoder()
        a["text"] = np.asarray(text_encoder(instructions), np.float32).reshape(n, -1)
    return CoarseDataset(a, instructions)


def load_npz(path: str | Path, text_encoder: Callable | None = None) -> CoarseDataset:
    """Reads samples in the module's ``.npz`` layout."""
    with np.load(Path(path), allow_pickle=False) as f:
        raw = {k: f[k] for k in f.files}
    return complete_arrays(raw, text_encoder)


def save_npz(path: str | Path, dataset: CoarseDataset) -> None:
    """Writes a dataset in the module's ``.npz`` layout (compressed)."""
    np.savez_compressed(Path(path), instruction=np.asarray(dataset.instructions), **dataset.arrays)


# ----------------------------------------------------------------------------------------------------------
# Sampling
# ----------------------------------------------------------------------------------------------------------


def batch_indices(seed: int, num_samples: int, batch_size: int, position: int) -> np.ndarray:
    """Indices of the ``position``-th batch (0-based) of a run: epochs of a seeded permutation, last partial batch
    of each epoch dropped. A pure function of its arguments, so the data position is one integer."""
    if batch_size > num_samples:
        raise ValueError(f"batch_size {batch_size} exceeds the number of samples {num_samples}")
    per_epoch = num_samples // batch_size
    epoch, i = divmod(int(position), per_epoch)
    perm = np.random.default_rng(np.random.SeedSequence([int(seed), epoch])).permutation(num_samples)
    return perm[i * batch_size:(i + 1) * batch_size]


def to_device(batch: CoarseBatch) -> CoarseBatch:
    """numpy leaves -> jnp arrays on the default device (use ``sharding.shard_batch`` for a mesh)."""
    return jax.tree_util.tree_map(jnp.asarray, batch)


class ArraySamples:
    """N samples as a dict of host arrays with a common leading axis: the training loop's ``Samples`` protocol
    (``len`` / ``batch(indices)`` -> the dict of the selected rows)."""

    def __init__(self, arrays: dict[str, np.ndarray]) -> None:
        n = {k: v.shape[0] for k, v in arrays.items()}
        if len(set(n.values())) != 1:
            raise ValueError(f"samples disagree on their count: {n}")
        self.arrays = arrays

    def __len__(self) -> int:
        return int(next(iter(self.arrays.values())).shape[0])

    def batch(self, indices: np.ndarray):
        return {k: v[indices] for k, v in self.arrays.items()}

