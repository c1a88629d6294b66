"""experiments/failure_split.py: a policy's rollouts re-run with the true contact or the true trajectory."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))


def test_swap_keeps_each_sides_part_and_starts_the_displacement_at_the_contact():
    import failure_split

    from envs.executor import Affordance

    rng = np.random.default_rng(0)
    m = Affordance(rng.normal(size=(1, 3)), rng.normal(size=(1, 3)), rng.normal(size=(1, 5, 3)))
    g = Affordance(rng.normal(size=(1, 3)), rng.normal(size=(1, 3)), rng.normal(size=(1, 5, 3)))
    a = failure_split.swap(m, g, "gt_contact")
    np.testing.assert_allclose(a.contact, g.contact, atol=1e-6)
    np.testing.assert_allclose(a.trajectory[0, 0], g.contact[0], atol=1e-6)
    np.testing.assert_allclose(np.diff(a.trajectory, axis=1), np.diff(m.trajectory, axis=1), atol=1e-5)
    b = failure_split.swap(m, g, "gt_trajectory")
    np.testing.assert_allclose(b.approach, m.approach, atol=1e-6)
    np.testing.assert_allclose(np.diff(b.trajectory, axis=1), np.diff(g.trajectory, axis=1), atol=1e-5)
    c = failure_split.swap(m, g, "true_depth_contact")  # the model's pixel at the true depth
    np.testing.assert_allclose(c.contact[0, 2], g.contact[0, 2], atol=1e-6)
    np.testing.assert_allclose(np.cross(c.contact[0], m.contact[0]), 0.0, atol=1e-5)  # on the same camera ray
    np.testing.assert_allclose(np.diff(c.trajectory, axis=1), np.diff(m.trajectory, axis=1), atol=1e-5)
    with pytest.raises(ValueError, match="variant"):
        failure_split.swap(m, g, "both")


def test_path_deviation_ignores_the_pace_along_the_path():
    import failure_split

    s = np.linspace(0.0, 1.0, 20)[:, None]
    line = s * np.array([[0.3, 0.0, 0.0]])
    assert failure_split.path_deviation(line, line) < 1e-12
    assert failure_split.path_deviation((s ** 3) * np.array([[0.3, 0.0, 0.0]]), line) < 1e-12  # another pace
    bent = line + np.array([[0.0, 0.05, 0.0]]) * np.sin(np.pi * s)
    assert abs(failure_split.path_deviation(bent, line) - 0.05) < 1e-3


def test_a_still_policy_fails_by_its_trajectory_not_its_contact():
    import failure_split

    res = failure_split.main(["--policy", "still", "--tasks", "T06", "--views", "0", "--backend", "cpu",
                              "--no-render"])
    o = res["overall"]
    assert o["n"] == 1
    assert o["model_success"] == 0 and o["gt_contact_success"] == 0  # no motion: the drawer stays shut
    assert o["gt_trajectory_success"] == 1 and o["oracle_success"] == 1
    assert o["median_contact_cm"] < 1e-3 and o["median_path_length_ratio"] < 1e-6
    assert o["median_displacement_end_cm"] > 10.0  # the drawer's pull, all missed
