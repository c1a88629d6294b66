"""The temporal U-Net's speed variants (convolutions as matmuls, the closed-form GroupNorm derivative) agree."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_params import perturbed

from vidbot_jax.nn.unet1d import ConvTranspose1d, TemporalUNet, conv1d_as_matmul

RNG = np.random.default_rng(0)


@pytest.mark.parametrize("kernel,stride,padding", [(5, 1, "SAME"), (1, 1, "SAME"), (3, 2, ((1, 1),)),
                                                   (4, 1, "VALID"), (3, 3, ((0, 2),))])
def test_conv1d_as_matmul_equals_lax_convolution(kernel, stride, padding):
    x = jnp.asarray(RNG.normal(size=(3, 20, 6)), jnp.float32)
    w = jnp.asarray(RNG.normal(size=(kernel, 6, 5)), jnp.float32)
    dn = ("NWC", "WIO", "NWC")
    want = jax.lax.conv_general_dilated(x, w, (stride,), padding, dimension_numbers=dn,
                                        precision=jax.lax.Precision.HIGHEST)
    got = conv1d_as_matmul(x, w, (stride,), padding, dimension_numbers=dn, precision=jax.lax.Precision.HIGHEST)
    assert got.shape == want.shape
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)


def test_conv1d_as_matmul_transposed_equals_lax_conv_transpose():
    x = jnp.asarray(RNG.normal(size=(2, 10, 4)), jnp.float32)
    w = jnp.asarray(RNG.normal(size=(4, 4, 3)), jnp.float32)
    want = jax.lax.conv_transpose(x, w, (2,), "SAME", dimension_numbers=("NWC", "WIO", "NWC"),
                                  precision=jax.lax.Precision.HIGHEST)
    m = nn.ConvTranspose(3, (4,), strides=(2,), padding="SAME")
    p = {"params": {"kernel": w, "bias": jnp.zeros(3)}}
    np.testing.assert_allclose(m.apply(p, x), want, rtol=1e-5, atol=1e-5)
    got = ConvTranspose1d(3, 4, strides=2, padding="SAME").apply(p, x)
    assert got.shape == (2, 20, 3)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_conv1d_as_matmul_rejects_what_it_does_not_compute():
    x, w = jnp.zeros((1, 8, 2)), jnp.zeros((3, 2, 2))
    with pytest.raises(ValueError, match="feature groups"):
        conv1d_as_matmul(x, w, (1,), "SAME", feature_group_count=2)
    with pytest.raises(ValueError, match=r"\(B, W, C\)"):
        conv1d_as_matmul(x[0], w, (1,), "SAME")
    with pytest.raises(ValueError, match="conv_impl"):
        TemporalUNet(conv_impl="cudnn").init(jax.random.PRNGKey(0), jnp.zeros((1, 8, 3)), jnp.zeros((1, 4)))


# (variant, perturb the parameters, (rtol, atol) of the output, (rtol, atol) of the input gradient)
VARIANTS = [({"conv_impl": "matmul"}, False, (1e-4, 1e-5), (1e-4, 1e-4)),
            # the closed-form GroupNorm derivative (nn.group_norm); XLA may fuse, so round, the two programs
            # differently, to 1 ulp
            ({"norm_impl": "fused"}, True, (1e-6, 1e-6), (1e-4, 1e-5))]


@pytest.mark.parametrize("variant,perturb,tol_out,tol_grad", VARIANTS, ids=["matmul_conv", "fused_norm"])
def test_temporal_unet_speed_variants_have_the_same_parameters_output_and_input_gradient(variant, perturb, tol_out,
                                                                                          tol_grad):
    x = jnp.asarray(RNG.normal(size=(2, 8, 5)), jnp.float32)
    cond = jnp.asarray(RNG.normal(size=(2, 6)), jnp.float32)
    # Two levels: strided down-convolutions, a transposed up-convolution, 1x1 skips and the output head.
    kw = dict(out_features=3, base_features=4, dim_mults=(1, 2), groups=2)
    ref, fast = TemporalUNet(**kw), TemporalUNet(**kw, **variant)
    params = jax.jit(ref.init)(jax.random.PRNGKey(1), x, cond)
    params_fast = jax.jit(fast.init)(jax.random.PRNGKey(1), x, cond)
    # The same tree, shapes and initial values: a checkpoint of one loads into the other.
    assert jax.tree.structure(params) == jax.tree.structure(params_fast)
    jax.tree.map(lambda a, b: np.testing.assert_array_equal(a, b), params, params_fast)
    if perturb:
        params = perturbed(params, 4)

    def out_and_input_grad(model):  # the guidance gradient flows w.r.t. the input, through the network
        f = lambda z: model.apply(params, z, cond)  # noqa: E731
        return jax.jit(lambda z: (f(z), jax.grad(lambda u: jnp.sum(f(u) ** 2))(z)))(x)

    with jax.default_matmul_precision("highest"):
        want, g_want = out_and_input_grad(ref)
        got, g_got = out_and_input_grad(fast)
    np.testing.assert_allclose(got, want, rtol=tol_out[0], atol=tol_out[1])
    np.testing.assert_allclose(g_got, g_want, rtol=tol_grad[0], atol=tol_grad[1])
