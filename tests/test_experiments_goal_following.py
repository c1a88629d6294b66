"""experiments/goal_following.py: the samples' chords measured against their goal and the true displacement."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

H = 81


def _samples(directions, lengths, start=(0.1, -0.2, 1.3)):
    s = np.linspace(0.0, 1.0, H)[None, :, None]
    d = np.asarray(directions, float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    return np.asarray(start, float) + s * (np.asarray(lengths, float)[:, None, None] * d[:, None, :])


def test_samples_that_follow_a_true_goal_score_one():
    from goal_following import chord_summary

    chord = np.array([0.4, 0.0, 0.0])
    c = np.array([0.1, -0.2, 1.3])
    traj = _samples([[1, 0, 0]] * 3, [0.4, 0.4, 0.4])
    s = chord_summary(traj, c, c + chord, normal=np.array([0.0, 0.0, -1.0]), true_chord=chord)
    assert s["goal_dir_cos"] == pytest.approx(1.0) and s["goal_len_ratio"] == pytest.approx(1.0)
    assert s["samples_true_cos"] == pytest.approx(1.0) and s["samples_len_ratio"] == pytest.approx(1.0)
    assert s["samples_goal_cos"] == pytest.approx(1.0) and s["samples_goal_len_ratio"] == pytest.approx(1.0)
    assert s["samples_normal_cos"] == pytest.approx(0.0, abs=1e-9) and s["goal_normal_cos"] == pytest.approx(0.0)


def test_a_slide_taken_for_a_pull_is_measured():
    """The goal 10 cm out along the normal, the samples 30 cm along it, the true slide sideways (T02's view 0)."""
    from goal_following import chord_summary

    n = np.array([0.0, 0.0, -1.0])  # facing the camera
    c = np.array([0.0, 0.0, 1.2])
    traj = _samples([[0, 0, -1], [0, 0, -1], [1, 0, -1]], [0.3, 0.3, 0.3], start=c)
    s = chord_summary(traj, c, c + 0.1 * n, n, true_chord=np.array([0.4, 0.0, 0.0]))
    assert s["goal_dir_cos"] == pytest.approx(0.0) and s["goal_len_ratio"] == pytest.approx(0.25)
    assert s["goal_normal_cos"] == pytest.approx(1.0)
    assert s["samples_true_cos"] == pytest.approx(0.0, abs=1e-9)  # the median of 0, 0, 0.71
    assert s["samples_len_ratio"] == pytest.approx(0.75)
    assert s["samples_goal_len_ratio"] == pytest.approx(3.0)  # three times the goal's distance
    assert s["best_true_cos"] == pytest.approx(0.0, abs=1e-9) and s["best_len_ratio"] == pytest.approx(0.75)


def test_bad_shapes_and_a_zero_true_chord_are_refused():
    from goal_following import chord_summary

    c = np.zeros(3)
    with pytest.raises(ValueError, match="trajectories must be"):
        chord_summary(np.zeros((4, 3)), c, c + 1, c + 1, np.ones(3))
    with pytest.raises(ValueError, match="true_chord"):
        chord_summary(_samples([[1, 0, 0]], [0.2]), c, c + 1, np.array([0, 0, 1.0]), np.zeros(3))
