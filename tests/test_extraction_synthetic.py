"""The clip renderer: its two-pass RGB / depth / geom-id output against ``mujoco.Renderer``'s three passes."""

import mujoco
import numpy as np
import pytest

from vidbot_jax.extraction import synthetic


def _three_pass_reference(rend: synthetic.ClipRenderer):
    """What ``ClipRenderer.render_all`` returned through ``mujoco.Renderer`` (one pass per output)."""
    mujoco.mj_kinematics(rend.model, rend.data)
    mujoco.mj_camlight(rend.model, rend.data)
    r = mujoco.Renderer(rend.model, height=rend.height, width=rend.width)
    try:
        r.update_scene(rend.data, camera=rend.camera, scene_option=rend.option)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        r.update_scene(rend.data, camera=rend.camera, scene_option=rend.option)
        depth = r.render().astype(np.float32)
        r.enable_segmentation_rendering()
        r.update_scene(rend.data, camera=rend.camera, scene_option=rend.option)
        seg = r.render()
    finally:
        r.close()
    geom = np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)
    far = rend.model.vis.map.zfar * rend.model.stat.extent
    depth[(depth >= 0.999 * far) | (geom < 0)] = 0.0
    return rgb, depth, geom


@pytest.fixture(scope="module")
def posed_renderer():
    cfg = synthetic.SyntheticConfig(num_frames=4, height=48, width=64)
    rng = np.random.default_rng(5)
    xml, assets, params = synthetic.build_scene(rng, cfg)
    model = mujoco.MjModel.from_xml_string(xml, assets)
    motion = synthetic.sample_motion(rng, cfg, params)
    target = 0.5 * (motion["hand"][0] + motion["hand"][-1])
    world_from_cam, _ = synthetic.sample_camera(rng, cfg, target)
    fovy = 60.0
    rend = synthetic.ClipRenderer(model, cfg.height, cfg.width)
    hand = model.body_mocapid[mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand")]
    rend.data.mocap_pos[hand] = motion["hand"][0]
    rend.data.mocap_quat[hand] = synthetic.mat_to_quat_wxyz(motion["R_hand"][0])
    rend.set_camera(world_from_cam[0], fovy)
    yield rend
    rend.close()


def test_two_pass_render_matches_three_pass_renderer(posed_renderer):
    rgb, depth, geom = posed_renderer.render_all()
    ref_rgb, ref_depth, ref_geom = _three_pass_reference(posed_renderer)
    assert rgb.shape == (48, 64, 3) and rgb.dtype == np.uint8
    assert depth.dtype == np.float32 and geom.dtype == np.int32
    np.testing.assert_array_equal(rgb, ref_rgb)
    np.testing.assert_array_equal(geom, ref_geom)
    np.testing.assert_allclose(depth, ref_depth, rtol=1e-6, atol=1e-7)
    # a real view: several geoms seen, metric depths of a table-top scene
    assert len(np.unique(geom[geom >= 0])) >= 3
    assert 0.1 < np.median(depth[depth > 0]) < 5.0


def test_render_is_repeatable_and_follows_the_scene(posed_renderer):
    model, data = posed_renderer.model, posed_renderer.data
    first = posed_renderer.render_all()
    again = posed_renderer.render_all()
    for a, b in zip(first, again, strict=True):
        np.testing.assert_array_equal(a, b)
    body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand")
    hand_geoms = np.nonzero(model.geom_bodyid == body)[0]
    assert np.isin(first[2], hand_geoms).sum() > 20  # the hand is in view
    saved = data.mocap_pos[model.body_mocapid[body]].copy()
    data.mocap_pos[model.body_mocapid[body]] = [0.0, 0.0, -5.0]  # the hand leaves the view
    try:
        _, depth, geom = posed_renderer.render_all()
    finally:
        data.mocap_pos[model.body_mocapid[body]] = saved
    assert not np.isin(geom, hand_geoms).any()
    was_hand = np.isin(first[2], hand_geoms)
    assert (depth[was_hand] > first[1][was_hand]).mean() > 0.9  # what was behind the hand is farther


def test_image_larger_than_the_offscreen_buffer_is_refused(posed_renderer):
    h = posed_renderer.model.vis.global_.offheight
    with pytest.raises(ValueError, match="offscreen buffer"):
        synthetic.ClipRenderer(posed_renderer.model, h + 1, 64)
