import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_params import numpy_params

from vidbot_jax import diffusion, fine
from vidbot_jax.nn import unet1d

TINY = fine.FineConfig(horizon=16, tsdf_resolution=8, feature_dim=8, tsdf_unet_features=(8, 16), unet_base=8,
                       unet_mults=(1, 2, 4), object_crop=16, vit_dim=16, vit_depth=1, vit_heads=2, vit_patch=8,
                       cond_dim=32, time_dim=8, pe_frequencies=2, cond_heads=2)
B = 3


def inputs(key, b=B, cfg=TINY):
    ks = jax.random.split(key, 6)
    r = cfg.tsdf_resolution
    return dict(
        x_n=jax.random.uniform(ks[0], (b, cfg.horizon, 3), minval=-1, maxval=1),
        k=jax.random.randint(ks[1], (b,), 0, 100),
        tsdf_values=jax.random.uniform(ks[2], (b, r, r, r), minval=-1, maxval=1),
        tsdf_origin=jnp.full((b, 3), -1.0), tsdf_voxel_size=jnp.full((b,), 2.0 / r),
        object_crop=jax.random.uniform(ks[3], (b, cfg.object_crop, cfg.object_crop, 3)),
        text_emb=jax.random.normal(ks[4], (b, cfg.text_dim)),
        goal=jax.random.normal(ks[5], (b, 3)) * 0.3, contact=jnp.zeros((b, 3)),
        centre=jnp.zeros((b, 3)), radius=jnp.full((b,), 0.5),
    )


def one_observation_context(model, params, key):
    """Inputs of one observation (b = 1), its encoded context and trajectory normaliser."""
    x = inputs(key, b=1)
    ctx = model.apply(params, x["tsdf_values"], x["tsdf_origin"], x["tsdf_voxel_size"], x["object_crop"],
                      x["text_emb"], x["goal"], x["contact"], method=fine.FineModel.encode)
    return x, ctx, diffusion.TrajectoryNormalizer(centre=x["centre"][0], radius=x["radius"][0])


@pytest.fixture(scope="module")
def model_and_params():
    model = fine.FineModel(TINY)
    params = numpy_params(model.init, jax.random.key(0), **inputs(jax.random.key(1)))
    return model, params


def test_forward_shape_and_finite(model_and_params):
    model, params = model_and_params
    out = jax.jit(model.apply)(params, **inputs(jax.random.key(2)))
    assert out.shape == (B, TINY.horizon, 3)
    assert bool(jnp.isfinite(out).all())


def test_shared_feature_volume_equals_per_sample_lookup(model_and_params):
    model, params = model_and_params
    x, ctx, nz = one_observation_context(model, params, jax.random.key(3))
    xs = jax.random.uniform(jax.random.key(4), (5, TINY.horizon, 3), minval=-1, maxval=1)
    ks = jnp.arange(5)
    shared = fine.make_denoise_fn(model, params, ctx, nz, index=0)(xs, ks, jnp.ones((5,), bool))
    rep = lambda a: jnp.repeat(a, 5, axis=0)  # noqa: E731
    per = model.apply(params, xs, ks, rep(ctx.cond), rep(ctx.features), rep(ctx.origin), rep(ctx.voxel_size),
                      rep(x["centre"]), rep(x["radius"]), method=fine.FineModel.denoise)
    np.testing.assert_allclose(shared, per, atol=1e-5)


@pytest.mark.parametrize("dtype", ["float32", "bfloat16"])
def test_film_table_denoiser_equals_the_per_step_one(model_and_params, dtype):
    """make_denoise_fn(num_steps=K) looks the FiLM vectors up in a table: the same x0 for every step and branch
    (mixed in one batch), NaN for a step outside the table, and the same gradient w.r.t. x_k."""
    model, params = model_and_params
    model = fine.FineModel(dataclasses.replace(TINY, dtype=dtype))
    xs = jax.random.uniform(jax.random.key(4), (6, TINY.horizon, 3), minval=-1, maxval=1)
    ks = jnp.array([0, 7, 19, 0, 7, 19])
    branch = jnp.array([True, True, True, False, False, False])

    @jax.jit
    def run(params, xs):
        _, ctx, nz = one_observation_context(model, params, jax.random.key(3))
        per_step = fine.make_denoise_fn(model, params, ctx, nz, index=0)
        table = fine.make_denoise_fn(model, params, ctx, nz, index=0, num_steps=20)
        loss = lambda den: lambda z: jnp.sum(jnp.sin(3.0 * den(z, ks, branch)))  # noqa: E731
        # steps outside the table (20 and -1): NaN, not another step's (or a wrapped) row
        outside = table(xs[:2], jnp.array([20, -1]), branch[:2])
        flipped = table(xs[:1], ks[:1], ~branch[:1])  # the other branch's row
        return (table(xs, ks, branch), per_step(xs, ks, branch), jax.grad(loss(table))(xs),
                jax.grad(loss(per_step))(xs), outside, flipped)

    got, want, g_got, g_want, outside, flipped = run(params, xs)
    tol = 2e-2 if dtype == "bfloat16" else 1e-5
    np.testing.assert_allclose(got, want, atol=tol)
    np.testing.assert_allclose(g_got, g_want, atol=5 * tol)
    assert bool(jnp.isnan(outside).all())
    # the unconditional rows differ from the conditional ones, so the lookup picks the branch
    assert float(jnp.abs(got[:1] - flipped).max()) > 1e-4


def test_bfloat16_denoiser_casts_its_weights_once_with_the_same_values(model_and_params):
    """make_denoise_fn casts a bfloat16 model's U-Net weights ahead (not per step): bit-identical x0, and the
    float32 output convolution and GroupNorm parameters are left alone."""
    model, params = model_and_params
    model = fine.FineModel(dataclasses.replace(TINY, dtype="bfloat16"))
    _, ctx, nz = one_observation_context(model, params, jax.random.key(3))
    xs = jax.random.uniform(jax.random.key(4), (4, TINY.horizon, 3), minval=-1, maxval=1)
    ks, branch = jnp.array([0, 5, 9, 5]), jnp.array([True, True, False, False])
    cond = jnp.where(branch[:, None], ctx.cond[0], ctx.uncond[0])
    direct = model.apply(params, xs, ks, cond, ctx.features[0], ctx.origin[0], ctx.voxel_size[0], nz.centre,
                         nz.radius, method=fine.FineModel.denoise)
    np.testing.assert_array_equal(fine.make_denoise_fn(model, params, ctx, nz, index=0)(xs, ks, branch), direct)
    cast = unet1d.cast_params_to_compute_dtype(params["params"]["unet"], TINY.unet_mults, jnp.bfloat16)
    assert cast["Conv_2"]["kernel"].dtype == jnp.float32  # the output convolution (float32 by design)
    assert cast["Conv1dBlock_0"]["GroupNorm_0"]["scale"].dtype == jnp.float32
    assert cast["Conv1dBlock_0"]["Conv_0"]["kernel"].dtype == jnp.bfloat16


def test_condition_dropout_switches_to_unconditional(model_and_params):
    model, params = model_and_params
    x = inputs(jax.random.key(5))
    enc = lambda drop: model.apply(params, x["tsdf_values"], x["tsdf_origin"], x["tsdf_voxel_size"],  # noqa: E731
                                   x["object_crop"], x["text_emb"], x["goal"], x["contact"], drop,
                                   method=fine.FineModel.encode)
    ctx = enc(jnp.array([True, False, True]))
    np.testing.assert_allclose(ctx.cond[0], ctx.uncond[0], atol=1e-6)
    assert float(jnp.abs(ctx.cond[1] - ctx.uncond[1]).max()) > 1e-4


def test_default_config_size():
    model = fine.FineModel(fine.FineConfig())
    x = inputs(jax.random.key(6), b=1, cfg=fine.FineConfig())
    shapes = jax.eval_shape(model.init, jax.random.key(0), **x)
    n = sum(int(np.prod(a.shape)) for a in jax.tree.leaves(shapes))
    assert 7e6 < n < 9e6  # ~4.7M temporal U-Net (the original's 4.8M) + encoders; shipped in float16 (< 30 MB)


def test_skip_coefficients_limits():
    """Preconditioned output: x0 ~ x_k at the lowest noise, the network alone (scaled by sigma_data) at pure noise."""
    c_skip, c_out = fine.skip_coefficients(jnp.array([0, 99]), 100, 0.5)
    assert abs(float(c_skip[0]) - 1.0) < 0.01 and float(c_out[0]) < 0.05
    assert float(c_skip[1]) < 1e-3 and abs(float(c_out[1]) - 0.5) < 1e-3


@pytest.mark.slow
def test_preconditioned_denoiser_follows_x_k_at_low_noise():
    """With skip_schedule_steps, a perturbation of x_k at k = 0 passes to x0 almost whole (even untrained), so
    reconstruction guidance on x_k is not undone by the denoiser."""
    cfg = dataclasses.replace(TINY, skip_schedule_steps=100)
    model = fine.FineModel(cfg)
    x = inputs(jax.random.key(7), b=1, cfg=cfg)
    params = jax.jit(model.init)(jax.random.key(0), **x)
    delta = 0.05 * jax.random.normal(jax.random.key(8), x["x_n"].shape)
    apply = jax.jit(model.apply)
    xk = dict(x, k=jnp.array([0]))
    shift = apply(params, **dict(xk, x_n=x["x_n"] + delta)) - apply(params, **xk)
    ratio = float(jnp.linalg.norm(shift) / jnp.linalg.norm(delta))
    assert 0.9 <= ratio <= 1.1, ratio


def test_preconditioning_must_match_the_training_schedule():
    from vidbot_jax.train.fine_step import FineTask

    with pytest.raises(ValueError, match="skip_schedule_steps"):
        FineTask(model=dataclasses.replace(TINY, skip_schedule_steps=50), num_steps=100)


def test_cube_goal_frame_is_the_camera_model_fed_the_goal_in_cube_coordinates(model_and_params):
    # Same parameters (the token's input width does not change, so a camera-frame release can warm-start it).
    model, params = model_and_params
    cube = fine.FineModel(dataclasses.replace(TINY, goal_frame="cube", cube_half_side=0.9))
    x = inputs(jax.random.key(7))
    contact = x["contact"] + jnp.array([0.1, -0.2, 0.8])
    goal = contact + jnp.array([[0.5, 0.1, 0.0], [0.0, -0.3, 0.3], [0.05, 0.0, -0.6]])
    nz = jax.vmap(lambda c, g: fine.trajectory_normalizer(cube.config, c, g))(contact, goal)
    goal_cube = (goal - contact) / nz.radius[:, None]

    def enc(m, g):
        return m.apply(params, x["tsdf_values"], x["tsdf_origin"], x["tsdf_voxel_size"], x["object_crop"],
                       x["text_emb"], g, contact, method=fine.FineModel.encode)

    np.testing.assert_allclose(enc(cube, goal).cond, enc(model, goal_cube).cond, rtol=1e-5, atol=1e-6)
    assert float(jnp.abs(enc(cube, goal).cond - enc(model, goal).cond).max()) > 1e-3
    # radius = half side x the largest component of the unit goal direction
    np.testing.assert_allclose(nz.radius[0], 0.9 * 0.5 / np.hypot(0.5, 0.1), rtol=1e-6)


def test_cube_half_side_bounds_the_path_length_the_network_can_represent():
    # The dishwasher's 77 cm chord (T08/T09) is clipped at the original's 0.65 m, not at 0.9 m.
    contact, goal = jnp.zeros(3), jnp.array([0.0, -0.77, 0.0])
    for half_side, reach in ((0.65, 0.65), (0.9, 0.77)):
        nz = fine.trajectory_normalizer(fine.FineConfig(cube_half_side=half_side), contact, goal)
        end = nz.unnormalize(nz.normalize(goal))
        np.testing.assert_allclose(float(jnp.linalg.norm(end - contact)), reach, rtol=1e-6)


@pytest.mark.parametrize("field, value", [("goal_frame", "world"), ("cube_half_side", 0.0)])
def test_bad_cube_options_raise_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"FineConfig.{field}"):
        fine.FineConfig(**{field: value})
