"""DDPM for trajectories (§3.3.2, DESIGN §4): cosine schedule, forward process, posterior, and ONE sampler.

The sampler is a jitted ``lax.scan`` over the K denoising steps (the last, unguided one after the loop). At
every step it
1. predicts x0 with classifier-free guidance, ``x0 = (1 + w) x0_cond - w x0_uncond`` (the network predicts x0
   directly; the original's w = -0.7, i.e. 0.3 conditional + 0.7 unconditional);
2. applies reconstruction guidance (eq. 9) for k >= 1: ``x0' = x0 - c s_k * grad_{x_k} J(x0(x_k))``, the
   gradient taken through the denoiser w.r.t. the noisy x_k (or, as a cheaper ablation, w.r.t. x0 only); ``s_k``
   is 1 (the original, whose authors found the paper's Sigma_k scaling hurt) or ``Sigma_k``
   (``scale_by_variance``), and ``c = guidance_scale`` (default 1/40: see :class:`SamplerConfig`);
3. pins the start waypoint to the contact (inpainting) and steps ``x_{k-1} = mu(x0', x_k) + sigma_k z``.
Optionally (``smooth_sigma > 0``) the x0 estimate is projected onto temporally smooth trajectories at every
step, ``x0 <- S x0`` with S a Gaussian filter along the horizon (:func:`smoothing_matrix`), and the guidance
gradient is taken through S too. Why: the training labels are Savitzky-Golay smoothed hand tracks, but a
briefly trained 1D U-Net leaves a ~1 cm high-frequency residual in its x0, and with a preconditioned output
(``FineConfig.skip_schedule_steps``) the per-waypoint guidance gradient reaches single waypoints; a position-
controlled gripper following such a zig-zag builds up force in the grasp and slips.
After the last step the per-term guidance costs of every sample are evaluated on the final trajectories so that
ranking needs no extra pass.

Trajectories live in two spaces: the network's normalised cube (DESIGN §2, see
:class:`TrajectoryNormalizer`) and the camera frame (metres) where the costs are defined. Each sample's cost
depends on that sample only, so its guidance gradient does not change with the number of samples N.

Shapes: one observation's samples are (N, H, 3); batch over observations with ``jax.vmap``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from functools import partial
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vidbot_jax import guidance

Array = jax.Array


# ----------------------------------------------------------------------------------------------------------
# Schedule
# ----------------------------------------------------------------------------------------------------------


@struct.dataclass
class Schedule:
    """DDPM quantities for steps k = 0..K-1 (index k is the paper's step k+1). All (K,) float32."""

    betas: Array
    alphas_cumprod: Array
    alphas_cumprod_prev: Array
    posterior_variance: Array
    posterior_log_variance: Array
    posterior_mean_coef1: Array  # multiplies x0
    posterior_mean_coef2: Array  # multiplies x_k

    @property
    def num_steps(self) -> int:
        return int(self.betas.shape[0])


def cosine_schedule(num_steps: int = 100, s: float = 0.008, max_beta: float = 0.999) -> Schedule:
    """Nichol & Dhariwal's cosine schedule, betas clipped at ``max_beta`` (the original's settings)."""
    if num_steps < 1:
        raise ValueError(f"num_steps must be >= 1; got {num_steps}")
    t = np.linspace(0, num_steps, num_steps + 1, dtype=np.float64) / num_steps
    f = np.cos((t + s) / (1 + s) * np.pi / 2) ** 2
    betas = np.clip(1 - f[1:] / f[:-1], 0.0, max_beta)
    alphas = 1.0 - betas
    ac = np.cumprod(alphas)
    ac_prev = np.concatenate([[1.0], ac[:-1]])
    post_var = betas * (1.0 - ac_prev) / (1.0 - ac)
    # log variance clipped at the first step, where the posterior variance is 0 (as in DDPM).
    post_logvar = np.log(np.concatenate([[post_var[1] if num_steps > 1 else betas[0]], post_var[1:]]))
    coef1 = betas * np.sqrt(ac_prev) / (1.0 - ac)
    coef2 = (1.0 - ac_prev) * np.sqrt(alphas) / (1.0 - ac)
    f32 = partial(jnp.asarray, dtype=jnp.float32)
    return Schedule(f32(betas), f32(ac), f32(ac_prev), f32(post_var), f32(post_logvar), f32(coef1), f32(coef2))


def q_sample(schedule: Schedule, x0: Array, k: Array, noise: Array) -> Array:
    """Forward process q(x_k | x0): sqrt(abar_k) x0 + sqrt(1 - abar_k) noise. ``k`` broadcasts over x0's batch."""
    ab = schedule.alphas_cumprod[k]
    ab = ab.reshape(ab.shape + (1,) * (x0.ndim - ab.ndim))
    return jnp.sqrt(ab) * x0 + jnp.sqrt(1.0 - ab) * noise


def posterior(schedule: Schedule, x0: Array, x_k: Array, k: Array) -> tuple[Array, Array]:
    """Mean and variance of q(x_{k-1} | x_k, x0)."""
    c1 = schedule.posterior_mean_coef1[k]
    c2 = schedule.posterior_mean_coef2[k]
    var = schedule.posterior_variance[k]
    expand = lambda a: a.reshape(a.shape + (1,) * (x0.ndim - a.ndim))  # noqa: E731
    return expand(c1) * x0 + expand(c2) * x_k, expand(var)


# ----------------------------------------------------------------------------------------------------------
# Normalisation (DESIGN §2)
# ----------------------------------------------------------------------------------------------------------


@struct.dataclass
class TrajectoryNormalizer:
    """The network's cube around the contact: ``x_n = clip((x - centre) / radius, -1, 1)``.

    ``radius = 0.65 * max_i |d_i|`` with ``d = unit(goal - contact)`` (the original's cube of side
    1.3 max|d_i| centred on the contact). Camera frame, metres.
    """

    centre: Array  # (3,)
    radius: Array  # ()

    @staticmethod
    def from_contact_goal(contact: Array, goal: Array, half_side: float = 0.65) -> TrajectoryNormalizer:
        d = guidance.safe_unit(goal - contact)
        r = half_side * jnp.max(jnp.abs(d), axis=-1)
        # A goal equal to the contact gives d = 0: fall back to the largest cube.
        r = jnp.where(r > 0, r, half_side)
        return TrajectoryNormalizer(centre=contact, radius=r)

    def normalize(self, x: Array) -> Array:
        return jnp.clip((x - self.centre) / self.radius, -1.0, 1.0)

    def unnormalize(self, x_n: Array) -> Array:
        return x_n * self.radius + self.centre


# ----------------------------------------------------------------------------------------------------------
# Sampler
# ----------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """Static settings of :func:`sample` (hashable)."""

    num_samples: int = 40
    horizon: int = 80
    cfg_weight: float = -0.7
    guide: bool = True
    guide_wrt: str = "noisy"  # "noisy": grad w.r.t. x_k through the denoiser; "clean": w.r.t. x0 only
    scale_by_variance: bool = False
    # The original averaged J over its N = 40 samples, which scaled every sample's guidance step by 1/40. Costs
    # here are per sample (the step no longer depends on N); this factor keeps the original's step at N = 40.
    guidance_scale: float = 1.0 / 40.0
    inpaint_start: bool = True
    clip_x0: bool = True
    cost_options: guidance.CostOptions = guidance.CostOptions()
    # Std (waypoints) of the Gaussian temporal filter applied to every step's x0 estimate (and, through it, to
    # the guidance gradient); 0 = off (the original sampler). See the module docstring.
    smooth_sigma: float = 0.0
    # Denoising steps per iteration of the compiled loop: >1 trades compile time for fewer loop round trips
    # (on a GPU each iteration of an XLA while loop costs a host-visible predicate check).
    scan_unroll: int = 1

    def __post_init__(self):
        if self.scan_unroll < 1:
            raise ValueError(f"scan_unroll must be >= 1; got {self.scan_unroll}")
        if self.guide_wrt not in ("noisy", "clean"):
            raise ValueError(f"guide_wrt must be 'noisy' or 'clean'; got {self.guide_wrt!r}")
        if not (np.isfinite(self.smooth_sigma) and self.smooth_sigma >= 0):
            raise ValueError(f"smooth_sigma must be a finite number >= 0 (waypoints); got {self.smooth_sigma}")
        if self.num_samples < 1 or self.horizon < 2:
            raise ValueError(f"num_samples must be >= 1 and horizon >= 2; got {self.num_samples}, {self.horizon}")


# denoise_fn(x_k_normalised (B, H, 3), k (B,) int32, conditional (B,) bool) -> x0_normalised (B, H, 3).
# ``conditional`` selects, per row, the conditional or the unconditional (blanked object and text) embedding, so
# that classifier-free guidance runs both branches in ONE batched network pass.
DenoiseFn = Callable[[Array, Array, Array], Array]


@struct.dataclass
class SampleOutput:
    """Trajectories (camera frame, metres) and their final costs; index order is the sampling order."""

    trajectories: Array  # (N, H, 3)
    total_cost: Array  # (N,)
    costs: dict[str, Any]  # per term, each (N,)


def smoothing_matrix(horizon: int, sigma: float) -> np.ndarray:
    """(H, H) row-stochastic Gaussian filter along the horizon (std ``sigma`` waypoints, truncated at 3 sigma,
    edges replicated): ``S @ traj`` smooths a (H, 3) trajectory; a straight line at constant speed is kept
    except within 3 sigma of the ends, a constant trajectory exactly. ``sigma = 0``: the identity."""
    if sigma <= 0:
        return np.eye(horizon, dtype=np.float32)
    r = int(np.ceil(3.0 * sigma))
    taps = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    taps /= taps.sum()
    m = np.zeros((horizon, horizon), np.float64)
    for i in range(horizon):
        for t, w in zip(range(i - r, i + r + 1), taps, strict=True):
            m[i, min(max(t, 0), horizon - 1)] += w
    return m.astype(np.float32)


def cfg_denoise(denoise_fn: DenoiseFn, x_k: Array, k: Array, cfg_weight: float) -> Array:
    """Classifier-free guided x0: (1 + w) x0_cond - w x0_uncond, both branches in one batched pass (the
    conditional branch alone when w == 0)."""
    n = x_k.shape[0]
    if cfg_weight == 0.0:
        return denoise_fn(x_k, k, jnp.ones((n,), bool))
    both = denoise_fn(jnp.concatenate([x_k, x_k]), jnp.concatenate([k, k]),
                      jnp.concatenate([jnp.ones((n,), bool), jnp.zeros((n,), bool)]))
    cond, uncond = both[:n], both[n:]
    return (1.0 + cfg_weight) * cond - cfg_weight * uncond


def sample(
    denoise_fn: DenoiseFn,
    schedule: Schedule,
    normalizer: TrajectoryNormalizer,
    scene: guidance.GuidanceScene,
    weights: guidance.GuidanceWeights,
    key: Array,
    config: SamplerConfig,
) -> SampleOutput:
    """Draws ``config.num_samples`` trajectories for one observation (pure; jit and vmap at the call site).

    Args:
      denoise_fn: the fine model with its observation context bound (see ``fine.make_denoise_fn``).
      schedule: diffusion schedule (K steps).
      normalizer: the observation's trajectory cube (centred on the best contact).
      scene: guidance inputs (goal candidates, contacts, normal, hand points, TSDF), camera frame.
      weights: guidance weights (traced: changing them does not recompile).
      key: PRNG key for the initial noise and every step's noise.
      config: static sampler settings.
    """
    n, h = config.num_samples, config.horizon
    num_steps = schedule.num_steps
    start_n = normalizer.normalize(normalizer.centre)  # 0 by construction; kept general
    key_init, key_steps = jax.random.split(key)
    x = jax.random.normal(key_init, (n, h, 3), jnp.float32)

    def pin(traj_n):
        return traj_n.at[:, 0, :].set(start_n) if config.inpaint_start else traj_n

    def cost_of_normalised(x0_n):
        total, _ = guidance.total_cost(normalizer.unnormalize(x0_n), scene, weights, config.cost_options)
        return total

    smoother = jnp.asarray(smoothing_matrix(h, config.smooth_sigma)) if config.smooth_sigma > 0 else None

    def smooth(traj_n):
        return traj_n if smoother is None else jnp.einsum("ij,njc->nic", smoother, traj_n)

    def predict(x_k, k_vec):
        x0 = smooth(cfg_denoise(denoise_fn, x_k, k_vec, config.cfg_weight))
        return jnp.clip(x0, -1.0, 1.0) if config.clip_x0 else x0

    def step(x_k, k_and_noise, guided: bool = config.guide):
        k, eps = k_and_noise
        k_vec = jnp.full((n,), k, jnp.int32)
        if guided and config.guide_wrt == "noisy":
            # Sum over samples: each sample's cost depends on its own x_k only, so this is per-sample.
            (x0), vjp = jax.vjp(lambda xk: predict(pin(xk), k_vec), x_k)
            g_x0 = jax.grad(lambda z: jnp.sum(cost_of_normalised(pin(z))))(x0)
            grad = vjp(g_x0)[0]
        else:
            x0 = predict(pin(x_k), k_vec)
            # Through S as in the noisy case (S is symmetric away from the ends): the step stays smooth.
            grad = smooth(jax.grad(lambda z: jnp.sum(cost_of_normalised(pin(z))))(x0)) if guided else None
        if guided:
            scale = config.guidance_scale * (schedule.posterior_variance[k] if config.scale_by_variance else 1.0)
            x0 = x0 - scale * grad
            if config.clip_x0:
                x0 = jnp.clip(x0, -1.0, 1.0)
        x0 = pin(x0)
        mean, var = posterior(schedule, x0, x_k, k_vec)
        x_prev = mean + jnp.where(k > 0, jnp.sqrt(var), 0.0) * eps
        return pin(x_prev), None

    ks = jnp.arange(num_steps - 1, -1, -1)
    # Every step's noise drawn up front (step k's from fold_in(key, k)), so that the loop's body is only the
    # network, the guidance and the update.
    noise = jax.vmap(lambda k: jax.random.normal(jax.random.fold_in(key_steps, k), (n, h, 3), jnp.float32))(ks)
    # Guidance applies at k >= 1 only (the paper's k >= 2), so the last step (k = 0) runs outside the loop
    # without the guidance gradient: the same result as a guided step with zero step size, minus one backward
    # pass through the denoiser.
    x, _ = jax.lax.scan(step, pin(x), (ks[:-1], noise[:-1]), unroll=config.scan_unroll)
    x, _ = step(x, (ks[-1], noise[-1]), guided=False)
    traj = normalizer.unnormalize(x)
    total, terms = guidance.total_cost(traj, scene, weights, config.cost_options)
    return SampleOutput(trajectories=traj, total_cost=total, costs=terms)


def rank(output: SampleOutput) -> SampleOutput:
    """Sorts samples by total cost, lowest (best) first."""
    order = jnp.argsort(output.total_cost)
    return jax.tree.map(lambda a: a[order], output)


@partial(jax.jit, static_argnames=("denoise_fn", "config"))
def sample_jit(denoise_fn, schedule, normalizer, scene, weights, key, config):
    """``sample`` under jit, for denoisers that close over nothing traced (tests, stand-ins)."""
    return sample(denoise_fn, schedule, normalizer, scene, weights, key, config)
