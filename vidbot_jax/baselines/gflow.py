"""GFlow baseline ("General Flow as Foundation Affordance", Yuan et al. 2024), rebuilt here: from the object's
point cloud and the instruction, a point network predicts the future 3D trajectory (flow) of every point over
``keyframes`` steps; the gripper follows the flow of the contact point. Trained with the privileged simulator
labels GFlow's training data stands for (ground-truth depth, camera and object poses; :mod:`.gflow_train`).

Input (one observation, camera frame, OpenCV axes, metres): ``num_points`` pixels with valid depth drawn at
random (with replacement), ``object_fraction`` of them on the object mask and the rest from the context box (the
object box scaled by ``context_pad``: the static carcass, the table, ...). Per point: its position minus the
object's centroid, an on-object flag and its normalised colour.

Network: a shared point MLP, one EdgeConv-style kNN layer (``knn`` neighbours, local geometry: handle vs door),
a masked max-pooled global feature and the instruction embedding (FiLM on the point features, and concatenated
to the head's input) -> per-point flow offsets (T, 3) from the point; offset 0 is the point itself (zero).
Flow is metric and predicted directly (GFlow's scale is its known weak spot: it has to be read off the scene).

Plan: the contact (standardised: our model's contact, as the paper does for every baseline; or the model's own,
the object point of the largest predicted flow) moves with the weighted rigid motion fitted to the predicted
flow of its ``interp_k`` nearest object points (:func:`contact_flow`); the T keyframes (uniform in the motion's
progress) are resampled to the horizon H with the oracle's smoothstep time profile, so waypoint 0 is the contact.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from vidbot_jax import coarse, geometry
from vidbot_jax.guidance import _estimate_contact_normal
from vidbot_jax.nn.mlp import MLP

Array = jax.Array
NUM_FEATURES = 7  # xyz - centroid (3), on-object flag (1), normalised RGB (3)


@dataclasses.dataclass(frozen=True)
class GFlowConfig:
    """Defaults: 512 points, 16 keyframes, 0.46 M parameters (small_config: 128 points, 8 keyframes, 62 k)."""

    num_points: int = 512  # N points per observation
    object_fraction: float = 0.5  # share of the N drawn from the object mask (the rest: context)
    context_pad: float = 1.5  # the context box: the object box scaled about its centre
    max_depth_m: float = 5.0  # depth beyond this (or 0) is no point
    keyframes: int = 16  # T flow keyframes, uniform in the motion's progress (the first: the point itself)
    point_hidden: tuple[int, ...] = (64, 128)  # shared per-point MLP
    knn: int = 16  # neighbours of the local layer (0: PointNet only)
    local_dim: int = 64
    global_dim: int = 256
    head_hidden: tuple[int, ...] = (256, 128)
    text_dim: int = coarse.TEXT_DIM
    flow_scale: float = 0.1  # metres per unit of the head's output (a well-scaled start)
    moving_weight: float = 2.0  # loss weight of the points that move (the object's) vs the static context
    interp_k: int = 8  # nearest object points whose flows give the contact's flow
    rigid_interp: bool = True  # their local rigid motion (first order) rather than their mean flow
    normal_window: int = 7  # pixels; the surface normal at the contact (PCA of the window's points)
    horizon: int = 80


class FlowNet(nn.Module):
    """(feats (B, N, 7), valid (B, N) bool, text (B, 384)) -> flow (B, N, T, 3) metres, camera frame, flow[..., 0, :]
    = 0."""

    cfg: GFlowConfig

    @nn.compact
    def __call__(self, feats: Array, valid: Array, text: Array) -> Array:
        c = self.cfg
        b, n, _ = feats.shape
        h = nn.gelu(MLP(c.point_hidden[:-1], c.point_hidden[-1], name="point_mlp")(feats))
        t = nn.gelu(nn.Dense(c.global_dim, name="text_proj")(text))  # (B, G)
        film = nn.Dense(2 * c.point_hidden[-1], name="film", kernel_init=nn.initializers.zeros)(t)
        h = h * (1.0 + film[:, None, :c.point_hidden[-1]]) + film[:, None, c.point_hidden[-1]:]
        parts = [h]
        if c.knn > 0:
            xyz = feats[..., :3]
            d2 = jnp.sum((xyz[:, :, None] - xyz[:, None]) ** 2, -1)
            d2 = jnp.where(valid[:, None, :], d2, jnp.inf)
            _, idx = jax.lax.top_k(-d2, min(c.knn, n))  # (B, N, k)
            # EdgeConv max_j gelu(W [h_i, h_j - h_i, x_j - x_i]) with the linear parts split before the gather
            a = nn.Dense(c.local_dim, name="edge_self")(h)
            m = nn.Dense(c.local_dim, use_bias=False, name="edge_nbr")(h)
            p = nn.Dense(c.local_dim, use_bias=False, name="edge_xyz")(xyz)
            nb = jax.vmap(lambda v, i: v[i])(m + p, idx)  # (B, N, k, L)
            local = jnp.max(nn.gelu(a[:, :, None] - m[:, :, None] - p[:, :, None] + nb), axis=2)
            parts.append(local)
        x = jnp.concatenate(parts, -1)
        g = nn.Dense(c.global_dim, name="global_proj")(x)
        g = jnp.max(jnp.where(valid[..., None], g, -1e9), axis=1)
        g = jnp.where(jnp.any(valid, 1, keepdims=True), g, 0.0)
        z = jnp.concatenate([x, jnp.broadcast_to(g[:, None], (b, n, c.global_dim)),
                             jnp.broadcast_to(t[:, None], (b, n, c.global_dim))], -1)
        out = MLP(c.head_hidden, (c.keyframes - 1) * 3, name="head")(z).reshape(b, n, c.keyframes - 1, 3)
        out = out * c.flow_scale
        return jnp.concatenate([jnp.zeros((b, n, 1, 3), out.dtype), out], axis=2)


def _inverse_cdf(weights: Array, key: Array, n: int) -> Array:
    """n flat indices drawn (with replacement) in proportion to ``weights`` (M,) >= 0 (uniform if all are 0)."""
    w = jnp.where(jnp.sum(weights) > 0, weights, jnp.ones_like(weights))
    cdf = jnp.cumsum(w)
    u = jax.random.uniform(key, (n,)) * cdf[-1]
    return jnp.clip(jnp.searchsorted(cdf, u, side="right"), 0, w.shape[0] - 1)


def featurize(obs: coarse.Observation, key: Array, cfg: GFlowConfig) -> dict[str, Array]:
    """One observation (no batch axis) -> its sampled point cloud.

    Returns: pixel (N,) int32 flat pixel index (row-major), points (N, 3) camera frame metres, feats (N, 7),
    on_object (N,) bool, valid (N,) bool (False only when the observation has no object point), centroid (3,).
    """
    h, w = obs.depth.shape
    depth = obs.depth
    pts = geometry.backproject_depth(depth, obs.K).reshape(-1, 3)
    ok = ((depth > 0) & (depth <= cfg.max_depth_m)).reshape(-1)
    mask = obs.mask.reshape(-1)
    grid = geometry.pixel_grid(h, w).reshape(-1, 2)
    centre = 0.5 * (obs.bbox[:2] + obs.bbox[2:])
    half = 0.5 * cfg.context_pad * (obs.bbox[2:] - obs.bbox[:2])
    in_box = jnp.all(jnp.abs(grid - centre) <= half, -1)
    w_obj = (ok & mask).astype(jnp.float32)
    w_ctx = (ok & ~mask & in_box).astype(jnp.float32)
    w_ctx = jnp.where(jnp.sum(w_ctx) > 0, w_ctx, w_obj)  # no context in view: more object points
    n_obj = max(1, int(round(cfg.num_points * cfg.object_fraction)))
    k_obj, k_ctx = jax.random.split(key)
    pix = jnp.concatenate([_inverse_cdf(w_obj, k_obj, n_obj), _inverse_cdf(w_ctx, k_ctx, cfg.num_points - n_obj)])
    has = jnp.any(ok & mask)
    valid = ok[pix] & has
    points = jnp.where(valid[:, None], pts[pix], 0.0)
    on = mask[pix] & valid
    wo = on.astype(jnp.float32)[:, None]
    centroid = jnp.sum(points * wo, 0) / jnp.maximum(jnp.sum(wo), 1.0)
    rgb = coarse.normalize_rgb(obs.rgb).reshape(-1, 3)[pix]
    feats = jnp.concatenate([points - centroid, on.astype(jnp.float32)[:, None], rgb], -1)
    feats = jnp.where(valid[:, None], feats, 0.0)
    return {"pixel": pix.astype(jnp.int32), "points": points, "feats": feats, "on_object": on, "valid": valid,
            "centroid": centroid}


def loss_fn(params: dict, batch: dict, cfg: GFlowConfig) -> tuple[Array, dict]:
    """Weighted mean squared flow error (m^2 per keyframe) over the valid points; metrics in metres.

    batch: feats (B, N, 7), valid (B, N), text (B, 384), flow (B, N, T, 3) labels (camera frame, metres).
    """
    pred = FlowNet(cfg).apply(params, batch["feats"], batch["valid"], batch["text"])
    gt = batch["flow"]
    valid = batch["valid"].astype(jnp.float32)
    moving = (batch["feats"][..., 3] > 0.5).astype(jnp.float32) * valid
    static = valid - moving
    err = jnp.sum((pred - gt) ** 2, -1)  # (B, N, T)
    wgt = valid + (cfg.moving_weight - 1.0) * moving
    loss = jnp.sum(jnp.mean(err[..., 1:], -1) * wgt) / jnp.maximum(jnp.sum(wgt), 1.0)
    end = jnp.sqrt(err[..., -1] + 1e-12)
    pn, gn = jnp.linalg.norm(pred[..., -1, :], axis=-1), jnp.linalg.norm(gt[..., -1, :], axis=-1)
    nm = jnp.maximum(jnp.sum(moving), 1.0)
    return loss, {"loss": loss,
                  "end_error_moving_m": jnp.sum(end * moving) / nm,
                  "end_error_static_m": jnp.sum(end * static) / jnp.maximum(jnp.sum(static), 1.0),
                  "scale_ratio_moving": jnp.sum(pn * moving) / jnp.maximum(jnp.sum(gn * moving), 1e-6)}


def contact_flow(points: Array, flow: Array, on_object: Array, contact: Array, k: int, rigid: bool = True,
                 reg: float = 1e-5) -> Array:
    """The flow (T, 3) at ``contact`` (3,) from its ``k`` nearest object points (points (N, 3), flow (N, T, 3),
    on_object (N,) bool; camera frame, metres), inverse-distance weighted.

    ``rigid``: per keyframe, the weighted least-squares rigid motion of the neighbours (Kabsch; ``reg`` m^2
    biases it to no rotation where the neighbourhood is degenerate) applied to the contact, i.e. the flow field
    interpolated to first order (a hinge's flow differs between the handle and the door behind it); else the
    weighted mean of the neighbours' flows.
    """
    d = jnp.linalg.norm(points - contact, axis=-1)
    d = jnp.where(on_object, d, jnp.inf)
    neg, idx = jax.lax.top_k(-d, min(k, points.shape[0]))
    wgt = jnp.where(jnp.isfinite(neg), 1.0 / (-neg + 5e-3), 0.0)
    wgt = wgt / jnp.maximum(jnp.sum(wgt), 1e-12)
    fl = flow[idx]  # (k, T, 3)
    mean = jnp.einsum("k,ktc->tc", wgt, fl)
    if not rigid:
        return mean
    x = points[idx]
    mx = jnp.einsum("k,kc->c", wgt, x)
    y = x[:, None] + fl  # (k, T, 3)
    my = mx[None] + mean
    H = jnp.einsum("k,ki,ktj->tij", wgt, x - mx, y - my[None]) + reg * jnp.eye(3)
    U, _, Vt = jnp.linalg.svd(H)
    R0 = jnp.einsum("tji,tkj->tik", Vt, U)  # V U^T
    sgn = jnp.sign(jnp.linalg.det(R0))
    D = jnp.ones((flow.shape[1], 3)).at[:, 2].set(sgn)
    R = jnp.einsum("tji,tj,tkj->tik", Vt, D, U)  # V diag(1, 1, det) U^T
    return jnp.einsum("tij,j->ti", R, contact - mx) + my - contact


def upsample(flow: Array, horizon: int) -> Array:
    """Keyframe flow (T, 3) (uniform in progress, flow[0] = 0) -> (horizon, 3) with the smoothstep profile."""
    t = flow.shape[0]
    s = jnp.linspace(0.0, 1.0, horizon)
    u = s * s * (3 - 2 * s) * (t - 1)
    i0 = jnp.clip(jnp.floor(u).astype(jnp.int32), 0, t - 2)
    a = (u - i0)[:, None]
    return flow[i0] * (1 - a) + flow[i0 + 1] * a


def flow_trajectory(points: Array, flow: Array, on_object: Array, contact: Array, cfg: GFlowConfig) -> Array:
    """(H, 3) camera-frame waypoints: ``contact`` (3,) plus its interpolated flow, resampled to the horizon."""
    fl = contact_flow(points, flow, on_object, contact, cfg.interp_k, cfg.rigid_interp)
    return contact[None] + upsample(fl, cfg.horizon)


def own_contact(points: Array, flow: Array, on_object: Array) -> Array:
    """The no-standardisation contact (3,): the object point whose predicted flow ends farthest."""
    mag = jnp.where(on_object, jnp.linalg.norm(flow[:, -1], axis=-1), -1.0)
    return points[jnp.argmax(mag)]


@partial(jax.jit, static_argnames=("cfg", "use_own_contact"))
def plan_jit(params: dict, obs: coarse.Observation, contact: Array, key: Array, cfg: GFlowConfig,
             use_own_contact: bool = False) -> dict[str, Array]:
    """:func:`plan` without the host-side input checks."""
    b = obs.depth.shape[0]
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(b))
    f = jax.vmap(lambda o, k: featurize(o, k, cfg))(obs, keys)
    flow = FlowNet(cfg).apply(params, f["feats"], f["valid"], obs.text)
    if use_own_contact:
        contact = jax.vmap(own_contact)(f["points"], flow, f["on_object"])
    traj = jax.vmap(lambda p, fl, on, c: flow_trajectory(p, fl, on, c, cfg))(f["points"], flow, f["on_object"],
                                                                            contact)
    normal = jax.vmap(lambda d, K, c: _estimate_contact_normal(d, K, c[None], None, cfg.normal_window)[0])(
        obs.depth, obs.K, contact)
    return {"trajectory": traj, "contact": contact, "normal": normal, "points": f["points"], "flow": flow,
            "on_object": f["on_object"], "valid": f["valid"]}


def check_plan_inputs(obs: coarse.Observation, contact: Array | None, cfg: GFlowConfig) -> None:
    """Host checks of :func:`plan`'s inputs (skipped under tracing): ``ValueError`` naming the bad one."""
    depth = obs.depth
    if isinstance(depth, jax.core.Tracer):
        return
    depth = np.asarray(depth)
    if depth.ndim != 3:
        raise ValueError(f"obs.depth must be (B, H, W) (a batch); got shape {depth.shape}")
    b = depth.shape[0]
    if not np.all(np.isfinite(depth)):
        rows = sorted({int(i) for i in np.nonzero(~np.isfinite(depth))[0]})
        raise ValueError(f"obs.depth contains NaN or inf values (rows {rows}); mark missing depth with 0")
    if np.shape(obs.mask) != depth.shape:
        raise ValueError(f"obs.mask must have the depth's shape {depth.shape}; got {np.shape(obs.mask)}")
    on = np.asarray(obs.mask).astype(bool) & (depth > 0) & (depth <= cfg.max_depth_m)
    empty = [i for i in range(b) if not on[i].any()]
    if empty:
        raise ValueError(f"no object points: rows {empty} have no object-mask pixel with valid depth "
                         f"(0 < depth <= {cfg.max_depth_m} m)")
    if np.shape(obs.text) != (b, cfg.text_dim):
        raise ValueError(f"obs.text must be ({b}, {cfg.text_dim}) instruction embeddings; got {np.shape(obs.text)}")
    if contact is not None:
        c = np.asarray(contact)
        if c.shape != (b, 3):
            raise ValueError(f"contact must have shape ({b}, 3) (camera frame, metres); got {c.shape}")
        if not np.all(np.isfinite(c)):
            raise ValueError("contact contains NaN or inf values")


def plan(params: dict, obs: coarse.Observation, contact: Array | None, key: Array, cfg: GFlowConfig,
         use_own_contact: bool = False) -> dict[str, Array]:
    """Batched GFlow plan (host checks, then the jitted :func:`plan_jit`).

    Args:
      obs: ``coarse.Observation`` with a leading batch axis B (mask: the object; text: the instruction's (B, 384)
        embedding).
      contact: (B, 3) camera-frame contacts (the standardised contact); ignored (may be None) with
        ``use_own_contact`` (the no-standardisation variant: the point of the largest predicted flow).
      key: PRNG key of the point sampling (row i uses ``fold_in(key, i)``).

    Returns: trajectory (B, H, 3) camera frame metres, starting at the contact; contact (B, 3) used; normal (B, 3)
    the outward (camera-facing) surface normal there (approach = -normal); points (B, N, 3), flow (B, N, T, 3),
    on_object (B, N), valid (B, N). ``ValueError`` on bad inputs (NaN depth, no object points, shapes).
    """
    if contact is None and not use_own_contact:
        raise ValueError("contact is None: give the (B, 3) contacts or use_own_contact=True")
    check_plan_inputs(obs, None if use_own_contact else contact, cfg)
    if use_own_contact:
        contact = jnp.zeros((obs.depth.shape[0], 3), jnp.float32)
    return plan_jit(params, obs, jnp.asarray(contact, jnp.float32), key, cfg, use_own_contact)


def init_params(cfg: GFlowConfig, key: Array) -> dict:
    n = cfg.num_points
    return FlowNet(cfg).init(key, jnp.zeros((1, n, NUM_FEATURES)), jnp.ones((1, n), bool),
                             jnp.zeros((1, cfg.text_dim)))
