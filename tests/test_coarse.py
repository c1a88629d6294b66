"""Coarse predictors: shapes, sizes, crops, input validation, and the jitted batched read-out."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax import coarse, geometry
from vidbot_jax.train import batches, synthetic_coarse

GOAL = coarse.tiny_goal_config()
CONTACT = coarse.tiny_contact_config()
MAX_CHECKPOINT_BYTES = 30e6


def _random_params(init, cfg, seed: int):
    """Parameters of the right shapes filled on the host (no compilation; values only need to be generic)."""
    shapes = jax.eval_shape(lambda k: init(cfg, k), jax.random.PRNGKey(0))
    rng = np.random.default_rng(seed)
    return jax.tree_util.tree_map(lambda s: jnp.asarray(0.1 * rng.standard_normal(s.shape), s.dtype), shapes)


def _fake_text(texts):
    return np.ones((len(texts), coarse.TEXT_DIM), np.float32) / np.sqrt(coarse.TEXT_DIM)


@pytest.fixture(scope="module")
def samples():
    cfg = synthetic_coarse.SyntheticConfig(height=GOAL.height, width=GOAL.width, points_per_label=16)
    ds, _ = synthetic_coarse.make_samples(2, 5, cfg, text_encoder=synthetic_coarse.random_text_encoder())
    return ds


def test_default_models_fit_a_shippable_checkpoint():
    for cfg, init in ((coarse.GoalConfig(), coarse.init_goal), (coarse.ContactConfig(), coarse.init_contact)):
        shapes = jax.eval_shape(lambda k, c=cfg, f=init: f(c, k), jax.random.PRNGKey(0))
        n = coarse.param_count(shapes)
        print(type(cfg).__name__, n, "params", 4 * n / 1e6, "MB float32")
        assert 4 * n <= MAX_CHECKPOINT_BYTES


def test_output_shapes():
    key = jax.random.PRNGKey(0)
    gp = jax.eval_shape(lambda k: coarse.init_goal(GOAL, k), key)
    out = jax.eval_shape(lambda p: coarse.apply_goal(p, GOAL, jnp.zeros((3, 32, 56, 4)), jnp.zeros((3, 4)),
                                                     jnp.zeros((3, 384))), gp)
    assert out["heatmap_logit"].shape == (3, 32, 56) and out["vf"].shape == (3, 32, 56, 2)
    assert out["depth_residual"].shape == (3, 32, 56)
    cp = jax.eval_shape(lambda k: coarse.init_contact(CONTACT, k), key)
    out = jax.eval_shape(lambda p: coarse.apply_contact(p, CONTACT, jnp.zeros((3, 32, 32, 3)), jnp.zeros((3, 384))),
                         cp)
    assert out["heatmap_logit"].shape == (3, 32, 32) and out["vf"].shape == (3, 32, 32, 2)
    with pytest.raises(ValueError, match="goal input must be 32x56"):
        jax.eval_shape(lambda p: coarse.apply_goal(p, GOAL, jnp.zeros((1, 32, 64, 4)), jnp.zeros((1, 4)),
                                                   jnp.zeros((1, 384))), gp)
    with pytest.raises(ValueError, match="divisible"):
        coarse.GoalConfig(height=250)


def test_crop_window_round_trip_and_intrinsics():
    bbox = jnp.array([10.5, 4.5, 30.5, 14.5])
    win = coarse.crop_window(bbox, CONTACT)
    # Square of side 1.5 * 20 = 30 centred on the box.
    np.testing.assert_allclose(np.asarray(win.origin), [5.5, -5.5])
    np.testing.assert_allclose(float(win.scale), 30 / 32)
    uv = jnp.array([[12.3, 7.1], [0.0, 0.0]])
    np.testing.assert_allclose(np.asarray(win.to_image(win.to_crop(uv))), np.asarray(uv), atol=1e-5)
    # The crop's K projects points where the window maps their full-image projections.
    K = geometry.intrinsics_from_fovy(60.0, 32, 56)
    pts = jnp.array([[0.05, -0.02, 1.0], [-0.1, 0.03, 0.7]])
    uv_full, _ = geometry.project(pts, K)
    uv_crop, _ = geometry.project(pts, win.intrinsics(K))
    np.testing.assert_allclose(np.asarray(uv_crop), np.asarray(win.to_crop(uv_full)), atol=1e-4)


def test_contact_input_is_the_masked_crop(samples):
    obs = batches.to_device(samples.batch(np.arange(1))).obs
    o = jax.tree_util.tree_map(lambda a: a[0], obs)
    x, win = coarse.contact_input(o, CONTACT)
    assert x.shape == (32, 32, 3)
    grid = np.asarray(coarse.crop_pixel_grid(win, 32))
    m = np.asarray(o.mask)
    ij = np.clip(np.round(grid).astype(int), 0, [m.shape[1] - 1, m.shape[0] - 1])
    outside = ~m[ij[..., 1], ij[..., 0]]
    # Far from the mask (all four bilinear neighbours outside) the crop is exactly 0 (the mean colour).
    far = outside & ~np.pad(np.asarray(m), 1)[ij[..., 1], ij[..., 0]]
    assert np.all(np.asarray(x)[far] == 0.0)
    assert np.abs(np.asarray(x)[~outside]).sum() > 0


def test_bad_inputs_raise_clear_errors(samples):
    a = samples.arrays
    rgb, depth, K, mask = a["rgb"][0], a["depth"][0], a["K"][0], a["mask"][0]
    kw = {"goal_cfg": GOAL, "text_encoder": _fake_text}
    obs = coarse.make_observation(rgb, depth, K, "open the drawer", mask=mask, **kw)
    assert obs.rgb.shape == (1, 32, 56, 3) and obs.text.shape == (1, 384)
    cases = [
        (dict(instruction=""), "instruction is empty"),
        (dict(instruction="   "), "instruction is empty"),
        (dict(bbox=[60.0, 2.0, 70.0, 9.0]), "bbox .* outside"),
        (dict(bbox=[-20.0, -9.0, -3.0, -1.0]), "bbox .* outside"),
        (dict(bbox=[5.0, 5.0, 5.0, 9.0]), "bbox has zero area"),
        (dict(bbox=[5.0, 9.0, 8.0, 2.0]), "bbox has zero area"),
        (dict(bbox=[1.0, 2.0, 3.0]), "bbox must be 4 numbers"),
        (dict(rgb=np.zeros((32, 64, 3), np.uint8)), "rgb must be a 32x56x3"),
        (dict(rgb=np.zeros((32, 56), np.uint8)), "rgb must be a 32x56x3"),
        (dict(depth=np.zeros((31, 56), np.float32)), "depth must be 32x56"),
        (dict(K=np.zeros((3, 3))), "K must have positive focal"),
        (dict(mask=np.zeros((32, 56), bool)), "mask is empty"),
        (dict(depth=np.zeros((32, 56), np.float32)), "depth has no valid pixel on the object"),
    ]
    for change, msg in cases:
        args = {"rgb": rgb, "depth": depth, "K": K, "instruction": "open the drawer", "mask": mask, "bbox": None}
        args.update(change)
        with pytest.raises(ValueError, match=msg):
            coarse.make_observation(args.pop("rgb"), args.pop("depth"), args.pop("K"), args.pop("instruction"),
                                    **args, **kw)
    # Edge-convention boxes ([0, W]) are accepted and clipped to the image extent.
    np.testing.assert_allclose(coarse.check_bbox([0, 0, 56, 32], 32, 56), [0, 0, 55.5, 31.5])


def test_predict_coarse_batched_jitted(samples):
    gp = _random_params(coarse.init_goal, GOAL, 0)
    cp = _random_params(coarse.init_contact, CONTACT, 1)
    obs = batches.to_device(samples.batch(np.arange(2))).obs
    pred = coarse.predict_coarse(gp, cp, obs, jax.random.PRNGKey(1), goal_cfg=GOAL, contact_cfg=CONTACT)
    n = coarse.ReadoutConfig().num_samples
    assert pred.contact.points.shape == (2, n, 3) and pred.goal.points.shape == (2, n, 3)
    assert pred.contact.best.shape == (2, 3) and pred.goal.best.shape == (2, 3)
    assert pred.contact.gmm.means.shape == (2, 4, 2) and pred.goal.gmm.means.shape == (2, 1, 2)
    for ps in (pred.contact, pred.goal):
        assert bool(jnp.all(jnp.isfinite(ps.points)))
        i = jnp.argmax(ps.log_prob, axis=1)
        np.testing.assert_allclose(np.asarray(ps.best), np.asarray(ps.points[jnp.arange(2), i]))
    # Goal depth = start depth + predicted residual at the sample; contacts sit on observed depth.
    uv = np.asarray(pred.goal.uv)
    assert np.all((uv >= -0.5) & (uv <= np.array([55.5, 31.5])))
    found = np.asarray(pred.contact.depth_found)
    assert found.mean() > 0.9
    # Same key -> same result (the read-out is deterministic given its key); another key -> other samples.
    again = coarse.predict_coarse(gp, cp, obs, jax.random.PRNGKey(1), goal_cfg=GOAL, contact_cfg=CONTACT)
    np.testing.assert_array_equal(np.asarray(again.contact.points), np.asarray(pred.contact.points))
    other = coarse.predict_coarse(gp, cp, obs, jax.random.PRNGKey(2), goal_cfg=GOAL, contact_cfg=CONTACT)
    assert not np.allclose(np.asarray(other.goal.uv), uv)


def test_contact_readout_stays_on_the_object_mask():
    """A heatmap whose strongest blob lies off the object (where the masked input carries no information) still
    gives a best contact on the object mask, with the observed depth there."""
    h, w, s = 40, 60, 32
    depth = jnp.full((h, w), 2.0).at[10:30, 20:40].set(1.0)  # the object is nearer
    mask = jnp.zeros((h, w), bool).at[10:30, 20:40].set(True)
    K = jnp.array([[50.0, 0, 29.5], [0, 50.0, 19.5], [0, 0, 1]])
    window = coarse.CropWindow(origin=jnp.array([10.0, 0.0]), scale=jnp.array(40.0 / s))
    grid = np.asarray(coarse.crop_pixel_grid(window, s))
    uv_on = np.array([25.0, 20.0])  # on the object
    uv_off = np.array([45.0, 35.0])  # off it (background)
    d_on = np.sum((grid - uv_on) ** 2, -1)
    d_off = np.sum((grid - uv_off) ** 2, -1)
    prob = jnp.asarray(0.4 * np.exp(-d_on / 4.0) + 0.9 * np.exp(-d_off / 4.0))
    r = coarse.ReadoutConfig()
    out = coarse.readout_contact(prob, window, depth, mask, jnp.asarray(1.5), K, jax.random.key(0), r)
    best = np.asarray(out.best_uv)
    assert np.linalg.norm(best - uv_on) < 3.0, best
    assert abs(float(out.best[2]) - 1.0) < 1e-5
