"""Coarse labels and read-out: heatmaps, the vector-field definition, EM, heatmap sampling, robust lifting."""

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax import geometry, heatmaps


def test_default_sigma_follows_opencv_kernel_rule():
    # 256x256: kernel int(256 / 3) = 85 -> sigma 0.3 * (42 - 1) + 0.8.
    assert heatmaps.default_sigma(256, 256) == pytest.approx(13.1)
    assert heatmaps.default_sigma(32, 32) == pytest.approx(0.3 * (5 - 1) + 0.8)  # kernel 10 -> 11


def test_gaussian_heatmap_matches_the_originals_blur_inside_its_kernel():
    h, w = 64, 64
    k = int(np.sqrt(h * w) / 3) | 1
    sigma = heatmaps.default_sigma(h, w)
    uv = jnp.array([[30.2, 25.7], [0.0, 0.0]])  # second label is padding
    heat = np.asarray(heatmaps.gaussian_heatmap(uv, jnp.array([True, False]), h, w, sigma))
    counts = np.zeros((h, w), np.float32)
    counts[26, 30] = 1.0  # round(uv) = (30, 26)
    ref = cv2.GaussianBlur(counts, (k, k), 0)
    ref /= ref.max()
    r = k // 2
    win = (slice(26 - r, 26 + r + 1), slice(30 - r, 30 + r + 1))
    np.testing.assert_allclose(heat[win], ref[win], atol=1e-5)
    assert heat.max() == pytest.approx(1.0) and heat[26, 30] == pytest.approx(1.0)


def test_gaussian_heatmap_without_labels_is_zero():
    heat = heatmaps.gaussian_heatmap(jnp.zeros((3, 2)), jnp.zeros((3,), bool), 8, 8, 2.0)
    assert float(jnp.max(heat)) == 0.0


def _vf_reference(labels: np.ndarray, h: int, w: int) -> np.ndarray:
    """The docstring's definition, by brute force."""
    out = np.zeros((h, w, 2))
    for v in range(h):
        for u in range(w):
            d = labels - np.array([u, v], float)
            n = int(np.argmin(np.sum(d * d, axis=1)))
            norm = np.linalg.norm(d[n])
            out[v, u] = d[n] / norm if norm > 0 else 0.0
    return out


def test_vector_field_points_to_the_nearest_label_pixel():
    h, w = 7, 9
    uv = jnp.array([[1.2, 1.9], [7.0, 5.4], [20.0, 3.0], [4.0, 4.0]])  # third is clipped to u = 8
    valid = jnp.array([True, True, True, False])  # fourth is padding
    vf = np.asarray(heatmaps.vector_field(uv, valid, h, w))
    labels = np.array([[1.0, 2.0], [7.0, 5.0], [8.0, 3.0]])
    np.testing.assert_allclose(vf, _vf_reference(labels, h, w), atol=1e-6)
    norms = np.linalg.norm(vf, axis=-1)
    for u, v in labels.astype(int):
        assert norms[v, u] == 0.0  # zero at label pixels
    mask = np.ones((h, w), bool)
    mask[labels[:, 1].astype(int), labels[:, 0].astype(int)] = False
    np.testing.assert_allclose(norms[mask], 1.0, atol=1e-6)  # unit elsewhere
    # The padded label at (4, 4) is ignored: pixel (4, 4) is not a label pixel, so its vector has unit length.
    assert norms[4, 4] == pytest.approx(1.0)
    # (du, dv) in pixel units: pixel (0, 2) -> label (1, 2) is +u.
    np.testing.assert_allclose(vf[2, 0], [1.0, 0.0], atol=1e-6)


def test_vector_field_without_labels_is_zero():
    vf = heatmaps.vector_field(jnp.zeros((2, 2)), jnp.zeros((2,), bool), 5, 6)
    assert float(jnp.max(jnp.abs(vf))) == 0.0


def test_em_recovers_a_known_two_component_mixture():
    rng = np.random.default_rng(0)
    n = 4000
    means = np.array([[12.0, 40.0], [45.0, 20.0]])
    stds = np.array([[2.0, 3.0], [4.0, 1.5]])
    weights = np.array([0.3, 0.7])
    comp = rng.choice(2, size=n, p=weights)
    x = means[comp] + rng.normal(size=(n, 2)) * stds[comp]
    fit = jax.jit(lambda x, k: heatmaps.fit_diag_gmm(x, k, 2, 50, 0.1))
    gmm = fit(jnp.asarray(x, jnp.float32), jax.random.PRNGKey(3))
    order = np.argsort(np.asarray(gmm.means)[:, 0])
    mu = np.asarray(gmm.means)[order]
    sd = np.sqrt(np.asarray(gmm.variances)[order])
    w = np.exp(np.asarray(gmm.log_weights))[order]
    print("EM mean error (px):", np.abs(mu - means).max(), "std rel error:", np.abs(sd / stds - 1).max(),
          "weight error:", np.abs(w - weights).max())
    np.testing.assert_allclose(mu, means, atol=0.3)
    np.testing.assert_allclose(sd, stds, rtol=0.08)
    np.testing.assert_allclose(w, weights, atol=0.03)
    # The density integrates to ~1 over a grid covering the data.
    g = np.stack(np.meshgrid(np.arange(-10, 70, 0.5), np.arange(-10, 70, 0.5)), -1).reshape(-1, 2)
    mass = float(jnp.sum(jnp.exp(heatmaps.gmm_log_prob(gmm, jnp.asarray(g, jnp.float32)))) * 0.25)
    assert mass == pytest.approx(1.0, abs=1e-3)
    s = np.asarray(heatmaps.sample_gmm(gmm, jax.random.PRNGKey(4), 20000))
    assert np.mean(s[:, 0] < 28) == pytest.approx(0.3, abs=0.02)


def test_draw_top_pixels_stays_in_the_top_fraction():
    rng = np.random.default_rng(1)
    heat = jnp.asarray(rng.random((20, 30)), jnp.float32)
    uv = np.asarray(heatmaps.draw_top_pixels(heat, jax.random.PRNGKey(0), 500, 0.05))
    thresh = np.sort(np.asarray(heat).ravel())[-30]  # 5% of 600 pixels
    vals = np.asarray(heat)[np.round(uv[:, 1]).astype(int), np.round(uv[:, 0]).astype(int)]
    assert np.all(vals >= thresh)
    assert np.all(np.abs(uv - np.round(uv)) <= 0.5)


def _tilted_plane_depth(K: np.ndarray, h: int, w: int) -> np.ndarray:
    """z-depth of the plane n . x = d with n = unit(0.2, -0.3, 1)."""
    n = np.array([0.2, -0.3, 1.0])
    n /= np.linalg.norm(n)
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    ray = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    return (1.1 / (ray @ n)).astype(np.float32)


def test_lifting_with_known_K_and_depth_returns_the_true_points():
    h, w = 40, 60
    K = np.asarray(geometry.intrinsics_from_fovy(60.0, h, w))
    depth = _tilted_plane_depth(K, h, w)
    rng = np.random.default_rng(2)
    pix = np.stack([rng.integers(3, w - 3, 50), rng.integers(3, h - 3, 50)], -1).astype(np.float32)
    true = np.asarray(geometry.backproject_pixels(jnp.asarray(pix), jnp.asarray(depth[pix[:, 1].astype(int),
                                                                                   pix[:, 0].astype(int)]), K))
    z, found = heatmaps.robust_depth(jnp.asarray(depth), jnp.asarray(pix), 5, 1e-3, 10.0, 3.0, 0.02, 0.0)
    pts = np.asarray(heatmaps.lift(jnp.asarray(pix), z, jnp.asarray(K)))
    assert bool(jnp.all(found))
    # A linear depth ramp over a symmetric window has its median at the centre pixel: exact.
    np.testing.assert_allclose(pts, true, atol=1e-5)
    # Camera-frame check against projection: the points project back onto their pixels.
    uv, _ = geometry.project(jnp.asarray(pts), jnp.asarray(K))
    np.testing.assert_allclose(np.asarray(uv), pix, atol=1e-3)


def test_robust_depth_ignores_holes_outliers_and_background():
    h, w = 20, 20
    depth = np.full((h, w), 0.8, np.float32)
    depth[:, 12:] = 1.9  # background right of column 12
    mask = np.zeros((h, w), bool)
    mask[:, :12] = True
    depth[9, 9] = 0.0  # hole at the query pixel
    depth[10, 10] = 0.0
    depth[8, 10] = 7.0  # flying pixel
    depth[10, 8] = 0.05  # spurious near reading
    uv = jnp.array([[9.0, 9.0], [11.0, 5.0], [40.0, 40.0]])
    z, found = heatmaps.robust_depth(jnp.asarray(depth), uv, 5, 0.1, 10.0, 3.0, 0.02, jnp.array(1.23),
                                     jnp.asarray(mask))
    np.testing.assert_allclose(np.asarray(z[:2]), [0.8, 0.8], atol=1e-6)  # (11, 5) straddles the edge
    assert not bool(found[2]) and float(z[2]) == pytest.approx(1.23)  # outside the image: fallback


def test_front_depth_reads_a_handle_before_its_panel_where_the_median_reads_the_panel():
    h, w = 20, 20
    depth = np.full((h, w), 1.50, np.float32)  # the panel
    depth[:, 10:12] = 1.47  # a 2-pixel handle standing 3 cm in front of it
    depth[:, 16:] = 0.60  # something nearer, outside the object mask
    depth[5, 5] = 0.0  # a hole
    mask = np.zeros((h, w), bool)
    mask[:, :16] = True
    uv = jnp.array([[8.0, 10.0], [5.0, 5.0], [14.0, 10.0], [50.0, 50.0]])
    args = (jnp.asarray(depth), uv, 5, 0.1, 10.0)
    z_med, _ = heatmaps.robust_depth(*args, 3.0, 0.02, jnp.array(1.23), jnp.asarray(mask))
    z, found = heatmaps.front_depth(*args, jnp.array(1.23), jnp.asarray(mask))
    assert float(z_med[0]) == pytest.approx(1.50)  # 2 handle pixels of 25: the median is the panel
    assert float(z[0]) == pytest.approx(1.47)  # the handle, two pixels away
    assert float(z[1]) == pytest.approx(1.50)  # the hole is skipped
    assert float(z[2]) == pytest.approx(1.50)  # the nearer background (column 16) is outside the mask
    assert bool(found[0]) and not bool(found[3]) and float(z[3]) == pytest.approx(1.23)  # off the image: fallback


def test_readout_config_refuses_an_unknown_contact_depth_mode():
    from vidbot_jax import coarse

    assert coarse.ReadoutConfig(contact_depth="front").contact_depth == "front"
    with pytest.raises(ValueError, match="contact_depth must be one of"):
        coarse.ReadoutConfig(contact_depth="nearest")
