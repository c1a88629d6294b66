"""experiments/robot_learning.py: the summary pairs each guided run with its never-guided control, seed by seed."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))


def _curves(rate):
    rate = np.asarray(rate, float)
    return {"success_rate": rate, "coincidental": np.cumsum(rate, axis=1), "zero_shot": rate.mean(1),
            "mode": "goal"}


def test_late_gain_is_measured_against_the_paired_control():
    import robot_learning

    guided = _curves([[0.2, 0.2, 0.6, 0.8], [0.0, 0.2, 0.4, 0.4]])  # 2 seeds x 4 episodes
    control = _curves([[0.2, 0.2, 0.2, 0.2], [0.0, 0.2, 0.2, 0.0]])
    s = robot_learning.summarise(guided, 4, control)
    assert s["late_gain_over_zero_shot_per_seed"] == pytest.approx([0.5, 0.3])  # episodes 3-4 only
    assert s["late_gain_over_zero_shot_mean"] == pytest.approx(0.4)
    assert s["zero_shot_success_rate_mean"] == pytest.approx([0.1, 0.2, 0.2, 0.1])
    assert s["final_coincidental_gain_over_zero_shot_mean"] == pytest.approx((1.8 - 0.8 + 1.0 - 0.4) / 2)
    bare = robot_learning.summarise(guided, 4)
    assert "late_gain_over_zero_shot_mean" not in bare and bare["late_success_rate_mean"] == pytest.approx(0.55)
