"""Octo-style regression baseline: waypoint targets, resampling, training on a dataset, release round trip."""

import jax.numpy as jnp
import numpy as np

from vidbot_jax.baselines import octo


def test_targets_and_resampling_reproduce_a_smooth_trajectory():
    cfg = octo.OctoConfig(waypoints=16, horizon=80)
    s = np.linspace(0.0, 1.0, 80)[:, None]
    traj = jnp.asarray(np.array([0.1, 0.0, 1.0]) + np.hstack([0.3 * s, 0.1 * s ** 2, -0.2 * s]), jnp.float32)
    tgt = octo.targets(traj, cfg)
    assert tgt.shape == (16, 3)
    np.testing.assert_allclose(np.asarray(tgt[0]), 0.0, atol=1e-7)
    back = traj[0] + octo.resample(tgt, 80)
    np.testing.assert_allclose(np.asarray(back), np.asarray(traj), atol=2e-3)  # piecewise-linear in s^2: mm


def test_octo_trains_on_a_dataset_and_round_trips(tmp_path, tiny_dataset):
    from vidbot_jax.baselines import octo_train

    out = octo_train.train_octo_main(out_dir=tmp_path / "run", data=tiny_dataset, steps=20, batch_size=2,
                                     warmup_steps=1, log_every=10, small=True, progress=False,
                                     text_encoder=lambda t: np.zeros((len(t), 384), np.float32))
    assert out["steps_done"] == 20 and np.isfinite(out["final"]["loss"])
    cfg, params = octo_train.load_release(tmp_path / "run" / "release")
    assert cfg == octo_train.small_config()
    from vidbot_jax.baselines.octo_train import samples_from_dataset

    ds = samples_from_dataset(tiny_dataset, cfg, lambda t: np.zeros((len(t), 384), np.float32))
    pred = octo.OctoPolicy(cfg).apply(params, jnp.asarray(ds.arrays["x"]), jnp.asarray(ds.arrays["text"]))
    assert pred.shape == (len(ds), cfg.waypoints, 3) and np.all(np.isfinite(np.asarray(pred)))
