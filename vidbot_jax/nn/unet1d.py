"""1D temporal U-Net (Diffuser / TRACE style) for trajectory denoising.

Input (B, H, C_in) with H the horizon (waypoints) and C_in = 3 + feature channels; output (B, H, C_out).
Residual blocks are Conv1d(k=5) -> GroupNorm(8) -> Mish, twice, with the conditioning vector injected between
them as FiLM (scale and shift), an allowed improvement over the original's additive conditioning.
Two down- and two up-samplings for ``dim_mults=(2, 4, 8)``: H must be divisible by 4 (H = 80 -> 40 -> 20).

``conv_impl="matmul"`` computes every convolution as one matrix product over the k shifted copies of its input
(:func:`conv1d_as_matmul`) instead of XLA's convolution; the parameters and the function are the same (tests:
``test_nn_unet1d.py``), only the kernels XLA emits differ, so which is faster is a benchmark question
(``bench_sampling.py --conv-impl``), not a modelling one. On the CPU the matmul form ran the full-size guided
sampler 1.7x faster, but compiles more slowly, so tiny, compile-bound runs (the tests) get slower; the default
stays XLA's convolution (BENCHMARKS.md).
"""

from __future__ import annotations

from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from vidbot_jax.nn.group_norm import GroupNorm, check_norm_impl

Array = jax.Array
CONV_IMPLS = ("xla", "matmul")
# Variable collection of precomputed FiLM vectors (one "film" per residual block, (B, 2 F)): a block that finds
# one there uses it instead of its Dense over the condition (``fine.make_denoise_fn``'s step table).
FILM_COLLECTION = "film"


def check_conv_impl(conv_impl: str) -> str:
    """Checks a ``conv_impl`` name ("xla" or "matmul") and returns it."""
    if conv_impl not in CONV_IMPLS:
        raise ValueError(f"conv_impl must be one of {CONV_IMPLS}; got {conv_impl!r}")
    return conv_impl


def transpose_padding(kernel_size: int, stride: int, padding: str) -> tuple[int, int]:
    """The explicit (low, high) padding of ``lax.conv_transpose``'s 'SAME' / 'VALID' on one spatial axis."""
    if padding == "SAME":
        pad_len = kernel_size + stride - 2
        low = kernel_size - 1 if stride > kernel_size - 1 else int(np.ceil(pad_len / 2))
    elif padding == "VALID":
        pad_len = kernel_size + stride - 2 + max(kernel_size - stride, 0)
        low = kernel_size - 1
    else:
        raise ValueError(f"padding must be 'SAME' or 'VALID'; got {padding!r}")
    return low, pad_len - low


def conv1d_as_matmul(lhs: Array, rhs: Array, window_strides, padding, lhs_dilation=None, rhs_dilation=None,
                     dimension_numbers=None, feature_group_count: int = 1, precision=None,
                     preferred_element_type=None) -> Array:
    """``lax.conv_general_dilated`` for 1D channels-last inputs, as ONE matrix product.

    lhs (B, W, C_in), rhs (k, C_in, C_out) -> (B, W_out, C_out). The k shifted (strided) views of the padded
    input are stacked into (B, W_out, k C_in) and multiplied by the kernel reshaped to (k C_in, C_out).
    ``lhs_dilation`` (transposed convolutions) interleaves zeros. Supports what the temporal U-Net uses: no
    kernel dilation, no feature groups.
    """
    if lhs.ndim != 3 or rhs.ndim != 3:
        raise ValueError(f"conv1d_as_matmul: expected lhs (B, W, C) and rhs (k, C_in, C_out); got {lhs.shape}, "
                         f"{rhs.shape}")
    if feature_group_count != 1 or (rhs_dilation is not None and tuple(rhs_dilation) != (1,)):
        raise ValueError("conv1d_as_matmul supports neither feature groups nor kernel dilation")
    if dimension_numbers is not None:
        dn = jax.lax.conv_dimension_numbers(lhs.shape, rhs.shape, dimension_numbers)
        if tuple(dn.lhs_spec) != (0, 2, 1) or tuple(dn.rhs_spec) != (2, 1, 0) or tuple(dn.out_spec) != (0, 2, 1):
            raise ValueError(f"conv1d_as_matmul needs channels-last (NWC, WIO, NWC); got {dimension_numbers}")
    k = rhs.shape[0]
    (stride,) = tuple(window_strides)
    dil = 1 if lhs_dilation is None else tuple(lhs_dilation)[0]
    x = lhs
    if dil > 1:
        b, w, c = x.shape
        x = jnp.concatenate([x[:, :, None, :], jnp.zeros((b, w, dil - 1, c), x.dtype)], axis=2)
        x = x.reshape(b, w * dil, c)[:, : (w - 1) * dil + 1]
    if isinstance(padding, str):
        (pads,) = jax.lax.padtype_to_pads(x.shape[1:2], (k,), (stride,), padding)
    else:
        (pads,) = tuple(tuple(p) for p in padding)
    x = jnp.pad(x, ((0, 0), tuple(pads), (0, 0)))
    w_out = (x.shape[1] - k) // stride + 1
    if w_out < 1:
        raise ValueError(f"conv1d_as_matmul: kernel {k} longer than the padded input {x.shape[1]}")
    cols = jnp.concatenate([x[:, i: i + stride * (w_out - 1) + 1: stride] for i in range(k)], axis=-1)
    return jax.lax.dot_general(cols, rhs.reshape(k * rhs.shape[1], rhs.shape[2]), (((2,), (0,)), ((), ())),
                               precision=precision, preferred_element_type=preferred_element_type)


class ConvTranspose1d(nn.Module):
    """``nn.ConvTranspose`` (1D, channels last, 'SAME' or 'VALID', no kernel transpose) through
    :func:`conv1d_as_matmul`; the same parameters ('kernel' (k, C_in, C_out), 'bias') and initialisers."""

    features: int
    kernel_size: int
    strides: int = 1
    padding: str = "SAME"
    dtype: jnp.dtype = jnp.float32
    kernel_init: nn.initializers.Initializer = nn.initializers.lecun_normal()
    bias_init: nn.initializers.Initializer = nn.initializers.zeros_init()

    @nn.compact
    def __call__(self, x: Array) -> Array:
        kernel = self.param("kernel", self.kernel_init, (self.kernel_size, x.shape[-1], self.features), jnp.float32)
        bias = self.param("bias", self.bias_init, (self.features,), jnp.float32)
        x, kernel, bias = nn.dtypes.promote_dtype(x, kernel, bias, dtype=self.dtype)
        pads = transpose_padding(self.kernel_size, self.strides, self.padding)
        y = conv1d_as_matmul(x, kernel, (1,), (pads,), lhs_dilation=(self.strides,))
        return y + bias


def mish(x: Array) -> Array:
    return x * jnp.tanh(jax.nn.softplus(x))


def sinusoidal_embedding(t: Array, dim: int, max_period: float = 10000.0) -> Array:
    """Transformer-style sinusoidal embedding of scalars t (...,) -> (..., dim)."""
    half = dim // 2
    freqs = jnp.exp(-jnp.log(max_period) * jnp.arange(half, dtype=jnp.float32) / half)
    args = jnp.asarray(t, jnp.float32)[..., None] * freqs
    return jnp.concatenate([jnp.sin(args), jnp.cos(args)], axis=-1)


def _conv_fn(conv_impl: str):
    """The ``conv_general_dilated`` that ``nn.Conv`` gets: None (XLA's convolution) or the matmul form."""
    return conv1d_as_matmul if check_conv_impl(conv_impl) == "matmul" else None


class Conv1dBlock(nn.Module):
    """Conv1d -> GroupNorm -> Mish (optionally FiLM-modulated before the activation)."""

    features: int
    kernel_size: int = 5
    groups: int = 8
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"
    norm_impl: str = "flax"

    @nn.compact
    def __call__(self, x: Array, film: Array | None = None) -> Array:
        x = nn.Conv(self.features, (self.kernel_size,), padding="SAME", dtype=self.dtype,
                    conv_general_dilated=_conv_fn(self.conv_impl))(x)
        impl = check_norm_impl(self.norm_impl)
        if impl == "flax":
            x = nn.GroupNorm(num_groups=self.groups, dtype=self.dtype)(x)
        else:  # the same parameter tree and auto-name as flax's
            x = GroupNorm(num_groups=self.groups, dtype=self.dtype, channel_sums=impl == "fused_sums")(x)
        if film is not None:
            scale, shift = jnp.split(film, 2, axis=-1)
            x = x * (1.0 + scale[:, None, :]) + shift[:, None, :]
        return mish(x)


class ResidualTemporalBlock(nn.Module):
    features: int
    kernel_size: int = 5
    groups: int = 8
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"
    norm_impl: str = "flax"

    @nn.compact
    def __call__(self, x: Array, cond: Array) -> Array:
        if self.has_variable(FILM_COLLECTION, "film"):
            # Looked up ahead by the caller: in the sampler the FiLM vectors depend only on the step and the CFG
            # branch, so they are computed once for all steps instead of once per step (fewer kernels per step).
            film = self.get_variable(FILM_COLLECTION, "film").astype(self.dtype)
        else:
            film = nn.Dense(2 * self.features, dtype=self.dtype)(mish(cond))
            if self.is_mutable_collection(FILM_COLLECTION) and not self.is_initializing():
                self.put_variable(FILM_COLLECTION, "film", film)
        block = lambda: Conv1dBlock(self.features, self.kernel_size, self.groups, self.dtype,  # noqa: E731
                                    self.conv_impl, self.norm_impl)
        h = block()(x)
        h = block()(h, film)
        skip = x if x.shape[-1] == self.features else nn.Conv(
            self.features, (1,), dtype=self.dtype, conv_general_dilated=_conv_fn(self.conv_impl))(x)
        return h + skip


def cast_params_to_compute_dtype(params, dim_mults: Sequence[int], dtype) -> dict:
    """A ``TemporalUNet``'s parameters with the kernels and biases of its ``dtype`` layers cast to ``dtype`` ahead.

    Flax casts them (float32 -> the module's dtype) at every call; inside the sampler's loop that is one convert
    kernel per layer per step, which XLA does not hoist (BENCHMARKS.md). The same values: the float32 output
    convolution and the GroupNorms (float32 statistics) keep theirs. ``params`` is the U-Net's subtree.
    """
    output_conv = f"Conv_{len(dim_mults) - 1}"  # the last nn.Conv of TemporalUNet.__call__, after the downsamplers

    def cast(path, leaf):
        names = [getattr(p, "key", str(p)) for p in path]
        if names[0] == output_conv or any(n.startswith("GroupNorm") for n in names):
            return leaf
        return leaf.astype(dtype)

    return jax.tree_util.tree_map_with_path(cast, params)


class TemporalUNet(nn.Module):
    """x (B, H, C_in), cond (B, C_cond) -> (B, H, out_features)."""

    out_features: int = 3
    base_features: int = 32
    dim_mults: Sequence[int] = (2, 4, 8)
    kernel_size: int = 5
    groups: int = 8
    dtype: jnp.dtype = jnp.float32
    conv_impl: str = "xla"  # "xla" | "matmul" (module docstring)
    norm_impl: str = "flax"  # "flax" | "fused" | "fused_sums" (nn.group_norm: a hand-written derivative)

    @nn.compact
    def __call__(self, x: Array, cond: Array) -> Array:
        dims = [self.base_features * m for m in self.dim_mults]
        x = x.astype(self.dtype)
        cond = cond.astype(self.dtype)
        conv = _conv_fn(self.conv_impl)  # checks the name
        block = lambda f: ResidualTemporalBlock(f, self.kernel_size, self.groups, self.dtype,  # noqa: E731
                                                self.conv_impl, self.norm_impl)
        skips = []
        for i, f in enumerate(dims):
            x = block(f)(x, cond)
            x = block(f)(x, cond)
            skips.append(x)
            if i < len(dims) - 1:
                x = nn.Conv(f, (3,), strides=(2,), padding=((1, 1),), dtype=self.dtype, conv_general_dilated=conv)(x)
        x = block(dims[-1])(x, cond)
        x = block(dims[-1])(x, cond)
        for j, (i, f) in enumerate(reversed(list(enumerate(dims[:-1])))):
            if self.conv_impl == "matmul":  # named as nn.ConvTranspose would be: the same parameter tree
                x = ConvTranspose1d(f, 4, strides=2, padding="SAME", dtype=self.dtype, name=f"ConvTranspose_{j}")(x)
            else:
                x = nn.ConvTranspose(f, (4,), strides=(2,), padding="SAME", dtype=self.dtype)(x)
            x = jnp.concatenate([x, skips[i]], axis=-1)
            x = block(f)(x, cond)
            x = block(f)(x, cond)
        x = Conv1dBlock(self.base_features, self.kernel_size, self.groups, self.dtype, self.conv_impl,
                        self.norm_impl)(x)
        return nn.Conv(self.out_features, (1,), dtype=jnp.float32, conv_general_dilated=conv)(x).astype(jnp.float32)
