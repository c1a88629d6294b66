"""Coarse affordance stage (paper §3.3.1, DESIGN §3): the goal predictor pi_c^goal, the contact predictor
pi_c^cont, their input preparation, and the read-out of heatmaps into 3D contact and goal points.

Frames and units: camera frame (OpenCV axes), metres, z-depth; pixels ``(u, v)`` = (column, row) with integer
pixel centres (``vidbot_jax.geometry``). An *observation* is one RGB-D frame at the goal predictor's input size
(``GoalConfig.height x width``; resize it and scale K first, see :func:`resize_observation`), its intrinsics, the
object of interest as a boolean mask and/or a box ``(u0, v0, u1, v1)`` (continuous pixel coordinates of the box
edges: pixels ``a..b`` of a row are covered by ``a - 0.5 .. b + 0.5``) and the instruction's 384-d sentence
embedding (``vidbot_jax.text``).

Goal predictor. Input (H, W, 4): ImageNet-normalised RGB and a depth channel ``D' - d_s``, where ``d_s`` is the
*start depth* (median observed depth of the object) and ``D'`` the observed depth with holes filled with ``d_s``,
so the channel is the scene depth relative to the object. An encoder (GroupNorm/SiLU residual levels, stride 2
between levels) gives a bottleneck feature map; its cells become tokens (+ 2D sinusoidal positions). Conditions:
the RoI-aligned (bilinear, 6x6) bottleneck feature in the object box (36 tokens, as tokens rather than the
original's mean so the Perceiver sees the object's layout), a 64-d MLP feature of the normalised box, and the
projected text embedding. A Perceiver fuses them into the tokens; a transformer + MLP over the fused tokens
regresses the goal depth residual ``d_g - d_s`` per token (bilinearly upsampled to full resolution); the decoder
turns the fused tokens into a per-pixel goal heatmap logit and a 2-channel vector field. By default the goal
decoder has no skip connections (as the original), which forces the heatmap through the conditioned bottleneck.

Contact predictor. Input (S, S, 3): the object crop (a square of side ``crop_pad_ratio`` x the box's longer side,
centred on the box, resampled to S x S) with pixels outside the object mask set to the mean colour (0 after
normalisation). Encoder, Perceiver fusion with the text token, a transformer layer, and a U-Net decoder with
skips: heatmap logit + vector field, in crop pixels.

Read-out (:func:`predict_coarse`): keep the top 5% of each heatmap, draw pixels with probability proportional
to it, fit a diagonal GMM by EM (4 components for contact, 1 for goal), draw 100 samples, and lift them: contact
samples with the observed depth (robust window median, object mask preferred, or with
``ReadoutConfig.contact_depth = "front"`` the window's nearest depth; fallback the start depth), goal
samples with the predicted depth. The best contact/goal is the sample of highest GMM density.
"""

from __future__ import annotations

import dataclasses
from functools import partial

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vidbot_jax import geometry, heatmaps
from vidbot_jax.nn.conv2d import Decoder2D, Encoder2D, check_divisible
from vidbot_jax.nn.mlp import MLP
from vidbot_jax.nn.perceiver import PerceiverFusion
from vidbot_jax.nn.positional import sinusoidal_2d
from vidbot_jax.nn.roi_align import image_box_to_feature, roi_align
from vidbot_jax.nn.sampling import bilinear_sample
from vidbot_jax.nn.transformer import TransformerEncoder

Array = jax.Array

# ImageNet statistics (the original normalises its RGB input with them).
RGB_MEAN = (0.485, 0.456, 0.406)
RGB_STD = (0.229, 0.224, 0.225)
TEXT_DIM = 384
# Output channels of both decoders: heatmap logit, vector field (du, dv).
OUT_CHANNELS = 3
# The original's goal input size (rows, columns).
GOAL_INPUT_HW = (256, 448)
# Smallest crop side (pixels of the observation), so that tiny boxes do not ask for infinite magnification.
MIN_CROP_SIDE_PX = 8.0
# Standard deviation of learned embeddings (RoI bins, condition types), as the Perceiver latents.
EMBED_INIT_STD = 0.02


def _dtype(name: str) -> jnp.dtype:
    return jnp.dtype(name)


# ----------------------------------------------------------------------------------------------------------
# Configurations
# ----------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GoalConfig:
    """pi_c^goal. Defaults: 256x448 input (the original's), 4.67 M parameters (18.7 MB in float32).

    The original used a VQGAN-style hourglass with 64 channels, multipliers (1, 2, 4, 8, 16) and 2 residual
    blocks per level (~10x more parameters); ours keeps the five levels (bottleneck = input / 16) with fewer
    channels so that a checkpoint ships (<= 30 MB) and a step is fast.
    """

    height: int = GOAL_INPUT_HW[0]
    width: int = GOAL_INPUT_HW[1]
    channels: tuple[int, ...] = (32, 64, 96, 128, 192)
    blocks_per_level: int = 1
    norm_groups: int = 32
    use_skips: bool = False
    token_dim: int = 192
    roi_size: int = 6
    roi_sampling_ratio: int = 2
    bbox_feature_dim: int = 64
    text_dim: int = TEXT_DIM
    num_latents: int = 16
    num_heads: int = 8
    num_self_attn_layers: int = 2
    perceiver_widening: int = 1
    dropout: float = 0.1
    depth_dim: int = 128
    depth_layers: int = 2
    depth_heads: int = 4
    depth_mlp_hidden: tuple[int, ...] = (128,)
    # Soft normalisation of the vector field: v / sqrt(|v|^2 + eps^2) (unit away from 0, finite gradient at 0).
    vf_eps: float = 1e-2
    dtype: str = "float32"

    def __post_init__(self) -> None:
        check_divisible(self.height, self.width, len(self.channels), "GoalConfig input")

    @property
    def stride(self) -> int:
        return 2 ** (len(self.channels) - 1)

    @property
    def token_hw(self) -> tuple[int, int]:
        return self.height // self.stride, self.width // self.stride


@dataclasses.dataclass(frozen=True)
class ContactConfig:
    """pi_c^cont. Defaults: 256x256 crops (the original's), 4.93 M parameters (19.7 MB in float32).

    The original used an ImageNet-pretrained ResNet-50 encoder/decoder (no such weights ship here); ours is
    trained from scratch.
    """

    crop_size: int = 256
    crop_pad_ratio: float = 1.5
    channels: tuple[int, ...] = (32, 64, 96, 128, 192)
    blocks_per_level: int = 1
    norm_groups: int = 32
    use_skips: bool = True
    token_dim: int = 192
    text_dim: int = TEXT_DIM
    num_latents: int = 16
    num_heads: int = 8
    num_self_attn_layers: int = 2
    perceiver_widening: int = 1
    dropout: float = 0.1
    transformer_layers: int = 1
    transformer_widening: int = 2
    vf_eps: float = 1e-2
    dtype: str = "float32"

    def __post_init__(self) -> None:
        check_divisible(self.crop_size, self.crop_size, len(self.channels), "ContactConfig crop")

    @property
    def stride(self) -> int:
        return 2 ** (len(self.channels) - 1)


CONTACT_DEPTH_MODES = ("median", "front")


@dataclasses.dataclass(frozen=True)
class ReadoutConfig:
    """Heatmap -> 3D points (DESIGN §3). Pixel quantities are in the heatmap's own pixels."""

    top_fraction: float = 0.05
    num_draws: int = 512
    num_samples: int = 100
    em_iters: int = 30
    contact_components: int = 4
    goal_components: int = 1
    # Variance floor of the GMM (pixels^2): a uniformly jittered pixel alone has variance 1/12.
    min_variance_px2: float = 0.25
    depth_window: int = 5
    min_depth_m: float = 1e-3
    max_depth_m: float = 10.0
    outlier_mads: float = 3.0
    outlier_floor_m: float = 0.02
    # How a contact pixel's depth is read from the window: "median" (robust to outliers, the original's; beside
    # a protruding handle it reads the panel) | "front" (the nearest valid depth, heatmaps.front_depth). On the
    # benchmark "front" attached far less (experiments/contact_attachment.py): the pixel lies beside the handle.
    contact_depth: str = "median"

    def __post_init__(self):
        if self.contact_depth not in CONTACT_DEPTH_MODES:
            raise ValueError(f"contact_depth must be one of {CONTACT_DEPTH_MODES}; got {self.contact_depth!r}")


def tiny_goal_config(height: int = 32, width: int = 56) -> GoalConfig:
    """A few-thousand-parameter goal predictor for tests and CPU smoke runs (3 levels, stride 4)."""
    return GoalConfig(height=height, width=width, channels=(8, 16, 16), norm_groups=8, token_dim=16, num_latents=4,
                      num_heads=2, depth_dim=16, depth_heads=2, depth_mlp_hidden=(16,), bbox_feature_dim=8,
                      dropout=0.0)


def compact_goal_config(height: int = GOAL_INPUT_HW[0], width: int = GOAL_INPUT_HW[1]) -> GoalConfig:
    """A ~0.4 M-parameter goal predictor with the default's five levels (CPU-scale training)."""
    return GoalConfig(height=height, width=width, channels=(16, 32, 48, 64, 96), norm_groups=8, token_dim=96,
                      num_latents=8, num_heads=4, depth_dim=64, depth_heads=4, depth_mlp_hidden=(64,),
                      bbox_feature_dim=32)


def compact_contact_config(crop_size: int = 128) -> ContactConfig:
    """A ~0.4 M-parameter contact predictor on 128 x 128 crops (CPU-scale training)."""
    return ContactConfig(crop_size=crop_size, channels=(16, 32, 48, 64, 96), norm_groups=8, token_dim=96,
                         num_latents=8, num_heads=4)


def tiny_contact_config(crop_size: int = 32) -> ContactConfig:
    """A few-thousand-parameter contact predictor for tests and CPU smoke runs."""
    return ContactConfig(crop_size=crop_size, channels=(8, 16, 16), norm_groups=8, token_dim=16, num_latents=4,
                         num_heads=2, dropout=0.0)


# ----------------------------------------------------------------------------------------------------------
# Observations and input preparation (pure jnp, one sample; vmap for batches)
# ----------------------------------------------------------------------------------------------------------


@struct.dataclass
class Observation:
    """One RGB-D observation with its object and instruction (add a leading batch axis B for batches).

    Attributes:
      rgb: (H, W, 3) uint8.
      depth: (H, W) float32 z-depth, metres, 0 = missing.
      K: (3, 3) intrinsics of this (H, W) image.
      mask: (H, W) bool object mask (use :func:`box_mask` when only a box is known).
      bbox: (4,) float32 object box (u0, v0, u1, v1), edges in continuous pixel coordinates.
      text: (384,) float32 sentence embedding of the instruction.
    """

    rgb: Array
    depth: Array
    K: Array
    mask: Array
    bbox: Array
    text: Array


@struct.dataclass
class CropWindow:
    """A square window of the observation resampled to an S x S crop.

    ``origin`` (2,) is the window's top-left edge (u, v) in observation pixels and ``scale`` the size of one
    crop pixel in observation pixels: crop pixel centre ``c`` <-> observation ``origin + (c + 0.5) * scale``.
    """

    origin: Array
    scale: Array

    def to_image(self, uv_crop: Array) -> Array:
        return self.origin + (uv_crop + 0.5) * self.scale

    def to_crop(self, uv_image: Array) -> Array:
        return (uv_image - self.origin) / self.scale - 0.5

    def intrinsics(self, K: Array) -> Array:
        """K of the crop (principal point shifted and scaled, unlike the original)."""
        s = self.scale
        return jnp.array(
            [[K[0, 0] / s, K[0, 1] / s, (K[0, 2] - self.origin[0]) / s - 0.5],
             [0.0, K[1, 1] / s, (K[1, 2] - self.origin[1]) / s - 0.5],
             [0.0, 0.0, 1.0]],
            K.dtype,
        )


def normalize_rgb(rgb: Array) -> Array:
    """uint8 (..., 3) -> float32 ImageNet-normalised."""
    x = rgb.astype(jnp.float32) / 255.0
    return (x - jnp.asarray(RGB_MEAN, jnp.float32)) / jnp.asarray(RGB_STD, jnp.float32)


def box_mask(bbox: Array, height: int, width: int) -> Array:
    """(H, W) bool: pixel centres inside the box (u0, v0, u1, v1)."""
    grid = geometry.pixel_grid(height, width)
    u, v = grid[..., 0], grid[..., 1]
    return (u >= bbox[0]) & (u <= bbox[2]) & (v >= bbox[1]) & (v <= bbox[3])


def mask_bbox(mask: np.ndarray) -> np.ndarray:
    """Host helper: the tight box (4,) float32 of a non-empty (H, W) bool mask (edges: +-0.5 around pixels)."""
    rows = np.flatnonzero(np.any(mask, axis=1))
    cols = np.flatnonzero(np.any(mask, axis=0))
    if rows.size == 0:
        raise ValueError("mask is empty: the object must cover at least one pixel")
    return np.array([cols[0] - 0.5, rows[0] - 0.5, cols[-1] + 0.5, rows[-1] + 0.5], np.float32)


def start_depth(obs: Observation, min_depth: float, max_depth: float) -> Array:
    """() median observed depth over the object (mask pixels with valid depth); over the box if the mask has no
    valid depth; 0 if neither has (the host-side checks reject such observations)."""
    h, w = obs.depth.shape
    valid = (obs.depth > min_depth) & (obs.depth <= max_depth)
    flat = obs.depth.reshape(1, -1)
    on_obj = (obs.mask & valid).reshape(1, -1)
    in_box = (box_mask(obs.bbox, h, w) & valid).reshape(1, -1)
    med_obj, n_obj = heatmaps.masked_median(flat, on_obj)
    med_box, _ = heatmaps.masked_median(flat, in_box)
    return jnp.where(n_obj[0] > 0, med_obj[0], med_box[0])


def goal_input(obs: Observation, readout: ReadoutConfig) -> tuple[Array, Array]:
    """-> (x (H, W, 4) float32 network input, start depth () metres). See the module docstring."""
    d_s = start_depth(obs, readout.min_depth_m, readout.max_depth_m)
    valid = (obs.depth > readout.min_depth_m) & (obs.depth <= readout.max_depth_m)
    rel = jnp.where(valid, obs.depth, d_s) - d_s
    return jnp.concatenate([normalize_rgb(obs.rgb), rel[..., None]], axis=-1), d_s


def crop_window(bbox: Array, cfg: ContactConfig) -> CropWindow:
    """The square window around a box: side ``crop_pad_ratio * max(box sides)``, centred on the box."""
    centre = 0.5 * (bbox[:2] + bbox[2:])
    side = jnp.maximum(cfg.crop_pad_ratio * jnp.max(bbox[2:] - bbox[:2]), MIN_CROP_SIDE_PX)
    return CropWindow(origin=centre - 0.5 * side, scale=side / cfg.crop_size)


def crop_pixel_grid(window: CropWindow, size: int) -> Array:
    """(S, S, 2) observation pixel coordinates of the crop's pixel centres."""
    return window.to_image(geometry.pixel_grid(size, size))


def contact_input(obs: Observation, cfg: ContactConfig) -> tuple[Array, CropWindow]:
    """-> (x (S, S, 3) float32 masked, normalised object crop, its window). Bilinear resampling; pixels outside
    the image or the object mask take the mean colour (0 after normalisation)."""
    window = crop_window(obs.bbox, cfg)
    grid = crop_pixel_grid(window, cfg.crop_size)
    x = normalize_rgb(obs.rgb)
    crop = bilinear_sample(x, grid, mode="constant", cval=0.0)
    m = bilinear_sample(obs.mask.astype(jnp.float32), grid, mode="constant", cval=0.0)
    return jnp.where((m >= 0.5)[..., None], crop, 0.0), window


# ----------------------------------------------------------------------------------------------------------
# Networks
# ----------------------------------------------------------------------------------------------------------


def _soft_unit(v: Array, eps: float) -> Array:
    return v * jax.lax.rsqrt(jnp.sum(v * v, axis=-1, keepdims=True) + eps * eps)


def _tokens(feature: Array, dim: int, dtype: jnp.dtype, name: str) -> Array:
    """(B, h, w, C) -> (B, h w, dim) projected tokens + fixed 2D sinusoidal positions."""
    b, h, w, c = feature.shape
    tok = nn.Dense(dim, dtype=dtype, name=name)(feature.reshape(b, h * w, c))
    return tok + jnp.asarray(sinusoidal_2d(h, w, dim), tok.dtype)[None]


def _split_outputs(out: Array, eps: float) -> dict[str, Array]:
    return {"heatmap_logit": out[..., 0], "vf": _soft_unit(out[..., 1:3], eps)}


class GoalPredictor(nn.Module):
    """(x (B, H, W, 4), bbox (B, 4) observation pixels, text (B, 384)) ->
    {heatmap_logit (B, H, W), vf (B, H, W, 2), depth_residual (B, H, W) metres}."""

    cfg: GoalConfig

    @nn.compact
    def __call__(self, x: Array, bbox: Array, text: Array, deterministic: bool = True) -> dict[str, Array]:
        c = self.cfg
        dt = _dtype(c.dtype)
        b, h, w, _ = x.shape
        if (h, w) != (c.height, c.width):
            raise ValueError(f"goal input must be {c.height}x{c.width}; got {h}x{w}")
        feats = Encoder2D(c.channels, c.blocks_per_level, c.norm_groups, dt, name="encoder")(x)
        bottleneck = feats[-1]
        th, tw = bottleneck.shape[1], bottleneck.shape[2]
        tokens = _tokens(bottleneck, c.token_dim, dt, "token_proj")

        # Object: RoI-align of the bottleneck in the box -> roi_size^2 tokens with learned bin embeddings.
        fbox = image_box_to_feature(bbox, float(c.stride))
        roi = jax.vmap(lambda f, bx: roi_align(f, bx, c.roi_size, c.roi_size, c.roi_sampling_ratio))(
            bottleneck, fbox
        )
        roi = nn.Dense(c.token_dim, dtype=dt, name="roi_proj")(roi.reshape(b, c.roi_size**2, -1))
        roi_pos = self.param("roi_pos", nn.initializers.normal(EMBED_INIT_STD), (c.roi_size**2, c.token_dim))
        roi = roi + roi_pos.astype(dt)
        # Box: normalised edges in [0, 1] -> MLP feature.
        norm = jnp.asarray([w, h, w, h], jnp.float32)
        box_feat = MLP((c.bbox_feature_dim,), c.bbox_feature_dim, dtype=dt, name="bbox_mlp")((bbox + 0.5) / norm)
        box_tok = nn.Dense(c.token_dim, dtype=dt, name="bbox_proj")(box_feat)[:, None]
        text_tok = nn.Dense(c.token_dim, dtype=dt, name="text_proj")(text.astype(dt))[:, None]
        # Type embeddings tell the three kinds of condition apart.
        kinds = self.param("cond_type", nn.initializers.normal(EMBED_INIT_STD), (3, c.token_dim)).astype(dt)
        cond = jnp.concatenate([roi + kinds[0], box_tok + kinds[1], text_tok + kinds[2]], axis=1)

        fused = PerceiverFusion(c.num_latents, c.num_heads, c.num_self_attn_layers, c.perceiver_widening,
                                c.dropout, dtype=dt, name="perceiver")(tokens, cond, deterministic)

        # Goal depth: transformer + MLP over the fused tokens -> residual per token -> full resolution.
        dtok = nn.Dense(c.depth_dim, dtype=dt, name="depth_proj")(fused)
        dtok = dtok + jnp.asarray(sinusoidal_2d(th, tw, c.depth_dim), dt)[None]
        dtok = TransformerEncoder(c.depth_layers, c.depth_heads, dropout=c.dropout, dtype=dt, name="depth_tf")(
            dtok, deterministic
        )
        res = MLP(c.depth_mlp_hidden, 1, dtype=dt, name="depth_mlp")(dtok).astype(jnp.float32)
        res = jax.image.resize(res.reshape(b, th, tw, 1), (b, h, w, 1), method="bilinear")[..., 0]

        z = nn.Dense(c.channels[-1], dtype=dt, name="unproj")(fused).reshape(b, th, tw, c.channels[-1])
        out = Decoder2D(c.channels, OUT_CHANNELS, c.blocks_per_level, c.use_skips, c.norm_groups, dt,
                        name="decoder")(z, feats if c.use_skips else None)
        result = _split_outputs(out, c.vf_eps)
        result["depth_residual"] = res
        return result


class ContactPredictor(nn.Module):
    """(x (B, S, S, 3) masked crop, text (B, 384)) -> {heatmap_logit (B, S, S), vf (B, S, S, 2)} in crop pixels."""

    cfg: ContactConfig

    @nn.compact
    def __call__(self, x: Array, text: Array, deterministic: bool = True) -> dict[str, Array]:
        c = self.cfg
        dt = _dtype(c.dtype)
        b, h, w, _ = x.shape
        if (h, w) != (c.crop_size, c.crop_size):
            raise ValueError(f"contact input must be {c.crop_size}x{c.crop_size}; got {h}x{w}")
        feats = Encoder2D(c.channels, c.blocks_per_level, c.norm_groups, dt, name="encoder")(x)
        bottleneck = feats[-1]
        th, tw = bottleneck.shape[1], bottleneck.shape[2]
        tokens = _tokens(bottleneck, c.token_dim, dt, "token_proj")
        text_tok = nn.Dense(c.token_dim, dtype=dt, name="text_proj")(text.astype(dt))[:, None]
        fused = PerceiverFusion(c.num_latents, c.num_heads, c.num_self_attn_layers, c.perceiver_widening,
                                c.dropout, dtype=dt, name="perceiver")(tokens, text_tok, deterministic)
        fused = TransformerEncoder(c.transformer_layers, c.num_heads, c.transformer_widening, c.dropout, dt,
                                   name="transformer")(fused, deterministic)
        z = nn.Dense(c.channels[-1], dtype=dt, name="unproj")(fused).reshape(b, th, tw, c.channels[-1])
        out = Decoder2D(c.channels, OUT_CHANNELS, c.blocks_per_level, c.use_skips, c.norm_groups, dt,
                        name="decoder")(z, feats if c.use_skips else None)
        return _split_outputs(out, c.vf_eps)


# ----------------------------------------------------------------------------------------------------------
# Pure functional entry points
# ----------------------------------------------------------------------------------------------------------


def init_rng(key: Array) -> Array:
    """A parameter-initialisation key derived from a raw (threefry) key.

    Flax draws every parameter from its own split of the init key; with threefry that puts ~200 inlined
    threefry hashes in the init program, which takes XLA tens of seconds to compile on a CPU. Initialisation
    only needs distinct, well-spread streams, so it uses XLA's RngBitGenerator (``unsafe_rbg``: its key
    splitting is statistically weaker, which does not matter for weights) and compiles ~3x faster. The result
    is a deterministic function of ``key`` on a given backend (CPU and GPU values differ).
    """
    return jax.random.wrap_key_data(jax.random.bits(key, (4,), jnp.uint32), impl="unsafe_rbg")


def init_goal(cfg: GoalConfig, key: Array) -> dict:
    """Parameters of the goal predictor (a pytree) from a raw PRNG key."""
    x = jnp.zeros((1, cfg.height, cfg.width, 4), jnp.float32)
    box = jnp.array([[0.0, 0.0, cfg.width / 2, cfg.height / 2]], jnp.float32)
    return GoalPredictor(cfg).init(init_rng(key), x, box, jnp.zeros((1, cfg.text_dim), jnp.float32))["params"]


def init_contact(cfg: ContactConfig, key: Array) -> dict:
    """Parameters of the contact predictor (a pytree) from a raw PRNG key."""
    x = jnp.zeros((1, cfg.crop_size, cfg.crop_size, 3), jnp.float32)
    return ContactPredictor(cfg).init(init_rng(key), x, jnp.zeros((1, cfg.text_dim), jnp.float32))["params"]


def apply_goal(params: dict, cfg: GoalConfig, x: Array, bbox: Array, text: Array,
               rng: Array | None = None) -> dict[str, Array]:
    """Goal forward pass; dropout is active iff ``rng`` is given (training)."""
    rngs = None if rng is None else {"dropout": rng}
    return GoalPredictor(cfg).apply({"params": params}, x, bbox, text, deterministic=rng is None, rngs=rngs)


def apply_contact(params: dict, cfg: ContactConfig, x: Array, text: Array,
                  rng: Array | None = None) -> dict[str, Array]:
    """Contact forward pass; dropout is active iff ``rng`` is given (training)."""
    rngs = None if rng is None else {"dropout": rng}
    return ContactPredictor(cfg).apply({"params": params}, x, text, deterministic=rng is None, rngs=rngs)


def param_count(params) -> int:
    return int(sum(np.prod(p.shape) for p in jax.tree_util.tree_leaves(params)))


# ----------------------------------------------------------------------------------------------------------
# Read-out
# ----------------------------------------------------------------------------------------------------------


@struct.dataclass
class PointSet:
    """Samples lifted to 3D for one kind (contact or goal); leading batch axis B when batched.

    Attributes:
      points: (N, 3) camera frame, metres.
      uv: (N, 2) observation pixels.
      log_prob: (N,) GMM log density of each sample (in the heatmap's pixels).
      best: (3,) the sample of highest density; best_uv (2,).
      depth_found: (N,) bool, the depth came from observed pixels (contacts) / always True (goals).
      gmm: the fitted mixture (heatmap pixels: crop pixels for contacts).
    """

    points: Array
    uv: Array
    log_prob: Array
    best: Array
    best_uv: Array
    depth_found: Array
    gmm: heatmaps.DiagGMM


@struct.dataclass
class CoarsePrediction:
    """Output of :func:`predict_coarse` (leading batch axis B).

    contact / goal: PointSet; goal_heatmap (B, H, W) and contact_heatmap (B, S, S) probabilities; window: the
    contact crop windows; start_depth (B,) metres; goal_depth_residual (B, H, W) metres.
    """

    contact: PointSet
    goal: PointSet
    goal_heatmap: Array
    contact_heatmap: Array
    window: CropWindow
    start_depth: Array
    goal_depth_residual: Array


def _fit_and_sample(prob: Array, key: Array, n_components: int, r: ReadoutConfig):
    h, w = prob.shape
    k_draw, k_fit, k_sample = jax.random.split(key, 3)
    draws = heatmaps.draw_top_pixels(prob, k_draw, r.num_draws, r.top_fraction)
    gmm = heatmaps.fit_diag_gmm(draws, k_fit, n_components, r.em_iters, r.min_variance_px2)
    uv = heatmaps.sample_gmm(gmm, k_sample, r.num_samples)
    uv = jnp.stack([jnp.clip(uv[:, 0], -0.5, w - 0.5), jnp.clip(uv[:, 1], -0.5, h - 0.5)], axis=-1)
    return gmm, uv, heatmaps.gmm_log_prob(gmm, uv)


def readout_goal(prob: Array, depth_residual: Array, d_s: Array, K: Array, key: Array,
                 r: ReadoutConfig) -> PointSet:
    """Goal heatmap (H, W) probabilities -> goal PointSet lifted with the predicted depth d_s + residual."""
    gmm, uv, lp = _fit_and_sample(prob, key, r.goal_components, r)
    z = d_s + bilinear_sample(depth_residual, uv, mode="edge")
    pts = heatmaps.lift(uv, z, K)
    i = jnp.argmax(lp)
    return PointSet(points=pts, uv=uv, log_prob=lp, best=pts[i], best_uv=uv[i],
                    depth_found=jnp.ones(uv.shape[:1], bool), gmm=gmm)


def readout_contact(prob: Array, window: CropWindow, depth: Array, mask: Array, d_s: Array, K: Array,
                    key: Array, r: ReadoutConfig) -> PointSet:
    """Contact heatmap (S, S) in crop pixels -> contact PointSet lifted with the observed depth (the window's
    robust median, or its nearest valid value with ``r.contact_depth = "front"``).

    The contact lies on the visible object: crop pixels outside the image or the object mask get probability 0
    before the GMM fit (the network never sees them: its input is masked), unless that leaves nothing (then the
    in-image pixels are used). The best contact is the most probable sample that lies on the mask with its depth
    found; failing that, the most probable one with depth found; failing that, the most probable one.
    """
    h, w = depth.shape
    grid = crop_pixel_grid(window, prob.shape[0])
    inside = ((grid[..., 0] >= -0.5) & (grid[..., 0] <= w - 0.5) & (grid[..., 1] >= -0.5)
              & (grid[..., 1] <= h - 0.5))
    on_object = bilinear_sample(mask.astype(jnp.float32), grid, mode="constant", cval=0.0) >= 0.5
    support = jnp.where(jnp.any(inside & on_object), inside & on_object, inside)
    gmm, uv_crop, lp = _fit_and_sample(jnp.where(support, prob, 0.0), key, r.contact_components, r)
    uv = window.to_image(uv_crop)
    uv = jnp.stack([jnp.clip(uv[:, 0], -0.5, w - 0.5), jnp.clip(uv[:, 1], -0.5, h - 0.5)], axis=-1)
    if r.contact_depth == "front":
        z, found = heatmaps.front_depth(depth, uv, r.depth_window, r.min_depth_m, r.max_depth_m, d_s, mask)
    else:
        z, found = heatmaps.robust_depth(depth, uv, r.depth_window, r.min_depth_m, r.max_depth_m, r.outlier_mads,
                                         r.outlier_floor_m, d_s, mask)
    pts = heatmaps.lift(uv, z, K)
    pix = jnp.round(uv).astype(jnp.int32)
    on_mask = mask[jnp.clip(pix[:, 1], 0, h - 1), jnp.clip(pix[:, 0], 0, w - 1)] & found
    eligible = jnp.where(jnp.any(on_mask), on_mask, jnp.where(jnp.any(found), found, True))
    i = jnp.argmax(jnp.where(eligible, lp, -jnp.inf))
    return PointSet(points=pts, uv=uv, log_prob=lp, best=pts[i], best_uv=uv[i], depth_found=found, gmm=gmm)


@partial(jax.jit, static_argnames=("goal_cfg", "contact_cfg", "readout"))
def predict_coarse(goal_params: dict, contact_params: dict, obs: Observation, key: Array, *,
                   goal_cfg: GoalConfig, contact_cfg: ContactConfig,
                   readout: ReadoutConfig = ReadoutConfig()) -> CoarsePrediction:
    """Batched coarse prediction: obs with leading axis B -> CoarsePrediction (leading axis B).

    ``key`` is split per sample and per kind, so sample i's result does not depend on the batch size.
    """
    b = obs.rgb.shape[0]
    xg, d_s = jax.vmap(lambda o: goal_input(o, readout))(obs)
    xc, window = jax.vmap(lambda o: contact_input(o, contact_cfg))(obs)
    g = apply_goal(goal_params, goal_cfg, xg, obs.bbox, obs.text)
    c = apply_contact(contact_params, contact_cfg, xc, obs.text)
    g_prob = jax.nn.sigmoid(g["heatmap_logit"])
    c_prob = jax.nn.sigmoid(c["heatmap_logit"])
    keys = jax.vmap(lambda i: jax.random.split(jax.random.fold_in(key, i)))(jnp.arange(b))  # (B, 2, key)
    goal = jax.vmap(lambda p, res, ds, K, k: readout_goal(p, res, ds, K, k, readout))(
        g_prob, g["depth_residual"], d_s, obs.K, keys[:, 0]
    )
    contact = jax.vmap(lambda p, win, dep, m, ds, K, k: readout_contact(p, win, dep, m, ds, K, k, readout))(
        c_prob, window, obs.depth, obs.mask, d_s, obs.K, keys[:, 1]
    )
    return CoarsePrediction(contact=contact, goal=goal, goal_heatmap=g_prob, contact_heatmap=c_prob,
                            window=window, start_depth=d_s, goal_depth_residual=g["depth_residual"])


# ----------------------------------------------------------------------------------------------------------
# Host-side validation and convenience
# ----------------------------------------------------------------------------------------------------------


def check_instruction(instruction, name: str = "instruction") -> str:
    """``ValueError`` unless a non-blank str."""
    if not isinstance(instruction, str):
        raise ValueError(f"{name} must be a str; got {type(instruction).__name__}")
    if not instruction.strip():
        raise ValueError(f"{name} is empty: give the task, e.g. 'open the drawer'")
    return instruction


def check_bbox(bbox, height: int, width: int, name: str = "bbox") -> np.ndarray:
    """Validates a box (u0, v0, u1, v1) for an (H, W) image -> float32 (4,), clipped to the image extent.

    ``ValueError`` if it is not 4 finite numbers, has zero (or negative) area, or is not inside the image extent
    ``[-0.5, W - 0.5] x [-0.5, H - 0.5]``; up to half a pixel beyond it is tolerated (and clipped) so that boxes in
    the ``[0, W] x [0, H]`` edge convention are accepted.
    """
    b = np.asarray(bbox, np.float64)
    if b.shape != (4,):
        raise ValueError(f"{name} must be 4 numbers (u0, v0, u1, v1); got shape {b.shape}")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"{name} contains NaN or inf: {b.tolist()}")
    if b[2] <= b[0] or b[3] <= b[1]:
        raise ValueError(f"{name} has zero area (need u1 > u0 and v1 > v0): {b.tolist()}")
    lo, hi_u, hi_v = -1.0, width, height  # the extent plus half a pixel of tolerance
    if b[0] < lo or b[1] < lo or b[2] > hi_u or b[3] > hi_v:
        raise ValueError(f"{name} {b.tolist()} lies (partly) outside the {width}x{height} image")
    out = np.array([max(b[0], -0.5), max(b[1], -0.5), min(b[2], width - 0.5), min(b[3], height - 0.5)])
    return out.astype(np.float32)


def check_observation_arrays(rgb, depth, K, height: int, width: int) -> None:
    """``ValueError`` naming the argument for an image of the wrong size/type, a bad depth map or a bad K."""
    if np.shape(rgb) != (height, width, 3):
        raise ValueError(f"rgb must be a {height}x{width}x3 image (the model's input size; use resize_observation);"
                         f" got shape {tuple(np.shape(rgb))}")
    if np.asarray(rgb).dtype != np.uint8:
        raise ValueError(f"rgb must be uint8; got {np.asarray(rgb).dtype}")
    if np.shape(depth) != (height, width):
        raise ValueError(f"depth must be {height}x{width} like rgb; got shape {tuple(np.shape(depth))}")
    geometry.check_depth(depth)
    geometry.check_intrinsics(K)


def make_observation(rgb, depth, K, instruction: str, *, bbox=None, mask=None, goal_cfg: GoalConfig,
                     text_encoder=None, readout: ReadoutConfig = ReadoutConfig()) -> Observation:
    """Validates one observation and embeds its instruction -> an ``Observation`` with batch axis 1.

    Give ``mask`` (H, W) bool and/or ``bbox``; the box defaults to the mask's tight box, the mask to the box.
    ``text_encoder``: a callable list[str] -> (B, 384) (default ``vidbot_jax.text.get_text_encoder()``).
    """
    h, w = goal_cfg.height, goal_cfg.width
    check_observation_arrays(rgb, depth, K, h, w)
    check_instruction(instruction)
    if mask is None and bbox is None:
        raise ValueError("give the object as bbox and/or mask")
    if mask is not None:
        mask = np.asarray(mask).astype(bool)
        if mask.shape != (h, w):
            raise ValueError(f"mask must be {h}x{w} like rgb; got shape {mask.shape}")
        if not mask.any():
            raise ValueError("mask is empty: the object must cover at least one pixel")
    box = check_bbox(bbox if bbox is not None else mask_bbox(mask), h, w)
    if mask is None:
        mask = np.asarray(box_mask(jnp.asarray(box), h, w))
    d = np.asarray(depth, np.float32)
    ok = (d > readout.min_depth_m) & (d <= readout.max_depth_m)
    if not (ok & mask).any() and not (ok & np.asarray(box_mask(jnp.asarray(box), h, w))).any():
        raise ValueError("depth has no valid pixel on the object (mask/bbox): cannot anchor the start depth")
    if text_encoder is None:
        from vidbot_jax.text import get_text_encoder

        text_encoder = get_text_encoder()
    text = np.asarray(text_encoder([instruction]), np.float32)
    return Observation(rgb=jnp.asarray(rgb)[None], depth=jnp.asarray(d)[None],
                       K=jnp.asarray(K, jnp.float32)[None], mask=jnp.asarray(mask)[None],
                       bbox=jnp.asarray(box)[None], text=jnp.asarray(text))


def resize_observation(rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, height: int, width: int,
                       mask: np.ndarray | None = None):
    """Host helper: resize RGB (area/linear), depth and mask (nearest, so no depth is invented across edges) to
    (height, width) and scale K accordingly -> (rgb, depth, K, mask)."""
    import cv2

    h0, w0 = depth.shape
    sx, sy = width / w0, height / h0
    interp = cv2.INTER_AREA if sx < 1 and sy < 1 else cv2.INTER_LINEAR
    rgb2 = cv2.resize(np.asarray(rgb), (width, height), interpolation=interp)
    depth2 = cv2.resize(np.asarray(depth, np.float32), (width, height), interpolation=cv2.INTER_NEAREST)
    K2 = np.asarray(K, np.float64).copy()
    # Pixel centres at integers: u' = (u + 0.5) * s - 0.5.
    K2[0, :] *= sx
    K2[1, :] *= sy
    K2[0, 2] = (K[0, 2] + 0.5) * sx - 0.5
    K2[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
    mask2 = None
    if mask is not None:
        mask2 = cv2.resize(np.asarray(mask, np.uint8), (width, height), interpolation=cv2.INTER_NEAREST) > 0
    return rgb2, depth2, K2.astype(np.float32), mask2
