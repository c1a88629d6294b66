"""The left-right mirror augmentation: projections, crops, labels and TSDF lookups commute with it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax import coarse, geometry, tsdf
from vidbot_jax.affordance import object_crop
from vidbot_jax.train import augment, coarse_losses, synthetic_coarse
from vidbot_jax.train.coarse_step import CoarseTask
from vidbot_jax.train.fine_step import FineBatch, FineTask

H, W = 32, 56
TRUE, FALSE = jnp.array(True), jnp.array(False)


@pytest.fixture(scope="module")
def samples():
    cfg = synthetic_coarse.SyntheticConfig(height=H, width=W)
    return synthetic_coarse.make_samples(2, 0, cfg, text_encoder=synthetic_coarse.random_text_encoder())[0]


def _obs(samples, i=0) -> coarse.Observation:
    b = samples.batch(np.array([i]))
    return jax.tree.map(lambda a: jnp.asarray(a[0]), b.obs)


def test_projection_commutes_with_the_mirror():
    K = geometry.intrinsics_from_fovy(50.0, H, W).at[0, 2].add(3.3)  # an off-centre principal point
    pts = jax.random.uniform(jax.random.key(0), (20, 3), minval=jnp.array([-0.5, -0.3, 0.5]),
                             maxval=jnp.array([0.5, 0.3, 2.0]))
    uv, _ = geometry.project(pts, K)
    uv_m, _ = geometry.project(augment.mirror_points(pts, TRUE), augment.mirror_intrinsics(K, W, TRUE))
    np.testing.assert_allclose(uv_m[:, 0], W - 1 - uv[:, 0], atol=1e-4)
    np.testing.assert_allclose(uv_m[:, 1], uv[:, 1], atol=1e-4)
    np.testing.assert_array_equal(augment.mirror_points(pts, FALSE), pts)


def test_mirror_twice_is_the_identity_and_the_box_is_the_mirrored_mask_box(samples):
    obs = _obs(samples)
    m = augment.mirror_observation(obs, TRUE)
    np.testing.assert_array_equal(m.rgb, obs.rgb[:, ::-1])
    np.testing.assert_allclose(m.bbox, coarse.mask_bbox(np.asarray(m.mask)), atol=1e-6)
    back = augment.mirror_observation(m, TRUE)
    for a, b in zip(jax.tree.leaves(back), jax.tree.leaves(obs), strict=True):
        np.testing.assert_allclose(a, b, atol=1e-5)
    same = augment.mirror_observation(obs, FALSE)
    for a, b in zip(jax.tree.leaves(same), jax.tree.leaves(obs), strict=True):
        np.testing.assert_array_equal(a, b)


def test_coarse_labels_and_crops_of_a_mirrored_sample_are_the_mirrored_ones(samples):
    task = CoarseTask("goal", coarse.tiny_goal_config(H, W), coarse.tiny_contact_config())
    obs = _obs(samples)
    b = samples.batch(np.array([0]))
    gp, gv = jnp.asarray(b.goal_points[0]), jnp.asarray(b.goal_valid[0])
    cp, cv = jnp.asarray(b.contact_points[0]), jnp.asarray(b.contact_valid[0])
    obs_m = augment.mirror_observation(obs, TRUE)
    g = coarse_losses.goal_targets(obs, gp, gv, task.goal, task.loss_cfg, task.readout)
    g_m = coarse_losses.goal_targets(obs_m, augment.mirror_points(gp, TRUE), gv, task.goal, task.loss_cfg,
                                     task.readout)
    assert float(jnp.max(g["heatmap"])) > 0.5
    np.testing.assert_allclose(g_m["heatmap"], g["heatmap"][:, ::-1], atol=1e-5)
    np.testing.assert_allclose(g_m["x"], g["x"][:, ::-1], atol=1e-5)
    np.testing.assert_allclose(g_m["depth_residual"], g["depth_residual"], atol=1e-6)
    np.testing.assert_allclose(g_m["vf"][..., 0], -g["vf"][:, ::-1, 0], atol=1e-5)  # u flips, v stays
    c = coarse_losses.contact_targets(obs, cp, cv, task.contact, task.loss_cfg)
    c_m = coarse_losses.contact_targets(obs_m, augment.mirror_points(cp, TRUE), cv, task.contact, task.loss_cfg)
    np.testing.assert_allclose(c_m["x"], c["x"][:, ::-1], atol=1e-4)
    np.testing.assert_allclose(c_m["heatmap"], c["heatmap"][:, ::-1], atol=1e-5)
    np.testing.assert_allclose(object_crop(obs_m, 16), object_crop(obs, 16)[:, ::-1], atol=1e-5)


def test_a_mirrored_volume_answers_mirrored_queries(samples):
    obs = _obs(samples)
    vol = tsdf.tsdf_from_depth(obs.depth, obs.K, 16, unknown_free=True)
    vals, origin = augment.mirror_volume(vol.values, vol.origin, vol.voxel_size, TRUE)
    pts = geometry.backproject_depth(obs.depth, obs.K).reshape(-1, 3)[::7] * 0.97  # just in front of the surface
    q = tsdf.trilinear(vol.values, vol.origin, vol.voxel_size, pts)
    q_m = tsdf.trilinear(vals, origin, vol.voxel_size, augment.mirror_points(pts, TRUE))
    assert float(jnp.std(q)) > 0.01
    np.testing.assert_allclose(q_m, q, atol=1e-5)
    # and it is (up to the two grids' resampling) the volume fused from the mirrored depth
    obs_m = augment.mirror_observation(obs, TRUE)
    fused = tsdf.tsdf_from_depth(obs_m.depth, obs_m.K, 16, unknown_free=True)
    q_f = tsdf.trilinear(fused.values, fused.origin, fused.voxel_size, augment.mirror_points(pts, TRUE))
    assert float(jnp.median(jnp.abs(q_f - q))) < 0.05


def test_the_tasks_mirror_in_training_only(samples):
    batch = jax.tree.map(jnp.asarray, samples.batch(np.array([0, 1])))
    rng = jax.random.key(3)
    task = CoarseTask("goal", coarse.tiny_goal_config(H, W), coarse.tiny_contact_config(), mirror_probability=1.0)
    params = task.init_params(jax.random.key(0))
    mirrored = augment.mirror_coarse_batch(batch, rng, 1.0)
    off = CoarseTask("goal", task.goal, task.contact, mirror_probability=0.0)
    np.testing.assert_allclose(task.loss(params, batch, rng)[0], off.loss(params, mirrored, rng)[0], rtol=1e-5)
    np.testing.assert_allclose(task.loss(params, batch, None)[0], off.loss(params, batch, None)[0], rtol=1e-6)
    assert not np.allclose(task.loss(params, batch, rng)[0], off.loss(params, batch, rng)[0], rtol=1e-4)
    with pytest.raises(ValueError, match="mirror_probability"):
        CoarseTask("goal", mirror_probability=1.5)

    fb = FineBatch(traj=jnp.ones((2, 8, 3)) * jnp.array([0.1, 0.0, 1.0]), tsdf_values=jnp.zeros((2, 4, 4, 4)),
                   tsdf_origin=jnp.zeros((2, 3)), tsdf_voxel_size=jnp.ones((2,)),
                   object_crop=jnp.arange(2 * 4 * 4 * 3.0).reshape(2, 4, 4, 3), text_emb=jnp.zeros((2, 384)),
                   goal=jnp.array([[0.1, 0.2, 1.0]] * 2), contact=jnp.array([[0.3, 0.0, 1.0]] * 2))
    m = augment.mirror_fine_batch(fb, rng, 1.0)
    np.testing.assert_allclose(m.goal[:, 0], -0.1)
    np.testing.assert_allclose(m.contact[:, 0], -0.3)
    np.testing.assert_allclose(m.tsdf_origin[:, 0], -4.0)
    np.testing.assert_array_equal(m.object_crop, fb.object_crop[:, :, ::-1])
    unmirrored = augment.mirror_fine_batch(fb, rng, 0.0)
    np.testing.assert_array_equal(unmirrored.traj, fb.traj)
    with pytest.raises(ValueError, match="mirror_probability"):
        FineTask(mirror_probability=-0.1)
