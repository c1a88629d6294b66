"""experiments/coarse_accuracy.py: the coarse stage's errors against the true grasp and end points."""

import os
import sys
from types import SimpleNamespace

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))


K = np.array([[100.0, 0.0, 50.0], [0.0, 100.0, 40.0], [0.0, 0.0, 1.0]])
BBOX = np.array([30.0, 20.0, 70.0, 60.0])  # u0 v0 u1 v1: 40 px wide, centred on the principal point


def _pred(best_contact, contact_points, best_goal):
    p = K @ np.asarray(best_contact, np.float64)
    return SimpleNamespace(contact=SimpleNamespace(best=np.asarray([best_contact]),
                                                   points=np.asarray([contact_points]),
                                                   best_uv=np.asarray([p[:2] / p[2]])),
                           goal=SimpleNamespace(best=np.asarray([best_goal])))


def test_view_errors_in_cm_and_the_displacement_is_blind_to_a_shared_offset():
    import coarse_accuracy

    c_true, g_true = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 1.0])
    off = np.array([0.0, 0.1, 0.0])  # both predictions 10 cm off the same way
    e = coarse_accuracy.view_errors(_pred(c_true + off, [c_true + off, c_true + [0.02, 0, 0]], g_true + off),
                                    c_true, g_true, K, BBOX)
    assert abs(e["contact_cm"] - 10.0) < 1e-9 and abs(e["goal_cm"] - 10.0) < 1e-9
    assert abs(e["contact_min_cm"] - 2.0) < 1e-9
    assert e["displacement_cm"] < 1e-9
    assert abs(e["contact_lateral_cm"] - 10.0) < 1e-9 and abs(e["contact_depth_cm"]) < 1e-9  # same depth
    behind = coarse_accuracy.view_errors(_pred(c_true * 1.05, [c_true], g_true), c_true, g_true, K, BBOX)
    assert behind["contact_lateral_cm"] < 1e-9 and abs(behind["contact_depth_cm"] - 5.0) < 1e-9
    s = coarse_accuracy.summarise([e, {**e, "contact_cm": 4.0}])
    assert s["n"] == 2 and s["contact_within_5cm"] == 1 and abs(s["median_contact_cm"] - 7.0) < 1e-9


def test_view_errors_place_the_contact_and_the_grasp_in_the_object_box():
    import coarse_accuracy

    c_true, g_true = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 1.0])  # pixel u = 50: the box's middle
    right = np.array([0.15, 0.0, 1.0])  # pixel u = 65: 35/40 of the way across
    e = coarse_accuracy.view_errors(_pred(right, [right], g_true), c_true, g_true, K, BBOX)
    assert abs(e["true_box_u"] - 0.5) < 1e-9 and abs(e["contact_box_u"] - 0.875) < 1e-9
    assert abs(e["box_u_error"] - 0.375) < 1e-9


def test_view_errors_read_the_contact_pixels_own_depth_and_the_nearest_in_its_window():
    import coarse_accuracy

    c_true, g_true = np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 1.0])
    depth = np.full((80, 100), 1.05)  # a panel 5 cm behind the true point ...
    depth[40, 52] = 1.0  # ... and the handle's front two pixels right of the contact pixel (50, 40)
    e = coarse_accuracy.view_errors(_pred(c_true, [c_true], g_true), c_true, g_true, K, BBOX, depth, window=5)
    assert abs(e["contact_pixel_depth_cm"] - 5.0) < 1e-9 and abs(e["contact_window_front_cm"]) < 1e-9
    narrow = coarse_accuracy.view_errors(_pred(c_true, [c_true], g_true), c_true, g_true, K, BBOX, depth, window=3)
    assert abs(narrow["contact_window_front_cm"] - 5.0) < 1e-9  # the handle is outside a 3 x 3 window


def test_view_options_out_of_range_are_refused_by_name():
    import argparse

    import coarse_accuracy as ca
    import pytest

    ap = argparse.ArgumentParser()
    ca.add_view_arguments(ap, draws=2, draws_help="")
    ca.check_view_arguments(ap.parse_args([]))  # the defaults are fine
    for argv, word in ((["--draws", "0"], "--draws"), (["--views-per-instance", "0"], "--views-per-instance"),
                       (["--protocol", "extended", "--instances", "11", "--views-per-instance", "10"],
                        "--instances x --views-per-instance")):
        with pytest.raises(ValueError, match=word):
            ca.check_view_arguments(ap.parse_args(argv))
    assert ap.parse_args(["--protocol", "extended", "--instances", "10", "--views-per-instance", "10"]).instances == 10
