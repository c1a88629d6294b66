"""The baselines as policies (envs/baselines.py): own-contact snapping, registration of every variant."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest


def _plane(h=12, w=16, z=1.0):
    K = np.array([[20.0, 0, w / 2], [0, 20.0, h / 2], [0, 0, 1]], np.float32)
    depth = np.full((h, w), z, np.float32)
    mask = np.zeros((h, w), bool)
    mask[3:8, 5:11] = True
    return depth, K, mask


def test_snap_to_object_returns_the_nearest_observed_object_point():
    from envs.baselines import snap_to_object
    from vidbot_jax import geometry

    depth, K, mask = _plane()
    pts = np.asarray(geometry.backproject_depth(jnp.asarray(depth), jnp.asarray(K)))
    # above the masked pixel (row 5, col 7), 4 cm off the surface; and one far outside the mask (row 0, col 0)
    query = np.stack([pts[5, 7] + np.array([0.0, 0.0, -0.04]), pts[0, 0] - np.array([0.0, 0.0, 0.02])])
    out = np.asarray(snap_to_object(depth[None].repeat(2, 0), K[None].repeat(2, 0), mask[None].repeat(2, 0),
                                    query.astype(np.float32)))
    np.testing.assert_allclose(out[0], pts[5, 7], atol=1e-6)
    np.testing.assert_allclose(out[1], pts[3, 5], atol=1e-6)  # the mask's nearest corner, not the background


def test_every_baseline_is_registered_with_and_without_standardisation():
    from envs.policies import BASELINE_NAMES, get_policy

    for name in BASELINE_NAMES:
        assert get_policy(name) is not get_policy(name + "-nostd")
    assert get_policy("gapartnet-nostd").supported_tasks == get_policy("gapartnet").supported_tasks
    with pytest.raises(ValueError, match="unknown policy"):
        get_policy("vrb-nostd-nostd")


@pytest.fixture(scope="module")
def drawer():
    from envs.cameras import observe
    from envs.instance import build_task

    inst = build_task("T06", 0, "franka")
    return inst, observe(inst, 0)


@pytest.mark.slow  # loads the shipped checkpoints and compiles the full-size contact predictor (~2 min on CPU)
def test_registered_baseline_policies_answer_trials_and_groups(drawer):
    """``vidbot eval --policy NAME[-nostd]``: the shipped checkpoints load; one call answers all trials of a
    view (per-trial draws), ``many`` answers several views; own contacts lie on the observed object."""
    from envs.baselines import snap_to_object
    from envs.policies import BASELINE_NAMES, get_policy
    from envs.scene import SEG_OBJECT, SEG_PART

    inst, obs = drawer
    seg = np.asarray(obs.seg)
    mask = (seg == SEG_OBJECT) | (seg == SEG_PART)
    for name in BASELINE_NAMES:
        for variant in (name, name + "-nostd"):
            aff = get_policy(variant)(obs, inst, jax.random.key(0), trials=2)
            assert aff.contact.shape == (2, 3) and aff.trajectory.shape == (2, 80, 3), variant
            np.testing.assert_allclose(aff.trajectory[:, 0], aff.contact, atol=1e-5)  # every trajectory starts there
            assert np.all(np.isfinite(aff.trajectory)) and np.all(np.isfinite(aff.approach)), variant
            if variant.endswith("-nostd") and name != "vrb":  # VRB's own contact ignores the mask by design
                on = np.asarray(snap_to_object(obs.depth[None].repeat(2, 0), obs.K[None].repeat(2, 0),
                                               mask[None].repeat(2, 0), aff.contact))
                np.testing.assert_allclose(on, aff.contact, atol=1e-3)
    outs = get_policy("octo").many([obs, obs], inst, jax.random.key(1), top_k=3)
    assert len(outs) == 2 and outs[0].trajectory.shape == (3, 80, 3)
    assert get_policy("gapartnet").supported_tasks[-1] == "T09"
