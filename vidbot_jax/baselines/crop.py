"""The object-crop input shared by the image-based baselines (GAPartNet, Where2Act, Octo)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from vidbot_jax import coarse, geometry
from vidbot_jax.nn.sampling import bilinear_sample

Array = jax.Array


def centred_crop_input(obs: coarse.Observation, contact_cfg: coarse.ContactConfig
                       ) -> tuple[Array, Array, coarse.CropWindow]:
    """One observation -> (x (S, S, 6): the masked normalised RGB crop (the contact predictor's window) + its
    point map minus the object's centroid, zero off the mask (metres, camera frame); centroid (3,) of the mask's
    points with depth; the crop window)."""
    rgb, window = coarse.contact_input(obs, contact_cfg)
    grid = coarse.crop_pixel_grid(window, contact_cfg.crop_size)
    pts = geometry.backproject_depth(obs.depth, obs.K)
    on = obs.mask & (obs.depth > 0)
    w = on.astype(jnp.float32)[..., None]
    centroid = jnp.sum(pts * w, (0, 1)) / jnp.maximum(jnp.sum(w), 1.0)
    xyz = bilinear_sample(pts - centroid, grid, mode="constant", cval=0.0)
    m = bilinear_sample(on.astype(jnp.float32), grid, mode="constant", cval=0.0) >= 0.5
    return jnp.concatenate([rgb, jnp.where(m[..., None], xyz, 0.0)], -1), centroid, window
