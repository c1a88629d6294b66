"""envs.protocol: Wilson intervals, the extended protocol (seeded, recorded), summaries, tables, plots, scripts."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from envs.cameras import CameraView
from envs.evaluate import run_trials
from envs.protocol import (
    PAPER_TABLE1,
    TABLE1_BASELINES,
    ExtendedTrial,
    bar_plot,
    collect_extended_trials,
    comparison_table,
    instance_seeds,
    markdown_table,
    run_chunked,
    summarize_with_intervals,
    trial_records,
    wilson_interval,
)

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_wilson_interval():
    lo, hi = wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    lo, hi = wilson_interval(0, 15)
    assert lo == 0.0 and hi == pytest.approx(0.2039, abs=1e-4)
    lo, hi = wilson_interval(15, 15)
    assert hi == 1.0 and lo == pytest.approx(0.7961, abs=1e-4)
    lo, hi = wilson_interval(50, 100, z=1.0)
    assert (lo + hi) / 2 == pytest.approx(0.5) and lo < 0.5 < hi
    with pytest.raises(ValueError):
        wilson_interval(0, 0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_instance_seeds():
    assert instance_seeds(0, 3) == [0, 1, 2]
    assert instance_seeds(2, 2) == [2000, 2001]
    with pytest.raises(ValueError):
        instance_seeds(1000, 1)  # would reach the demonstration seeds (>= 1,000,000)
    with pytest.raises(ValueError):
        instance_seeds(0, 0)


def _fingerprint(trials):
    return [(t.task_id, t.instance_seed, t.view_index, t.rank, tuple(t.key), tuple(t.camera["eye"]),
             tuple(np.asarray(t.aff.contact).ravel().round(6))) for t in trials]


def test_extended_trials_seeded():
    kw = dict(tasks="T04,T11", views_per_task=2, trajectories=2, instances=2, render=False)
    a = collect_extended_trials("oracle", seed=0, **kw)
    b = collect_extended_trials("oracle", seed=0, **kw)
    c = collect_extended_trials("oracle", seed=1, **kw)
    assert len(a) == 2 * 2 * 2 * 2 and all(isinstance(t, ExtendedTrial) for t in a)
    assert _fingerprint(a) == _fingerprint(b)
    fa, fc = _fingerprint(a), _fingerprint(c)
    assert all(x[5] != y[5] and x[6] != y[6] for x, y in zip(fa, fc, strict=True))
    assert {t.instance_seed for t in a} == {0, 1} and {t.instance_seed for t in c} == {1000, 1001}
    # views differ across views and instances; ranks of one call share a camera, keys differ (fold_in)
    t04 = [t for t in a if t.task_id == "T04"]
    assert len({tuple(t.camera["eye"]) for t in t04}) == 4
    assert t04[0].camera == t04[1].camera and t04[0].key != t04[1].key
    assert all(t.view == -1 and t.view_attempts >= 1 and t.view_rng[1] == t.instance_seed for t in a)
    cam = t04[0].camera
    view = CameraView(tuple(cam["eye"]), tuple(cam["lookat"]), cam["fovy"], cam["width"], cam["height"])
    np.testing.assert_allclose(t04[0].cam_from_world, view.cam_from_world, atol=1e-6)
    # the task subset does not change a task's trials
    only = collect_extended_trials("oracle", seed=0, **{**kw, "tasks": "T11"})
    assert _fingerprint(only) == [f for f in fa if f[0] == "T11"]


def _repeat_rows(aff, k: int):
    """A one-row affordance repeated as k ranked rows (a stand-in for a policy's top-k)."""
    return type(aff)(*[np.repeat(x, k, axis=0) for x in (aff.contact, aff.approach, aff.trajectory)])


def test_batched_policy_gets_top_k():
    from envs.policies import oracle_policy

    calls = []

    def pol(obs, task, key, trials=1, top_k=1):
        calls.append((trials, top_k))
        return _repeat_rows(oracle_policy(obs, task), top_k)

    pol.batched_trials = True
    tr = collect_extended_trials(pol, "T06", views_per_task=2, trajectories=3, instances=1, render=False)
    assert calls == [(1, 3), (1, 3)] and len(tr) == 6 and [t.rank for t in tr] == [0, 1, 2] * 2
    assert tr[0].key == tr[1].key  # one call per view: its key


def test_extended_protocol_groups_views_for_a_many_policy_without_padding_past_the_views():
    from envs.policies import oracle_policy

    sizes = []

    def pol(obs, task, key):
        return oracle_policy(obs, task)

    def many(observations, task, key, top_k=1):
        sizes.append(len(observations))
        return [_repeat_rows(oracle_policy(o, task), top_k) for o in observations]

    pol.many = many
    few = collect_extended_trials(pol, "T06", views_per_task=2, trajectories=2, instances=1, render=False)
    assert sizes == [2] and len(few) == 4 and [t.rank for t in few] == [0, 1, 0, 1]
    assert few[0].key[:-1] == few[2].key[:-1] and (few[0].key[-1], few[2].key[-1]) == (0, 1)  # one group's rows
    sizes.clear()
    many_views = collect_extended_trials(pol, "T06", views_per_task=7, trajectories=1, instances=1, render=False)
    assert sizes == [5, 5] and len(many_views) == 7  # groups of 5; the last padded to the compiled shape


def test_oracle_and_still_extended_cpu():
    kw = dict(tasks="T06", views_per_task=2, trajectories=2, instances=2, seed=0, render=False)
    tr = collect_extended_trials("oracle", **kw)
    s = summarize_with_intervals(tr, run_trials(tr, backend="cpu"))
    p = s["tasks"]["T06"]
    assert p["n"] == 8 and p["success_rate"] == 1.0 and p["collision_rate"] == 0.0 and p["slip_rate"] == 0.0
    assert p["instances"] == 2 and p["views"] == 4
    assert p["success_ci"] == pytest.approx(list(wilson_interval(8, 8)))
    assert s["mean_success"] == 1.0 and s["n"] == 8
    st = collect_extended_trials("still", **kw)
    res = run_chunked(st, backend="cpu")
    s0 = summarize_with_intervals(st, res)
    assert s0["mean_success"] == 0.0 and s0["mean_success_ci"][0] == 0.0
    rows = trial_records(st, res)
    assert len(rows) == 8 and {"instance_seed", "view_index", "rank", "camera", "key", "success"} <= set(rows[0])
    json.dumps(rows)


def _fake_summary(rates: dict, n: int = 10) -> dict:
    class _I:
        def __init__(self, seed):
            self.seed = seed

    trials, results = [], []
    for tid, k in rates.items():
        for j in range(n):
            trials.append(type("T", (), {"task_id": tid, "view": 0, "instance": _I(0)})())
            results.append({"success": j < k, "collision": False, "slip": j >= k, "attached": True,
                            "dof_final": 0.0})
    return summarize_with_intervals(trials, results)


def test_markdown_and_plot(tmp_path):
    s = _fake_summary({"T04": 8, "T02": 10})
    assert list(s["tasks"]) == ["T02", "T04"] and s["mean_success"] == pytest.approx(0.9)
    assert s["tasks"]["T04"]["success_ci"] == pytest.approx([0.4902, 0.9433], abs=1e-4)
    md = markdown_table(s, paper={"mean": PAPER_TABLE1["vidbot"]}, references=TABLE1_BASELINES, title="x")
    mean_row = [ln for ln in md.splitlines() if ln.startswith("| **mean**")]
    assert len(mean_row) == 1 and "90.0" in mean_row[0] and "88.2" in mean_row[0]
    assert "| T04 | open_hinge_cabinet | 10 | 80.0 [49.0, 94.3]" in md and "GAPartNet 51.1" in md
    cmp = comparison_table({"a": s, "b": _fake_summary({"T02": 5})}, paper={"a": 85.6})
    assert "| a | 100.0 | 80.0 | **90.0**" in cmp and "85.6" in cmp
    p = bar_plot({"a": s, "b": _fake_summary({"T02": 5})}, str(tmp_path / "s.png"), paper={"a": 85.6})
    assert os.path.getsize(p) > 1000
    p2 = bar_plot({"paper": {"a": s}, "extended": {"a": s}}, str(tmp_path / "s2.png"), title="t")
    assert os.path.getsize(p2) > 1000


def _script(name, args, tmp_path):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    r = subprocess.run([sys.executable, os.path.join(ROOT, "experiments", name), *args, "--out-dir", str(tmp_path)],
                       capture_output=True, text=True, env=env, cwd=ROOT, timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout[r.stdout.index("{"):])


def test_benchmark_script_reproducible(tmp_path):
    args = ["--policy", "oracle", "--protocol", "both", "--backend", "cpu", "--tasks", "T11", "--trials", "1",
            "--views", "0", "--instances", "1", "--views-per-task", "2", "--trajectories", "1", "--no-render"]
    a = _script("benchmark.py", args, tmp_path)
    b = _script("benchmark.py", args, tmp_path)
    assert a["digest"] == b["digest"] and a["out_dir"] != b["out_dir"]
    assert a["protocols"]["paper"]["n"] == 1 and a["protocols"]["extended"]["n"] == 2
    assert a["protocols"]["extended"]["mean_success"] == 1.0
    for f in ("config.json", "metrics.json", "table.md", "success.png"):
        assert os.path.getsize(os.path.join(a["out_dir"], f)) > 0
    md = open(os.path.join(a["out_dir"], "table.md")).read()
    assert "| **mean** |" in md and "vidbot 88.2" in md
    with open(os.path.join(a["out_dir"], "metrics.json")) as f:
        m = json.load(f)
    assert len(m["trials"]["extended"]) == 2 and "camera" in m["trials"]["extended"][0]


def test_ablation_script(tmp_path):
    out = _script("ablation.py", ["--policies", "oracle,still", "--protocol", "extended", "--backend", "cpu",
                                  "--tasks", "T06", "--instances", "1", "--views-per-task", "1",
                                  "--trajectories", "2", "--no-render"], tmp_path)
    ext = out["protocols"]["extended"]
    assert ext["oracle"]["mean_success"] == 1.0 and ext["still"]["mean_success"] == 0.0
    md = open(os.path.join(out["out_dir"], "table.md")).read()
    assert "| oracle |" in md and "full 85.6" in md
    assert os.path.getsize(os.path.join(out["out_dir"], "success.png")) > 1000


@pytest.mark.slow
def test_extended_mjx_matches_cpu():
    """Several instances of one template batch together under MJX and score like plain MuJoCo."""
    tr = collect_extended_trials("oracle", "T04,T06", views_per_task=2, trajectories=1, instances=2, render=False)
    cpu = run_trials(tr, backend="cpu")
    mjx = run_chunked(tr, backend="mjx", chunk=3)
    assert [r["success"] for r in cpu] == [r["success"] for r in mjx] == [True] * 8


def test_paper_table1_rows_average_to_their_means():
    from envs.protocol import PAPER_TABLE1_TASKS, POLICY_PAPER_ROW

    for row, vals in PAPER_TABLE1_TASKS.items():
        tasks = [v for k, v in vals.items() if k != "mean"]
        assert abs(np.mean(tasks) - vals["mean"]) < 0.1, row
    assert set(POLICY_PAPER_ROW.values()) == set(PAPER_TABLE1_TASKS)
    assert "T10" not in PAPER_TABLE1_TASKS["GAPartNet"]  # the paper leaves T10-T13 empty for it
