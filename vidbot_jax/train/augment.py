"""Training-time augmentation: the left-right mirror of a sample (camera frame, OpenCV axes).

The mirror image of a scene is another valid scene (a cabinet hinged on the other side, the same verb), so a
sample mirrored through the camera's y-z plane is a new, exactly labelled sample: the image's columns are
reversed (pixel u -> W - 1 - u, pixel centres at integers), the principal point moves to W - 1 - cx, and every
camera-frame point has its x negated. Projection commutes with it: ``project(mirror(p), mirror(K))`` is the
mirrored pixel of ``project(p, K)``. A voxel cube ``[o, o + R v]`` (``tsdf.TSDFVolume``) mirrors to
``[-(o_x + R v), -o_x]`` along x with its x index reversed.

Why: the released models memorised their ~1,200 training clips (experiments/README.md, "The fine model
memorised its clips"); a mirror doubles the distinct samples at no build cost. Each function mirrors one sample
where ``flip`` is true and returns it unchanged where false, so the batched forms are a ``vmap`` with a
per-sample Bernoulli draw (:func:`flip_draws`), inside the jitted loss.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vidbot_jax.coarse import Observation

Array = jax.Array

_X = jnp.array([-1.0, 1.0, 1.0], jnp.float32)
# fold_in data of the mirror draws: a stream of their own, so that a task's other draws (dropout, noise levels)
# are those of an unmirrored run with the same key
_MIRROR_STREAM = 0x6D6972  # "mir"


def flip_draws(rng: Array, batch_size: int, probability: float) -> Array:
    """(B,) bool: which samples of a batch are mirrored (each with ``probability``), drawn from ``rng``'s own
    mirror stream."""
    return jax.random.bernoulli(jax.random.fold_in(rng, _MIRROR_STREAM), probability, (batch_size,))


def mirror_points(points: Array, flip: Array) -> Array:
    """(..., 3) camera-frame points with x negated where ``flip`` (a scalar bool)."""
    return jnp.where(flip, points * _X.astype(points.dtype), points)


def mirror_intrinsics(K: Array, width: int, flip: Array) -> Array:
    """(3, 3) intrinsics of the column-reversed image: cx -> W - 1 - cx (and the skew's sign)."""
    m = K.at[0, 2].set(width - 1 - K[0, 2]).at[0, 1].set(-K[0, 1])
    return jnp.where(flip, m, K)


def mirror_image(image: Array, flip: Array) -> Array:
    """(H, W, ...) image with its columns reversed where ``flip``."""
    return jnp.where(flip, image[:, ::-1], image)


def mirror_box(bbox: Array, width: int, flip: Array) -> Array:
    """(4,) box (u0, v0, u1, v1) (edges, continuous pixels) of the column-reversed image."""
    u0, v0, u1, v1 = bbox[0], bbox[1], bbox[2], bbox[3]
    m = jnp.stack([width - 1 - u1, v0, width - 1 - u0, v1])
    return jnp.where(flip, m, bbox)


def mirror_observation(obs: Observation, flip: Array) -> Observation:
    """One :class:`~vidbot_jax.coarse.Observation` (no batch axis) mirrored where ``flip``."""
    w = obs.rgb.shape[1]
    return obs.replace(rgb=mirror_image(obs.rgb, flip), depth=mirror_image(obs.depth, flip),
                       mask=mirror_image(obs.mask, flip), K=mirror_intrinsics(obs.K, w, flip),
                       bbox=mirror_box(obs.bbox, w, flip))


def mirror_volume(values: Array, origin: Array, voxel_size: Array, flip: Array) -> tuple[Array, Array]:
    """A cube's (R, R, R, ...) values (x index first) and (3,) minimum corner mirrored where ``flip``."""
    r = values.shape[0]
    new_origin = origin.at[0].set(-(origin[0] + r * voxel_size))
    return jnp.where(flip, values[::-1], values), jnp.where(flip, new_origin, origin)


def check_probability(p: float) -> None:
    if not 0.0 <= p <= 1.0:
        raise ValueError(f"mirror_probability must be in [0, 1]; got {p}")


def mirror_coarse_batch(batch, rng: Array, probability: float):
    """A ``train.batches.CoarseBatch`` (leading axis B) with each sample mirrored with ``probability``."""
    flip = flip_draws(rng, batch.contact_points.shape[0], probability)
    return batch.replace(
        obs=jax.vmap(mirror_observation)(batch.obs, flip),
        contact_points=jax.vmap(mirror_points)(batch.contact_points, flip),
        goal_points=jax.vmap(mirror_points)(batch.goal_points, flip),
    )


def mirror_fine_batch(batch, rng: Array, probability: float):
    """A ``train.fine_step.FineBatch`` (leading axis B) with each sample mirrored with ``probability``: the
    trajectory, goal and contact, the network TSDF cube and the object crop."""
    flip = flip_draws(rng, batch.traj.shape[0], probability)
    values, origin = jax.vmap(mirror_volume)(batch.tsdf_values, batch.tsdf_origin, batch.tsdf_voxel_size, flip)
    return batch.replace(
        traj=jax.vmap(mirror_points)(batch.traj, flip), goal=jax.vmap(mirror_points)(batch.goal, flip),
        contact=jax.vmap(mirror_points)(batch.contact, flip), tsdf_values=values, tsdf_origin=origin,
        object_crop=jax.vmap(mirror_image)(batch.object_crop, flip),
    )
