"""`vidbot train fine`: dataset -> fine samples (TSDF, crop, text, contact/goal from the label), the shared loop's
time budget, and CLI errors."""

import numpy as np
import pytest
from typer.testing import CliRunner

from vidbot_jax.cli import app
from vidbot_jax.data import build
from vidbot_jax.train import fine_cli
from vidbot_jax.train.synthetic_coarse import random_text_encoder

OPTS = {"num_frames": 8, "height": 64, "width": 80, "hand_radius": 0.08}


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("ds")
    cfg = build.BuildConfig(num_clips=3, source="analytic", source_options=OPTS, shard_size=3,
                            pycolmap_fraction=0.0, refine_iterations=10)
    rep = build.build_dataset(str(out), cfg, workers=1, progress=False)
    assert rep["kept"] >= 2
    return out


def test_fine_samples_hold_the_label_and_its_observation(dataset):
    cfg = fine_cli.small_fine_config()
    ds = fine_cli.fine_samples_from_dataset(dataset, cfg, random_text_encoder(), chunk=2)
    n = len(ds)
    a = ds.arrays
    r = cfg.tsdf_resolution
    assert a["tsdf_values"].shape == (n, r, r, r) and a["object_crop"].shape == (n, cfg.object_crop, cfg.object_crop, 3)
    np.testing.assert_array_equal(a["contact"], a["traj"][:, 0])
    np.testing.assert_array_equal(a["goal"], a["traj"][:, -1])
    assert np.all(np.abs(a["tsdf_values"]) <= 1.0) and np.any(a["tsdf_values"] < 0.99)  # a surface was fused
    assert a["object_crop"].max() > 0.0  # the crop sees the object, not the padding
    b = ds.batch(np.array([1, 0]))
    np.testing.assert_array_equal(b.traj[0], a["traj"][1])


@pytest.mark.slow  # compiles the fine train step (about 2 min on a 2-core CPU)
def test_time_budget_stops_training_with_a_checkpoint(dataset, tmp_path):
    out = fine_cli.train_fine_main(out_dir=tmp_path / "run", data=str(dataset), steps=50, batch_size=2, small=True,
                                   num_steps=10, warmup_steps=1, text_encoder=random_text_encoder(),
                                   time_budget_s=0.0, progress=False)
    assert out["stopped_by_time_budget"] and out["steps_done"] == 1
    assert (tmp_path / "run" / "params_ema").is_dir() and (tmp_path / "run" / "log.jsonl").is_file()
    cfg, params = fine_cli.load_trained_fine(tmp_path / "run")
    assert cfg == fine_cli.small_fine_config() and "params" in params


def test_cli_errors_exit_2(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["train", "fine", "--out-dir", str(tmp_path / "x")])
    assert r.exit_code == 2 and "--data" in r.output
    r = runner.invoke(app, ["train", "policy", "--out-dir", str(tmp_path / "x")])
    assert r.exit_code == 2 and "fine" in r.output
    r = runner.invoke(app, ["train", "fine", "--out-dir", str(tmp_path / "x"), "--data", str(tmp_path / "none")])
    assert r.exit_code == 2 and "dataset.json" in r.output
    r = runner.invoke(app, ["train", "vrb", "--out-dir", str(tmp_path / "x"), "--data", str(tmp_path), "--mirror",
                            "0.5"])
    assert r.exit_code == 2 and "--mirror applies to goal, contact and fine" in r.output
    r = runner.invoke(app, ["train", "fine", "--out-dir", str(tmp_path / "x"), "--data", str(tmp_path / "none"),
                            "--mirror", "1.5"])
    assert r.exit_code == 2 and "mirror_probability must be in [0, 1]" in r.output


def test_model_overrides_reach_the_run_config(dataset, tmp_path):
    # `vidbot train fine --cube-half-side 0.9 --goal-frame cube`: the run (and so its release) records them
    import dataclasses

    over = {"cube_half_side": 0.9, "goal_frame": "cube"}
    out = fine_cli.train_fine_main(out_dir=tmp_path / "run", data=str(dataset), steps=5, batch_size=2, small=True,
                                   num_steps=10, text_encoder=random_text_encoder(), stop_after=0, progress=False,
                                   model_overrides=over)
    assert out["steps_done"] == 0
    cfg, _ = fine_cli.load_trained_fine(tmp_path / "run")
    assert cfg == dataclasses.replace(fine_cli.small_fine_config(), **over)


def test_cli_rejects_bad_cube_options(tmp_path):
    runner = CliRunner()
    r = runner.invoke(app, ["train", "fine", "--out-dir", str(tmp_path / "x"), "--data", str(tmp_path / "none"),
                            "--goal-frame", "world"])
    assert r.exit_code == 2 and "FineConfig.goal_frame" in r.output
    r = runner.invoke(app, ["train", "vrb", "--out-dir", str(tmp_path / "x"), "--data", str(tmp_path),
                            "--cube-half-side", "0.9"])
    assert r.exit_code == 2 and "apply to the fine model only" in r.output
