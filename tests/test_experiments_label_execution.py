"""experiments/label_execution.py: the true grasp path a label is scored against, and the quality split."""

import os
import sys

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))


class _Hinge:
    """A grasp point at radius ``r`` from a vertical hinge through the origin; DoF in radians."""

    r = 0.4

    def handle_world(self, dof):
        return np.array([self.r * np.cos(dof), self.r * np.sin(dof), 0.7]), np.array([np.cos(dof), np.sin(dof), 0.0])


def test_true_grasp_path_follows_the_arc_in_the_camera_frame():
    import label_execution

    cam = np.eye(4)
    cam[:3, 3] = [0.1, -0.2, 1.5]
    dofs = np.array([0.0, 0.3, 0.7, 1.2])  # uneven per-frame steps, as a demo's are
    path = label_execution.true_grasp_path(_Hinge(), dofs, cam, per_frame=8)
    assert path.shape == (3 * 8 + 1, 3)
    world = path - cam[:3, 3]
    np.testing.assert_allclose(np.linalg.norm(world[:, :2], axis=1), _Hinge.r, atol=1e-9)  # on the arc
    np.testing.assert_allclose(world[0], _Hinge().handle_world(0.0)[0], atol=1e-12)
    np.testing.assert_allclose(world[-1], _Hinge().handle_world(1.2)[0], atol=1e-12)
    # the polyline's chords stay within 1 mm of the arc: dense enough to score a label's cm-scale error
    step = np.diff(np.arctan2(world[:, 1], world[:, 0]))
    assert np.all(step > 0) and _Hinge.r * (1 - np.cos(step.max() / 2)) < 1e-3


def test_rank_correlation_and_the_quality_halves():
    import label_execution

    x = np.arange(6.0)
    assert abs(label_execution.rank_correlation(x, x ** 3) - 1.0) < 1e-12
    assert abs(label_execution.rank_correlation(x, -x) + 1.0) < 1e-12
    assert np.isnan(label_execution.rank_correlation(x[:2], x[:2]))
    assert np.isnan(label_execution.rank_correlation(x, np.ones(6)))
    # four clips: the two with the lower loss have the smaller label errors and both succeed
    rows = [(1.0, 2.0, True), (2.0, 3.0, True), (3.0, 9.0, False), (4.0, 12.0, False)]
    rollouts = [{"success": s, "slip": not s, "path_deviation_cm": d,
                 "quality": {"quality": q, "hand_frame_fraction": 1.0 - q / 10, "landmark_mad": None}}
                for q, d, s in rows]
    out = label_execution.by_quality(rollouts)
    assert set(out) == {"quality", "hand_frame_fraction"}  # a measure that was not taken is left out
    q = out["quality"]
    assert q["rank_corr_with_deviation"] > 0.99
    assert q["better_half"] == {"n": 2, "success": 2, "slip": 0, "median_path_deviation_cm": 2.5,
                                "measure_range": [1.0, 2.0]}
    assert q["worse_half"]["success"] == 0 and q["worse_half"]["measure_range"] == [3.0, 4.0]
    # "high is better": the better half is the high fractions, i.e. the same two clips
    assert out["hand_frame_fraction"]["better_half"]["success"] == 2
    # ties: the split moves to the edge of the tied run (three clips at 1.0 against one), and a single value
    # has no halves at all
    for r, f in zip(rollouts, (1.0, 1.0, 1.0, 0.8), strict=True):
        r["quality"] |= {"hand_frame_fraction": f, "refined_frame_fraction": 1.0}
    out = label_execution.by_quality(rollouts)
    h = out["hand_frame_fraction"]
    assert h["better_half"]["n"] == 3 and h["worse_half"]["measure_range"] == [0.8, 0.8]
    assert out["refined_frame_fraction"]["constant"] and "better_half" not in out["refined_frame_fraction"]
    assert np.isnan(out["refined_frame_fraction"]["rank_corr_with_deviation"])
