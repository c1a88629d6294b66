"""Octo-style baseline (Octo Model Team, RSS 2024), rebuilt here: a transformer policy that maps the observation
(object crop RGB + its point map) and the instruction embedding straight to a 3D trajectory, with no coarse stage,
no goal and no test-time guidance; trained on the extracted labels (Octo's fine-tuning on our data; its
large-scale pre-training cannot be reproduced here).

Tokens: the 2D encoder's last feature map (one token per cell, fixed 2D sinusoidal positions) + one instruction
token + one readout token -> transformer encoder -> the readout embedding -> an action head that outputs
``waypoints`` positions (metres, camera frame) relative to the object's centroid, linearly resampled to the
horizon H. The point map is relative to the same centroid (an observation statistic: Octo is given no contact).

Action heads, as Octo has both: ``"regression"`` (an MLP, L2 loss) and ``"diffusion"`` (a DDPM denoiser MLP
conditioned on the readout embedding, epsilon-prediction, cosine schedule, ancestral sampling).

The trajectory's first waypoint is Octo's own grasp point. With the paper's contact standardisation the
trajectory is translated so that it starts at the given contact (its shape is Octo's).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp

from vidbot_jax import coarse, diffusion
from vidbot_jax.baselines.crop import centred_crop_input
from vidbot_jax.nn.conv2d import Encoder2D
from vidbot_jax.nn.mlp import MLP
from vidbot_jax.nn.positional import sinusoidal_2d
from vidbot_jax.nn.transformer import TransformerEncoder
from vidbot_jax.nn.unet1d import sinusoidal_embedding

Array = jax.Array
HEADS = ("regression", "diffusion")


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
    head: str = "regression"  # or "diffusion"
    head_hidden: tuple[int, ...] = (256, 256)
    diffusion_steps: int = 20
    time_dim: int = 32
    action_scale_m: float = 0.5  # waypoints are divided by this before noising (unit-scale actions)
    x0_clip: float = 3.0  # the denoised estimate is clipped to +-this (in units of action_scale_m)

    def __post_init__(self):
        if self.head not in HEADS:
            raise ValueError(f"OctoConfig.head must be one of {HEADS}; got {self.head!r}")

    @property
    def contact_config(self) -> coarse.ContactConfig:
        return coarse.ContactConfig(crop_size=self.crop_size, crop_pad_ratio=self.crop_pad_ratio)

    @property
    def schedule(self) -> diffusion.Schedule:
        return diffusion.cosine_schedule(self.diffusion_steps)


class OctoPolicy(nn.Module):
    """embed: (x (B, S, S, 6), text (B, 384)) -> readout (B, D); regress: readout -> waypoints (B, W, 3) metres
    from the centroid; denoise: (readout, noisy scaled waypoints (B, W, 3), step (B,)) -> predicted noise."""

    cfg: OctoConfig

    def setup(self):
        c = self.cfg
        self.encoder = Encoder2D(c.channels, norm_groups=c.norm_groups)
        self.patch_proj = nn.Dense(c.token_dim)
        self.text_proj = nn.Dense(c.token_dim)
        self.readout = self.param("readout_token", nn.initializers.normal(0.02), (1, 1, c.token_dim))
        self.transformer = TransformerEncoder(c.num_layers, c.num_heads)
        self.head = MLP(c.head_hidden, c.waypoints * 3)

    def embed(self, x: Array, text: Array) -> Array:
        c = self.cfg
        f = self.encoder(x)[-1]
        b, h, w, ch = f.shape
        tok = self.patch_proj(f.reshape(b, h * w, ch)) + jnp.asarray(sinusoidal_2d(h, w, c.token_dim))[None]
        lang = self.text_proj(text)[:, None]
        readout = jnp.broadcast_to(self.readout, (b, 1, c.token_dim))
        return self.transformer(jnp.concatenate([readout, lang, tok], axis=1))[:, 0]

    def regress(self, y: Array) -> Array:
        return self.head(y).reshape(y.shape[0], self.cfg.waypoints, 3)

    def denoise(self, y: Array, a_k: Array, k: Array) -> Array:
        c = self.cfg
        t = sinusoidal_embedding(k.astype(jnp.float32), c.time_dim)
        return self.head(jnp.concatenate([y, a_k.reshape(a_k.shape[0], -1), t], -1)).reshape(a_k.shape)

    def __call__(self, x: Array, text: Array) -> Array:
        """Initialises every parameter: the regression output, or the denoiser at step 0 on zeros."""
        y = self.embed(x, text)
        if self.cfg.head == "regression":
            return self.regress(y)
        return self.denoise(y, jnp.zeros((y.shape[0], self.cfg.waypoints, 3)), jnp.zeros((y.shape[0],)))


def net_input(obs: coarse.Observation, cfg: OctoConfig) -> tuple[Array, Array]:
    """One observation -> (x (S, S, 6): masked normalised RGB crop + its point map minus the object centroid,
    centroid (3,) metres, camera frame)."""
    x, centroid, _ = centred_crop_input(obs, cfg.contact_config)
    return x, centroid


def resample(waypoints: Array, horizon: int) -> Array:
    """(..., W, 3) -> (..., horizon, 3) by linear interpolation in normalised time."""
    w = waypoints.shape[-2]
    t = jnp.linspace(0.0, w - 1.0, horizon)
    i0 = jnp.clip(jnp.floor(t).astype(jnp.int32), 0, w - 2)
    a = (t - i0)[:, None]
    return waypoints[..., i0, :] * (1 - a) + waypoints[..., i0 + 1, :] * a


def targets(trajectory: Array, centroid: Array, cfg: OctoConfig) -> Array:
    """Label (H, 3) -> (waypoints, 3) positions relative to ``centroid``, sampled at the waypoints' times."""
    h = trajectory.shape[0]
    idx = jnp.round(jnp.linspace(0.0, h - 1.0, cfg.waypoints)).astype(jnp.int32)
    return trajectory[idx] - centroid


def loss_fn(params: dict, batch: dict, rng: Array | None, cfg: OctoConfig) -> tuple[Array, dict]:
    """Regression: mean squared waypoint error (m^2). Diffusion: the noise-prediction MSE at uniformly drawn
    steps. Both report the regression / one-step-denoised start-point error (m) as a diagnostic."""
    net = OctoPolicy(cfg)
    y = net.apply(params, batch["x"], batch["text"], method=OctoPolicy.embed)
    tgt = batch["target"]
    if cfg.head == "regression":
        pred = net.apply(params, y, method=OctoPolicy.regress)
        err = jnp.sum((pred - tgt) ** 2, -1)
        loss = jnp.mean(err)
        return loss, {"loss": loss, "start_error_m": jnp.mean(jnp.sqrt(err[:, 0] + 1e-12)),
                      "end_error_m": jnp.mean(jnp.sqrt(err[:, -1] + 1e-12))}
    if rng is None:
        raise ValueError("the diffusion head's loss needs an rng key")
    sched = cfg.schedule
    k_step, k_noise = jax.random.split(rng)
    k = jax.random.randint(k_step, (tgt.shape[0],), 0, cfg.diffusion_steps)
    noise = jax.random.normal(k_noise, tgt.shape)
    a0 = tgt / cfg.action_scale_m
    eps = net.apply(params, y, diffusion.q_sample(sched, a0, k, noise), k, method=OctoPolicy.denoise)
    loss = jnp.mean(jnp.sum((eps - noise) ** 2, -1))
    return loss, {"loss": loss}


def ddpm_sample(eps_fn, shape: tuple[int, ...], key: Array, cfg: OctoConfig) -> Array:
    """Ancestral DDPM sampling in scaled action units: ``eps_fn(a_k (shape), k (B,)) -> noise`` -> a_0 (shape)."""
    sched = cfg.schedule
    b = shape[0]
    k_init, k_loop = jax.random.split(key)

    def step(a, inp):
        k, kk = inp
        ks = jnp.full((b,), k)
        eps = eps_fn(a, ks)
        ab = sched.alphas_cumprod[k]
        x0 = jnp.clip((a - jnp.sqrt(1.0 - ab) * eps) / jnp.sqrt(ab), -cfg.x0_clip, cfg.x0_clip)
        mean, var = diffusion.posterior(sched, x0, a, ks)
        return mean + jnp.where(k > 0, jnp.sqrt(var), 0.0) * jax.random.normal(kk, a.shape), None

    ks = jnp.arange(cfg.diffusion_steps - 1, -1, -1)
    a, _ = jax.lax.scan(step, jax.random.normal(k_init, shape), (ks, jax.random.split(k_loop, cfg.diffusion_steps)))
    return a


def sample_actions(params: dict, y: Array, key: Array, cfg: OctoConfig) -> Array:
    """The diffusion head's samples: readout (B, D) -> waypoints (B, W, 3) metres from the centroid."""
    net = OctoPolicy(cfg)
    eps_fn = lambda a, ks: net.apply(params, y, a, ks, method=OctoPolicy.denoise)  # noqa: E731
    return ddpm_sample(eps_fn, (y.shape[0], cfg.waypoints, 3), key, cfg) * cfg.action_scale_m


@partial(jax.jit, static_argnames=("cfg", "standardise"))
def plan(params: dict, obs: coarse.Observation, contact: Array | None, key: Array, cfg: OctoConfig,
         standardise: bool = True) -> Array:
    """Batched: obs (leading B) -> trajectory (B, H, 3) camera frame. With ``standardise`` the trajectory is
    translated to start at ``contact`` (B, 3); otherwise it starts at Octo's own predicted grasp point."""
    x, centroid = jax.vmap(lambda o: net_input(o, cfg))(obs)
    net = OctoPolicy(cfg)
    y = net.apply(params, x, obs.text, method=OctoPolicy.embed)
    if cfg.head == "regression":
        way = net.apply(params, y, method=OctoPolicy.regress)
    else:
        way = sample_actions(params, y, key, cfg)
    traj = centroid[:, None] + resample(way, cfg.horizon)
    if standardise:
        traj = contact[:, None] + (traj - traj[:, :1])
    return traj


def init_params(cfg: OctoConfig, key: Array) -> dict:
    s = cfg.crop_size
    return OctoPolicy(cfg).init(key, jnp.zeros((1, s, s, 6)), jnp.zeros((1, 384)))
