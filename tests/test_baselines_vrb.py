"""VRB baseline: label directions, RAM's normal-cluster lifting, the straight-line execution, training, release."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax import geometry
from vidbot_jax.baselines import vrb

K = jnp.array([[100.0, 0.0, 63.5], [0.0, 100.0, 47.5], [0.0, 0.0, 1.0]])
CFG = vrb.VrbConfig()


def test_label_direction_is_the_projected_post_contact_motion():
    s = jnp.linspace(0.0, 1.0, 80)[:, None]
    traj = jnp.array([0.0, 0.0, 1.0]) + s * jnp.array([0.0, -0.2, 0.0])  # upwards in the image (-v)
    d, valid = vrb.label_direction(traj, K, CFG)
    np.testing.assert_allclose(np.asarray(d), [0.0, -1.0], atol=1e-5)
    assert bool(valid)
    still = jnp.repeat(traj[:1], 80, axis=0)
    _, valid = vrb.label_direction(still, K, CFG)
    assert not bool(valid)  # no motion: no label


def _tilted_plane(h=96, w=128):
    """A plane through (0, 0, 1) with normal n facing the camera, tilted about the camera's y axis."""
    n = np.array([-np.sin(0.6), 0.0, -np.cos(0.6)])
    rays = np.asarray(geometry.backproject_depth(jnp.ones((h, w)), K))  # rays with z = 1
    t = (n @ np.array([0.0, 0.0, 1.0])) / (rays @ n)
    depth = t * rays[..., 2]
    return jnp.asarray(depth, jnp.float32), jnp.asarray(n, jnp.float32)


def test_lifting_picks_the_normal_cluster_aligned_with_the_2d_direction():
    depth, n = _tilted_plane()
    mask = jnp.zeros(depth.shape, bool).at[20:76, 30:100].set(True)
    c = jnp.array([0.0, 0.0, 1.0])
    uv0, _ = geometry.project(c[None], K)
    for sign in (1.0, -1.0):
        uv1, _ = geometry.project((c + sign * 0.05 * n)[None], K)
        d2 = (uv1 - uv0)[0] / jnp.linalg.norm(uv1 - uv0)
        d3, normal = vrb.lift_direction(depth, K, mask, c, d2, jax.random.key(0), CFG)
        assert float(d3 @ (sign * n)) > 0.99, (sign, d3)
        assert abs(float(normal @ n)) > 0.99


def test_straight_line_runs_from_the_contact():
    c, d = jnp.array([0.1, 0.0, 1.0]), jnp.array([0.0, 0.0, -1.0])
    tau = vrb.straight_line(c, d, jnp.float32(0.3), 80)
    np.testing.assert_allclose(np.asarray(tau[0]), np.asarray(c), atol=1e-6)
    np.testing.assert_allclose(np.asarray(tau[-1]), [0.1, 0.0, 0.7], atol=1e-6)


@pytest.fixture(scope="module")
def rendered():
    """Rendered views of a drawer (T06) and a hinged cabinet door (T04) with their oracle (ground truth)."""
    from envs.cameras import observe
    from envs.instance import build_task
    from envs.policies import oracle_affordance

    out = {}
    for tid in ("T06", "T04"):
        inst = build_task(tid, 0, "franka")
        obs = observe(inst, 0)
        out[tid] = (inst, obs, oracle_affordance(inst, obs.cam_from_world))
    return out


def _vrb_from_ground_truth(inst, obs, gt):
    """VRB's representation filled with ground truth (contact pixel, 2D direction of the true motion), then lifted
    and executed exactly as the baseline does: what a perfect VRB network would achieve."""
    from envs.scene import SEG_PART

    c = jnp.asarray(gt.contact[0])
    d2, _ = vrb.label_direction(jnp.asarray(gt.trajectory[0]), jnp.asarray(obs.K), CFG)
    mask = jnp.asarray(np.asarray(obs.seg) == SEG_PART)
    d3, _ = vrb.lift_direction(jnp.asarray(obs.depth), jnp.asarray(obs.K), mask, c, d2, jax.random.key(0), CFG)
    length = float(np.linalg.norm(gt.trajectory[0, -1] - gt.trajectory[0, 0]))
    tau = vrb.straight_line(c, d3, jnp.float32(length), CFG.horizon)
    from envs.executor import Affordance

    return Affordance(gt.contact, gt.approach, np.asarray(tau)[None].astype(np.float32)), np.asarray(d3)


def test_straight_line_lifting_solves_the_drawer_and_fails_the_hinged_door(rendered):
    """In line with the paper's discussion: a straight pull opens a drawer, not a hinged door (an arc)."""
    from envs.executor import execute_cpu

    inst, obs, gt = rendered["T06"]
    aff, d3 = _vrb_from_ground_truth(inst, obs, gt)
    true_dir = gt.trajectory[0, -1] - gt.trajectory[0, 0]
    assert float(d3 @ true_dir / np.linalg.norm(true_dir)) > 0.95  # the drawer normal: the pull direction
    assert bool(execute_cpu(inst, aff, obs.cam_from_world).success[0])
    inst, obs, gt = rendered["T04"]
    aff, _ = _vrb_from_ground_truth(inst, obs, gt)
    assert not bool(execute_cpu(inst, aff, obs.cam_from_world).success[0])


def test_vrb_trains_on_a_dataset_and_round_trips_its_release(tmp_path, tiny_dataset):
    from vidbot_jax.baselines import vrb_train

    out = vrb_train.train_vrb_main(out_dir=tmp_path / "run", data=tiny_dataset, steps=30, batch_size=2,
                                   warmup_steps=2, log_every=10, small=True, progress=False,
                                   text_encoder=lambda texts: np.zeros((len(texts), 384), np.float32))
    log = out["final"]
    assert np.isfinite(log["loss"]) and out["steps_done"] == 30
    cfg, params, length = vrb_train.load_release(tmp_path / "run" / "release")
    assert cfg == vrb_train.small_config() and 0.0 < length < 2.0
    with pytest.raises(FileNotFoundError, match="vrb.json"):
        vrb_train.load_release(tmp_path)


def test_own_contact_is_the_heatmap_peak_lifted_with_the_depth_there():
    """VRB without standardisation: the peak of its heatmap, wherever it is (no object mask), at the depth there."""
    from vidbot_jax import coarse, geometry

    h, w = 24, 32
    K = jnp.asarray([[30.0, 0, w / 2], [0, 30.0, h / 2], [0, 0, 1]], jnp.float32)
    depth = jnp.full((h, w), 0.8).at[:, :8].set(0.0)  # no depth in the left columns
    window = coarse.crop_window(jnp.asarray([4.0, 4.0, 20.0, 20.0]), coarse.ContactConfig(crop_size=16))
    grid = np.asarray(coarse.crop_pixel_grid(window, 16))
    prob = np.zeros((16, 16), np.float32)
    prob[9, 12] = 1.0
    prob[9, 0] = 2.0  # a higher peak where there is no depth: skipped
    c = np.asarray(vrb.heatmap_peak_contact(jnp.asarray(prob), window, depth, K))
    uv = np.round(grid[9, 12])
    want = np.asarray(geometry.backproject_pixels(jnp.asarray(grid[9, 12])[None], jnp.asarray([0.8]), K))[0]
    assert depth[int(uv[1]), int(uv[0])] > 0
    np.testing.assert_allclose(c, want, atol=1e-5)
