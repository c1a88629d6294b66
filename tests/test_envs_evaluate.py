"""envs.evaluate: the protocol runner (views x trials, keys recorded, metrics JSON, videos)."""

import json
import os

import pytest

from envs.evaluate import collect_trials, evaluate, paper_view_key, parse_views


def test_cpu_protocol_subset(tmp_path):
    m = evaluate("oracle", tasks="T04,T11", trials=2, views="0,2", seed=0, backend="cpu", out_dir=str(tmp_path),
                 video=True)
    assert set(m["tasks"]) == {"T04", "T11"}
    for p in m["tasks"].values():
        assert p["n"] == 4 and p["success_rate"] == 1.0 and p["collision_rate"] == 0.0
    assert len(m["trials"]) == 8 and len({tuple(t["key"]) for t in m["trials"]}) == 8
    run = m["out_dir"]
    with open(os.path.join(run, "metrics.json")) as f:
        saved = json.load(f)
    assert saved["config"]["seed"] == 0 and saved["mean_success"] == 1.0
    vids = [p for p in m["files"] if p.endswith((".mp4", ".gif"))]
    assert len(vids) == 2 and all(os.path.getsize(p) > 1000 for p in vids)
    still = evaluate("still", tasks="T04,T11", trials=1, views="0", backend="mujoco", out_dir=None)
    assert still["mean_success"] == 0.0


def test_a_task_draws_the_same_keys_whichever_tasks_run():
    """Trial keys fold in the task's place among all 13, so `--tasks T04` repeats the full table's T04 trials."""
    def keys(tasks):
        return {(t.task_id, t.view, t.trial): t.key for t in collect_trials("still", tasks, trials=2, views="0,1",
                                                                             render=False)}
    alone, with_others = keys("T04"), keys("T02,T04")
    assert len(alone) == 4 and all(alone[k] == with_others[k] for k in alone)
    assert keys("T01")[("T01", 0, 0)] != alone[("T04", 0, 0)]


def test_paper_view_key_folds_the_task_index_then_the_view():
    import jax
    import numpy as np

    root = jax.random.PRNGKey(0)
    want = jax.random.fold_in(jax.random.fold_in(root, 1), 2)  # T02 is the second of the 13 tasks
    assert np.array_equal(np.asarray(paper_view_key(root, "T02", 2)), np.asarray(want))


def test_errors():
    with pytest.raises(ValueError, match="oracle"):
        evaluate("gpt", tasks="T01", out_dir=None)
    with pytest.raises(ValueError, match="unknown task"):
        evaluate("oracle", tasks="T01,T77", out_dir=None)
    with pytest.raises(ValueError, match="backend"):
        evaluate("oracle", tasks="T01", backend="isaac", out_dir=None)
    with pytest.raises(ValueError, match="views"):
        parse_views("0,5")
    assert parse_views("2,0") == [2, 0]


@pytest.mark.slow
def test_full_protocol_mjx():
    """The paper protocol (13 tasks x 3 views x 5 trials) with the oracle under MJX."""
    m = evaluate("oracle", tasks="all", trials=5, views="0,1,2", backend="mjx", out_dir=None, video=False)
    assert len(m["trials"]) == 195
    for tid, p in m["tasks"].items():
        assert p["success_rate"] >= 0.95, tid
