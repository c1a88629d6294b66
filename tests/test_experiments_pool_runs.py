"""experiments/pool_runs.py: extended-protocol runs over disjoint scenes -> one summary; overlaps refused."""

import json
import os
import sys

import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    """Two oracle runs of the extended protocol on T06 with seeds 0 and 1 (disjoint instances)."""
    import benchmark

    base = tmp_path_factory.mktemp("ext")
    dirs = []
    for seed in (0, 1):
        out = benchmark.main(["--policy", "oracle", "--protocol", "extended", "--tasks", "T06", "--instances", "1",
                              "--views-per-task", "2", "--trajectories", "1", "--seed", str(seed), "--backend",
                              "cpu", "--no-render", "--out-dir", str(base / f"s{seed}")])
        dirs.append(out["out_dir"])
    return base, dirs


def test_pooled_summary_counts_every_trial_once(two_runs):
    import pool_runs

    from envs.protocol import summarize_records

    base, dirs = two_runs
    res = pool_runs.main(dirs + ["--out-dir", str(base / "pooled")])
    s = res["protocols"]["extended"]
    t06 = s["tasks"]["T06"]
    assert s["n"] == 4 and t06["instances"] == 2 and t06["views"] == 4
    assert s["successes"] == 4 and t06["views_with_success"] == 4  # the oracle opens every drawer
    runs = [pool_runs.load_metrics(d) for d in dirs]
    records = runs[0]["trials"]["extended"] + runs[1]["trials"]["extended"]
    assert s["mean_success_ci"] == summarize_records(records)["mean_success_ci"]
    md = (base / "pooled").glob("*/table.md")
    text = next(md).read_text()
    assert "2 runs pooled (4 trials)" in text and "T06 4/4" in text
    stored = json.loads(next((base / "pooled").glob("*/metrics.json")).read_text())
    assert len(stored["trials"]["extended"]) == 4 and stored["config"]["sources"] == dirs


def test_overlapping_or_mismatched_runs_are_refused(two_runs):
    import pool_runs

    base, dirs = two_runs
    with pytest.raises(ValueError, match="is in both"):
        pool_runs.main([dirs[0], dirs[0], "--out-dir", ""])
    other = pool_runs.load_metrics(dirs[1])
    other["config"]["gripper"] = "robotiq"
    with pytest.raises(ValueError, match="'gripper'"):
        pool_runs.pool([pool_runs.load_metrics(dirs[0]), other], "extended")
    with pytest.raises(ValueError, match="no 'paper' trials"):
        pool_runs.pool([pool_runs.load_metrics(dirs[0])], "paper")
    with pytest.raises(FileNotFoundError, match="no benchmark metrics"):
        pool_runs.main([str(base / "missing"), "--out-dir", ""])


def test_runs_of_one_release_pool_by_digest_whatever_its_folder(two_runs):
    import pool_runs

    _, dirs = two_runs
    a, b = (pool_runs.load_metrics(d) for d in dirs)
    a["config"].update(checkpoint="/tmp/copy", release_digest="d1")
    b["config"].update(checkpoint=None, release_digest="d1")
    assert len(pool_runs.pool([a, b], "extended")["records"]) == 4
    b["config"]["release_digest"] = "d2"
    with pytest.raises(ValueError, match="release None \\(digest d2\\)"):
        pool_runs.pool([a, b], "extended")
    b["config"].pop("release_digest")  # a run from before digests were recorded: matched by folder
    with pytest.raises(ValueError, match="release None"):
        pool_runs.pool([a, b], "extended")


def test_runs_recorded_before_attach_from_pool_with_grasp_point_runs_only(two_runs):
    """Runs from before the field read as grasp_point: they do not pool with a default (jaw_tips) run."""
    import pool_runs

    _, dirs = two_runs
    old, new = pool_runs.load_metrics(dirs[0]), pool_runs.load_metrics(dirs[1])
    assert new["config"]["exec"]["attach_from"] == "jaw_tips"
    del old["config"]["exec"]["attach_from"]  # as every run recorded before the field existed
    with pytest.raises(ValueError, match="'exec'"):
        pool_runs.pool([old, new], "extended")
    new["config"]["exec"]["attach_from"] = "grasp_point"
    assert pool_runs.pool([old, new], "extended")["records"]


def test_benchmark_executes_the_same_trials_under_each_attach_from(tmp_path):
    """--attach-from a,b: one collection, one run folder per executor setting, the same trials in each."""
    import benchmark
    import pool_runs

    out = benchmark.main(["--policy", "oracle", "--protocol", "extended", "--tasks", "T05", "--instances", "1",
                          "--views-per-task", "1", "--trajectories", "1", "--seed", "3", "--backend", "cpu",
                          "--no-render", "--attach-from", "grasp_point,jaw_tips", "--out-dir", str(tmp_path)])
    assert out["config"]["exec"]["attach_from"] == "grasp_point"  # the summary returned is the first value's
    runs = {v: pool_runs.load_metrics(str(next((tmp_path / f"attach_{v}").iterdir())))
            for v in ("grasp_point", "jaw_tips")}
    assert runs["jaw_tips"]["config"]["exec"]["attach_from"] == "jaw_tips"
    keys = [[r["key"] for r in run["trials"]["extended"]] for run in runs.values()]
    assert keys[0] == keys[1] and len(keys[0]) == 1
    with pytest.raises(SystemExit):
        benchmark.main(["--policy", "oracle", "--attach-from", "palm", "--out-dir", ""])


def test_benchmark_break_away_on_off_executes_the_same_trials_both_ways(tmp_path):
    """--break-away on,off: the second setting's run folder is attach_<value>_nobreak; a chord on a hinge
    (policy line) slips with the break-away and not without it; older runs pool as break_away on."""
    import benchmark
    import pool_runs

    benchmark.main(["--policy", "line", "--protocol", "extended", "--tasks", "T04", "--instances", "1",
                    "--views-per-task", "1", "--trajectories", "1", "--seed", "3", "--backend", "cpu",
                    "--no-render", "--break-away", "on,off", "--out-dir", str(tmp_path)])
    runs = {v: pool_runs.load_metrics(str(next((tmp_path / v).iterdir())))
            for v in ("attach_jaw_tips", "attach_jaw_tips_nobreak")}
    on, off = (runs[v]["trials"]["extended"] for v in runs)
    assert [r["key"] for r in on] == [r["key"] for r in off]
    assert runs["attach_jaw_tips_nobreak"]["config"]["exec"]["break_away"] is False
    assert on[0]["slip"] and not off[0]["slip"] and off[0]["max_force"] > on[0]["max_force"]
    old = runs["attach_jaw_tips"]
    del old["config"]["exec"]["break_away"]  # as every run recorded before the field existed
    with pytest.raises(ValueError, match="'exec'"):
        pool_runs.pool([old, runs["attach_jaw_tips_nobreak"]], "extended")
    with pytest.raises(SystemExit):
        benchmark.main(["--policy", "oracle", "--break-away", "sometimes", "--out-dir", ""])


def test_ablation_break_away_on_off_executes_the_same_trials_both_ways(tmp_path):
    """ablation.py --break-away on,off (as benchmark.py): one collection, one run folder per setting, and the
    pool of the held runs refuses a run with the break-away."""
    import ablation
    import pool_ablation

    out = ablation.main(["--policies", "line,still", "--protocol", "extended", "--tasks", "T04", "--instances", "1",
                         "--views-per-task", "1", "--trajectories", "1", "--seed", "3", "--backend", "cpu",
                         "--no-render", "--break-away", "on,off", "--out-dir", str(tmp_path)])
    assert out["config"]["exec"]["break_away"] is True
    runs = {v: pool_ablation.load_metrics(str(next((tmp_path / v).iterdir())))
            for v in ("attach_jaw_tips", "attach_jaw_tips_nobreak")}
    on, off = (runs[v]["trials"]["extended"]["line"] for v in runs)
    assert [r["key"] for r in on] == [r["key"] for r in off]
    assert runs["attach_jaw_tips_nobreak"]["config"]["exec"]["break_away"] is False
    assert on[0]["slip"] and not on[0]["success"] and off[0]["success"] and not off[0]["slip"]
    assert runs["attach_jaw_tips_nobreak"]["protocols"]["extended"]["still"]["mean_success"] == 0.0
    with pytest.raises(ValueError, match="'exec'"):
        pool_ablation.pool_policies(list(runs.values()), "extended", list(runs))


def test_write_json_gzips_by_suffix(tmp_path):
    """--out x.json.gz (the records' name) is a gzip file; x.json stays plain. Both read back equal."""
    import gzip

    import pool_runs

    obj = {"views": [{"task": "T01", "successes": 38}]}
    pool_runs.write_json(str(tmp_path / "a.json.gz"), obj)
    pool_runs.write_json(str(tmp_path / "b.json"), obj)
    assert (tmp_path / "a.json.gz").read_bytes()[:2] == b"\x1f\x8b"
    with gzip.open(tmp_path / "a.json.gz", "rt") as f:
        assert json.load(f) == obj
    assert json.loads((tmp_path / "b.json").read_text()) == obj
