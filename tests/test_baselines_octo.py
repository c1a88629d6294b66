"""Octo-style baseline: waypoint targets, resampling, both action heads, training on a dataset, release."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax.baselines import octo


def _zero_text(texts):
    return np.zeros((len(texts), 384), np.float32)


def test_targets_and_resampling_reproduce_a_smooth_trajectory():
    cfg = octo.OctoConfig(waypoints=16, horizon=80)
    s = np.linspace(0.0, 1.0, 80)[:, None]
    traj = jnp.asarray(np.array([0.1, 0.0, 1.0]) + np.hstack([0.3 * s, 0.1 * s ** 2, -0.2 * s]), jnp.float32)
    centroid = jnp.asarray([0.05, 0.02, 1.1])
    tgt = octo.targets(traj, centroid, cfg)
    assert tgt.shape == (16, 3)
    np.testing.assert_allclose(np.asarray(tgt[0] + centroid), np.asarray(traj[0]), atol=1e-6)
    back = centroid + octo.resample(tgt, 80)
    np.testing.assert_allclose(np.asarray(back), np.asarray(traj), atol=2e-3)  # piecewise-linear in s^2: mm


def test_ddpm_sampler_with_the_exact_noise_of_a_point_mass_returns_it():
    """The diffusion head's sampler: with the exact noise predictor of a point mass a0 it lands on a0."""
    cfg = octo.OctoConfig(diffusion_steps=20)
    a0 = jnp.asarray(np.random.default_rng(0).uniform(-1, 1, (3, 16, 3)), jnp.float32)
    ab = cfg.schedule.alphas_cumprod

    def eps_fn(a, ks):
        r = ab[ks][:, None, None]
        return (a - jnp.sqrt(r) * a0) / jnp.sqrt(1.0 - r)

    out = octo.ddpm_sample(eps_fn, a0.shape, jax.random.key(0), cfg)
    np.testing.assert_allclose(np.asarray(out), np.asarray(a0), atol=1e-4)


def test_unknown_head_is_rejected():
    with pytest.raises(ValueError, match="head"):
        octo.OctoConfig(head="flow")


@pytest.mark.parametrize("head", ["regression", "diffusion"])
def test_octo_trains_on_a_dataset_and_round_trips(tmp_path, tiny_dataset, head):
    from vidbot_jax import coarse
    from vidbot_jax.baselines import octo_train

    out = octo_train.train_octo_main(out_dir=tmp_path / "run", data=tiny_dataset, steps=20, batch_size=2,
                                     warmup_steps=1, log_every=10, small=True, progress=False,
                                     text_encoder=_zero_text, head=head)
    assert out["steps_done"] == 20 and np.isfinite(out["final"]["loss"]) and out["head"] == head
    cfg, params = octo_train.load_release(tmp_path / "run" / "release")
    assert cfg == octo_train.small_config(head)
    from vidbot_jax.data.loader import AffordanceDataset

    it = AffordanceDataset(str(tiny_dataset))[0]
    obs = coarse.Observation(rgb=jnp.asarray(it["rgb"])[None], depth=jnp.asarray(it["depth"])[None],
                             K=jnp.asarray(it["K"])[None], mask=jnp.asarray(it["object_mask"])[None],
                             bbox=jnp.asarray(it["object_box"], jnp.float32)[None], text=jnp.zeros((1, 384)))
    contact = jnp.asarray(it["trajectory"][0])[None]
    std = octo.plan(params, obs, contact, jax.random.key(0), cfg)
    own = octo.plan(params, obs, None, jax.random.key(0), cfg, standardise=False)
    assert std.shape == own.shape == (1, cfg.horizon, 3) and np.all(np.isfinite(np.asarray(own)))
    np.testing.assert_allclose(np.asarray(std[:, 0]), np.asarray(contact), atol=1e-6)  # standardised start
    np.testing.assert_allclose(np.asarray(std - std[:, :1]), np.asarray(own - own[:, :1]), atol=1e-5)  # same shape


def test_octo_waypoints_express_the_hinge_arc_and_too_few_do_not():
    """Octo's output (W waypoints resampled to H) can carry a curved trajectory: 16 waypoints of the true arc
    open the hinged door (T04); 2 waypoints (a straight line, what the direction-vector baselines execute) slip."""
    from envs.cameras import observe
    from envs.executor import Affordance, execute_cpu
    from envs.instance import build_task
    from envs.policies import oracle_affordance

    inst = build_task("T04", 0, "franka")
    obs = observe(inst, 0)
    gt = oracle_affordance(inst, obs.cam_from_world)
    centroid = jnp.asarray(gt.contact[0]) + 0.1  # any reference point: targets are relative to it
    results = {}
    for w in (16, 2):
        cfg = octo.OctoConfig(waypoints=w)
        traj = centroid + octo.resample(octo.targets(jnp.asarray(gt.trajectory[0]), centroid, cfg), cfg.horizon)
        aff = Affordance(gt.contact, gt.approach, np.asarray(traj)[None].astype(np.float32))
        results[w] = execute_cpu(inst, aff, obs.cam_from_world)
    assert bool(results[16].success[0])
    assert not bool(results[2].success[0])
