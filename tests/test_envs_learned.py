"""envs.learned: the batched, per-row-keyed prediction the robot-learning loop uses gives each row exactly what it
would get alone."""

import dataclasses

import jax
import numpy as np
import pytest

from envs import learned
from envs.cameras import observe
from envs.instance import build_task
from vidbot_jax import affordance
from vidbot_jax.infer import reduced_config


@pytest.fixture(autouse=True)
def _no_persistent_cache(monkeypatch):
    monkeypatch.setenv("VIDBOT_JAX_CACHE", "off")


def test_predict_rows_draws_each_row_as_it_would_alone(tmp_path):
    from test_infer import make_tiny_release

    rel = str(make_tiny_release(tmp_path / "release"))
    cfg = learned.load_model(rel)[0]
    base = dataclasses.replace(reduced_config(cfg, num_samples=2, collision="field", hand_points=32), num_steps=3)
    obs = [observe(build_task("T06", s, "franka"), 0) for s in (0, 1)]
    keys = jax.numpy.stack([jax.random.PRNGKey(7), jax.random.PRNGKey(8)])
    g = affordance.num_goal_candidates(base)
    pts = (np.random.default_rng(0).normal(size=(2, g, 3)) * 0.05 + [0.0, 0.0, 1.0]).astype(np.float32)
    use = np.array([True, False])
    rows = learned.predict_rows(obs, keys, checkpoint=rel, base_config=base, goal_points=pts, use_goal_points=use)
    assert rows.trajectories.shape[0] == 2
    for j in range(2):
        alone = learned.predict_observations([obs[j]], keys[j], checkpoint=rel, base_config=base,
                                             goal_points=pts[j:j + 1], use_goal_points=use[j:j + 1])
        np.testing.assert_allclose(np.asarray(rows.trajectories[j]), np.asarray(alone.trajectories[0]), atol=2e-4)
        np.testing.assert_allclose(np.asarray(rows.contact[j]), np.asarray(alone.contact[0]), atol=2e-4)
    # a buffer contact and normal in row 0 only: row 0 starts there, row 1 is as before
    c = np.asarray([[0.01, 0.02, 0.9], [0.0, 0.0, 0.0]], np.float32)
    n = np.asarray([[0.0, 0.6, -0.8], [0.0, 0.0, -1.0]], np.float32)
    guided = learned.predict_rows(obs, keys, checkpoint=rel, base_config=base, goal_points=pts, use_goal_points=use,
                                  contact_points=c, use_contact_points=np.array([True, False]), contact_normals=n)
    np.testing.assert_allclose(np.asarray(guided.trajectories[0, :, 0]), np.broadcast_to(c[0], (2, 3)), atol=1e-5)
    np.testing.assert_allclose(np.asarray(guided.normal[0]), n[0], atol=1e-5)
    np.testing.assert_allclose(np.asarray(guided.trajectories[1]), np.asarray(rows.trajectories[1]), atol=2e-4)
    with pytest.raises(ValueError, match="contact_points must have shape"):
        learned.predict_rows(obs, keys, checkpoint=rel, base_config=base, contact_points=c[:1])
    with pytest.raises(ValueError, match="contact_normals needs contact_points"):
        learned.predict_rows(obs, keys, checkpoint=rel, base_config=base, contact_normals=n)
    with pytest.raises(ValueError, match="contact_points contains NaN"):
        learned.predict_rows(obs, keys, checkpoint=rel, base_config=base, contact_points=c * np.nan)
    with pytest.raises(ValueError, match="one key per observation"):
        learned.predict_rows(obs, keys[:1], checkpoint=rel, base_config=base)
    with pytest.raises(ValueError, match="NaN"):
        learned.predict_rows(obs, keys, checkpoint=rel, base_config=base, goal_points=pts * np.nan)


def test_true_goal_point_is_the_oracle_end_and_replaces_the_goal_candidates(tmp_path):
    from test_infer import make_tiny_release

    from envs.policies import oracle_affordance, oracle_world

    inst = build_task("T06", 0, "franka")
    ob = observe(inst, 0)
    g = learned.true_goal_point(inst, ob.cam_from_world)
    T = np.asarray(ob.cam_from_world)
    c_w, _, tau_w = oracle_world(inst)
    np.testing.assert_allclose(T[:3, :3].T @ (g - T[:3, 3]), tau_w[-1], atol=1e-5)
    # the drawer's grasp point travels by the task's goal opening (0.35 m pull, DESIGN §7) or more
    assert np.linalg.norm(tau_w[-1] - c_w) >= 0.35 - 1e-6

    rel = str(make_tiny_release(tmp_path / "release"))
    cfg = learned.load_model(rel)[0]
    base = dataclasses.replace(reduced_config(cfg, num_samples=2, collision="field", hand_points=32), num_steps=3)
    key = jax.random.PRNGKey(3)
    one = learned.predict_observation(ob, key, checkpoint=rel, base_config=base, goal_point=g)
    pts = np.broadcast_to(g, (1, affordance.num_goal_candidates(base), 3))
    ref = learned.predict_observations([ob], key, checkpoint=rel, base_config=base, goal_points=pts)
    np.testing.assert_allclose(np.asarray(one.goal[0]), g, atol=1e-6)  # the condition is the true end point
    assert np.abs(np.asarray(one.goal) - np.asarray(ref.goal)).max() > 1e-3  # not the predicted goal
    # the trajectory cube and the condition moved with the goal, so the samples differ from J_goal-only ones
    assert np.abs(np.asarray(one.trajectories) - np.asarray(ref.trajectories)).max() > 1e-4
    with pytest.raises(ValueError, match="goal_condition must have shape"):
        affordance.predict(*_predict_args(rel, base, ob), goal_condition=np.zeros((2, 3), np.float32))

    # the true contact too: every trajectory starts there (start-point inpainting) and it is the reported contact
    c = np.asarray(oracle_affordance(inst, ob.cam_from_world).contact[0])
    both = learned.predict_observation(ob, key, checkpoint=rel, base_config=base, goal_point=g, contact_point=c)
    np.testing.assert_allclose(np.asarray(both.contact[0]), c, atol=1e-6)
    np.testing.assert_allclose(np.asarray(both.trajectories[0, :, 0]), np.broadcast_to(c, (2, 3)), atol=1e-4)
    with pytest.raises(ValueError, match="contact_condition contains NaN"):
        affordance.predict(*_predict_args(rel, base, ob), contact_condition=np.full((1, 3), np.nan, np.float32))


def _predict_args(rel, cfg, ob):
    cfg_, params, weights = learned._model_for(ob.instruction, rel, cfg, "full")
    obs = learned.model_observation(ob, cfg_.goal)
    return params, obs, learned.hand_points("franka", cfg_.hand_points), jax.random.PRNGKey(0), weights, cfg_


def test_conv_impl_env_overrides_the_release_fine_config_and_rejects_unknown_names(tmp_path, monkeypatch):
    from test_infer import make_tiny_release

    rel = str(make_tiny_release(tmp_path / "release"))
    monkeypatch.delenv(learned.CONV_IMPL_ENV, raising=False)
    assert learned.load_model(rel)[0].fine.conv_impl == "xla"
    monkeypatch.setenv(learned.CONV_IMPL_ENV, "matmul")
    cfg, params, _ = learned.load_model(rel)
    assert cfg.fine.conv_impl == "matmul" and cfg.goal == learned.load_model(rel)[0].goal
    monkeypatch.setenv(learned.CONV_IMPL_ENV, "cudnn")
    with pytest.raises(ValueError, match="VIDBOT_CONV_IMPL.*conv_impl must be one of"):
        learned.load_model(rel)
