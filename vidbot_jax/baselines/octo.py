"""Octo-style baseline (Octo Model Team, RSS 2024), rebuilt here: a transformer policy that maps the observation
(object crop RGB + its point map) and the instruction embedding straight to a 3D trajectory, with no coarse stage,
no goal and no test-time guidance; trained by regression on the extracted labels (Octo's fine-tuning on our
data; its large-scale pre-training cannot be reproduced here).

Tokens: the 2D encoder's last feature map (one token per cell, fixed 2D sinusoidal positions) + one instruction
token + one readout token -> transformer encoder -> the readout token -> ``waypoints`` displacements (metres,
camera frame) from the contact, linearly resampled to the horizon H. The point map is relative to the contact
(the trajectory start in training; the standardised contact at test time, as the paper does for baselines).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp

from vidbot_jax import coarse, geometry
from vidbot_jax.nn.conv2d import Encoder2D
from vidbot_jax.nn.mlp import MLP
from vidbot_jax.nn.positional import sinusoidal_2d
from vidbot_jax.nn.sampling import bilinear_sample
from vidbot_jax.nn.transformer import TransformerEncoder

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class OctoConfig:
    crop_size: int = 64
    crop_pad_ratio: float = 1.2
    channels: tuple[int, ...] = (16, 32, 64, 64)
    norm_groups: int = 8
    token_dim: int = 64
    num_layers: int = 2
    num_heads: int = 4
    waypoints: int = 16  # predicted; resampled to ``horizon``
    horizon: int = 80

    @property
    def contact_config(self) -> coarse.ContactConfig:
        return coarse.ContactConfig(crop_size=self.crop_size, crop_pad_ratio=self.crop_pad_ratio)


class OctoPolicy(nn.Module):
    """(x (B, S, S, 6), text (B, 384)) -> displacements (B, waypoints, 3) metres from the contact."""

    cfg: OctoConfig

    @nn.compact
    def __call__(self, x: Array, text: Array) -> Array:
        c = self.cfg
        f = Encoder2D(c.channels, norm_groups=c.norm_groups, name="encoder")(x)[-1]
        b, h, w, ch = f.shape
        tok = nn.Dense(c.token_dim, name="patch_proj")(f.reshape(b, h * w, ch))
        tok = tok + jnp.asarray(sinusoidal_2d(h, w, c.token_dim))[None]
        lang = nn.Dense(c.token_dim, name="text_proj")(text)[:, None]
        readout = jnp.broadcast_to(self.param("readout", nn.initializers.normal(0.02), (1, 1, c.token_dim)),
                                   (b, 1, c.token_dim))
        y = TransformerEncoder(c.num_layers, c.num_heads, name="transformer")(
            jnp.concatenate([readout, lang, tok], axis=1))
        disp = MLP((128,), c.waypoints * 3, name="head")(y[:, 0]).reshape(b, c.waypoints, 3)
        return disp.at[:, 0].set(0.0)  # the trajectory starts at the contact by construction


def net_input(obs: coarse.Observation, contact: Array, cfg: OctoConfig) -> Array:
    """(S, S, 6): masked normalised RGB crop + its point map minus the contact (metres, camera frame)."""
    rgb, window = coarse.contact_input(obs, cfg.contact_config)
    grid = coarse.crop_pixel_grid(window, cfg.crop_size)
    pts = geometry.backproject_depth(obs.depth, obs.K)
    on = obs.mask & (obs.depth > 0)
    xyz = bilinear_sample(pts - contact, grid, mode="constant", cval=0.0)
    m = bilinear_sample(on.astype(jnp.float32), grid, mode="constant", cval=0.0) >= 0.5
    return jnp.concatenate([rgb, jnp.where(m[..., None], xyz, 0.0)], -1)


def resample(displacements: Array, horizon: int) -> Array:
    """(..., W, 3) -> (..., horizon, 3) by linear interpolation in normalised time."""
    w = displacements.shape[-2]
    t = jnp.linspace(0.0, w - 1.0, horizon)
    i0 = jnp.clip(jnp.floor(t).astype(jnp.int32), 0, w - 2)
    a = (t - i0)[:, None]
    return displacements[..., i0, :] * (1 - a) + displacements[..., i0 + 1, :] * a


def targets(trajectory: Array, cfg: OctoConfig) -> Array:
    """Label (H, 3) -> (waypoints, 3) displacements from its start, sampled at the waypoints' times."""
    h = trajectory.shape[0]
    idx = jnp.round(jnp.linspace(0.0, h - 1.0, cfg.waypoints)).astype(jnp.int32)
    return trajectory[idx] - trajectory[0]


def loss_fn(params: dict, batch: dict, cfg: OctoConfig) -> tuple[Array, dict]:
    """Mean squared waypoint error (m^2) and the mean end-point error (m)."""
    pred = OctoPolicy(cfg).apply(params, batch["x"], batch["text"])
    err = jnp.sum((pred - batch["target"]) ** 2, -1)
    loss = jnp.mean(err)
    end = jnp.mean(jnp.sqrt(err[:, -1] + 1e-12))
    return loss, {"loss": loss, "end_error_m": end}


@partial(jax.jit, static_argnames=("cfg",))
def plan(params: dict, obs: coarse.Observation, contact: Array, cfg: OctoConfig) -> Array:
    """Batched: obs (leading B), contact (B, 3) -> trajectory (B, H, 3) camera frame, starting at the contact."""
    x = jax.vmap(lambda o, c: net_input(o, c, cfg))(obs, contact)
    disp = OctoPolicy(cfg).apply(params, x, obs.text)
    return contact[:, None] + resample(disp, cfg.horizon)


def init_params(cfg: OctoConfig, key: Array) -> dict:
    s = cfg.crop_size
    return OctoPolicy(cfg).init(key, jnp.zeros((1, s, s, 6)), jnp.zeros((1, 384)))
