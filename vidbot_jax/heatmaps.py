"""Coarse-stage labels and read-out: Gaussian heatmaps, nearest-label vector fields, diagonal GMMs fitted by EM,
heatmap sampling and robust lifting of pixels to 3D (DESIGN §3, paper §3.3.1 and §3.3.4).

Conventions (as ``vidbot_jax.geometry``): pixels ``(u, v)`` = (column, row) with pixel ``[i, j]`` centred at
``(j, i)``; camera frame OpenCV, metres, z-depth. Everything is pure jnp (jit/vmap friendly) with static shapes;
variable-size label sets are padded and carry a ``valid`` mask.

Label pixels. A label point (camera frame) is projected with K; its *label pixel* is the nearest pixel centre,
``round(uv)``, clipped into the image (so labels that leave the frame pile up at the border, as in the original
implementation; points behind the camera are dropped).

Heatmap. ``H(p) = sum_n exp(-|p - q_n|^2 / (2 sigma^2))`` over label pixels ``q_n`` (duplicates add), divided by
its maximum: what the original computed by accumulating label counts into an image and Gaussian-blurring it
(``cv2.GaussianBlur`` with kernel ``k = int(sqrt(H W) / 3)``, made odd, and OpenCV's default
``sigma = 0.3 ((k - 1) / 2 - 1) + 0.8``); here without the kernel truncation.

Vector field. For each pixel ``p``: ``q* = argmin_n |q_n - p|`` over valid label pixels (ties: lowest n), and
``V(p) = (q* - p) / |q* - p|``, a unit (du, dv) vector in pixel units pointing at the nearest label pixel; ``V = 0``
at label pixels themselves and everywhere when there is no valid label.
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
from flax import struct

from vidbot_jax import geometry

Array = jax.Array

# The original's heatmap kernel: k = int(sqrt(H * W) / KERNEL_RATIO).
DEFAULT_KERNEL_RATIO = 3.0
# Rows of the image processed together when computing a vector field (bounds memory to rows * W * N floats).
VF_ROW_CHUNK = 16
# MAD -> standard deviation for normally distributed values.
MAD_TO_STD = 1.4826
# A GMM component whose total responsibility is below this fraction of the data keeps its parameters.
DEAD_COMPONENT_FRACTION = 1e-6
# Floor inside logs of probabilities/weights (avoids log(0) = -inf in categorical draws).
LOG_FLOOR = 1e-30


# ----------------------------------------------------------------------------------------------------------
# Labels
# ----------------------------------------------------------------------------------------------------------


def opencv_sigma(kernel_size: int) -> float:
    """OpenCV's Gaussian sigma for a kernel size when sigma is left 0: ``0.3 ((k - 1) / 2 - 1) + 0.8``."""
    return 0.3 * ((kernel_size - 1) * 0.5 - 1.0) + 0.8


def default_sigma(height: int, width: int, kernel_ratio: float = DEFAULT_KERNEL_RATIO) -> float:
    """Heatmap sigma (pixels) of the original: kernel ``int(sqrt(H W) / kernel_ratio)`` made odd -> OpenCV sigma.

    256x256 -> kernel 85, sigma 13.1 px; 256x448 -> kernel 113, sigma 17.3 px; 32x32 -> kernel 11, sigma 2.0 px.
    """
    k = int(math.sqrt(height * width) / kernel_ratio)
    if k % 2 == 0:
        k += 1
    return opencv_sigma(k)


def project_labels(points: Array, K: Array, valid: Array | None = None) -> tuple[Array, Array]:
    """Label points (N, 3) camera frame -> (uv (N, 2) continuous pixels, valid (N,) bool: given and in front)."""
    uv, in_front = geometry.project(points, K)
    return uv, in_front if valid is None else (in_front & valid)


def label_pixels(uv: Array, height: int, width: int) -> Array:
    """(N, 2) continuous pixels -> (N, 2) float pixel centres ``round(uv)`` clipped into the image."""
    q = jnp.round(uv)
    return jnp.stack([jnp.clip(q[..., 0], 0, width - 1), jnp.clip(q[..., 1], 0, height - 1)], axis=-1)


def gaussian_heatmap(uv: Array, valid: Array, height: int, width: int, sigma: float) -> Array:
    """(H, W) float32 in [0, 1] (max 1 unless there is no valid label, then all 0); see the module docstring.

    Separable: ``sum_n g(u - qu_n) g(v - qv_n)`` as one (N, H) x (N, W) contraction, O(N (H + W) + H W N).
    """
    q = label_pixels(uv, height, width)
    w = valid.astype(jnp.float32)
    gu = jnp.exp(-0.5 * ((jnp.arange(width, dtype=jnp.float32)[None, :] - q[:, :1]) / sigma) ** 2)  # (N, W)
    gv = jnp.exp(-0.5 * ((jnp.arange(height, dtype=jnp.float32)[None, :] - q[:, 1:]) / sigma) ** 2)  # (N, H)
    heat = jnp.einsum("n,nh,nw->hw", w, gv, gu)
    peak = jnp.max(heat)
    return jnp.where(peak > 0, heat / jnp.where(peak > 0, peak, 1.0), 0.0)


def vector_field(uv: Array, valid: Array, height: int, width: int) -> Array:
    """(H, W, 2) float32 unit vectors (du, dv) from each pixel to its nearest label pixel; see the module docstring.

    Exact nearest neighbour over all N labels, computed ``VF_ROW_CHUNK`` image rows at a time.
    """
    q = label_pixels(uv, height, width)  # (N, 2)
    us = jnp.arange(width, dtype=jnp.float32)

    def row(v: Array) -> Array:  # one image row -> (W, 2)
        du = q[None, :, 0] - us[:, None]  # (W, N)
        dv = jnp.broadcast_to(q[None, :, 1] - v, du.shape)
        d2 = jnp.where(valid[None, :], du * du + dv * dv, jnp.inf)
        n = jnp.argmin(d2, axis=1)  # first minimum: ties go to the lowest index
        vec = jnp.stack([jnp.take_along_axis(du, n[:, None], 1)[:, 0], jnp.take_along_axis(dv, n[:, None], 1)[:, 0]],
                        axis=-1)
        norm = jnp.sqrt(jnp.sum(vec * vec, axis=-1, keepdims=True))
        unit = vec / jnp.where(norm > 0, norm, 1.0)
        return jnp.where(jnp.any(valid) & (norm > 0), unit, 0.0)

    rows = jnp.arange(height, dtype=jnp.float32)
    return jax.lax.map(row, rows, batch_size=min(VF_ROW_CHUNK, height))


# ----------------------------------------------------------------------------------------------------------
# Diagonal Gaussian mixtures
# ----------------------------------------------------------------------------------------------------------


@struct.dataclass
class DiagGMM:
    """A mixture of K axis-aligned Gaussians in D dimensions.

    Attributes:
      log_weights: (K,) log mixture weights (logsumexp = 0).
      means: (K, D).
      variances: (K, D) per-axis variances (> 0).
    """

    log_weights: Array
    means: Array
    variances: Array


def _component_log_prob(gmm: DiagGMM, x: Array) -> Array:
    """(N, D) -> (N, K) log N(x | mu_k, diag var_k) + log w_k."""
    d = x.shape[-1]
    diff = x[:, None, :] - gmm.means[None]
    maha = jnp.sum(diff * diff / gmm.variances[None], axis=-1)
    log_det = jnp.sum(jnp.log(gmm.variances), axis=-1)
    return gmm.log_weights[None] - 0.5 * (maha + log_det[None] + d * jnp.log(2.0 * jnp.pi))


def gmm_log_prob(gmm: DiagGMM, x: Array) -> Array:
    """Log density (N,) of points (N, D)."""
    return jax.nn.logsumexp(_component_log_prob(gmm, x), axis=-1)


def _farthest_point_init(x: Array, w: Array, key: Array, k: int) -> Array:
    """K initial means: a random weighted point, then repeatedly the (weighted) point farthest from those chosen."""
    first = jax.random.categorical(key, jnp.log(jnp.maximum(w, LOG_FLOOR)))
    d2 = jnp.sum((x - x[first]) ** 2, axis=-1)
    d2 = jnp.where(w > 0, d2, -1.0)

    def body(i, carry):
        idx, d2 = carry
        nxt = jnp.argmax(d2)
        idx = idx.at[i].set(nxt)
        d2 = jnp.where(w > 0, jnp.minimum(d2, jnp.sum((x - x[nxt]) ** 2, axis=-1)), -1.0)
        return idx, d2

    idx = jnp.zeros((k,), jnp.int32).at[0].set(first)
    idx, _ = jax.lax.fori_loop(1, k, body, (idx, d2))
    return x[idx]


def fit_diag_gmm(
    x: Array,
    key: Array,
    n_components: int,
    n_iters: int,
    min_variance: float,
    weights: Array | None = None,
) -> DiagGMM:
    """Fits a diagonal GMM to points x (N, D) by EM with a fixed number of iterations (jittable).

    Initialisation: farthest-point means (starting from a random point drawn with ``key``), the data's variance
    for every component, equal weights. ``min_variance`` floors every variance (avoids collapse onto duplicated
    points). ``weights`` (N,) >= 0 weight the points (e.g. a validity mask); a component that loses all its
    responsibility keeps its previous parameters.
    """
    n, d = x.shape
    w = jnp.ones((n,), x.dtype) if weights is None else weights.astype(x.dtype)
    wsum = jnp.maximum(jnp.sum(w), 1e-12)
    mean_all = jnp.sum(w[:, None] * x, 0) / wsum
    var_all = jnp.maximum(jnp.sum(w[:, None] * (x - mean_all) ** 2, 0) / wsum, min_variance)
    gmm = DiagGMM(
        log_weights=jnp.full((n_components,), -jnp.log(float(n_components)), x.dtype),
        means=_farthest_point_init(x, w, key, n_components),
        variances=jnp.broadcast_to(var_all, (n_components, d)),
    )

    def step(_, g: DiagGMM) -> DiagGMM:
        lp = _component_log_prob(g, x)
        resp = jnp.exp(lp - jax.nn.logsumexp(lp, axis=-1, keepdims=True)) * w[:, None]  # (N, K)
        nk = jnp.sum(resp, axis=0)  # (K,)
        alive = nk > DEAD_COMPONENT_FRACTION * wsum
        nk_safe = jnp.where(alive, nk, 1.0)
        means = jnp.einsum("nk,nd->kd", resp, x) / nk_safe[:, None]
        var = jnp.einsum("nk,nkd->kd", resp, (x[:, None, :] - means[None]) ** 2) / nk_safe[:, None]
        means = jnp.where(alive[:, None], means, g.means)
        var = jnp.where(alive[:, None], jnp.maximum(var, min_variance), g.variances)
        log_w = jnp.log(jnp.maximum(nk, LOG_FLOOR) / wsum)
        log_w = log_w - jax.nn.logsumexp(log_w)
        return DiagGMM(log_weights=log_w, means=means, variances=var)

    return jax.lax.fori_loop(0, n_iters, step, gmm)


def sample_gmm(gmm: DiagGMM, key: Array, n: int) -> Array:
    """Draws n points (n, D) from the mixture."""
    k_comp, k_noise = jax.random.split(key)
    comp = jax.random.categorical(k_comp, gmm.log_weights, shape=(n,))
    z = jax.random.normal(k_noise, (n, gmm.means.shape[-1]), gmm.means.dtype)
    return gmm.means[comp] + z * jnp.sqrt(gmm.variances[comp])


# ----------------------------------------------------------------------------------------------------------
# Heatmap read-out
# ----------------------------------------------------------------------------------------------------------


def draw_top_pixels(heatmap: Array, key: Array, n_draws: int, top_fraction: float) -> Array:
    """Draws n_draws pixel positions (n_draws, 2) (u, v) from the top ``top_fraction`` of a heatmap.

    Only the ``ceil(top_fraction * H * W)`` highest pixels are kept; among them a pixel is drawn with probability
    proportional to its value, and the position is jittered uniformly within the pixel (a pixel stands for its
    area, which also keeps fitted variances away from zero).
    """
    h, w = heatmap.shape
    k = max(1, math.ceil(top_fraction * h * w))
    vals, idx = jax.lax.top_k(heatmap.reshape(-1), k)
    k_pick, k_jit = jax.random.split(key)
    pick = jax.random.categorical(k_pick, jnp.log(jnp.maximum(vals, LOG_FLOOR)), shape=(n_draws,))
    flat = idx[pick]
    uv = jnp.stack([(flat % w).astype(jnp.float32), (flat // w).astype(jnp.float32)], axis=-1)
    return uv + jax.random.uniform(k_jit, uv.shape, minval=-0.5, maxval=0.5)


def window_pixels(depth: Array, uv: Array, window: int, min_depth: float, max_depth: float,
                  mask: Array | None = None) -> tuple[Array, Array]:
    """The ``window x window`` depth values around ``round(uv)`` (N, 2) -> (values (N, window^2), valid (N,
    window^2)). Valid: inside the image, depth in ``(min_depth, max_depth]`` (0 marks a hole) and, if ``mask``
    (H, W) bool is given and any window pixel is in it, inside the mask."""
    h, w = depth.shape
    r = window // 2
    offs = jnp.arange(-r, r + 1)
    dv, du = jnp.meshgrid(offs, offs, indexing="ij")
    c = jnp.round(uv).astype(jnp.int32)
    us = c[:, 0:1] + du.reshape(1, -1)
    vs = c[:, 1:2] + dv.reshape(1, -1)
    inside = (us >= 0) & (us < w) & (vs >= 0) & (vs < h)
    ui, vi = jnp.clip(us, 0, w - 1), jnp.clip(vs, 0, h - 1)
    d = depth[vi, ui]
    ok = inside & (d > min_depth) & (d <= max_depth)
    if mask is not None:
        in_mask = ok & mask[vi, ui]
        ok = jnp.where(jnp.any(in_mask, axis=-1, keepdims=True), in_mask, ok)
    return d, ok


def front_depth(depth: Array, uv: Array, window: int, min_depth: float, max_depth: float, fallback: Array,
                mask: Array | None = None) -> tuple[Array, Array]:
    """The nearest valid depth in the ``window x window`` pixels around each ``round(uv)`` (N, 2) -> (z (N,)
    metres, found (N,) bool); valid as in :func:`window_pixels` (the object mask preferred). ``fallback``
    (scalar or (N,)) where the window has no valid pixel.

    Unlike :func:`robust_depth`'s median this reads a thin part in front of a larger surface (a handle before
    its panel) when the pixel lies just beside it; it has no outlier rejection, so it suits clean or
    mask-gated depth (a flying pixel in front of the object wins)."""
    d, ok = window_pixels(depth, uv, window, min_depth, max_depth, mask)
    z = jnp.min(jnp.where(ok, d, jnp.inf), axis=-1)
    found = jnp.any(ok, axis=-1)
    return jnp.where(found, z, jnp.broadcast_to(fallback, z.shape)), found


def masked_median(values: Array, mask: Array) -> tuple[Array, Array]:
    """Median of values[mask] along the last axis -> (median, count); median is 0 where count is 0."""
    n = jnp.sum(mask, axis=-1)
    s = jnp.sort(jnp.where(mask, values, jnp.inf), axis=-1)
    lo = jnp.clip((n - 1) // 2, 0, values.shape[-1] - 1)
    hi = jnp.clip(n // 2, 0, values.shape[-1] - 1)
    med = 0.5 * (jnp.take_along_axis(s, lo[..., None], -1)[..., 0] + jnp.take_along_axis(s, hi[..., None], -1)[..., 0])
    return jnp.where(n > 0, med, 0.0), n


def robust_depth(
    depth: Array,
    uv: Array,
    window: int,
    min_depth: float,
    max_depth: float,
    outlier_mads: float,
    outlier_floor_m: float,
    fallback: Array,
    mask: Array | None = None,
) -> tuple[Array, Array]:
    """Observed depth at pixels uv (N, 2), robust to holes and outliers -> (z (N,) metres, found (N,) bool).

    Looks at the ``window x window`` pixels around ``round(uv)``. Valid pixels: inside the image, depth in
    ``(min_depth, max_depth]`` (0 marks a hole) and, if ``mask`` (H, W) bool is given and any window pixel is in it,
    inside the mask (so a window that straddles the object's edge reads the object, not the background). Then:
    median m and MAD of the valid values; values farther than ``max(outlier_mads * 1.4826 * MAD,
    outlier_floor_m)`` from m are dropped; z = median of the rest. ``fallback`` (scalar or (N,)) where the window
    has no valid pixel (``found`` False).
    """
    d, ok = window_pixels(depth, uv, window, min_depth, max_depth, mask)
    med, n = masked_median(d, ok)
    mad, _ = masked_median(jnp.abs(d - med[:, None]), ok)
    tol = jnp.maximum(outlier_mads * MAD_TO_STD * mad, outlier_floor_m)
    keep = ok & (jnp.abs(d - med[:, None]) <= tol[:, None])
    z, _ = masked_median(d, keep)
    found = n > 0
    return jnp.where(found, z, jnp.broadcast_to(fallback, z.shape)), found


def lift(uv: Array, z: Array, K: Array) -> Array:
    """Pixels (N, 2) with z-depth (N,) metres -> camera-frame points (N, 3) (``geometry.backproject_pixels``)."""
    return geometry.backproject_pixels(uv, z, K)
