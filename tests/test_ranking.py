import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax import ranking


def _paths(offsets_m):
    """Straight 10-waypoint paths along x from a shared start, each bent sideways by its offset (metres)."""
    h = np.linspace(0.0, 1.0, 10)[:, None]
    base = np.concatenate([0.3 * h, 0 * h, 0 * h], axis=1)
    return jnp.asarray(np.stack([base + np.array([0.0, o, 0.0]) * h for o in offsets_m]), jnp.float32)


def test_pairwise_distance_is_rms_of_displacements_and_ignores_the_start():
    t = _paths([0.0, 0.1])
    shifted = t.at[1].add(jnp.array([5.0, -2.0, 1.0]))  # a different start point, same displacement
    d = ranking.pairwise_path_distance(shifted)
    h = np.linspace(0.0, 1.0, 10)
    np.testing.assert_allclose(d[0, 1], 0.1 * np.sqrt(np.mean(h ** 2)), rtol=1e-4)
    np.testing.assert_allclose(np.diag(d), 0.0, atol=1e-6)


def test_cost_ranking_is_argsort_of_cost():
    t = _paths([0.0, 0.01, 0.02, 0.5])
    cost = jnp.array([3.0, 1.0, 2.0, 0.5])
    np.testing.assert_array_equal(ranking.rank_order(cost, t, "cost"), [3, 1, 2, 0])


def test_consensus_puts_the_medoid_first_and_the_outlier_last():
    t = _paths([0.0, 0.01, 0.02, 0.5])  # sample 3 is the outlier and the cheapest
    cost = jnp.array([3.0, 1.0, 2.0, 0.5])
    order = np.asarray(ranking.rank_order(cost, t, "consensus"))
    assert order[0] == 1 and order[-1] == 3


def test_consensus_pool_ranks_only_the_cheapest_then_the_rest_by_cost():
    t = _paths([0.0, 0.01, 0.02, 0.5, 0.011])
    cost = jnp.array([4.0, 5.0, 2.0, 0.5, 1.0])
    # pool of 3: samples 3, 4, 2 compete; 4 (0.011) and 2 (0.02) are close, 3 is far -> 4 or 2 first, 3 third
    order = np.asarray(ranking.rank_order(cost, t, "consensus", pool=3))
    assert set(order[:3]) == {2, 3, 4} and order[2] == 3
    np.testing.assert_array_equal(order[3:], [0, 1])  # the rest in cost order


def test_bad_ranking_settings_raise():
    t = _paths([0.0, 0.1])
    with pytest.raises(ValueError, match="ranking must be one of"):
        ranking.rank_order(jnp.zeros(2), t, "median")
    with pytest.raises(ValueError, match="ranking_pool"):
        ranking.check_ranking("consensus", -1)


def test_kinematic_residual_is_zero_on_lines_and_arcs_and_measures_a_bend():
    h = np.linspace(0.0, 1.0, 20)
    line = np.stack([0.3 * h, 0.1 * h, -0.2 * h], axis=1)
    ang = 1.2 * h
    arc = np.stack([0.5 * np.cos(ang), 0.5 * np.sin(ang), 0 * h], axis=1) @ np.linalg.qr(
        np.random.default_rng(0).normal(size=(3, 3)))[0]
    assert float(ranking.kinematic_residual(jnp.asarray(line, jnp.float32))) < 1e-4
    assert float(ranking.kinematic_residual(jnp.asarray(arc, jnp.float32))) < 1e-4
    # a path that goes 20 cm along x and then 20 cm along y is neither: its residual is centimetres
    zig = np.concatenate([np.stack([0.2 * h, 0 * h, 0 * h], 1), np.stack([0.2 + 0 * h, 0.2 * h, 0.1 * h ** 2], 1)])
    assert 0.005 < float(ranking.kinematic_residual(jnp.asarray(zig, jnp.float32))) < 0.1


def test_kinematic_ranking_prefers_the_arc_over_a_wobbly_path():
    h = np.linspace(0.0, 1.0, 20)
    ang = 1.0 * h
    arc = np.stack([0.4 * np.cos(ang) - 0.4, 0.4 * np.sin(ang), 0 * h], axis=1)
    wobbly = arc + np.stack([0 * h, 0 * h, 0.03 * np.sin(6 * np.pi * h)], axis=1)
    t = jnp.asarray(np.stack([wobbly, arc]), jnp.float32)
    np.testing.assert_array_equal(ranking.rank_order(jnp.array([0.0, 1.0]), t, "kinematic"), [1, 0])
    np.testing.assert_array_equal(ranking.rank_order(jnp.array([0.0, 1.0]), t, "kinematic", pool=1), [0, 1])
