"""GAPartNet baseline (Geng et al., CVPR 2023), rebuilt here: a part-pose estimator (joint type, joint axis, hinge
pivot) trained with simulator labels on training object instances, driving GAPartNet's heuristic motions along
the estimated axis. Articulated tasks only (T01-T09), as in the paper's Table 1.

Estimator: the masked object crop (RGB) plus its point map relative to the object's centroid (metres, camera
frame) -> joint-type logits, the joint axis (sign-free), the pivot and the handle (GAPartNet's handle pose: the
grasp point) as offsets from the centroid.
Heuristics (after GAPartNet's interaction policies): grasp the contact (standardised: our model's contact, as
the paper does for every baseline; without standardisation, the estimated handle), then a slide moves along the
axis by the median training travel, a hinge rotates the contact about the estimated axis by the median training
angle; the sign follows the verb (open / pull: away from the part's surface, i.e. along its outward normal;
close / push: into it).
"""

from __future__ import annotations

import dataclasses
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp

from vidbot_jax import coarse, geometry
from vidbot_jax.baselines.crop import centred_crop_input
from vidbot_jax.nn.conv2d import Encoder2D
from vidbot_jax.nn.mlp import MLP

Array = jax.Array

OPENING_VERBS = ("open", "pull")
CLOSING_VERBS = ("close", "push")


@dataclasses.dataclass(frozen=True)
class GAPartNetConfig:
    crop_size: int = 64
    crop_pad_ratio: float = 1.2
    channels: tuple[int, ...] = (16, 32, 64, 64)
    norm_groups: int = 8
    hidden: tuple[int, ...] = (128,)
    pivot_weight: float = 10.0  # loss weight of the pivot offset (metres^2), hinges only
    handle_weight: float = 10.0  # loss weight of the handle offset (metres^2)
    horizon: int = 80

    @property
    def contact_config(self) -> coarse.ContactConfig:
        return coarse.ContactConfig(crop_size=self.crop_size, crop_pad_ratio=self.crop_pad_ratio)


class PartPoseNet(nn.Module):
    """x (B, S, S, 6) -> {type_logits (B, 2), axis (B, 3) unit, pivot_offset, handle_offset (B, 3) metres}."""

    cfg: GAPartNetConfig

    @nn.compact
    def __call__(self, x: Array) -> dict[str, Array]:
        c = self.cfg
        feats = Encoder2D(c.channels, norm_groups=c.norm_groups, name="encoder")(x)
        out = MLP(c.hidden, 11, name="head")(jnp.mean(feats[-1], axis=(1, 2)))
        axis = out[:, 2:5] * jax.lax.rsqrt(jnp.sum(out[:, 2:5] ** 2, -1, keepdims=True) + 1e-6)
        return {"type_logits": out[:, :2], "axis": axis, "pivot_offset": out[:, 5:8], "handle_offset": out[:, 8:11]}


def net_input(obs: coarse.Observation, cfg: GAPartNetConfig) -> tuple[Array, Array]:
    """One observation -> (x (S, S, 6): masked normalised RGB + point map minus the object centroid, centroid
    (3,) camera frame)."""
    x, centroid, _ = centred_crop_input(obs, cfg.contact_config)
    return x, centroid


def loss_fn(params: dict, batch: dict, cfg: GAPartNetConfig) -> tuple[Array, dict]:
    """Cross-entropy of the joint type + (1 - |cos|) of the axis + pivot offset L2 (hinges) + handle offset L2."""
    out = PartPoseNet(cfg).apply(params, batch["x"])
    ce = -jnp.mean(jnp.take_along_axis(jax.nn.log_softmax(out["type_logits"]), batch["joint_type"][:, None], 1))
    axis_err = jnp.mean(1.0 - jnp.abs(jnp.sum(out["axis"] * batch["axis"], -1)))
    hinge = (batch["joint_type"] == 0).astype(jnp.float32)
    piv = jnp.sum(jnp.sum((out["pivot_offset"] - batch["pivot_offset"]) ** 2, -1) * hinge) / jnp.maximum(
        jnp.sum(hinge), 1.0)
    handle = jnp.mean(jnp.sum((out["handle_offset"] - batch["handle_offset"]) ** 2, -1))
    acc = jnp.mean((jnp.argmax(out["type_logits"], -1) == batch["joint_type"]).astype(jnp.float32))
    loss = ce + axis_err + cfg.pivot_weight * piv + cfg.handle_weight * handle
    return loss, {"loss": loss, "type_ce": ce, "axis_1_minus_cos": axis_err, "pivot_mse_m2": piv,
                  "handle_mse_m2": handle, "type_accuracy": acc}


def heuristic_trajectory(contact: Array, outward: Array, joint_type: Array, axis: Array, pivot: Array,
                         opening: Array, slide_travel: Array, hinge_travel: Array, horizon: int) -> Array:
    """(H, 3) camera-frame waypoints of GAPartNet's motion for one estimate.

    contact (3,), outward (3,) the part's outward surface normal at the contact, joint_type () 0 hinge / 1 slide,
    axis (3,) unit, pivot (3,), opening () bool (open/pull vs close/push), travels: metres / radians.
    """
    s = jnp.linspace(0.0, 1.0, horizon)
    s = s * s * (3 - 2 * s)
    want = jnp.where(opening, 1.0, -1.0)
    # slide: along +-axis, the sign that moves away from (opening) or into (closing) the surface
    d = axis * jnp.where(jnp.dot(axis, outward) * want >= 0, 1.0, -1.0)
    line = contact[None] + (s * slide_travel)[:, None] * d[None]
    # hinge: rotate about the axis through the pivot; the sign whose initial tangent points the same way
    r = contact - pivot
    tangent = jnp.cross(axis, r)
    sign = jnp.where(jnp.dot(tangent, outward) * want >= 0, 1.0, -1.0)
    angles = sign * s * hinge_travel
    rot = jax.vmap(lambda a: geometry.so3_exp(axis * a))(angles)
    arc = pivot[None] + jnp.einsum("hij,j->hi", rot, r)
    return jnp.where(joint_type == 0, arc, line)


@partial(jax.jit, static_argnames=("cfg",))
def plan(params: dict, obs: coarse.Observation, contact: Array, outward: Array, opening: Array,
         slide_travel: Array, hinge_travel: Array, cfg: GAPartNetConfig) -> dict[str, Array]:
    """Batched: obs (leading B), contact / outward (B, 3) camera frame, opening (B,) -> estimates (joint_type,
    axis, pivot, handle) + trajectory (B, H, 3) from ``contact``."""
    x, centroid = jax.vmap(lambda o: net_input(o, cfg))(obs)
    out = PartPoseNet(cfg).apply(params, x)
    jt = jnp.argmax(out["type_logits"], -1)
    pivot = centroid + out["pivot_offset"]
    traj = jax.vmap(lambda c, n, t, a, p, op: heuristic_trajectory(c, n, t, a, p, op, slide_travel, hinge_travel,
                                                                   cfg.horizon))(
        contact, outward, jt, out["axis"], pivot, opening)
    return {"joint_type": jt, "axis": out["axis"], "pivot": pivot, "handle": centroid + out["handle_offset"],
            "trajectory": traj}


@partial(jax.jit, static_argnames=("cfg",))
def estimate_handle(params: dict, obs: coarse.Observation, cfg: GAPartNetConfig) -> Array:
    """Batched: obs (leading B) -> the estimated handle (B, 3) camera frame (GAPartNet's own grasp point)."""
    x, centroid = jax.vmap(lambda o: net_input(o, cfg))(obs)
    return centroid + PartPoseNet(cfg).apply(params, x)["handle_offset"]


def init_params(cfg: GAPartNetConfig, key: Array) -> dict:
    s = cfg.crop_size
    return PartPoseNet(cfg).init(key, jnp.zeros((1, s, s, 6)))


def is_opening(instruction: str) -> bool:
    """The verb's direction: ``ValueError`` for instructions that are not an articulated-part motion."""
    words = instruction.lower().split()
    if any(v in words for v in OPENING_VERBS):
        return True
    if any(v in words for v in CLOSING_VERBS):
        return False
    raise ValueError(f"GAPartNet handles articulated parts (open/pull/close/push); got instruction {instruction!r}")
