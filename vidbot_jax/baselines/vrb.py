"""VRB baseline (Bahl et al., CVPR 2023), rebuilt here: a contact heatmap plus ONE post-contact 2D direction in
pixel space, lifted to 3D with RAM's normal-cluster strategy and executed as a straight line.

What VRB keeps of its own: the output representation (a 2D contact heatmap and a single 2D direction, no depth,
no 3D trajectory) and its training signal (hand-contact pixels and the hand's post-contact image motion, here
the extracted labels projected into the first frame). The contact heatmap is the one our contact predictor
learns from exactly those labels (same representation, same signal: DESIGN §3), so the VRB policy reads its
contact from our shipped contact predictor; the direction comes from :class:`DirectionNet`, trained here
(``vidbot train vrb``).

Lifting (RAM, Kuang et al. 2024): the object's surface normals (PCA of depth neighbourhoods on the object mask)
are clustered; each cluster normal n and its opposite -n is a candidate 3D direction; the candidate whose image
projection at the contact best aligns with the predicted 2D direction is the motion direction. The executed
trajectory is the straight line ``contact + s * L * direction`` (s a smooth 0 -> 1 profile); L is the median
label displacement of the training set (stored with the checkpoint), VRB having no notion of distance.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from vidbot_jax import coarse, geometry
from vidbot_jax.guidance import _patch_normals
from vidbot_jax.nn.conv2d import Encoder2D
from vidbot_jax.nn.mlp import MLP

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class VrbConfig:
    """The direction network and the 3D lifting (pixels, metres)."""

    crop_size: int = 64  # the masked object crop (the contact predictor's window) is resampled to this
    crop_pad_ratio: float = 1.2
    channels: tuple[int, ...] = (16, 32, 64, 64)
    norm_groups: int = 8
    text_dim: int = 128  # projection of the 384-d sentence embedding
    hidden: tuple[int, ...] = (128,)
    # The label direction: from the contact's pixel to the pixel of the first waypoint at least this far (metres)
    # from the contact (the trajectory end if none is).
    label_displacement_m: float = 0.05
    vf_eps: float = 1e-2
    # Lifting
    normal_window: int = 7
    normal_samples: int = 256  # object pixels whose normals are clustered
    normal_clusters: int = 4
    kmeans_iters: int = 10
    probe_m: float = 0.05  # length of the 3D probe projected to compare with the 2D direction
    line_length_m: float = 0.25  # default L when the checkpoint has no training-set statistic
    horizon: int = 80

    @property
    def contact_config(self) -> coarse.ContactConfig:
        """The crop geometry (window, masking, normalisation) shared with the contact predictor."""
        return coarse.ContactConfig(crop_size=self.crop_size, crop_pad_ratio=self.crop_pad_ratio)


class DirectionNet(nn.Module):
    """(masked object crop (B, S, S, 3), text (B, 384)) -> unit 2D post-contact direction (B, 2) in pixels."""

    cfg: VrbConfig

    @nn.compact
    def __call__(self, crop: Array, text: Array) -> Array:
        c = self.cfg
        feats = Encoder2D(c.channels, norm_groups=c.norm_groups, name="encoder")(crop)
        pooled = jnp.mean(feats[-1], axis=(1, 2))
        t = nn.gelu(nn.Dense(c.text_dim, name="text_proj")(text))
        out = MLP(c.hidden, 2, name="head")(jnp.concatenate([pooled, t], axis=-1))
        return out * jax.lax.rsqrt(jnp.sum(out * out, -1, keepdims=True) + c.vf_eps ** 2)


def crop_input(obs: coarse.Observation, cfg: VrbConfig) -> Array:
    """One observation -> (S, S, 3) masked, normalised object crop (the contact predictor's window)."""
    x, _ = coarse.contact_input(obs, cfg.contact_config)
    return x


def label_direction(trajectory: Array, K: Array, cfg: VrbConfig) -> tuple[Array, Array]:
    """Trajectory (H, 3) camera frame -> (unit 2D direction (2,) in pixels, valid ()) of the post-contact motion."""
    disp = jnp.linalg.norm(trajectory - trajectory[:1], axis=-1)
    far = disp >= cfg.label_displacement_m
    k = jnp.where(jnp.any(far), jnp.argmax(far), trajectory.shape[0] - 1)
    uv, front = geometry.project(jnp.stack([trajectory[0], trajectory[k]]), K)
    d = uv[1] - uv[0]
    n = jnp.linalg.norm(d)
    return d / jnp.maximum(n, 1e-6), jnp.all(front) & (n > 0.5)


def direction_loss(params: dict, crops: Array, text: Array, target: Array, valid: Array, cfg: VrbConfig
                   ) -> tuple[Array, dict]:
    """Mean (1 - cos) between predicted and label directions over valid rows."""
    pred = DirectionNet(cfg).apply(params, crops, text)
    cos = jnp.sum(pred * target, -1)
    w = valid.astype(cos.dtype)
    loss = jnp.sum((1.0 - cos) * w) / jnp.maximum(jnp.sum(w), 1.0)
    angle = jnp.sum(jnp.degrees(jnp.arccos(jnp.clip(cos, -1.0, 1.0))) * w) / jnp.maximum(jnp.sum(w), 1.0)
    return loss, {"loss": loss, "angle_deg": angle}


def _kmeans_normals(x: Array, valid: Array, k: int, iters: int) -> tuple[Array, Array]:
    """k-means on unit vectors (N, 3) with farthest-point initialisation -> (centres (k, 3) unit, counts (k,))."""
    wv = valid.astype(x.dtype)

    def pick(centres, i):
        d = jnp.min(jnp.sum((x[:, None] - centres[None]) ** 2, -1), axis=1)
        j = jnp.argmax(jnp.where(valid, d, -1.0))
        return centres.at[i].set(x[j]), None

    first = x[jnp.argmax(valid)]
    centres = jnp.broadcast_to(first, (k, 3))
    centres, _ = jax.lax.scan(pick, centres, jnp.arange(1, k))

    def step(centres, _):
        d = jnp.sum((x[:, None] - centres[None]) ** 2, -1)
        a = jax.nn.one_hot(jnp.argmin(d, -1), k, dtype=x.dtype) * wv[:, None]
        cnt = jnp.sum(a, 0)
        new = jnp.einsum("nk,ni->ki", a, x) / jnp.maximum(cnt[:, None], 1.0)
        return jnp.where(cnt[:, None] > 0, new, centres), cnt

    centres, cnts = jax.lax.scan(step, centres, None, length=iters)
    unit = centres / jnp.maximum(jnp.linalg.norm(centres, axis=-1, keepdims=True), 1e-9)
    return unit, cnts[-1]


def lift_direction(depth: Array, K: Array, mask: Array, contact: Array, direction_2d: Array, key: Array,
                   cfg: VrbConfig) -> tuple[Array, Array]:
    """RAM's lifting -> (3D unit direction (3,), the chosen cluster's normal (3,)), camera frame.

    Args:
      depth: (H, W) metres; K: (3, 3); mask: (H, W) bool object mask; contact: (3,) camera frame;
      direction_2d: (2,) unit pixel direction; key: PRNG key (which object pixels are sampled).
    """
    h, w = depth.shape
    points = geometry.backproject_depth(depth, K)
    ok = (mask & (depth > 0)).reshape(-1)
    pix = jax.random.choice(key, h * w, (cfg.normal_samples,), p=ok / jnp.maximum(jnp.sum(ok), 1))
    uv = jnp.stack([pix % w, pix // w], -1).astype(jnp.float32)
    normals, good = _patch_normals(points, mask & (depth > 0), uv, cfg.normal_window)
    good = good & ok[pix]
    centres, counts = _kmeans_normals(normals, good, cfg.normal_clusters, cfg.kmeans_iters)
    cand = jnp.concatenate([centres, -centres])  # (2k, 3)
    used = jnp.concatenate([counts, counts]) > 0
    uv0, _ = geometry.project(contact[None], K)
    uv1, front = geometry.project(contact[None] + cfg.probe_m * cand, K)
    d = uv1 - uv0
    d = d / jnp.maximum(jnp.linalg.norm(d, axis=-1, keepdims=True), 1e-6)
    score = jnp.where(used & front, d @ direction_2d, -jnp.inf)
    i = jnp.argmax(score)
    return cand[i], centres[i % cfg.normal_clusters]


def straight_line(contact: Array, direction: Array, length: Array, horizon: int) -> Array:
    """(H, 3): contact + s * length * direction, s a smoothstep profile 0 -> 1."""
    s = jnp.linspace(0.0, 1.0, horizon)
    s = s * s * (3 - 2 * s)
    return contact[None] + (s * length)[:, None] * direction[None]


@partial(jax.jit, static_argnames=("cfg",))
def plan(params: dict, obs: coarse.Observation, contact: Array, key: Array, line_length: Array,
         cfg: VrbConfig) -> dict[str, Array]:
    """Batched VRB plan: obs (leading B), contact (B, 3) camera frame -> {direction_2d (B, 2), direction (B, 3),
    normal (B, 3), trajectory (B, H, 3)} in the camera frame (metres)."""
    crops = jax.vmap(lambda o: crop_input(o, cfg))(obs)
    d2 = DirectionNet(cfg).apply(params, crops, obs.text)
    keys = jax.random.split(key, obs.rgb.shape[0])
    d3, normal = jax.vmap(lambda dep, k_, m, c, d, kk: lift_direction(dep, k_, m, c, d, kk, cfg))(
        obs.depth, obs.K, obs.mask, contact, d2, keys)
    traj = jax.vmap(lambda c, d: straight_line(c, d, line_length, cfg.horizon))(contact, d3)
    return {"direction_2d": d2, "direction": d3, "normal": normal, "trajectory": traj}


def heatmap_peak_contact(prob: Array, window: coarse.CropWindow, depth: Array, K: Array) -> Array:
    """VRB's own contact (no standardisation): the contact heatmap's peak (S, S) over the crop pixels that lie in
    the image with a depth (VRB has no object mask), lifted with the depth there -> (3,) camera frame, metres."""
    from vidbot_jax import heatmaps

    h, w = depth.shape
    grid = coarse.crop_pixel_grid(window, prob.shape[0]).reshape(-1, 2)
    inside = (grid[:, 0] >= -0.5) & (grid[:, 0] <= w - 0.5) & (grid[:, 1] >= -0.5) & (grid[:, 1] <= h - 0.5)
    pix = jnp.round(grid).astype(jnp.int32)
    z = depth[jnp.clip(pix[:, 1], 0, h - 1), jnp.clip(pix[:, 0], 0, w - 1)]  # nearest pixel: no depth blending
    i = jnp.argmax(jnp.where(inside & (z > 0), prob.reshape(-1), -jnp.inf))
    return heatmaps.lift(grid[i][None], z[i][None], K)[0]


def init_params(cfg: VrbConfig, key: Array) -> dict:
    s = cfg.crop_size
    return DirectionNet(cfg).init(key, jnp.zeros((1, s, s, 3)), jnp.zeros((1, 384)))


def median_line_length(trajectories: np.ndarray) -> float:
    """Median start-to-end displacement (metres) of label trajectories (N, H, 3)."""
    return float(np.median(np.linalg.norm(trajectories[:, -1] - trajectories[:, 0], axis=-1)))
