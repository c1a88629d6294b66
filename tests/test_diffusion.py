import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax import diffusion, geometry, guidance, raycast, tsdf

H_IMG, W_IMG = 96, 128
K = geometry.intrinsics_matrix(110.0, 110.0, 63.5, 47.5)
HORIZON = 16
N = 6


@pytest.fixture(scope="module")
def setup():
    shapes = [raycast.Plane((0, 0, 1.0), 1.8), raycast.Box((0.0, 0.0, 1.0), (0.12, 0.12, 0.12))]
    depth, _ = raycast.render_depth(shapes, np.asarray(K), H_IMG, W_IMG)
    volume = tsdf.tsdf_from_depth(depth, K, 48, trunc_voxels=4, unknown_free=False)
    contact = jnp.array([-0.35, 0.0, 0.9])
    goal = jnp.array([0.35, 0.0, 1.0])
    normalizer = diffusion.TrajectoryNormalizer.from_contact_goal(contact, goal)
    goals = goal + 0.02 * jax.random.normal(jax.random.key(0), (20, 3))
    hand = contact + 0.02 * jax.random.normal(jax.random.key(1), (32, 3))
    scene = guidance.make_scene(goals, contact[None], jnp.array([1.0, 0.0, 0.0]), hand, volume)
    # A "wrong" straight line from the contact through the box to a point short of the goal.
    s = jnp.linspace(0, 1, HORIZON)[:, None]
    wrong_end = jnp.array([0.25, 0.0, 1.05])
    line = contact + s * (wrong_end - contact)
    return dict(schedule=diffusion.cosine_schedule(20), normalizer=normalizer, scene=scene,
                line_n=normalizer.normalize(line), line=line, goal=goal)


def fixed_denoiser(target_n):
    return lambda x_k, k, conditional: jnp.broadcast_to(target_n, x_k.shape)


def leaky_denoiser(target_n):
    """x0 depends on x_k, so guidance through the denoiser has a gradient."""
    return lambda x_k, k, conditional: jnp.clip(target_n + 0.3 * x_k, -1, 1)


def test_cosine_schedule_matches_formula():
    sch = diffusion.cosine_schedule(100)
    f = lambda t: np.cos((t / 100 + 0.008) / 1.008 * np.pi / 2) ** 2  # noqa: E731
    np.testing.assert_allclose(sch.alphas_cumprod[49], f(50) / f(0), rtol=1e-5)
    assert float(sch.betas.max()) == pytest.approx(0.999)  # clipped
    assert float(sch.posterior_variance[0]) == pytest.approx(0.0, abs=1e-8)
    # Posterior mean with x_k = q_sample(x0, noise=0) ... coefficient identity: c1 * sqrt(ab) + c2 ... at k: DDPM.
    k = 30
    c1, c2 = sch.posterior_mean_coef1[k], sch.posterior_mean_coef2[k]
    ab, abp = sch.alphas_cumprod[k], sch.alphas_cumprod_prev[k]
    # E[x_{k-1} | x0] = sqrt(abp) x0 must equal c1 x0 + c2 sqrt(ab) x0.
    assert float(c1 + c2 * jnp.sqrt(ab)) == pytest.approx(float(jnp.sqrt(abp)), rel=1e-5)


def test_q_sample_statistics():
    sch = diffusion.cosine_schedule(100)
    x0 = jnp.ones((20000, 3))
    k = jnp.full((20000,), 60)
    xk = diffusion.q_sample(sch, x0, k, jax.random.normal(jax.random.key(0), x0.shape))
    ab = float(sch.alphas_cumprod[60])
    assert float(xk.mean()) == pytest.approx(np.sqrt(ab), abs=0.02)
    assert float(xk.std()) == pytest.approx(np.sqrt(1 - ab), abs=0.02)


def test_sampler_returns_fixed_prediction_without_guidance(setup):
    cfg = diffusion.SamplerConfig(num_samples=N, horizon=HORIZON, guide=False, cfg_weight=-0.7)
    out = diffusion.sample_jit(fixed_denoiser(setup["line_n"]), setup["schedule"], setup["normalizer"],
                               setup["scene"], guidance.GuidanceWeights(), jax.random.key(3), cfg)
    np.testing.assert_allclose(out.trajectories, np.broadcast_to(setup["line"], (N, HORIZON, 3)), atol=1e-5)
    assert out.total_cost.shape == (N,)
    assert set(out.costs) == {"goal", "collide", "normal", "contact"}


@pytest.mark.parametrize("guide_wrt", ["noisy", "clean"])
def test_guidance_lowers_costs_and_moves_toward_goal_and_out_of_obstacle(setup, guide_wrt):
    weights = guidance.GuidanceWeights(goal=100.0, collide=200.0, normal=0.0)
    base = dict(num_samples=N, horizon=HORIZON, cfg_weight=0.0)
    den = leaky_denoiser(setup["line_n"])
    args = (setup["schedule"], setup["normalizer"], setup["scene"], weights, jax.random.key(4))
    off = diffusion.sample_jit(den, *args, diffusion.SamplerConfig(guide=False, **base))
    on = diffusion.sample_jit(den, *args, diffusion.SamplerConfig(guide=True, guide_wrt=guide_wrt, **base))
    assert bool(jnp.isfinite(on.trajectories).all())
    for term in ("goal", "collide"):
        assert float(on.costs[term].mean()) < float(off.costs[term].mean()), term
    d_off = jnp.linalg.norm(off.trajectories[:, -1] - setup["goal"], axis=-1)
    d_on = jnp.linalg.norm(on.trajectories[:, -1] - setup["goal"], axis=-1)
    assert float(d_on.mean()) < float(d_off.mean())
    vol = setup["scene"].volume
    inside = lambda t: jnp.mean(tsdf.query(vol, t) < 0.0)  # noqa: E731
    assert float(inside(on.trajectories)) < float(inside(off.trajectories))
    # The start stays pinned at the contact.
    np.testing.assert_allclose(on.trajectories[:, 0], np.broadcast_to(setup["line"][0], (N, 3)), atol=1e-5)


def test_path_guidance_pulls_the_samples_onto_a_reference_path(setup):
    """J_path: guided toward a reference path (a bent detour around the box), the samples end nearer it than
    unguided with the same key, and the start stays pinned; a scene whose path is switched off samples as one
    without a path."""
    weights = guidance.GuidanceWeights(goal=0.0, collide=0.0, normal=0.0, path=300.0)
    base = dict(num_samples=N, horizon=HORIZON, cfg_weight=0.0)
    den = leaky_denoiser(setup["line_n"])
    s = jnp.linspace(0, 1, HORIZON)[:, None]
    c, g = setup["line"][0], setup["goal"]
    ref = c + s * (g - c) + jnp.sin(jnp.pi * s) * jnp.array([0.0, 0.0, -0.2])
    scene = setup["scene"].replace(path=ref, path_valid=jnp.asarray(True))
    args = (setup["schedule"], setup["normalizer"])
    off = diffusion.sample_jit(den, *args, scene, weights, jax.random.key(4),
                               diffusion.SamplerConfig(guide=False, **base))
    on = diffusion.sample_jit(den, *args, scene, weights, jax.random.key(4), diffusion.SamplerConfig(**base))
    dist = lambda out: float(jnp.mean(jnp.linalg.norm(out.trajectories - ref, axis=-1)))  # noqa: E731
    assert dist(on) < 0.7 * dist(off), (dist(on), dist(off))  # the leaky stand-in follows x_k by 0.3 only
    assert float(on.costs["path"].mean()) < float(off.costs["path"].mean())
    np.testing.assert_allclose(on.trajectories[:, 0], np.broadcast_to(c, (N, 3)), atol=1e-5)
    unused = scene.replace(path_valid=jnp.asarray(False))
    a = diffusion.sample_jit(den, *args, unused, weights, jax.random.key(4), diffusion.SamplerConfig(**base))
    b = diffusion.sample_jit(den, *args, setup["scene"], weights, jax.random.key(4), diffusion.SamplerConfig(**base))
    np.testing.assert_allclose(a.trajectories, b.trajectories, atol=1e-6)
    np.testing.assert_allclose(a.costs["path"], 0.0)


def test_sampler_equals_a_step_by_step_reference_guided_at_k_ge_1_only(setup):
    """The compiled sampler against a plain Python loop of the documented update (eq. 9): guidance through the
    denoiser at k >= 1, none at the last step k = 0, which the sampler runs outside its loop."""
    weights = guidance.GuidanceWeights(goal=100.0, collide=200.0, normal=10.0)
    den = leaky_denoiser(setup["line_n"])
    sch, nz, scene = setup["schedule"], setup["normalizer"], setup["scene"]
    cfg = diffusion.SamplerConfig(num_samples=N, horizon=HORIZON, cfg_weight=0.0)
    key = jax.random.key(11)
    out = diffusion.sample_jit(den, sch, nz, scene, weights, key, cfg)

    key_init, key_steps = jax.random.split(key)
    pin = lambda t: t.at[:, 0, :].set(0.0)  # noqa: E731  (the contact is the cube's centre)
    x0_of = lambda xk, k: jnp.clip(den(pin(xk), jnp.full((N,), k), jnp.ones((N,), bool)), -1, 1)  # noqa: E731
    cost = lambda xk, k: jnp.sum(guidance.total_cost(nz.unnormalize(pin(x0_of(xk, k))), scene, weights)[0])  # noqa: E731
    x = pin(jax.random.normal(key_init, (N, HORIZON, 3)))
    for k in range(sch.num_steps - 1, -1, -1):
        x0 = x0_of(x, k)
        if k >= 1:
            x0 = jnp.clip(x0 - cfg.guidance_scale * jax.grad(cost)(x, k), -1, 1)
        mean, var = diffusion.posterior(sch, pin(x0), x, jnp.full((N,), k))
        eps = jax.random.normal(jax.random.fold_in(key_steps, k), (N, HORIZON, 3))
        x = pin(mean + (jnp.sqrt(var) if k > 0 else 0.0) * eps)
    np.testing.assert_allclose(out.trajectories, nz.unnormalize(x), atol=1e-5)
    # A one-step sampler is the last step alone: guidance changes nothing.
    one = diffusion.cosine_schedule(1)
    args = (den, one, nz, scene, weights, key)
    np.testing.assert_array_equal(diffusion.sample_jit(*args, cfg).trajectories,
                                  diffusion.sample_jit(*args, dataclasses.replace(cfg, guide=False)).trajectories)


def test_same_key_same_samples_and_vmap_over_samples_equals_loop(setup):
    den = leaky_denoiser(setup["line_n"])
    cfg = diffusion.SamplerConfig(num_samples=N, horizon=HORIZON, cfg_weight=0.0)
    args = (setup["schedule"], setup["normalizer"], setup["scene"], guidance.GuidanceWeights())
    a = diffusion.sample_jit(den, *args, jax.random.key(5), cfg)
    b = diffusion.sample_jit(den, *args, jax.random.key(5), cfg)
    np.testing.assert_array_equal(a.trajectories, b.trajectories)
    # The per-sample computation does not depend on the other samples: a batch of N equals N batches of one
    # fed the same initial noise and step noise (vmapped vs looped over keys).
    cfg1 = diffusion.SamplerConfig(num_samples=1, horizon=HORIZON, cfg_weight=0.0)
    keys = jax.random.split(jax.random.key(6), 3)
    vm = jax.vmap(lambda kk: diffusion.sample(den, *args, kk, cfg1).trajectories)(keys)
    loop = jnp.stack([diffusion.sample_jit(den, *args, kk, cfg1).trajectories for kk in keys])
    np.testing.assert_allclose(vm, loop, atol=1e-5)


def test_per_sample_guidance_gradient_independent_of_n(setup):
    den = leaky_denoiser(setup["line_n"])
    args = (setup["schedule"], setup["normalizer"], setup["scene"], guidance.GuidanceWeights())
    one = diffusion.sample_jit(den, *args, jax.random.key(7), diffusion.SamplerConfig(1, HORIZON, cfg_weight=0.0))
    # Same key, N = 4: the first sample's initial noise differs (shape changes), so compare statistics instead:
    # guided costs per sample are of the same magnitude, not shrunk by 1/N.
    four = diffusion.sample_jit(den, *args, jax.random.key(7), diffusion.SamplerConfig(4, HORIZON, cfg_weight=0.0))
    assert float(four.total_cost.mean()) < 3.0 * float(one.total_cost.mean()) + 1.0


def test_second_call_with_new_inputs_does_not_recompile(setup):
    den = leaky_denoiser(setup["line_n"])
    cfg = diffusion.SamplerConfig(num_samples=N, horizon=HORIZON, cfg_weight=0.0)
    f = jax.jit(lambda sch, nz, sc, key: diffusion.sample(den, sch, nz, sc, guidance.GuidanceWeights(), key, cfg))
    f(setup["schedule"], setup["normalizer"], setup["scene"], jax.random.key(8))
    size = f._cache_size()
    sc2 = setup["scene"].replace(goals=setup["scene"].goals + 0.05)
    nz2 = setup["normalizer"].replace(centre=setup["normalizer"].centre + 0.01)
    f(setup["schedule"], nz2, sc2, jax.random.key(9))
    assert f._cache_size() == size


def test_normalizer_roundtrip_and_radius():
    nz = diffusion.TrajectoryNormalizer.from_contact_goal(jnp.zeros(3), jnp.array([0.3, 0.0, 0.4]))
    assert float(nz.radius) == pytest.approx(0.65 * 0.8)
    x = jnp.array([[0.1, -0.2, 0.3]])
    np.testing.assert_allclose(nz.unnormalize(nz.normalize(x)), x, atol=1e-6)


def test_sampler_config_validation():
    with pytest.raises(ValueError, match="guide_wrt"):
        diffusion.SamplerConfig(guide_wrt="both")
    with pytest.raises(ValueError, match="smooth_sigma"):
        diffusion.SamplerConfig(smooth_sigma=-1.0)


def test_smoothing_matrix_keeps_lines_and_removes_zigzag():
    h = 40
    s = diffusion.smoothing_matrix(h, 2.0)
    np.testing.assert_allclose(s.sum(1), 1.0, atol=1e-6)
    np.testing.assert_array_equal(diffusion.smoothing_matrix(h, 0.0), np.eye(h, dtype=np.float32))
    line = np.linspace(0.0, 1.0, h)
    np.testing.assert_allclose((s @ line)[6:-6], line[6:-6], atol=1e-6)  # away from the ends: unchanged
    zigzag = 0.01 * (-1.0) ** np.arange(h)
    assert np.abs(s @ zigzag)[6:-6].max() < 1e-3 * 0.01 * 10  # the alternating residual is gone (< 1 %)


@pytest.mark.parametrize("guide", [False, True])
def test_smoothing_removes_a_denoisers_jitter_and_keeps_the_start(setup, guide):
    """A stand-in denoiser whose x0 is the line plus a 1.5 cm zig-zag: with smooth_sigma the samples follow the
    line (the residual filtered out at every step), with the start still pinned at the contact."""
    zig = 0.015 / setup["normalizer"].radius * (-1.0) ** jnp.arange(HORIZON)[:, None] * jnp.array([0.0, 1.0, 0.0])
    den = fixed_denoiser(setup["line_n"] + zig)
    weights = guidance.GuidanceWeights(goal=100.0, collide=200.0, normal=0.0)
    args = (setup["schedule"], setup["normalizer"], setup["scene"], weights, jax.random.key(10))
    base = dict(num_samples=N, horizon=HORIZON, cfg_weight=0.0, guide=guide)
    raw = diffusion.sample_jit(den, *args, diffusion.SamplerConfig(**base))
    smooth = diffusion.sample_jit(den, *args, diffusion.SamplerConfig(smooth_sigma=2.0, **base))

    def jitter(t):  # mean |second difference| of the waypoints, metres
        return float(jnp.linalg.norm(jnp.diff(t, 2, axis=1), axis=-1).mean())

    assert jitter(raw.trajectories) > 0.03
    assert jitter(smooth.trajectories) < 0.25 * jitter(raw.trajectories)
    assert bool(jnp.isfinite(smooth.trajectories).all())
    np.testing.assert_allclose(smooth.trajectories[:, 0], np.broadcast_to(setup["line"][0], (N, 3)), atol=1e-5)
    if not guide:  # the interior follows the line within millimetres
        err = jnp.linalg.norm(smooth.trajectories[:, 6:-6] - setup["line"][6:-6], axis=-1)
        assert float(err.max()) < 0.004
