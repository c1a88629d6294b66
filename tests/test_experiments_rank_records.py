"""experiments/rank_records.py: ranking rules and attach settings compared on sample_paths records."""

import gzip
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))


def _sample(cost, disp, success, attached=True, jaw=None):
    s = {"total_cost": cost, "displacement_mm": disp, "success": success, "attached": attached}
    if jaw is not None:
        s["jaw_tips"] = {"success": jaw}
    return s


def _line(bend_mm):
    return [[10 * i, bend_mm * (i / 10) ** 2 * 10, 0] for i in range(11)]


def _record(tmp_path, name, views, seed=0):
    path = tmp_path / name
    with gzip.open(path, "wt") as f:
        json.dump({"config": {"seed": seed}, "views": views}, f)
    return str(path)


def test_rules_and_attach_settings_are_counted_per_view(tmp_path):
    import rank_records

    # view 0 attached: the cheapest sample is a bent failure, the straight ones succeed
    v0 = {"task": "T06", "view": 0, "samples": [_sample(0.0, _line(40), False), _sample(1.0, _line(0), True),
                                                  _sample(2.0, _line(1), True)]}
    # view 1 never attached under grasp_point; under jaw_tips the cheapest succeeds
    v1 = {"task": "T07", "view": 0, "samples": [_sample(0.0, _line(0), False, False, True),
                                                  _sample(1.0, _line(1), False, False, True)]}
    res = rank_records.main([_record(tmp_path, "a.json.gz", [v0, v1])])
    b = res["best_ranked_successes"]
    assert b["grasp_point"]["cost"] == 0 and b["grasp_point"]["kinematic"] == 1
    assert b["jaw_tips"]["cost"] == 1 and b["jaw_tips"]["kinematic"] == 2  # view 0 unchanged (it attached)
    assert res["jaw_tips_against_grasp_point"] == {"won": 1, "lost": 0, "views": 2}
    assert res["against_cost_lost_won"]["grasp_point"]["kinematic"] == [0, 1]


def test_a_record_without_displacements_is_refused(tmp_path):
    import rank_records

    v = {"task": "T06", "view": 0, "samples": [{"total_cost": 0.0, "success": True, "attached": True}]}
    with pytest.raises(ValueError, match="no displacement_mm"):
        rank_records.main([_record(tmp_path, "old.json.gz", [v])])
