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


def test_runs_over_disjoint_seeds_are_joined_and_summarised(tmp_path):
    import robot_learning

    flags = ["--policies", "vrb", "--modes", "goal", "--tasks", "T06", "--episodes", "2", "--backend", "cpu",
             "--no-control"]
    for s in ("3", "4"):
        robot_learning.main(flags + ["--seeds", s, "--out-dir", str(tmp_path / s)])
    both = robot_learning.main(flags + ["--seeds", "3,4", "--out-dir", str(tmp_path / "both")])
    joined = robot_learning.main(flags + ["--merge-from", str(tmp_path / "3"), str(tmp_path / "4"),
                                          "--out-dir", str(tmp_path / "joined")])
    assert joined["seeds"] == [3, 4]
    for key in ("success_rate_per_seed", "coincidental_per_seed", "unguided_draw_success_per_seed"):
        assert joined["results"]["goal"]["vrb"][key] == both["results"]["goal"]["vrb"][key]
    with pytest.raises(ValueError, match="different run"):  # flags unlike the joined runs' are refused
        robot_learning.main(flags + ["--replace-prob", "0.5", "--merge-from", str(tmp_path / "3"),
                                     str(tmp_path / "4"), "--out-dir", str(tmp_path / "other")])
