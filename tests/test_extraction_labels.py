"""Labels (hand centre -> frame 0, Savitzky-Golay, H = 80, contact/goal), quality filter, stand-in noise."""

import numpy as np
import pytest

from vidbot_jax.extraction import labels, noise, quality, synthetic


def _flat_hand(T=6, H=48, W=64, z=0.8):
    """A hand square at constant depth in front of a wall; the camera translates along +x by 1 cm a frame."""
    K = np.array([[60.0, 0, (W - 1) / 2], [0, 60.0, (H - 1) / 2], [0, 0, 1]])
    depth = np.full((T, H, W), 1.5, np.float32)
    mask = np.zeros((T, H, W), bool)
    cfw = np.tile(np.eye(4), (T, 1, 1))
    for i in range(T):
        depth[i, 20:30, 28:38] = z
        mask[i, 20:30, 28:38] = True
        cfw[i, 0, 3] = -0.01 * i  # camera centre at x = +1 cm * i
    return depth, mask, K, cfw


def test_hand_centres_move_into_frame0():
    depth, mask, K, cfw = _flat_hand()
    lab = labels.extract_labels(depth, mask, K, cfw, cfg=labels.LabelConfig(hand_erode=0, min_hand_pixels=5))
    # the hand is fixed in each camera, so in frame 0 it moves with the camera: +1 cm per frame along x
    x0 = (32.5 - K[0, 2]) / K[0, 0] * 0.8
    np.testing.assert_allclose(lab.centres[:, 0], x0 + 0.01 * np.arange(6), atol=1e-6)
    np.testing.assert_allclose(lab.centres[:, 2], 0.8, atol=1e-6)
    assert lab.trajectory.shape == (80, 3) and lab.contact.shape == (100, 3) and lab.goal.shape == (100, 3)
    # a linear motion survives the Savitzky-Golay filter and the resampling exactly
    np.testing.assert_allclose(lab.trajectory[[0, -1], 0], [x0, x0 + 0.05], atol=1e-6)
    np.testing.assert_allclose(lab.contact[:, 2], 0.8)
    np.testing.assert_allclose(lab.goal[:, 0].mean(), x0 + 0.05, atol=2e-3)
    assert lab.goal_frame == 5


def test_depth_scale_correction_and_missing_frames():
    depth, mask, K, cfw = _flat_hand()
    ds = np.array([1.0, 1.1, 0.9, 1.0, 1.2, 1.0])
    mask[3] = False  # no hand in frame 3: interpolated
    lab = labels.extract_labels(depth * ds[:, None, None], mask, K, cfw, ds=ds,
                                cfg=labels.LabelConfig(hand_erode=0, min_hand_pixels=5))
    assert lab.hand_valid.tolist() == [True, True, True, False, True, True]
    np.testing.assert_allclose(lab.centres[[0, 1, 2, 4, 5], 2], 0.8, atol=1e-6)
    np.testing.assert_allclose(lab.trajectory[:, 2], 0.8, atol=1e-6)
    mask[0] = False
    with pytest.raises(ValueError, match="observation frame"):
        labels.extract_labels(depth, mask, K, cfw, cfg=labels.LabelConfig(hand_erode=0, min_hand_pixels=5))


def test_erosion_ignores_a_dilated_masks_background():
    depth, mask, K, cfw = _flat_hand(T=3)
    import cv2

    big = np.stack([cv2.dilate(m.astype(np.uint8), np.ones((5, 5), np.uint8)) > 0 for m in mask])
    c, ok = labels.hand_centres(depth, big, K, cfg=labels.LabelConfig(hand_erode=2))
    np.testing.assert_allclose(c[:, 2], 0.8, atol=1e-6)


def test_smooth_resample_removes_jitter():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 40)
    clean = np.stack([0.2 * t, 0.1 * t**2, 0.7 + 0 * t], -1)
    noisy = clean + rng.normal(0, 0.005, clean.shape)
    out = labels.smooth_resample(noisy, np.ones(40, bool), 80, 9, 2)
    ref = np.stack([np.interp(np.linspace(0, 39, 80), np.arange(40), clean[:, d]) for d in range(3)], -1)
    assert np.abs(out - ref).mean() < 0.6 * np.abs(noisy - clean).mean()


def test_quality_filter_reasons():
    T = 10
    ok = quality.assess(0.012, np.full(T, 500), np.ones(T, bool), 2, np.full(T, 100), np.ones(T), np.ones(T, bool))
    assert ok["passed"] and ok["quality"] == pytest.approx(1.2)
    bad = quality.assess(0.05, np.full(T, 10), np.ones(T, bool), 2, np.full(T, 3), np.exp(np.linspace(-1, 1, T)),
                         np.zeros(T, bool))
    assert not bad["passed"]
    assert set(bad["reasons"]) == {"loss", "few_frames", "few_hand_frames", "inconsistent_reference", "scale_spread"}
    broken_sfm = quality.assess(0.012, np.full(T, 500), np.ones(T, bool), 2, np.full(T, 100), np.ones(T),
                                np.ones(T, bool), landmark_mad=0.2)
    assert broken_sfm["reasons"] == ["sfm_inconsistent"]
    d_sfm = np.array([[1.0, 2.0, 3.0], [1.0, 1.5, 2.0]])
    w = np.ones_like(d_sfm, bool)
    # a per-frame scale error alone leaves no within-frame spread
    assert quality.landmark_log_mad(d_sfm, d_sfm * np.array([[1.1], [0.9]]), w) == pytest.approx(0.0, abs=1e-12)


def test_depth_standin_statistics():
    rng = np.random.default_rng(0)
    gt = np.full((30, 64, 64), 1.0, np.float32)
    gt[:, 20:40, 20:40] = 0.6
    d, rec = noise.metric_depth_standin(gt, rng)
    scales = np.array(rec["frame_scales"])
    assert 0.06 < np.log(scales).std() < 0.14
    holes = (d == 0).mean()
    assert 0.01 < holes < 0.05
    # away from edges and holes, noisy / gt is the frame scale times a smooth field within a few percent
    r = d[:, 5:15, 45:60] / gt[:, 5:15, 45:60] / scales[:, None, None]
    valid = d[:, 5:15, 45:60] > 0
    assert np.abs(np.median(r[valid]) - 1) < 0.01 and np.percentile(np.abs(r[valid] - 1), 95) < 0.06


def test_mask_noise_and_inpainting():
    rng = np.random.default_rng(0)
    m = np.zeros((8, 40, 40), bool)
    m[:, 10:30, 10:30] = True
    out, rec = noise.noisy_masks(m, rng, noise.MaskNoiseConfig(max_dilate=3, max_erode=2))
    for o, k in zip(out, rec["dilate_px"], strict=True):
        assert np.sign(int(o.sum()) - 400) == np.sign(k)
    img = np.full((40, 40, 3), 100, np.uint8)
    img[m[0]] = (250, 10, 10)
    inp = noise.inpaint_hand(img, m[0], dilate=2)
    assert np.abs(inp[m[0]].astype(int) - 100).max() < 20


def test_hand_region_fill_removes_the_hole_and_the_hand_depth():
    """Without a hand-less render, the observation frame's depth and mask are filled over the (dilated) hand."""
    depth = np.full((40, 40), 2.0, np.float32)
    obj = np.zeros((40, 40), bool)
    obj[10:30, 5:35] = True
    hand = np.zeros((40, 40), bool)
    hand[15:25, 15:25] = True  # in front of the object, inside its box
    depth[hand] = 1.6
    obj_holed = obj & ~hand
    d0, m0 = noise.fill_hand_region(depth, obj_holed, hand, dilate=2, radius=5.0)
    assert np.abs(d0[hand] - 2.0).max() < 0.02 and (d0[:12] == depth[:12]).all()  # away from the dilated hand
    assert m0[hand].all() and not m0[:8].any()  # the hole is closed; nothing is added outside the object's box


def test_synthetic_clip_ground_truth_is_consistent():
    cfg = synthetic.SyntheticConfig(num_frames=4, height=64, width=80, texture_size=64)
    clip = synthetic.make_clip(5, cfg)
    assert clip.rgb.shape == (4, 64, 80, 3) and clip.hand_mask.any(axis=(1, 2)).all()
    # hand pixels back-project to points within a few cm of the palm centre (GT depth, GT pose, K agree)
    for i in (0, 3):
        pts = labels.hand_points(clip.depth[i], clip.hand_mask[i], clip.K, labels.LabelConfig(hand_erode=0,
                                                                                            min_hand_pixels=1))
        R, t = clip.cam_from_world[i, :3, :3], clip.cam_from_world[i, :3, 3]
        world = (pts - t) @ R
        assert np.linalg.norm(np.median(world, 0) - clip.hand_world[i]) < 0.06
    # the clean frame 0 has no hand and equals the render elsewhere; so do its depth and object mask
    assert np.abs(clip.rgb0_clean[~clip.hand_mask[0]].astype(int) - clip.rgb[0][~clip.hand_mask[0]]).mean() < 3
    away = ~clip.hand_mask[0]
    assert np.abs(clip.depth0_clean[away] - clip.depth[0][away]).max() < 1e-4
    assert (clip.object_mask0_clean[away] == clip.object_mask[0][away]).all()
    assert (clip.depth0_clean[clip.hand_mask[0]] > clip.depth[0][clip.hand_mask[0]]).mean() > 0.9
