"""coarse_cli.resize_samples: images, K and boxes resized consistently (a 3D label projects to the same place)."""

import numpy as np

from vidbot_jax.train.coarse_cli import resize_samples


def test_resize_keeps_projections_and_boxes_consistent():
    h, w = 32, 56
    K = np.array([[40.0, 0, (w - 1) / 2], [0, 40.0, (h - 1) / 2], [0, 0, 1]], np.float32)
    mask = np.zeros((h, w), bool)
    mask[8:16, 20:40] = True
    arrays = {"rgb": np.zeros((1, h, w, 3), np.uint8), "depth": np.ones((1, h, w), np.float32), "K": K[None],
              "mask": mask[None], "bbox": np.array([[19.5, 7.5, 39.5, 15.5]], np.float32)}
    out = resize_samples(arrays, 16, 28)
    assert out["rgb"].shape == (1, 16, 28, 3) and out["depth"].shape == (1, 16, 28) and out["mask"].shape == (1, 16, 28)
    p = np.array([0.1, -0.05, 1.0])
    uv0 = (K @ p)[:2] / p[2]
    uv1 = (out["K"][0] @ p)[:2] / p[2]
    np.testing.assert_allclose(uv1, (uv0 + 0.5) * 0.5 - 0.5, atol=1e-5)  # pixel centres at integers
    np.testing.assert_allclose(out["bbox"][0], [9.5, 3.5, 19.5, 7.5], atol=1e-6)
    ys, xs = np.nonzero(out["mask"][0])
    assert xs.min() >= 9 and xs.max() <= 19 and ys.min() >= 3 and ys.max() <= 7
