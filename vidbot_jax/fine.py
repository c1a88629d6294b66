"""The fine affordance model pi_f (§3.3.2, DESIGN §4): x0-predicting trajectory denoiser.

Per observation (computed once, :meth:`FineModel.encode`):
- a 3D U-Net over the 32^3 observation TSDF (``unknown_free=True``) -> a feature volume (R^3 x C_m);
- a small ViT over the object crop (multi-scale CLS) -> object feature;
- the conditioning tokens [text (384-d sentence embedding), object, PE(best goal) (camera frame or, with
  ``goal_frame="cube"``, the trajectory cube), PE(best contact)] -> one
  transformer layer across these tokens + MLP -> the condition vector. (The original's text transformer
  attended across the batch; ours attends across one sample's conditions.)
Per denoising step (:meth:`FineModel.denoise`): each noisy waypoint (normalised cube, DESIGN §2) is mapped back
to the camera frame, its C_m-d feature is looked up trilinearly in the feature volume (gradient stopped by
default, as the original), concatenated with the waypoint and fed to the 1D temporal U-Net with FiLM
conditioning on [condition, PE(k)].

The unconditional branch of classifier-free guidance blanks the object crop and the instruction (zero text
embedding); goal, contact and TSDF stay.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vidbot_jax import diffusion, tsdf
from vidbot_jax.nn.unet1d import FILM_COLLECTION, TemporalUNet, cast_params_to_compute_dtype, mish, sinusoidal_embedding
from vidbot_jax.nn.unet3d import UNet3D
from vidbot_jax.nn.vit import TransformerBlock, ViT

Array = jax.Array


GOAL_FRAMES = ("camera", "cube")


@dataclasses.dataclass(frozen=True)
class FineConfig:
    """Sizes of the fine model (defaults: the original's U-Net, smaller TSDF/object encoders to ship)."""

    horizon: int = 80
    tsdf_resolution: int = 32
    feature_dim: int = 64  # C_m, per-waypoint TSDF feature
    tsdf_unet_features: Sequence[int] = (32, 64, 128)
    unet_base: int = 32
    unet_mults: Sequence[int] = (2, 4, 8)
    object_crop: int = 64
    vit_dim: int = 128
    vit_depth: int = 4
    vit_heads: int = 4
    vit_patch: int = 8
    text_dim: int = 384
    cond_dim: int = 256
    time_dim: int = 32
    pe_frequencies: int = 8  # goal/contact positional encoding, octaves from 1/(2 pi) m^-1 up
    cond_heads: int = 4
    stop_feature_gradient: bool = True
    dtype: str = "float32"  # activations: "float32" or "bfloat16" (parameters stay float32)
    # How the temporal U-Net's convolutions are computed: "xla" (XLA's convolution) or "matmul" (one matrix product
    # over shifted copies each; the same parameters and function, ``nn.unet1d``). Speed only: on the CPU "matmul"
    # ran the full-size sampler 1.7x faster but compiles more slowly (BENCHMARKS.md).
    conv_impl: str = "xla"
    # How the U-Net's GroupNorms are differentiated: "flax" (autodiff of flax.linen.GroupNorm), "fused" (the same
    # forward values and parameters, a closed-form derivative with fewer reductions; ``nn.group_norm``) or
    # "fused_sums" (that, with group sums added from per-channel sums: fewer kernels, flax's values to rounding).
    # Speed only.
    norm_impl: str = "flax"
    # Output parameterisation. 0: the network's output is x0 (the original). K > 0: x0 = c_skip(k) x_k +
    # c_out(k) F (EDM-style preconditioning over the K-step cosine schedule, see :func:`skip_coefficients`), so
    # that at low noise x0 follows x_k by construction. A directly parameterised model trained briefly learns
    # x0 from its strong condition and ignores x_k (measured on the 2026-12 release: d x0 / d x_k ~ 0.05 at every
    # step, ideal ~1 at low noise); reconstruction guidance then has nothing to act through and the last,
    # unguided denoising step undoes it.
    skip_schedule_steps: int = 0
    sigma_data: float = 0.5  # std of normalised trajectory coordinates assumed by the preconditioning
    # Half side of the network's trajectory cube (``diffusion.TrajectoryNormalizer``), metres along the goal
    # direction. 0.65 is the original's; a path that leaves the contact by more along its direction is clipped
    # there, in training and in sampling alike (the dishwasher's 77 cm arc, T08/T09, ends at 0.65 / 0.77 of it).
    cube_half_side: float = 0.65
    # The frame of the goal condition. "camera": PE of the goal in the camera frame (metres), as the releases up to
    # 2026-12-24 were trained. "cube": PE of the goal in the trajectory cube, (goal - contact) / radius, where the
    # path's end should land: the original conditions on its scaled end point (its ``end_pos_scaled``). The
    # contact token stays in the camera frame (where in the scene the path starts).
    goal_frame: str = "camera"

    def __post_init__(self):
        if self.goal_frame not in GOAL_FRAMES:
            raise ValueError(f"FineConfig.goal_frame must be one of {GOAL_FRAMES}, got {self.goal_frame!r}")
        if not self.cube_half_side > 0:
            raise ValueError(f"FineConfig.cube_half_side must be > 0 metres, got {self.cube_half_side!r}")

    @property
    def jnp_dtype(self):
        return jnp.bfloat16 if self.dtype == "bfloat16" else jnp.float32


def skip_coefficients(k: Array, num_steps: int, sigma_data: float) -> tuple[Array, Array]:
    """(c_skip, c_out) of the preconditioned x0: x0 = c_skip x_k + c_out F at cosine-schedule step ``k``.

    With x_k = sqrt(abar) x0 + sqrt(1 - abar) eps, these are EDM's (Karras et al. 2022) coefficients for
    x_k / sqrt(abar) = x0 + sigma eps, sigma^2 = (1 - abar) / abar, written in x_k: c_skip -> 1, c_out -> 0 as
    k -> 0 (x0 ~ x_k) and c_skip -> 0, c_out -> sigma_data at pure noise.
    """
    ab = diffusion.cosine_schedule(num_steps).alphas_cumprod[k]
    denom = 1.0 - ab + sigma_data**2 * ab
    return sigma_data**2 * jnp.sqrt(ab) / denom, sigma_data * jnp.sqrt(1.0 - ab) / jnp.sqrt(denom)


def check_schedule(config: FineConfig, num_steps: int) -> None:
    """Raises unless a preconditioned model (``skip_schedule_steps`` > 0) runs on the schedule it was built for."""
    if config.skip_schedule_steps not in (0, num_steps):
        raise ValueError(f"FineConfig.skip_schedule_steps ({config.skip_schedule_steps}) must be 0 or the "
                         f"diffusion schedule's num_steps ({num_steps})")


def trajectory_normalizer(config: FineConfig, contact: Array, goal: Array) -> diffusion.TrajectoryNormalizer:
    """The trajectory cube of one query (contact, goal: (3,), camera frame) at the model's ``cube_half_side``."""
    return diffusion.TrajectoryNormalizer.from_contact_goal(contact, goal, config.cube_half_side)


def positional_encoding(x: Array, num_frequencies: int) -> Array:
    """NeRF-style encoding of points (..., 3) (metres, or trajectory-cube units) -> (..., 3 + 6 F)."""
    freqs = 2.0 ** jnp.arange(num_frequencies, dtype=jnp.float32)
    args = x[..., None, :] * freqs[:, None]  # (..., F, 3)
    enc = jnp.concatenate([jnp.sin(args), jnp.cos(args)], axis=-2).reshape(x.shape[:-1] + (-1,))
    return jnp.concatenate([x, enc], axis=-1)


@struct.dataclass
class FineContext:
    """What one observation contributes to every denoising step (batched: leading B)."""

    features: Array  # (B, R, R, R, C_m) TSDF feature volume
    origin: Array  # (B, 3) volume origin, camera frame
    voxel_size: Array  # (B,)
    cond: Array  # (B, D) conditional embedding
    uncond: Array  # (B, D) unconditional embedding (object and text blanked)


class FineModel(nn.Module):
    config: FineConfig = FineConfig()

    def setup(self):
        c = self.config
        dt = c.jnp_dtype
        self.tsdf_net = UNet3D(out_features=c.feature_dim, features=tuple(c.tsdf_unet_features), dtype=dt)
        self.object_net = ViT(out_features=c.cond_dim, dim=c.vit_dim, depth=c.vit_depth, heads=c.vit_heads,
                              patch=c.vit_patch, dtype=dt)
        self.text_in = nn.Dense(c.cond_dim)
        self.goal_in = nn.Dense(c.cond_dim)
        self.contact_in = nn.Dense(c.cond_dim)
        self.token_type = self.param("token_type", nn.initializers.normal(0.02), (4, c.cond_dim))
        self.cond_block = TransformerBlock(c.cond_dim, c.cond_heads)
        self.cond_out = nn.Dense(c.cond_dim)
        self.time_mlp = nn.Dense(c.time_dim)
        self.unet = TemporalUNet(out_features=3, base_features=c.unet_base, dim_mults=tuple(c.unet_mults), dtype=dt,
                                 conv_impl=c.conv_impl, norm_impl=c.norm_impl)

    def _condition(self, obj_feat: Array, text_emb: Array, goal: Array, contact: Array) -> Array:
        c = self.config
        if c.goal_frame == "cube":  # unclipped: a goal beyond the cube stays distinguishable
            nz = jax.vmap(lambda ci, gi: trajectory_normalizer(c, ci, gi))(contact, goal)
            goal = (goal - nz.centre) / nz.radius[:, None]
        tokens = jnp.stack([
            self.text_in(text_emb), obj_feat,
            self.goal_in(positional_encoding(goal, c.pe_frequencies)),
            self.contact_in(positional_encoding(contact, c.pe_frequencies)),
        ], axis=1) + self.token_type
        tokens = self.cond_block(tokens)
        return self.cond_out(mish(tokens.reshape(tokens.shape[0], -1)))

    def encode(
        self,
        tsdf_values: Array,
        tsdf_origin: Array,
        tsdf_voxel_size: Array,
        object_crop: Array,
        text_emb: Array,
        goal: Array,
        contact: Array,
        drop_condition: Array | None = None,
    ) -> FineContext:
        """Observation -> context.

        Args:
          tsdf_values: (B, R, R, R) observation TSDF (network input, ``unknown_free=True``).
          tsdf_origin, tsdf_voxel_size: (B, 3), (B,) its geometry (camera frame, metres).
          object_crop: (B, S, S, 3) float in [0, 1].
          text_emb: (B, 384) sentence embeddings.
          goal, contact: (B, 3) best goal and contact, camera frame.
          drop_condition: optional (B,) bool; True replaces the conditional embedding by the unconditional one
            (condition dropout for classifier-free guidance training).
        """
        feats = self.tsdf_net(tsdf_values[..., None])
        blank_crop = jnp.zeros_like(object_crop)
        both = self.object_net(jnp.concatenate([object_crop, blank_crop], axis=0))
        obj, obj_blank = jnp.split(both, 2, axis=0)
        cond = self._condition(obj, text_emb, goal, contact)
        uncond = self._condition(obj_blank, jnp.zeros_like(text_emb), goal, contact)
        if drop_condition is not None:
            cond = jnp.where(drop_condition[:, None], uncond, cond)
        return FineContext(features=feats, origin=tsdf_origin, voxel_size=tsdf_voxel_size, cond=cond, uncond=uncond)

    def denoise(self, x_n: Array, k: Array, cond: Array, features: Array, origin: Array,
                voxel_size: Array, centre: Array, radius: Array) -> Array:
        """One network pass: noisy normalised trajectories (B, H, 3), steps (B,) -> x0 (B, H, 3).

        ``cond`` (B, D) is a context's ``cond`` or ``uncond``. The waypoints are placed with ``centre``/``radius``
        ((B, 3)/(B,), or (3,)/() shared) and looked up in ``features``: either one volume (R, R, R, C_m) shared by
        the whole batch (sampling: the N samples of one observation, no copies) with ``origin`` (3,) and
        ``voxel_size`` (), or one volume per sample (B, R, R, R, C_m) with (B, 3) and (B,) (training).
        """
        c = self.config
        radius = jnp.asarray(radius)
        centre = jnp.asarray(centre)
        r = radius[:, None, None] if radius.ndim == 1 else radius
        ctr = centre[:, None, :] if centre.ndim == 2 else centre
        pts = x_n * r + ctr
        if features.ndim == 4:
            f = tsdf.trilinear(features, origin, voxel_size, pts, outside_value=0.0)
        else:
            f = jax.vmap(lambda g, o, v, p: tsdf.trilinear(g, o, v, p, outside_value=0.0))(
                features, origin, voxel_size, pts)
        if c.stop_feature_gradient:
            f = jax.lax.stop_gradient(f)
        t = self.time_mlp(sinusoidal_embedding(k, c.time_dim))
        h = jnp.concatenate([x_n, f.astype(x_n.dtype)], axis=-1)
        out = self.unet(h, jnp.concatenate([cond, mish(t)], axis=-1))
        if c.skip_schedule_steps:
            c_skip, c_out = skip_coefficients(k, c.skip_schedule_steps, c.sigma_data)
            out = c_skip[:, None, None] * x_n + c_out[:, None, None] * out
        return out

    def __call__(self, x_n, k, tsdf_values, tsdf_origin, tsdf_voxel_size, object_crop, text_emb, goal, contact,
                 centre, radius, drop_condition=None):
        """Training forward: encode + one denoising pass (used by ``init`` and the loss)."""
        ctx = self.encode(tsdf_values, tsdf_origin, tsdf_voxel_size, object_crop, text_emb, goal, contact,
                          drop_condition)
        return self.denoise(x_n, k, ctx.cond, ctx.features, ctx.origin, ctx.voxel_size, centre, radius)


def make_denoise_fn(model: FineModel, params, context: FineContext, normalizer: diffusion.TrajectoryNormalizer,
                    index: int | None = None, num_steps: int | None = None) -> diffusion.DenoiseFn:
    """Binds one observation's context: returns denoise_fn(x (B, H, 3), k (B,), conditional (B,) bool) -> x0.

    ``context`` holds one observation (unbatched leaves, e.g. inside ``vmap`` over observations) or, with
    ``index``, a batch from which observation ``index`` is taken. The N samples share the observation's feature
    volume (no per-sample copies).

    With ``num_steps`` (the sampler's K), the U-Net's FiLM vectors, which depend only on the step and the branch
    (conditional or not), are computed here for all 2 K (step, branch) pairs, once, and each call looks its rows
    up in that table instead of running the time embedding and the residual blocks' condition Dense layers: the
    same function for steps 0 <= k < K (a step outside them gives NaN), with fewer kernels inside the
    sampler's loop (BENCHMARKS.md). Call it outside the loop (as ``diffusion.sample``'s callers do). A bfloat16
    model's U-Net weights are cast to bfloat16 here too, once, for the same reason.
    """
    if index is not None:
        context = jax.tree.map(lambda a: a[index], context)
    if model.config.jnp_dtype != jnp.float32:  # cast once here, not at every step (the same values)
        cast = cast_params_to_compute_dtype(params["params"]["unet"], model.config.unet_mults, model.config.jnp_dtype)
        params = {**params, "params": {**params["params"], "unet": cast}}

    def apply(variables, x_k, k, conditional, mutable=False):
        cond = jnp.where(conditional[:, None], context.cond, context.uncond)
        return model.apply(variables, x_k, k, cond, context.features, context.origin, context.voxel_size,
                           normalizer.centre, normalizer.radius, method=FineModel.denoise, mutable=mutable)

    if num_steps is None:
        return lambda x_k, k, conditional: apply(params, x_k, k, conditional)

    # Row 2 k + b holds step k, branch b (0: conditional, 1: unconditional). The probe's waypoints are
    # irrelevant (the FiLM vectors do not depend on them): the shortest horizon the U-Net accepts.
    ks = jnp.repeat(jnp.arange(num_steps, dtype=jnp.int32), 2)
    branch = jnp.tile(jnp.array([True, False]), num_steps)
    probe = jnp.zeros((2 * num_steps, 2 ** (len(model.config.unet_mults) - 1), 3), jnp.float32)
    _, state = apply(params, probe, ks, branch, mutable=[FILM_COLLECTION])
    leaves, treedef = jax.tree.flatten(state[FILM_COLLECTION])
    splits = np.cumsum([leaf.shape[-1] for leaf in leaves])[:-1].tolist()
    table = jnp.concatenate(leaves, axis=-1)  # (2 K, sum of 2 F): one lookup per call for every block

    def denoise_fn(x_k, k, conditional):
        rows = table.at[2 * k + (~conditional).astype(k.dtype)].get(mode="fill", fill_value=jnp.nan,
                                                                   wrap_negative_indices=False)
        films = jax.tree.unflatten(treedef, jnp.split(rows, splits, axis=-1))
        return apply({**params, FILM_COLLECTION: films}, x_k, k, conditional)

    return denoise_fn


def param_count(params) -> int:
    return int(sum(x.size for x in jax.tree.leaves(params)))
