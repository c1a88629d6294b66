"""experiments/pool_ablation.py: ablation parts pooled per policy, paired tests against the full model."""

import gzip
import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import pool_ablation  # noqa: E402


def _record(task, inst, view, rank, success):
    return {"task_id": task, "scene_seed": inst, "instance_seed": inst, "view": -1, "view_index": view,
            "rank": rank, "trial": rank, "success": success, "collision": False, "slip": not success,
            "attached": True, "dof_final": 0.4 if success else 0.1}


def _run(seed, full, ablation, policies=("vidbot", "vidbot-V5")):
    """An ablation run of one view (instance seed * 1000) with the given per-rank successes of ``policies``
    (the full model's, then every other's)."""
    cfg = {"experiment": "ablation", "policies": list(policies), "tasks": "T06", "gripper": "franka",
           "exec": {"hold_steps": 30}, "checkpoint": None, "seed": seed,
           "extended": {"trajectories": len(full)}}
    trials = {pol: [_record("T06", seed * 1000, 0, k, s) for k, s in enumerate(full if i == 0 else ablation)]
              for i, pol in enumerate(policies)}
    return {"config": cfg, "trials": {"extended": trials}, "digest": f"d{seed}"}


def test_exact_mcnemar_matches_the_binomial_by_hand():
    t = pool_ablation.exact_mcnemar(6, 0)
    assert t["p_one_sided"] == pytest.approx(1 / 64) and t["p_two_sided"] == pytest.approx(2 / 64)
    t = pool_ablation.exact_mcnemar(3, 3)
    assert t["p_one_sided"] == pytest.approx(42 / 64) and t["p_two_sided"] == 1.0
    assert pool_ablation.exact_mcnemar(0, 0)["p_one_sided"] == 1.0
    with pytest.raises(ValueError, match="discordant"):
        pool_ablation.exact_mcnemar(-1, 2)


def test_paired_counts_over_trials_and_views(tmp_path):
    runs = [_run(0, [1, 1, 0, 0], [0, 1, 0, 1]), _run(1, [1, 1, 1, 0], [0, 0, 0, 0])]
    dirs = []
    for i, r in enumerate(runs):
        d = tmp_path / f"s{i}"
        d.mkdir()
        if i == 0:
            (d / "metrics.json").write_text(json.dumps(r))
        else:  # committed runs are gzipped (experiments/runs/README.md)
            with gzip.open(d / "metrics.json.gz", "wt") as f:
                json.dump(r, f)
        dirs.append(str(d))
    out = pool_ablation.main(dirs + ["--out-dir", str(tmp_path / "pooled")])
    p = out["paired"]["vidbot-V5"]
    # trials only the full model solved: run 0 rank 0, run 1 ranks 0-2; only V5: run 0 rank 3
    assert p["trials"] == 8 and p["trial_test"]["b"] == 4 and p["trial_test"]["c"] == 1
    # views: run 0 ties 2-2, run 1 the full model is better
    assert p["views"] == 2 and (p["view_test"]["b"], p["view_test"]["c"]) == (1, 0)
    s = out["protocols"]["extended"]
    assert s["vidbot"]["successes"] == 5 and s["vidbot-V5"]["successes"] == 2 and s["vidbot"]["n"] == 8
    assert all(os.path.isfile(f) for f in out["files"])


def test_overlapping_or_mismatched_runs_are_refused():
    a = _run(0, [1, 0], [0, 0])
    with pytest.raises(ValueError, match="in both"):
        pool_ablation.pool_policies([a, _run(0, [1, 0], [0, 0])], "extended", ["a", "b"])
    b = _run(1, [1, 0], [0, 0])
    b["config"]["gripper"] = "robotiq"
    with pytest.raises(ValueError, match="'gripper'"):
        pool_ablation.pool_policies([a, b], "extended", ["a", "b"])
    c = _run(2, [1, 0, 1], [0, 0, 1])
    with pytest.raises(ValueError, match="trajectories per view"):
        pool_ablation.pool_policies([a, c], "extended", ["a", "c"])
    d = _run(3, [1, 0], [0, 0])
    d["config"]["experiment"] = "benchmark"
    with pytest.raises(ValueError, match="not an ablation run"):
        pool_ablation.pool_policies([d], "extended", ["d"])


def test_rows_run_separately_on_the_same_scenes_are_paired(tmp_path):
    """Table 2's rows in two runs of one seed (full + V2, then V1 + V3) pair V1 and V3 with the full model."""
    runs = {"a": _run(0, [1, 1, 0, 0], [1, 0, 0, 0], policies=("vidbot", "vidbot-V2")),
            "b": _run(0, [0, 1, 0, 1], [0, 0, 0, 0], policies=("vidbot-V1", "vidbot-V3"))}
    for name, r in runs.items():
        (tmp_path / name).mkdir()
        (tmp_path / name / "metrics.json").write_text(json.dumps(r))
    out = pool_ablation.main([str(tmp_path / "a"), str(tmp_path / "b"), "--out-dir", ""])
    assert out["config"]["policies"] == ["vidbot", "vidbot-V2", "vidbot-V1", "vidbot-V3"]
    # V1: only the full model solved rank 0, only V1 rank 3; V3: only the full model ranks 0 and 1
    assert (out["paired"]["vidbot-V1"]["trial_test"]["b"], out["paired"]["vidbot-V1"]["trial_test"]["c"]) == (1, 1)
    assert (out["paired"]["vidbot-V3"]["trial_test"]["b"], out["paired"]["vidbot-V3"]["trial_test"]["c"]) == (2, 0)
    assert out["paired"]["vidbot-V2"]["trials"] == 4
    # an ablation measured on other scenes than the full model is refused by name
    c = _run(1, [1, 0, 0, 0], [0, 0, 0, 0], policies=("vidbot-V4", "vidbot-V5"))
    pooled = pool_ablation.pool_policies([runs["a"], c], "extended", ["a", "c"])
    with pytest.raises(ValueError, match="vidbot-V4"):
        pool_ablation.paired_comparison(pooled["vidbot"], pooled["vidbot-V4"], "extended", "vidbot-V4")


def test_a_policys_rollouts_do_not_depend_on_the_policies_beside_it(tmp_path):
    """What pairing rows of separate runs relies on: ``line``'s MJX rollouts are the same to the bit whether it
    runs first beside ``oracle`` or second beside ``still`` (same batch, other lanes)."""
    import ablation

    def line_records(policies):
        out = ablation.main(["--policies", policies, "--tasks", "T06", "--protocol", "extended",
                             "--views-per-task", "1", "--instances", "1", "--trajectories", "2", "--no-render",
                             "--backend", "mjx", "--out-dir", str(tmp_path / policies)])
        m = pool_ablation.load_metrics(out["out_dir"])
        return m["trials"]["extended"]["line"]

    a, b = line_records("line,oracle"), line_records("still,line")
    assert len(a) == len(b) == 2
    for x, y in zip(a, b, strict=True):
        assert (x["success"], x["dof_final"], x["max_force"]) == (y["success"], y["dof_final"], y["max_force"])
    assert any(r["dof_final"] > 0.05 for r in a)  # the line policy moved the drawer: the rollouts did run
