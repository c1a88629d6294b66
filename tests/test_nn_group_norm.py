"""The closed-form-derivative GroupNorm equals flax's: forward values, parameters and every derivative."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_params import perturbed

from vidbot_jax.nn.group_norm import GroupNorm, group_norm
from vidbot_jax.nn.unet1d import TemporalUNet

RNG = np.random.default_rng(0)


def _modules(groups, dtype=None):
    return nn.GroupNorm(num_groups=groups, dtype=dtype), GroupNorm(num_groups=groups, dtype=dtype)


@pytest.mark.parametrize("shape,groups", [((3, 10, 8), 2), ((2, 4, 5, 6), 3), ((4, 12), 4)])
def test_forward_and_parameters_equal_flax(shape, groups):
    x = jnp.asarray(RNG.normal(1.5, 2.0, size=shape), jnp.float32)
    ref, fused = _modules(groups)
    p_ref, p_fused = ref.init(jax.random.PRNGKey(0), x), fused.init(jax.random.PRNGKey(0), x)
    assert jax.tree.structure(p_ref) == jax.tree.structure(p_fused)
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a, b), p_ref, p_fused)
    p = perturbed(p_ref, 1)
    np.testing.assert_array_equal(fused.apply(p, x), ref.apply(p, x))


def test_bfloat16_forward_is_bitwise_flax_and_output_dtype_follows():
    x = jnp.asarray(RNG.normal(size=(4, 16, 32)), jnp.bfloat16)
    ref, fused = _modules(8, jnp.bfloat16)
    p = perturbed(ref.init(jax.random.PRNGKey(0), x), 2)
    got, want = fused.apply(p, x), ref.apply(p, x)
    assert got.dtype == want.dtype == jnp.bfloat16
    np.testing.assert_array_equal(np.asarray(got, np.float32), np.asarray(want, np.float32))
    # No module dtype: float32 statistics promote a bfloat16 input, as in flax.
    ref32, fused32 = _modules(8)
    assert fused32.apply(p, x).dtype == ref32.apply(p, x).dtype == jnp.float32


def _grads(m, p, x, w):
    """(d/dparams, d/dx) of sum(sin(m(x)) * w): a nonlinear loss, so every derivative term is exercised."""
    loss = lambda p, x: jnp.sum(jnp.sin(m.apply(p, x)) * w)  # noqa: E731
    return jax.jit(jax.grad(loss, argnums=(0, 1)))(p, x)


def test_reverse_mode_derivatives_equal_flax_autodiff():
    x = jnp.asarray(RNG.normal(0.3, 1.7, size=(3, 10, 8)), jnp.float32)
    w = jnp.asarray(RNG.normal(size=x.shape), jnp.float32)
    ref, fused = _modules(4)
    p = perturbed(ref.init(jax.random.PRNGKey(0), x), 3)
    (gp_ref, gx_ref), (gp_fused, gx_fused) = _grads(ref, p, x, w), _grads(fused, p, x, w)
    np.testing.assert_allclose(gx_fused, gx_ref, rtol=1e-5, atol=1e-5)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-5), gp_fused, gp_ref)


def test_forward_mode_and_vmap_compose():
    x = jnp.asarray(RNG.normal(size=(5, 2, 6, 4)), jnp.float32)  # vmapped over the leading axis
    dx = jnp.asarray(RNG.normal(size=x.shape), jnp.float32)
    scale, bias = jnp.asarray(RNG.normal(size=4), jnp.float32), jnp.asarray(RNG.normal(size=4), jnp.float32)
    ref = nn.GroupNorm(num_groups=2)
    p = {"params": {"scale": scale, "bias": bias}}
    f_ref = jax.vmap(lambda u: ref.apply(p, u))
    f_fused = jax.vmap(lambda u: group_norm(u, scale, bias, 2, 1e-6, jnp.dtype(jnp.float32)))
    y_ref, t_ref = jax.jvp(f_ref, (x,), (dx,))
    y_fused, t_fused = jax.jvp(f_fused, (x,), (dx,))
    np.testing.assert_array_equal(y_fused, y_ref)
    np.testing.assert_allclose(t_fused, t_ref, rtol=1e-5, atol=1e-5)
    # Second order (a Hessian-vector product), through the custom rule.
    hvp = lambda f: jax.jvp(jax.grad(lambda u: jnp.sum(f(u) ** 3)), (x,), (dx,))[1]  # noqa: E731
    np.testing.assert_allclose(hvp(f_fused), hvp(f_ref), rtol=1e-4, atol=1e-4)


def test_bad_groups_and_shapes_raise():
    with pytest.raises(ValueError, match="3 groups do not divide the 8 channels"):
        GroupNorm(num_groups=3).init(jax.random.PRNGKey(0), jnp.zeros((2, 5, 8)))
    with pytest.raises(ValueError, match=r"\(B, \.\.\., C\)"):
        GroupNorm(num_groups=2).init(jax.random.PRNGKey(0), jnp.zeros((8,)))
    with pytest.raises(ValueError, match="norm_impl"):
        TemporalUNet(norm_impl="apex").init(jax.random.PRNGKey(0), jnp.zeros((1, 8, 3)), jnp.zeros((1, 4)))


def test_channel_sums_form_equals_flax_to_rounding_and_its_derivatives():
    x = jnp.asarray(RNG.normal(0.8, 1.3, size=(3, 10, 16)), jnp.float32)
    w = jnp.asarray(RNG.normal(size=x.shape), jnp.float32)
    ref = nn.GroupNorm(num_groups=4)
    sums = GroupNorm(num_groups=4, channel_sums=True)
    p = perturbed(ref.init(jax.random.PRNGKey(0), x), 4)
    assert jax.tree.structure(sums.init(jax.random.PRNGKey(0), x)) == jax.tree.structure(p)
    np.testing.assert_allclose(sums.apply(p, x), ref.apply(p, x), rtol=1e-5, atol=1e-5)
    (gp_ref, gx_ref), (gp_sums, gx_sums) = _grads(ref, p, x, w), _grads(sums, p, x, w)
    np.testing.assert_allclose(gx_sums, gx_ref, rtol=1e-4, atol=1e-5)
    jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5), gp_sums, gp_ref)


def test_channel_sums_form_in_the_unet_keeps_the_parameter_tree():
    x = jnp.asarray(RNG.normal(size=(2, 8, 3)), jnp.float32)
    cond = jnp.asarray(RNG.normal(size=(2, 16)), jnp.float32)
    kw = dict(base_features=8, dim_mults=(1, 2), groups=4)
    ref, sums = TemporalUNet(**kw), TemporalUNet(**kw, norm_impl="fused_sums")
    p = perturbed(ref.init(jax.random.PRNGKey(0), x, cond), 5)
    assert jax.tree.structure(sums.init(jax.random.PRNGKey(0), x, cond)) == jax.tree.structure(p)
    np.testing.assert_allclose(sums.apply(p, x, cond), ref.apply(p, x, cond), rtol=1e-4, atol=1e-5)
