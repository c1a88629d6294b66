"""The inference API end to end with tiny random-weight models: shapes, ranking, ablations, determinism."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from random_params import numpy_params

from vidbot_jax import affordance, coarse, diffusion, fine, geometry, guidance, ranking, raycast
from vidbot_jax.train.fine_step import FineTask

H, W = 32, 56
FINE = fine.FineConfig(horizon=8, tsdf_resolution=8, feature_dim=4, tsdf_unet_features=(4, 8), unet_base=8,
                       unet_mults=(1, 2, 2), object_crop=16, vit_dim=16, vit_depth=1, vit_heads=2, cond_dim=16,
                       time_dim=8, pe_frequencies=2, cond_heads=2)
CFG = affordance.AffordanceConfig(
    goal=coarse.tiny_goal_config(H, W), contact=coarse.tiny_contact_config(16),
    readout=coarse.ReadoutConfig(num_draws=64, num_samples=16, em_iters=5), fine=FINE,
    sampler=diffusion.SamplerConfig(num_samples=5, horizon=8), num_steps=4, guidance_resolution=16,
    object_points=16)


def fake_text(texts):
    return np.stack([np.random.default_rng(len(t)).normal(size=384) for t in texts]).astype(np.float32)


@pytest.fixture(scope="module")
def setup():
    K = geometry.intrinsics_from_fovy(60.0, H, W)
    shapes = [raycast.Plane((0, 0, 1.0), 1.6), raycast.Box((0.0, 0.05, 1.0), (0.2, 0.15, 0.1))]
    depth, labels = raycast.render_depth(shapes, np.asarray(K), H, W)
    rgb = raycast.shade(depth, labels, np.asarray(K))
    obs = coarse.make_observation(rgb, depth, np.asarray(K), "open the cabinet", mask=labels == 1,
                                  goal_cfg=CFG.goal, text_encoder=fake_text)
    key = jax.random.key(0)
    kg, kc, kf = jax.random.split(key, 3)
    params = numpy_params(lambda kg, kc, kf: affordance.AffordanceParams(
        goal=coarse.init_goal(CFG.goal, kg), contact=coarse.init_contact(CFG.contact, kc),
        fine=FineTask(model=FINE).init_params(kf)), kg, kc, kf)
    hand = jnp.asarray(guidance.sample_surface_points([guidance.Primitive("box", (0.04, 0.01, 0.02))], 32))
    return obs, params, hand


def test_predict_shapes_ranking_and_determinism(setup):
    obs, params, hand = setup
    weights = guidance.ARTICULATE.weights
    a = affordance.predict(params, obs, hand, jax.random.key(1), weights, CFG)
    assert a.trajectories.shape == (1, 5, 8, 3)
    assert bool(jnp.isfinite(a.trajectories).all())
    assert bool(jnp.all(jnp.diff(a.total_cost[0]) >= 0))  # best first
    np.testing.assert_allclose(a.trajectories[0, :, 0], np.broadcast_to(a.contact[0], (5, 3)), atol=1e-5)
    np.testing.assert_allclose(jnp.linalg.norm(a.normal, axis=-1), 1.0, atol=1e-5)
    assert sorted(np.asarray(a.order[0]).tolist()) == list(range(5))
    b = affordance.predict(params, obs, hand, jax.random.key(1), weights, CFG)
    np.testing.assert_array_equal(a.trajectories, b.trajectories)


def test_consensus_ranking_reorders_the_same_samples_medoid_first(setup):
    obs, params, hand = setup
    weights = guidance.ARTICULATE.weights
    a = affordance.predict(params, obs, hand, jax.random.key(1), weights, CFG)
    c = affordance.predict(params, obs, hand, jax.random.key(1), weights, dataclasses.replace(CFG, ranking="consensus"))
    # same samples (same key), another order: by sampling index they coincide
    inv_a, inv_c = np.argsort(np.asarray(a.order[0])), np.argsort(np.asarray(c.order[0]))
    np.testing.assert_allclose(a.trajectories[0][inv_a], c.trajectories[0][inv_c], atol=1e-6)
    score = ranking.consensus_distance(c.trajectories[0])
    assert int(jnp.argmin(score)) == 0  # the executed sample is the medoid
    with pytest.raises(ValueError, match="ranking must be one of"):
        dataclasses.replace(CFG, ranking="mode")


@pytest.mark.slow
def test_batch_of_observations_matches_single(setup):
    obs, params, hand = setup
    two = jax.tree.map(lambda x: jnp.concatenate([x, x]), obs)
    a2 = affordance.predict(params, two, hand, jax.random.key(2), guidance.ARTICULATE.weights, CFG)
    assert a2.trajectories.shape == (2, 5, 8, 3)
    a1 = affordance.predict(params, obs, hand, jax.random.key(2), guidance.ARTICULATE.weights, CFG)
    np.testing.assert_allclose(a2.contact[0], a1.contact[0], atol=1e-5)
    # Float summation order differs between batch sizes and guidance amplifies it a little over the K steps.
    np.testing.assert_allclose(a2.trajectories[0], a1.trajectories[0], atol=1e-2)


@pytest.mark.slow
def test_ablations_change_what_they_should(setup):
    obs, params, hand = setup
    w = guidance.ARTICULATE.weights
    v5 = affordance.predict(params, obs, hand, jax.random.key(3), w, dataclasses.replace(CFG, ablation="V5"))
    full = affordance.predict(params, obs, hand, jax.random.key(3), w, CFG)
    # V5 ranks at random: same samples, other order.
    np.testing.assert_allclose(np.sort(v5.total_cost[0]), np.sort(full.total_cost[0]), rtol=1e-5)
    with pytest.raises(ValueError, match="ablation"):
        affordance.AffordanceConfig(ablation="V9")


def test_ablations_zero_the_weight_of_the_term_they_drop():
    w = guidance.ARTICULATE.weights
    zeroed = {"V1": "goal", "V2": "goal", "V3": "normal", "V4": "collide"}
    for ablation in affordance.ABLATIONS:
        a = affordance._ablated(w, ablation)
        for term in ("goal", "collide", "normal"):
            expected = 0.0 if zeroed.get(ablation) == term else float(getattr(w, term))
            assert float(getattr(a, term)) == expected, (ablation, term)


def test_config_for_instruction_uses_verb_preset():
    cfg, w = affordance.config_for_instruction("pick up the kettle", CFG)
    assert cfg.guidance_resolution == 128 and cfg.include_object_points and float(w.normal) == 10.0
    cfg, w = affordance.config_for_instruction("open the microwave", CFG)
    assert cfg.guidance_resolution == 32 and not cfg.include_object_points and float(w.normal) == 200.0
    # a release's (or caller's) factors scale the preset's weights
    scaled = dataclasses.replace(CFG, goal_weight_scale=4.0, normal_weight_scale=0.5)
    _, w = affordance.config_for_instruction("open the microwave", scaled)
    assert (float(w.goal), float(w.collide), float(w.normal)) == (400.0, 200.0, 100.0)
    with pytest.raises(ValueError, match="goal_weight_scale must be"):
        dataclasses.replace(CFG, goal_weight_scale=-1.0)
    kin = dataclasses.replace(CFG, ranking="kinematic")
    assert affordance.config_for_instruction("open the cabinet", kin)[0].ranking == "kinematic"
    assert affordance.config_for_instruction("pick up the can", kin)[0].ranking == "cost"
    cons = dataclasses.replace(CFG, ranking="consensus")
    assert affordance.config_for_instruction("pick up the can", cons)[0].ranking == "consensus"


def test_buffer_goal_points_replace_the_goal_candidates_of_j_goal(setup):
    """Test-time guidance from a buffer (§4.5): the reported J_goal is measured to the given points where
    ``use_goal_points`` is set, and the predicted goals' J_goal otherwise; wrong shapes are refused."""
    obs, params, hand = setup
    w = guidance.ARTICULATE.weights
    g = affordance.num_goal_candidates(CFG)
    target = np.asarray([0.3, -0.2, 0.6], np.float32)
    pts = np.broadcast_to(target, (1, g, 3)).copy()
    on = affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, goal_points=pts,
                            use_goal_points=np.asarray([True]))
    end = np.asarray(on.trajectories[0, :, -1])
    np.testing.assert_allclose(np.asarray(on.costs["goal"][0]), np.sum((end - target) ** 2, -1), rtol=1e-4)
    off = affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, goal_points=pts,
                             use_goal_points=np.asarray([False]))
    plain = affordance.predict(params, obs, hand, jax.random.key(4), w, CFG)
    np.testing.assert_allclose(np.asarray(off.trajectories), np.asarray(plain.trajectories), atol=1e-6)
    with pytest.raises(ValueError, match="goal_points must have shape"):
        affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, goal_points=pts[:, :3])


def test_path_points_pull_the_samples_toward_a_remembered_path_only_where_used(setup):
    """J_path (§4.5, buffer path replay): where ``use_path_points`` is set the costs report it and it changes
    the samples (whether it brings them nearer depends on the denoiser's response: tests/test_diffusion.py); a
    row that does not use it keeps the plain trajectories and costs; wrong shapes and a mask without paths are
    refused."""
    obs, params, hand = setup
    w = guidance.ARTICULATE.weights
    plain = affordance.predict(params, obs, hand, jax.random.key(4), w, CFG)
    start = np.asarray(plain.contact[0])
    ref = (start + np.linspace(0.0, 1.0, FINE.horizon)[:, None] * np.asarray([0.0, -0.15, -0.05]))[None]
    ref = ref.astype(np.float32)
    on = affordance.predict(params, obs, hand, jax.random.key(4), w.replace(path=jnp.float32(200.0)), CFG,
                            path_points=ref, use_path_points=np.asarray([True]))
    expected = np.sum((np.asarray(on.trajectories[0]) - ref[0]) ** 2, axis=(-2, -1))
    np.testing.assert_allclose(np.asarray(on.costs["path"][0]), expected, rtol=1e-4)
    assert float(np.max(np.abs(np.asarray(on.trajectories) - np.asarray(plain.trajectories)))) > 1e-4
    assert "path" not in plain.costs
    off = affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, path_points=ref,
                             use_path_points=np.asarray([False]))
    np.testing.assert_allclose(np.asarray(off.trajectories), np.asarray(plain.trajectories), atol=1e-6)
    np.testing.assert_allclose(np.asarray(off.total_cost), np.asarray(plain.total_cost), rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="path_points must have shape"):
        affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, path_points=ref[:, 1:])
    with pytest.raises(ValueError, match="use_path_points needs path_points"):
        affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, use_path_points=np.asarray([True]))


def test_contact_condition_replaces_the_contact_only_where_it_is_used(setup):
    """A buffer contact and approach (§4.5) become the start point of every sample in their row and its grasp
    normal; a row that does not use them keeps the model's contact, normal and trajectories; a use mask or normal
    without a point, or a mask of the wrong shape, is refused."""
    obs, params, hand = setup
    w = guidance.ARTICULATE.weights
    point = np.asarray([[0.02, 0.06, 0.93]], np.float32)
    normal = np.asarray([[0.6, 0.0, -0.8]], np.float32)
    on = affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, contact_condition=point,
                            use_contact_condition=np.asarray([True]), normal_condition=normal)
    np.testing.assert_allclose(np.asarray(on.contact), point, atol=1e-6)
    np.testing.assert_allclose(np.asarray(on.normal), normal, atol=1e-6)
    np.testing.assert_allclose(np.asarray(on.trajectories[0, :, 0]), np.broadcast_to(point, (5, 3)), atol=1e-5)
    off = affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, contact_condition=point,
                             use_contact_condition=np.asarray([False]), normal_condition=normal)
    plain = affordance.predict(params, obs, hand, jax.random.key(4), w, CFG)
    np.testing.assert_allclose(np.asarray(off.contact), np.asarray(plain.contact), atol=1e-6)
    np.testing.assert_allclose(np.asarray(off.normal), np.asarray(plain.normal), atol=1e-6)
    np.testing.assert_allclose(np.asarray(off.trajectories), np.asarray(plain.trajectories), atol=1e-6)
    with pytest.raises(ValueError, match="need contact_condition"):
        affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, normal_condition=normal)
    with pytest.raises(ValueError, match="need contact_condition"):
        affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, use_contact_condition=np.asarray([True]))
    with pytest.raises(ValueError, match="use_contact_condition must have shape"):
        affordance.predict(params, obs, hand, jax.random.key(4), w, CFG, contact_condition=point,
                           use_contact_condition=np.asarray([True, False]))


def test_weight_scale_factors_share_the_default_compiled_program(setup):
    obs, params, hand = setup
    weights = guidance.ARTICULATE.weights
    a = affordance.predict(params, obs, hand, jax.random.key(1), weights, CFG)
    compiled = affordance._predict._cache_size()
    scaled = dataclasses.replace(CFG, normal_weight_scale=0.5, goal_weight_scale=4.0)
    b = affordance.predict(params, obs, hand, jax.random.key(1), weights, scaled)
    assert affordance._predict._cache_size() == compiled  # no second compile
    np.testing.assert_array_equal(a.trajectories, b.trajectories)  # same weights given: the same program's result
    # the factors act through config_for_instruction's (traced) weights, not through the compiled config
    _, w_half = affordance.config_for_instruction("open the cabinet", scaled)
    assert float(w_half.normal) == 0.5 * float(weights.normal) and float(w_half.goal) == 4.0 * float(weights.goal)
