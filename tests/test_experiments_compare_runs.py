"""experiments/compare_runs.py: benchmark runs paired by trial identity against the first run."""

import gzip
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import compare_runs  # noqa: E402


def _run(successes: dict[str, list[bool]]) -> dict:
    """A paper-protocol benchmark run: one view per task, trial k's success successes[task][k]."""
    trials = [{"task_id": t, "scene_seed": 0, "view": 0, "trial": k, "success": s, "collision": False,
               "slip": not s, "attached": True, "dof_final": 0.0}
              for t, ss in successes.items() for k, s in enumerate(ss)]
    return {"config": {"experiment": "benchmark"}, "trials": {"paper": trials}, "digest": "x"}


def test_compare_counts_trials_won_each_way_and_writes_the_table_and_plot(tmp_path):
    a = _run({"T04": [False] * 5, "T06": [True, False, False, True, True]})
    b = _run({"T04": [True] * 5, "T06": [True, True, False, True, True]})
    for name, run in (("a", a), ("b", b)):
        (tmp_path / name).mkdir()
        with gzip.open(tmp_path / name / "metrics.json.gz", "wt") as f:
            json.dump(run, f)
    out = tmp_path / "out"
    res = compare_runs.main([str(tmp_path / "a"), str(tmp_path / "b"), "--labels", "old,new",
                             "--out-dir", str(out)])
    assert res["mean"] == {"old": pytest.approx(30.0), "new": pytest.approx(90.0)}
    assert res["per_task"]["new"] == {"T04": pytest.approx(100.0), "T06": pytest.approx(80.0)}
    t = res["paired"]["new"]["trial_test"]
    assert (t["b"], t["c"]) == (0, 6) and t["p_two_sided"] == pytest.approx(2 / 64)
    folder = next(out.iterdir())
    assert {p.name for p in folder.iterdir()} == {"compare.json", "compare.md", "compare.png"}
    assert "| new |" in (folder / "compare.md").read_text()


def test_compare_refuses_runs_of_other_trials_and_missing_protocols(tmp_path):
    a = _run({"T04": [True, False]})
    with pytest.raises(ValueError, match="not run on the same trials"):
        compare_runs.compare([a["trials"]["paper"], _run({"T05": [True, False]})["trials"]["paper"]],
                             ["a", "b"], "paper")
    with pytest.raises(ValueError, match="at least two runs"):
        compare_runs.compare([a["trials"]["paper"]], ["a"], "paper")
    (tmp_path / "metrics.json").write_text(json.dumps(a))
    with pytest.raises(ValueError, match="no 'extended' trials"):
        compare_runs.run_records(str(tmp_path), "extended")
