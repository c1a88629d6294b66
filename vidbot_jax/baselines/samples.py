"""Training samples of the baselines from a dataset built by ``vidbot build-dataset``: host arrays behind the
shared loop's ``Samples`` protocol, computed by a jitted per-chunk featuriser."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from vidbot_jax.train.batches import ArraySamples

__all__ = ["ArraySamples", "map_dataset"]


def map_dataset(data: str | Path, featurize: Callable, text_encoder=None, chunk: int = 64
                ) -> tuple[dict[str, np.ndarray], np.ndarray]:
    """Runs ``featurize(rgb, depth, K, mask, bbox, trajectory)`` (batched, one fixed chunk shape: one compilation)
    over the dataset -> (its outputs (a dict) + ``text`` (N, 384) instruction embeddings, trajectories (N, H, 3))."""
    from vidbot_jax.data.loader import AffordanceDataset

    ds = AffordanceDataset(str(data))
    if len(ds) == 0:
        raise ValueError(f"{data}: no samples to train on")
    if text_encoder is None:
        from vidbot_jax.text import get_text_encoder

        text_encoder = get_text_encoder()
    fields = (("rgb", np.uint8), ("depth", np.float32), ("K", np.float32), ("object_mask", bool),
              ("object_box", np.float32), ("trajectory", np.float32))
    out: dict[str, list] = {}
    trajs = []
    for start in range(0, len(ds), chunk):
        items = [ds[i] for i in range(start, min(start + chunk, len(ds)))]
        padded = items + items[:1] * (chunk - len(items))
        args = [np.stack([np.asarray(it[k], t) for it in padded]) for k, t in fields]
        n = len(items)
        for k, v in featurize(*args).items():
            out.setdefault(k, []).append(np.asarray(v[:n]))
        out.setdefault("text", []).append(np.asarray(text_encoder([it["instruction"] for it in items]), np.float32))
        trajs.append(args[-1][:n])
    return {k: np.concatenate(v) for k, v in out.items()}, np.concatenate(trajs)
