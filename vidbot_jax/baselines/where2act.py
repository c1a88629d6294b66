"""Where2Act baseline (Mo et al., ICCV 2021), rebuilt here: per-pixel actionability and 3D interaction directions
learned from interaction in the simulator, executed as a straight line. Articulated tasks only (T01-T09), as in
the paper's Table 1.

Where2Act's modules, on the masked part crop (RGB + point map relative to its centroid, camera frame, as
:func:`vidbot_jax.baselines.gapartnet.net_input`) through a fully-convolutional U-Net with one output per action
primitive (Where2Act trains one network per primitive; here the primitives share the backbone):

- actionability: per-pixel logit that some interaction there moves the part the primitive's way;
- action proposal: a per-pixel 3D unit direction, regressed (cosine) to the directions of the successful pokes
  there (a deterministic stand-in for Where2Act's cVAE proposals; the plan perturbs it into K proposals);
- action scoring (critic): (pixel feature, direction) -> success logit.

The primitives follow the verb: 0 = opening (open / pull: the DoF moves away from the closed state), 1 = closing
(close / push). Training signal (:mod:`vidbot_jax.baselines.where2act_train`): random straight pokes executed in
MJX on training instances, labelled by the DoF change they cause.

Plan: at the contact (standardised: our model's contact, as the paper does for every baseline; or its own, the
arg-max of the actionability over the part mask, :func:`propose_contact`) sample K directions around the
regressed one (plus uniform ones), keep the critic's best, and execute the straight line ``contact + s * L * d``
(s a smoothstep 0 -> 1, L the training median of the successful pokes' lengths for the primitive). A straight
line opens a drawer; on a hinge it drifts off the arc and the grasp slips (the paper's discussion).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp

from vidbot_jax import coarse, geometry
from vidbot_jax.baselines.crop import centred_crop_input
from vidbot_jax.baselines.vrb import straight_line
from vidbot_jax.guidance import _patch_normals
from vidbot_jax.nn.conv2d import Decoder2D, Encoder2D
from vidbot_jax.nn.mlp import MLP
from vidbot_jax.nn.sampling import bilinear_sample

Array = jax.Array

__all__ = ["Where2ActConfig", "Where2ActNet", "init_params", "is_opening", "loss_fn", "net_input", "plan",
           "primitive_index", "propose_contact", "straight_line", "PRIMITIVES"]

PRIMITIVES = ("opening", "closing")  # index 0: open / pull, 1: close / push
OPENING_VERBS = ("open", "pull")
CLOSING_VERBS = ("close", "push")


@dataclasses.dataclass(frozen=True)
class Where2ActConfig:
    """The network, its losses and the plan (pixels, metres)."""

    crop_size: int = 64  # the masked part crop (the contact predictor's window) is resampled to S x S
    crop_pad_ratio: float = 1.2
    channels: tuple[int, ...] = (16, 32, 64, 64)  # U-Net levels (S divisible by 2^(levels - 1))
    norm_groups: int = 8
    feature_dim: int = 32  # per-pixel feature width shared by the three heads
    critic_hidden: tuple[int, ...] = (64, 64)
    direction_weight: float = 1.0  # weight of the (1 - cos) proposal loss
    num_proposals: int = 64  # K directions scored by the critic at plan time
    uniform_proposals: int = 16  # of which drawn uniformly on the sphere (the rest around the regressed one)
    proposal_noise: float = 0.35  # std of the Gaussian perturbation of the regressed unit direction
    normal_window: int = 7  # pixels, PCA normal at the own contact (as our model's normal_window)
    contact_top_k: int = 1  # own contact: drawn uniformly among the k most actionable mask pixels (1: arg-max)
    eps: float = 1e-3
    horizon: int = 80

    @property
    def contact_config(self) -> coarse.ContactConfig:
        """The crop geometry (window, masking, normalisation) shared with the contact predictor."""
        return coarse.ContactConfig(crop_size=self.crop_size, crop_pad_ratio=self.crop_pad_ratio)


def _unit(v: Array, eps: float) -> Array:
    return v * jax.lax.rsqrt(jnp.sum(v * v, axis=-1, keepdims=True) + eps * eps)


class Where2ActNet(nn.Module):
    """x (B, S, S, 6) -> {features (B, S, S, F), action_logits (B, S, S, 2), direction (B, S, S, 2, 3) unit};
    ``critic(features (..., F), direction (..., 3)) -> (..., 2)`` success logits per primitive."""

    cfg: Where2ActConfig

    def setup(self) -> None:
        c = self.cfg
        self.encoder = Encoder2D(c.channels, norm_groups=c.norm_groups)
        self.decoder = Decoder2D(c.channels, c.feature_dim, use_skips=True, norm_groups=c.norm_groups)
        self.action_head = nn.Conv(len(PRIMITIVES), (1, 1))
        self.direction_head = nn.Conv(3 * len(PRIMITIVES), (1, 1))
        self.critic_mlp = MLP(c.critic_hidden, len(PRIMITIVES))

    def __call__(self, x: Array) -> dict[str, Array]:
        s = self.cfg.crop_size
        if x.shape[1:3] != (s, s):
            raise ValueError(f"Where2Act input must be {s}x{s}; got {x.shape[1]}x{x.shape[2]}")
        feats = self.encoder(x)
        f = self.decoder(feats[-1], feats)
        h = nn.silu(f)
        d = self.direction_head(h).reshape(*f.shape[:-1], len(PRIMITIVES), 3)
        return {"features": f, "action_logits": self.action_head(h), "direction": _unit(d, self.cfg.eps)}

    def critic(self, features: Array, direction: Array) -> Array:
        return self.critic_mlp(jnp.concatenate([nn.silu(features), direction], axis=-1))

    def _init_all(self, x: Array) -> Array:
        out = self(x)
        return self.critic(out["features"], out["direction"][..., 0, :])


@partial(jax.jit, static_argnames=("cfg",))
def init_params(cfg: Where2ActConfig, key: Array) -> dict:
    """Fresh parameters of :class:`Where2ActNet` (all three heads)."""
    s = cfg.crop_size
    return Where2ActNet(cfg).init(key, jnp.zeros((1, s, s, 6)), method=Where2ActNet._init_all)


def net_input(obs: coarse.Observation, cfg: Where2ActConfig) -> tuple[Array, coarse.CropWindow]:
    """One observation -> (x (S, S, 6): masked normalised RGB + point map minus the part's centroid (metres,
    camera frame), the crop window (observation pixels <-> crop pixels))."""
    x, _, window = centred_crop_input(obs, cfg.contact_config)
    return x, window


def _balanced_bce(logits: Array, target: Array, weight: Array) -> Array:
    """Binary cross-entropy with positives and negatives weighing half each (Where2Act balances its batches)."""
    t = target.astype(logits.dtype)
    ce = jax.nn.softplus(logits) - t * logits
    pos, neg = weight * t, weight * (1.0 - t)
    n_pos, n_neg = jnp.sum(pos), jnp.sum(neg)
    lp = jnp.sum(ce * pos) / jnp.maximum(n_pos, 1.0)
    ln = jnp.sum(ce * neg) / jnp.maximum(n_neg, 1.0)
    return jnp.where((n_pos > 0) & (n_neg > 0), 0.5 * (lp + ln), lp + ln)


def _balanced_accuracy(logits: Array, target: Array, weight: Array) -> Array:
    pred = logits > 0
    pos, neg = weight * target, weight * (1.0 - target)
    tpr = jnp.sum(pred * pos) / jnp.maximum(jnp.sum(pos), 1.0)
    tnr = jnp.sum((~pred) * neg) / jnp.maximum(jnp.sum(neg), 1.0)
    return 0.5 * (tpr + tnr)


def loss_fn(params: dict, batch: dict, cfg: Where2ActConfig) -> tuple[Array, dict]:
    """Balanced BCE of the actionability (a poked pixel is positive if any of its pokes succeeded) + balanced BCE
    of the critic on every poke + (1 - cos) of the proposal to the successful pokes' directions.

    batch: x (B, S, S, 6), uv (B, M, 2) crop pixels of the poked points, direction (B, M, D, 3) unit camera
    frame, success (B, M, D, 2) bool per primitive, valid (B, M, D) bool.
    """
    net = Where2ActNet(cfg)
    out = net.apply(params, batch["x"])
    sample = jax.vmap(lambda im, uv: bilinear_sample(im, uv, mode="edge"))
    b, m = batch["uv"].shape[:2]
    feat = sample(out["features"], batch["uv"])  # (B, M, F)
    act = sample(out["action_logits"], batch["uv"])  # (B, M, 2)
    prop = _unit(sample(out["direction"].reshape(*out["direction"].shape[:3], -1), batch["uv"]).reshape(b, m, -1, 3),
                 cfg.eps)  # (B, M, 2, 3)
    dirs = batch["direction"]
    succ = batch["success"].astype(jnp.float32) * batch["valid"][..., None]
    valid = batch["valid"].astype(jnp.float32)
    px_valid = jnp.max(valid, -1)  # (B, M)
    px_pos = jnp.max(succ, 2)  # (B, M, 2)
    act_w = jnp.broadcast_to(px_valid[..., None], px_pos.shape)
    act_loss = _balanced_bce(act, px_pos, act_w)
    logits = net.apply(params, jnp.broadcast_to(feat[:, :, None], (*dirs.shape[:3], feat.shape[-1])), dirs,
                       method=Where2ActNet.critic)  # (B, M, D, 2)
    crit_w = jnp.broadcast_to(valid[..., None], logits.shape)
    crit_loss = _balanced_bce(logits, succ, crit_w)
    cos = jnp.einsum("bmpi,bmdi->bmdp", prop, dirs)  # (B, M, D, 2)
    n_succ = jnp.sum(succ)
    dir_loss = jnp.sum((1.0 - cos) * succ) / jnp.maximum(n_succ, 1.0)
    angle = jnp.sum(jnp.degrees(jnp.arccos(jnp.clip(cos, -1.0, 1.0))) * succ) / jnp.maximum(n_succ, 1.0)
    loss = act_loss + crit_loss + cfg.direction_weight * dir_loss
    return loss, {"loss": loss, "actionability_bce": act_loss, "critic_bce": crit_loss,
                  "direction_1_minus_cos": dir_loss, "direction_angle_deg": angle,
                  "actionability_balanced_acc": _balanced_accuracy(act, px_pos, act_w),
                  "critic_balanced_acc": _balanced_accuracy(logits, succ, crit_w),
                  "positive_fraction": n_succ / jnp.maximum(jnp.sum(crit_w), 1.0)}


def _row_features(maps: dict[str, Array], window: coarse.CropWindow, uv_image: Array) -> tuple[Array, ...]:
    """One row's (feature (F,), action logits (2,), regressed directions (2, 3)) at an observation pixel."""
    cuv = window.to_crop(uv_image)
    feat = bilinear_sample(maps["features"], cuv, mode="edge")
    act = bilinear_sample(maps["action_logits"], cuv, mode="edge")
    d = maps["direction"]
    prop = bilinear_sample(d.reshape(*d.shape[:2], -1), cuv, mode="edge").reshape(-1, 3)
    return feat, act, prop


@partial(jax.jit, static_argnames=("cfg",))
def plan(params: dict, obs: coarse.Observation, contact: Array, opening: Array, line_length: Array, key: Array,
         cfg: Where2ActConfig) -> dict[str, Array]:
    """Batched Where2Act plan at given contacts.

    Args:
      obs: observations (leading B; mask = the part). contact: (B, 3) camera frame (OpenCV axes), metres.
      opening: (B,) bool primitive (open / pull vs close / push). line_length: () or (B,) metres.
      key: PRNG key of the K direction proposals.

    Returns: {direction (B, 3) unit (the critic's best proposal), regressed (B, 3) the proposal head's direction,
      score (B,) critic probability of ``direction``, actionability (B,) probability at the contact,
      trajectory (B, H, 3) the straight line from the contact (camera frame, metres)}.
    """
    b = contact.shape[0]
    x, window = jax.vmap(lambda o: net_input(o, cfg))(obs)
    net = Where2ActNet(cfg)
    maps = net.apply(params, x)
    length = jnp.broadcast_to(jnp.asarray(line_length, jnp.float32), (b,))
    keys = jax.random.split(key, b)
    n_uni = min(cfg.uniform_proposals, cfg.num_proposals - 1)
    n_near = cfg.num_proposals - 1 - n_uni

    def one(mp, win, K, c, op, k):
        uv, _ = geometry.project(c[None], K)
        feat, act, prop = _row_features(mp, win, uv[0])
        p = jnp.where(op, 0, 1)
        d0 = _unit(prop[p], cfg.eps)
        k1, k2 = jax.random.split(k)
        near = _unit(d0[None] + cfg.proposal_noise * jax.random.normal(k1, (n_near, 3)), cfg.eps)
        uni = _unit(jax.random.normal(k2, (n_uni, 3)), cfg.eps)
        cand = jnp.concatenate([d0[None], near, uni])  # (K, 3)
        logits = net.apply(params, jnp.broadcast_to(feat, (cand.shape[0], feat.shape[0])), cand,
                           method=Where2ActNet.critic)[:, p]
        i = jnp.argmax(logits)
        return cand[i], d0, jax.nn.sigmoid(logits[i]), jax.nn.sigmoid(act[p])

    maps_b = {k: maps[k] for k in ("features", "action_logits", "direction")}
    d, d0, score, act = jax.vmap(one)(maps_b, window, obs.K, contact, opening, keys)
    traj = jax.vmap(lambda c, v, n: straight_line(c, v, n, cfg.horizon))(contact, d, length)
    return {"direction": d, "regressed": d0, "score": score, "actionability": act, "trajectory": traj}


@partial(jax.jit, static_argnames=("cfg",))
def propose_contact(params: dict, obs: coarse.Observation, opening: Array, key: Array, cfg: Where2ActConfig
                    ) -> dict[str, Array]:
    """Where2Act's own contact (the rows "without standardisation"): the most actionable pixel of the part mask
    (drawn among the ``cfg.contact_top_k`` best) for the primitive.

    Returns: {contact (B, 3) camera frame metres, normal (B, 3) unit outward surface normal (faces the camera;
      the approach is its negative), uv (B, 2) observation pixel, actionability (B,) probability}.
    """
    x, window = jax.vmap(lambda o: net_input(o, cfg))(obs)
    maps = Where2ActNet(cfg).apply(params, x)
    keys = jax.random.split(key, x.shape[0])

    def one(o, win, act_map, op, k):
        h, w = o.depth.shape
        grid = geometry.pixel_grid(h, w)
        a = bilinear_sample(act_map, win.to_crop(grid), mode="edge")  # (H, W, 2)
        a = jnp.where(op, a[..., 0], a[..., 1])
        ok = o.mask & (o.depth > 0)
        flat = jnp.where(ok, a, -jnp.inf).reshape(-1)
        top, idx = jax.lax.top_k(flat, cfg.contact_top_k)
        n_ok = jnp.sum(jnp.isfinite(top))
        j = idx[jax.random.randint(k, (), 0, jnp.maximum(n_ok, 1))]
        uv = grid.reshape(-1, 2)[j]
        c = geometry.backproject_pixels(uv, o.depth.reshape(-1)[j], o.K)
        pts = geometry.backproject_depth(o.depth, o.K)
        n, _ = _patch_normals(pts, ok, uv[None], cfg.normal_window)
        return c, n[0], uv, jax.nn.sigmoid(flat[j])

    c, n, uv, act = jax.vmap(one)(obs, window, maps["action_logits"], opening, keys)
    return {"contact": c, "normal": n, "uv": uv, "actionability": act}


def primitive_index(instruction: str) -> int:
    """The instruction's action primitive (0 opening: open / pull, 1 closing: close / push); ``ValueError``
    naming the instruction when it is not an articulated-part motion."""
    words = instruction.lower().split()
    if any(v in words for v in OPENING_VERBS):
        return 0
    if any(v in words for v in CLOSING_VERBS):
        return 1
    raise ValueError(f"Where2Act handles articulated parts (open/pull/close/push); got instruction {instruction!r}")


def is_opening(instruction: str) -> bool:
    """``primitive_index(instruction) == 0``."""
    return primitive_index(instruction) == 0
