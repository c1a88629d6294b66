"""`vidbot demo` (vidbot_jax/demo.py): option and checkpoint errors (fast), the whole demo on a tiny release (slow)."""

import json
import os

import pytest

from vidbot_jax import demo

typer_testing = pytest.importorskip("typer.testing")


@pytest.fixture(autouse=True)
def _env(monkeypatch):
    monkeypatch.setenv("VIDBOT_JAX_CACHE", "off")
    monkeypatch.delenv("VIDBOT_CHECKPOINT", raising=False)


def _run(args):
    from vidbot_jax.cli import app

    return typer_testing.CliRunner().invoke(app, ["demo", *[str(a) for a in args]])


def test_demo_without_a_release_says_so_and_exits_2(tmp_path, monkeypatch):
    monkeypatch.setenv("VIDBOT_ASSETS", str(tmp_path / "assets"))  # the default assets/checkpoints: absent
    r = _run(["--out-dir", tmp_path / "out"])
    text = " ".join(r.output.split())
    assert r.exit_code == 2, text
    assert "no trained checkpoint" in text and "Traceback" not in r.output
    r = _run(["--out-dir", tmp_path / "out", "--checkpoint", tmp_path / "nothing"])
    assert r.exit_code == 2 and "no trained checkpoint" in " ".join(r.output.split())


@pytest.mark.parametrize("args,words", [(["--task", "T99"], ["--task", "T99"]), (["--view", "7"], ["--view"]),
                                        (["--gripper", "hook"], ["--gripper", "franka"]),
                                        (["--collision", "fuzzy"], ["--collision"])])
def test_demo_bad_options_exit_2(tmp_path, args, words):
    r = _run(["--out-dir", tmp_path / "out", *args])
    text = " ".join(r.output.split())
    assert r.exit_code == 2, text
    assert all(w in text for w in words), text
    assert "Traceback" not in r.output


@pytest.mark.slow
def test_demo_end_to_end_on_a_tiny_release(tmp_path):
    from test_infer import make_tiny_release

    rel = make_tiny_release(tmp_path / "release")
    cfg = demo.DemoConfig(checkpoint=str(rel), num_samples=4, top_k=3)
    rep = demo.run_demo(tmp_path / "out", cfg)
    out = tmp_path / "out"
    assert rep["task"]["id"] == "T06" and rep["task"]["instruction"] == "pull the drawer"
    assert any("N = 4" in s for s in rep["reduced_for_cpu"])
    best = rep["execution"]["best"]
    assert set(best) >= {"success", "collision", "slip", "dof_final"} and len(rep["execution"]["top_k"]) == 3
    assert isinstance(best["success"], bool) and isinstance(best["dof_final"], float)
    for k in ("overlay", "affordance", "video"):
        assert os.path.getsize(rep["files"][k]) > 0, k
    aff = json.loads((out / "affordance.json").read_text())
    assert aff["num_samples"] == 4 and aff["config"]["collision"] == "field"
    assert json.loads((out / "report.json").read_text())["timing_s"]["total"] > 0
    for f in ("rgb.png", "depth.png", "K.json", "mask.png"):
        assert (out / "inputs" / f).is_file()
