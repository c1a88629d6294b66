"""Training of the fine model (eq. 10): x0 L2 loss with condition dropout for classifier-free guidance.

The step, optimiser, EMA, sharding and checkpointing are the shared ones of ``vidbot_jax.train`` (the coarse
and fine tasks expose the same ``init_params(key)`` / ``loss(params, batch, rng)`` protocol).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vidbot_jax import diffusion, fine, tsdf
from vidbot_jax.train import augment

Array = jax.Array


@struct.dataclass
class FineBatch:
    """One batch of fine-model training samples (camera frame of each sample's observation, metres).

    traj (B, H, 3); tsdf_values (B, R, R, R) network TSDF (``unknown_free=True``), tsdf_origin (B, 3),
    tsdf_voxel_size (B,); object_crop (B, S, S, 3) float in [0, 1]; text_emb (B, 384); goal, contact (B, 3).
    """

    traj: Array
    tsdf_values: Array
    tsdf_origin: Array
    tsdf_voxel_size: Array
    object_crop: Array
    text_emb: Array
    goal: Array
    contact: Array


@dataclasses.dataclass(frozen=True)
class FineTask:
    """The fine model and its diffusion/loss settings (hashable: a static argument)."""

    model: fine.FineConfig = fine.FineConfig()
    num_steps: int = 100
    cond_dropout: float = 0.1
    # At inference the goal condition is a predicted goal (a few cm off) or, for ablation V1, absent (the
    # contact stands in): train for both.
    goal_noise_m: float = 0.02
    goal_dropout: float = 0.1
    # Share of the training samples mirrored left-right (train.augment; not in the evaluation loss).
    mirror_probability: float = 0.5
    kind: str = "fine"

    def __post_init__(self):
        fine.check_schedule(self.model, self.num_steps)
        augment.check_probability(self.mirror_probability)

    @property
    def model_config(self) -> fine.FineConfig:
        return self.model

    def init_params(self, key: Array) -> dict:
        c = self.model
        r = c.tsdf_resolution
        zeros = lambda *s: jnp.zeros((1, *s), jnp.float32)  # noqa: E731
        return fine.FineModel(c).init(
            key, zeros(c.horizon, 3), jnp.zeros((1,), jnp.int32), zeros(r, r, r), zeros(3), jnp.ones((1,)),
            zeros(c.object_crop, c.object_crop, 3), zeros(c.text_dim), zeros(3), zeros(3), zeros(3), jnp.ones((1,)),
        )

    def loss(self, params: dict, batch: FineBatch, rng: Array | None) -> tuple[Array, dict]:
        """Mean over the batch of ||tau_hat - tau_bar0||^2 in the normalised cube (eq. 10), k ~ U{0..K-1}.

        With ``rng=None`` (evaluation) k is spread evenly over the steps, noise is drawn from a fixed key and no
        condition is dropped.
        """
        err, radius = self.squared_errors(params, batch, rng)
        loss = jnp.mean(err)
        metres = jnp.sqrt(err) * radius[:, None]
        return loss, {"loss": loss, "x0_error_m": jnp.mean(metres)}

    def squared_errors(self, params: dict, batch: FineBatch, rng: Array | None) -> tuple[Array, Array]:
        """-> (per-waypoint squared x0 errors (B, H) in the normalised cube, the cubes' radii (B,) in metres):
        what :meth:`loss` averages (row b at noise level k = b K // B with ``rng=None``)."""
        schedule = diffusion.cosine_schedule(self.num_steps)
        b = batch.traj.shape[0]
        if rng is not None and self.mirror_probability > 0:
            batch = augment.mirror_fine_batch(batch, rng, self.mirror_probability)
        goal = batch.goal
        if rng is not None:
            key_k, key_noise, key_drop, key_goal, key_gdrop = jax.random.split(rng, 5)
            goal = goal + self.goal_noise_m * jax.random.normal(key_goal, goal.shape)
            no_goal = jax.random.bernoulli(key_gdrop, self.goal_dropout, (b,))
            goal = jnp.where(no_goal[:, None], batch.contact, goal)
        nz = jax.vmap(lambda c, g: fine.trajectory_normalizer(self.model, c, g))(batch.contact, goal)
        x0 = jax.vmap(lambda n, t: n.normalize(t))(nz, batch.traj)
        if rng is None:
            k = (jnp.arange(b) * self.num_steps // max(b, 1)).astype(jnp.int32)
            noise = jax.random.normal(jax.random.key(0), x0.shape)
            drop = jnp.zeros((b,), bool)
        else:
            k = jax.random.randint(key_k, (b,), 0, self.num_steps)
            noise = jax.random.normal(key_noise, x0.shape)
            drop = jax.random.bernoulli(key_drop, self.cond_dropout, (b,))
        x_k = diffusion.q_sample(schedule, x0, k, noise)
        x_k = x_k.at[:, 0, :].set(x0[:, 0, :])  # the start is pinned at sampling time (inpainting)
        pred = fine.FineModel(self.model).apply(
            params, x_k, k, batch.tsdf_values, batch.tsdf_origin, batch.tsdf_voxel_size, batch.object_crop,
            batch.text_emb, goal, batch.contact, nz.centre, nz.radius, drop,
        )
        return jnp.sum((pred - x0) ** 2, axis=-1), nz.radius


def make_batch(traj, depth, K, object_crop, text_emb, goal, contact, resolution: int = 32) -> FineBatch:
    """Builds a FineBatch from per-sample observations (fuses each depth map into the network TSDF).

    traj (B, H, 3); depth (B, h, w) metres; K (B, 3, 3); object_crop (B, S, S, 3) in [0, 1]; text_emb (B, 384);
    goal, contact (B, 3).
    """
    vols = [tsdf.tsdf_from_depth(d, k, resolution, unknown_free=True) for d, k in zip(depth, K, strict=True)]
    stack = lambda xs: jnp.stack(xs)  # noqa: E731
    return FineBatch(
        traj=jnp.asarray(traj, jnp.float32), tsdf_values=stack([v.values for v in vols]),
        tsdf_origin=stack([v.origin for v in vols]), tsdf_voxel_size=stack([v.voxel_size for v in vols]),
        object_crop=jnp.asarray(object_crop, jnp.float32), text_emb=jnp.asarray(text_emb, jnp.float32),
        goal=jnp.asarray(goal, jnp.float32), contact=jnp.asarray(contact, jnp.float32),
    )


def take(batch: FineBatch, idx: np.ndarray) -> FineBatch:
    return jax.tree.map(lambda a: a[idx], batch)
