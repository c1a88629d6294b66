"""Warm starts (`vidbot train goal|contact|fine --init-from RELEASE`): a fresh run begins from given parameters,
mismatched trees are refused by name, and the CLI rejects the flag where it does not apply."""

import json

import jax
import numpy as np
import pytest
from typer.testing import CliRunner

from vidbot_jax.cli import app
from vidbot_jax.train import checkpoint, coarse_cli, synthetic_coarse, warm_start
from vidbot_jax.train.coarse_step import TrainConfig, setup
from vidbot_jax.train.optim import OptimConfig

HW = (32, 56)
TEXT = synthetic_coarse.random_text_encoder()
KW = dict(synthetic=8, steps=40, batch_size=8, learning_rate=3e-3, warmup_steps=5, small=True, image_hw=HW,
          text_encoder=TEXT, log_every=1, checkpoint_every=1000, progress=False)


def _first_loss(run_dir):
    return json.loads((run_dir / "log.jsonl").read_text().splitlines()[0])["loss"]


def test_warm_started_run_begins_from_the_given_parameters(tmp_path, monkeypatch):
    cold = coarse_cli.train_coarse_main("goal", out_dir=tmp_path / "cold", **KW)
    trained = checkpoint.load_params(tmp_path / "cold" / "params_ema")
    monkeypatch.setattr(coarse_cli, "release_params", lambda d, kind: trained)
    start = coarse_cli.train_coarse_main("goal", out_dir=tmp_path / "start", init_from="rel", stop_after=0, **KW)
    assert start["steps_done"] == 0
    got = checkpoint.load_params(tmp_path / "start" / "params_ema")
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(trained), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    warm = coarse_cli.train_coarse_main("goal", out_dir=tmp_path / "warm", init_from="rel", stop_after=3, **KW)
    # The first logged loss is that of the starting parameters: the trained ones fit these samples far better.
    print(f"first loss: cold {_first_loss(tmp_path / 'cold'):.4f}, warm {_first_loss(tmp_path / 'warm'):.4f}; "
          f"cold final {cold['final']['loss']:.4f}")
    assert _first_loss(tmp_path / "warm") < 0.5 * _first_loss(tmp_path / "cold")
    assert json.loads((tmp_path / "warm" / "config.json").read_text())["init_from"] == "rel"
    assert warm["steps_done"] == 3


def test_mismatched_parameters_are_refused_by_name():
    task = coarse_cli.make_task("goal", HW, small=True)
    cfg = TrainConfig(batch_size=2, steps=2, seed=0, optim=OptimConfig(total_steps=2))
    mesh, state, _ = setup(task, cfg)
    params = jax.device_get(state.params)
    leaf_path, leaf = jax.tree_util.tree_leaves_with_path(params)[0]
    bad = jax.tree_util.tree_map_with_path(
        lambda p, x: np.zeros(x.shape + (2,), x.dtype) if p == leaf_path else x, params)
    with pytest.raises(ValueError, match="shapes at .*" + jax.tree_util.keystr(leaf_path)[:8].replace("[", r"\[")):
        warm_start.warm_start(state, bad, cfg, mesh)
    with pytest.raises(ValueError, match="missing"):
        warm_start.warm_start(state, {"params": {}}, cfg, mesh)


def test_release_params_names_a_folder_without_a_release(tmp_path):
    with pytest.raises(ValueError, match="--init-from .*release.json"):
        warm_start.release_params(tmp_path, "goal")


def test_release_params_refuses_a_fine_run_without_the_releases_preconditioning():
    # the shipped fine model is preconditioned (skip_schedule_steps = 100): a warm start without --x0-skip would
    # silently train its parameters as another function
    import dataclasses

    from vidbot_jax import fine, pretrained

    rel = pretrained.default_release_dir()
    with pytest.raises(ValueError, match="skip_schedule_steps=100.*pass --x0-skip"):
        warm_start.release_params(rel, "fine", fine.FineConfig())
    params = warm_start.release_params(rel, "fine", dataclasses.replace(fine.FineConfig(), skip_schedule_steps=100))
    assert jax.tree_util.tree_leaves(params)


def test_cli_rejects_init_from_for_a_baseline(tmp_path):
    r = CliRunner().invoke(app, ["train", "vrb", "--out-dir", str(tmp_path / "x"), "--data", str(tmp_path),
                                 "--init-from", str(tmp_path)])
    assert r.exit_code == 2 and "--init-from" in r.output
