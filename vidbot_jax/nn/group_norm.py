"""Group normalisation with a hand-written derivative (fewer reductions per backward pass).

``GroupNorm`` has the parameters (``scale``, ``bias``), the auto-name and the forward values of
``flax.linen.GroupNorm`` with its defaults (statistics in float32 as E[x^2] - E[x]^2, variance clipped at 0,
``epsilon`` 1e-6), so a checkpoint of either loads into the other. The difference is the derivative: autodiff of
flax's forward pass differentiates through the mean and the variance separately, six reductions per layer in
the backward pass; the JVP here is the closed form

    d xhat = r (dx - mean(dx) - xhat mean(xhat dx)),   r = 1 / sqrt(var + eps),

two sibling reductions over the same group, whose transpose (the VJP) is again two. The guided sampler
differentiates the U-Net at every denoising step (reconstruction guidance), and on the GPU that step is bound by
its number of small kernels (BENCHMARKS.md, fourth measurement), so this is a speed knob
(``FineConfig.norm_impl``), not a modelling one. It is a ``custom_jvp``, so ``grad``, ``vjp``, ``jvp`` and
``vmap`` all compose (tests: ``tests/test_nn_group_norm.py``).

``"fused_sums"`` is the same closed form with every group statistic computed as per-channel sums (one reduction
over the positions) added across the group's channels elementwise, so the group sum fuses into its consumer
instead of being a second, tiny reduction kernel. It sums in another order than flax, so its forward values
equal flax's to float rounding, not bitwise. On an H100 it removed 18 of the sampler's 346 kernels per step but
was not faster (BENCHMARKS.md, seventh measurement), so ``"fused"`` stays the faster choice.
"""

from __future__ import annotations

from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp

Array = jax.Array
NORM_IMPLS = ("flax", "fused", "fused_sums")


def check_norm_impl(norm_impl: str) -> str:
    """Checks a ``norm_impl`` name (one of ``NORM_IMPLS``) and returns it."""
    if norm_impl not in NORM_IMPLS:
        raise ValueError(f"norm_impl must be one of {NORM_IMPLS}; got {norm_impl!r}")
    return norm_impl


def _grouped(x: Array, num_groups: int) -> Array:
    """(B, ..., C) -> float32 (B, ..., G, C / G)."""
    return x.astype(jnp.promote_types(x.dtype, jnp.float32)).reshape(x.shape[:-1] + (num_groups, -1))


def _group_mean(xg: Array, channel_sums: bool = False) -> Array:
    """Mean over every axis but the batch (0) and the group (-2) axes, kept for broadcasting.

    channel_sums: reduce over the positions only and add the group's C / G per-channel sums one by one.
    """
    if not channel_sums:
        axes = tuple(range(1, xg.ndim - 2)) + (xg.ndim - 1,)
        return jnp.mean(xg, axis=axes, keepdims=True)
    per_channel = jnp.sum(xg, axis=tuple(range(1, xg.ndim - 2)), keepdims=True)
    total = per_channel[..., :1]
    for c in range(1, xg.shape[-1]):
        total = total + per_channel[..., c:c + 1]
    return total / (xg.size // (xg.shape[0] * xg.shape[-2]))


def _stats(xg: Array, epsilon: float, channel_sums: bool = False) -> tuple[Array, Array]:
    """(mean, 1 / sqrt(var + eps)) per sample and group, as flax computes them (E[x^2] - E[x]^2, clipped)."""
    mu, mu2 = _group_mean(xg, channel_sums), _group_mean(jnp.square(xg), channel_sums)
    var = jnp.maximum(0.0, mu2 - jnp.square(mu))
    return mu, jax.lax.rsqrt(var + epsilon)


def _primal(x, scale, bias, num_groups, epsilon, dtype, channel_sums):
    xg = _grouped(x, num_groups)
    mu, r = _stats(xg, epsilon, channel_sums)
    centred = (xg - mu).reshape(x.shape)
    inv = jnp.broadcast_to(r, xg.shape).reshape(x.shape)
    # The same operation order as flax's _normalize: (x - mean) * (rsqrt(var + eps) * scale) + bias.
    y = centred * (inv * scale) + bias
    return y.astype(dtype), xg, mu, r


@partial(jax.custom_jvp, nondiff_argnums=(3, 4, 5, 6))
def group_norm(x: Array, scale: Array, bias: Array, num_groups: int, epsilon: float, dtype,
               channel_sums: bool = False) -> Array:
    """Group normalisation of x (B, ..., C) over (..., C / num_groups) per sample and group; scale, bias (C,).

    channel_sums: the ``"fused_sums"`` form of the statistics (module docstring).
    """
    return _primal(x, scale, bias, num_groups, epsilon, dtype, channel_sums)[0]


@group_norm.defjvp
def _group_norm_jvp(num_groups, epsilon, dtype, channel_sums, primals, tangents):
    x, scale, bias = primals
    dx, dscale, dbias = tangents
    y, xg, mu, r = _primal(x, scale, bias, num_groups, epsilon, dtype, channel_sums)
    xhat_g = (xg - mu) * r
    dxg = _grouped(dx, num_groups)
    mean = partial(_group_mean, channel_sums=channel_sums)
    dxhat = (r * (dxg - mean(dxg) - xhat_g * mean(xhat_g * dxg))).reshape(x.shape)
    dy = dxhat * scale + xhat_g.reshape(x.shape) * dscale + dbias
    return y, dy.astype(y.dtype)


class GroupNorm(nn.Module):
    """``flax.linen.GroupNorm(num_groups, dtype=dtype)`` over (B, ..., C) with :func:`group_norm`'s derivative."""

    num_groups: int = 32
    epsilon: float = 1e-6
    dtype: jnp.dtype | None = None
    param_dtype: jnp.dtype = jnp.float32
    channel_sums: bool = False  # the "fused_sums" statistics (module docstring)

    @nn.compact
    def __call__(self, x: Array) -> Array:
        channels = x.shape[-1]
        if self.num_groups <= 0 or channels % self.num_groups != 0:
            raise ValueError(f"GroupNorm: {self.num_groups} groups do not divide the {channels} channels")
        if x.ndim < 2:
            raise ValueError(f"GroupNorm: x must be (B, ..., C); got shape {x.shape}")
        scale = self.param("scale", nn.initializers.ones, (channels,), self.param_dtype)
        bias = self.param("bias", nn.initializers.zeros, (channels,), self.param_dtype)
        # flax's output dtype: the module's dtype, else the promotion of the input and the float32 statistics
        dtype = self.dtype or jnp.result_type(x, scale, bias, jnp.float32)
        return group_norm(x, scale, bias, self.num_groups, self.epsilon, jnp.dtype(dtype), self.channel_sums)
