"""experiments/sample_paths.py: a sample's displacement measured against the true path, and a view's summary."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

H = 81


def _line(direction, length=0.4, start=(0.1, -0.2, 1.3)):
    s = np.linspace(0.0, 1.0, H)[:, None]
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    return np.asarray(start, float) + s * length * d


def test_a_sample_on_the_true_path_has_no_error():
    from sample_paths import sample_geometry

    true = _line([0.0, 0.0, -1.0])
    g = sample_geometry(true + [0.3, 0.0, 0.0], true, normal=np.array([0.0, 0.0, -2.0]))  # same displacement
    assert g["direction_cos"] == pytest.approx(1.0)
    assert g["length_ratio"] == pytest.approx(1.0)
    assert g["path_deviation_cm"] == pytest.approx(0.0, abs=1e-6)
    assert g["backtrack_cm"] == 0.0
    assert g["normal_cos"] == pytest.approx(1.0) and g["true_normal_cos"] == pytest.approx(1.0)
    assert g["along_cm"][-1] == pytest.approx(40.0) and g["true_along_cm"] == g["along_cm"]
    assert max(g["lateral_cm"]) == pytest.approx(0.0, abs=1e-6)
    assert len(g["along_cm"]) == 9  # every eighth of the horizon


def test_a_sideways_sample_with_a_hook_is_measured():
    from sample_paths import sample_geometry

    true = _line([1.0, 0.0, 0.0])
    side = _line([0.0, 1.0, 0.0], length=0.3)
    g = sample_geometry(side, true, normal=np.array([0.0, 1.0, 0.0]))
    assert g["direction_cos"] == pytest.approx(0.0, abs=1e-9)
    assert g["normal_cos"] == pytest.approx(1.0) and g["true_normal_cos"] == pytest.approx(0.0, abs=1e-9)
    assert g["length_ratio"] == pytest.approx(0.75)
    assert g["path_deviation_cm"] == pytest.approx(30.0)
    # first 5 cm against the true chord, then along it
    hook = true.copy()
    hook[1:11] = true[0] + np.linspace(0.0, -0.05, 11)[1:, None] * [1.0, 0.0, 0.0]
    assert sample_geometry(hook, true, normal=np.array([1.0, 0.0, 0.0]))["backtrack_cm"] == pytest.approx(5.0)


def test_view_summary_counts_successes_and_their_rank():
    from sample_paths import view_summary

    rows = [{"success": s, "direction_cos": c, "total_cost": k, "path_deviation_cm": d}
            for s, c, k, d in [(False, 0.9, 1.0, 10.0), (True, 0.95, 2.0, 3.0), (False, 0.2, 3.0, 20.0)]]
    out = view_summary(rows)
    assert out["successes"] == 1 and out["first_success_rank"] == 1 and not out["best_ranked_success"]
    assert out["right_direction"] == 2
    assert out["median_path_deviation_cm_success"] == 3.0 and out["median_path_deviation_cm_failure"] == 15.0
    none = view_summary([dict(r, success=False) for r in rows])
    assert none["successes"] == 0 and none["first_success_rank"] is None
    assert "median_total_cost_success" not in none


def test_view_summary_splits_each_guidance_term_by_outcome():
    from sample_paths import view_summary

    rows = [{"success": s, "direction_cos": 0.9, "total_cost": 1.0, "path_deviation_cm": 1.0,
             "costs": {"goal": g, "collide": c}}
            for s, g, c in [(True, 0.1, 0.5), (False, 0.2, 0.1), (False, 0.4, 0.3)]]
    out = view_summary(rows)
    assert out["median_cost_collide_success"] == 0.5 and out["median_cost_collide_failure"] == pytest.approx(0.2)
    assert out["median_cost_goal_success"] == 0.1 and out["median_cost_goal_failure"] == pytest.approx(0.3)


def test_other_rankings_picks_and_the_recorded_displacement():
    from sample_paths import OTHER_RANKINGS, RANKING_POOLS, displacement_mm, ranking_picks, view_summary

    true = _line([1.0, 0.0, 0.0])
    bent = true + np.linspace(0.0, 1.0, H)[:, None] ** 2 * [0.0, 0.15, 0.0]  # a hooked path, the cheapest
    traj = np.stack([bent, true, true + [0.0, 0.0, 0.005], true + [0.0, 0.0, -0.005]])
    picks = ranking_picks(np.array([0.0, 1.0, 2.0, 3.0]), traj)
    assert set(picks) == {f"{m}_pool{k}" for m in OTHER_RANKINGS for k in RANKING_POOLS}
    assert picks["kinematic_pool0"] != 0 and picks["consensus_pool0"] != 0  # neither executes the hook
    rows = [{"success": s, "direction_cos": 1.0, "total_cost": float(i), "path_deviation_cm": 0.0}
            for i, s in enumerate([False, True, True, True])]
    out = view_summary(rows, picks)
    assert not out["best_ranked_success"] and out["kinematic_pool0_success"] and out["consensus_pool0_success"]
    d = displacement_mm(true)
    assert d[0] == [0, 0, 0] and d[-1] == [400, 0, 0] and len(d) == 21  # every 4th of 81, and the last


def test_release_config_with_replaces_only_what_is_given():
    import argparse

    from sample_paths import add_weight_scale_args, release_config_with

    from envs.learned import load_model

    ap = argparse.ArgumentParser()
    ap.add_argument("--checkpoint", default=None)
    add_weight_scale_args(ap)
    assert release_config_with(ap.parse_args([])) is None  # the release as it is
    cfg = release_config_with(ap.parse_args(["--goal-weight-scale", "4"]), {"collision_margin_m": 0.02})
    base, _, _ = load_model(None)
    assert cfg.goal_weight_scale == 4.0 and cfg.normal_weight_scale == base.normal_weight_scale
    assert cfg.sampler.cost_options.collision_margin_m == 0.02
    assert cfg.sampler.cost_options.normal_sign == base.sampler.cost_options.normal_sign
    assert cfg.sampler.smooth_sigma == base.sampler.smooth_sigma
