"""experiments/coarse_accuracy.py: the coarse stage's errors against the true grasp and end points."""

import os
import sys
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))


def _pred(best_contact, contact_points, best_goal):
    return SimpleNamespace(contact=SimpleNamespace(best=np.asarray([best_contact]),
                                                   points=np.asarray([contact_points])),
                           goal=SimpleNamespace(best=np.asarray([best_goal])))


def test_view_errors_in_cm_and_the_displacement_is_blind_to_a_shared_offset():
    import coarse_accuracy

    c_true, g_true = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 1.0])
    off = np.array([0.0, 0.1, 0.0])  # both predictions 10 cm off the same way
    e = coarse_accuracy.view_errors(_pred(c_true + off, [c_true + off, c_true + [0.02, 0, 0]], g_true + off),
                                    c_true, g_true)
    assert abs(e["contact_cm"] - 10.0) < 1e-9 and abs(e["goal_cm"] - 10.0) < 1e-9
    assert abs(e["contact_min_cm"] - 2.0) < 1e-9
    assert e["displacement_cm"] < 1e-9
    assert abs(e["contact_lateral_cm"] - 10.0) < 1e-9 and abs(e["contact_depth_cm"]) < 1e-9  # same depth
    behind = coarse_accuracy.view_errors(_pred(c_true * 1.05, [c_true], g_true), c_true, g_true)  # same pixel
    assert behind["contact_lateral_cm"] < 1e-9 and abs(behind["contact_depth_cm"] - 5.0) < 1e-9
    s = coarse_accuracy.summarise([e, {**e, "contact_cm": 4.0}])
    assert s["n"] == 2 and s["contact_within_5cm"] == 1 and abs(s["median_contact_cm"] - 7.0) < 1e-9
