"""Stand-ins for the foundation models of §3.2, with the errors real ones make.

No metric-depth, segmentation or video-inpainting weights can ship (DESIGN §8), so synthetic clips are turned
into what those models would output:

- "metric depth" = GT depth x a per-frame log-normal scale error (default sigma = 10%) x a smooth multiplicative
  bias field x per-pixel noise, with edge artefacts (flying pixels blended across depth discontinuities) and
  holes (missing depth = 0);
- hand / object masks with per-frame random dilation or erosion;
- the hand-less first frame by ``cv2.inpaint`` over the (dilated) hand mask, or the clean render as an option;
- the hand-less first frame's depth and object mask, what the depth and segmentation models give on that
  inpainted frame (the paper's model inputs are the inpainted colour and *its* depth, §3.2). Without them the
  training inputs carry the hand: a hand-shaped hole in the object mask right at the contact, and the hand's
  own depth. A contact predictor trained so learns to find the hole, which no test scene has (measured in the
  eleventh session with ``experiments/input_shortcut.py``: on 16 demo frames it lands on the hand 9 times with
  the training inputs, 5 times with test-like ones). From the clip's hand-less render where the generator
  gives one (``Clip.depth0_clean`` / ``object_mask0_clean``), with frame 0's depth scale error; otherwise the
  dilated hand region is filled (depth by ``cv2.inpaint``, the mask closed over the hand inside the object's
  box).

Every setting and every per-frame draw is returned in a JSON-serialisable record for the clip's metadata.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import cv2
import numpy as np


@dataclasses.dataclass(frozen=True)
class DepthNoiseConfig:
    """Metric-depth stand-in.

    Attributes:
      scale_sigma: std of log(per-frame scale); 0.1 = the "10% log-normal" default.
      bias_amplitude: max relative amplitude of the smooth multiplicative bias field (per frame).
      bias_cells: the field is a bicubic upsampling of a (bias_cells x bias_cells) random grid.
      pixel_noise: std of the relative per-pixel noise.
      hole_fraction: expected fraction of pixels set to 0 (missing) in random blobs.
      edge_band: width in pixels of the flying-pixel band at depth discontinuities (0 = off).
      edge_threshold: relative depth jump that counts as a discontinuity.
      max_depth: beyond this (metres) the stand-in returns 0 (a model's range).
    """

    scale_sigma: float = 0.10
    bias_amplitude: float = 0.03
    bias_cells: int = 4
    pixel_noise: float = 0.005
    hole_fraction: float = 0.02
    edge_band: int = 2
    edge_threshold: float = 0.05
    max_depth: float = 10.0


@dataclasses.dataclass(frozen=True)
class MaskNoiseConfig:
    """Segmentation stand-in: each frame's mask is dilated (k > 0) or eroded (k < 0) by k pixels,
    k uniform in [-max_erode, max_dilate]; a frame's mask is dropped entirely with ``drop_prob``."""

    max_dilate: int = 3
    max_erode: int = 2
    drop_prob: float = 0.0


@dataclasses.dataclass(frozen=True)
class StandinConfig:
    depth: DepthNoiseConfig = DepthNoiseConfig()
    mask: MaskNoiseConfig = MaskNoiseConfig()
    inpaint: str = "cv2"  # "cv2" (cv2.inpaint TELEA over the dilated hand mask) or "clean" (the hand-less render)
    inpaint_dilate: int = 4
    inpaint_radius: float = 5.0


def fill_hand_region(depth0: np.ndarray, object_mask0: np.ndarray, hand_mask0: np.ndarray, dilate: int,
                      radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Fallback hand-less depth (H, W) and object mask (H, W) of frame 0 when the clip has no hand-less render:
    depth inpainted (cv2 TELEA, in millimetres) over the dilated hand, the object mask extended over the
    dilated hand within the object's box (so that the hand leaves no hole or notch in it)."""
    hand = cv2.dilate(np.asarray(hand_mask0, np.uint8), _disk(dilate)) > 0 if dilate > 0 else np.asarray(hand_mask0)
    d = np.asarray(depth0, np.float32)
    fill = (hand | (d <= 0)).astype(np.uint8)
    mm = np.clip(d * 1000.0, 0, 65535).astype(np.uint16)
    filled = cv2.inpaint(mm, fill, radius, cv2.INPAINT_TELEA).astype(np.float32) / 1000.0
    depth = np.where(hand, filled, d).astype(np.float32)
    obj = np.asarray(object_mask0, bool)
    mask = obj.copy()
    if obj.any():
        vs, us = np.nonzero(obj)
        box = np.zeros_like(obj)
        box[vs.min():vs.max() + 1, us.min():us.max() + 1] = True
        grown = cv2.morphologyEx((obj | hand).astype(np.uint8), cv2.MORPH_CLOSE, _disk(max(dilate, 1))) > 0
        mask = obj | (grown & hand & box)
    return depth, mask


def _disk(r: int) -> np.ndarray:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))


def metric_depth_standin(
    depth: np.ndarray, rng: np.random.Generator, cfg: DepthNoiseConfig = DepthNoiseConfig()
) -> tuple[np.ndarray, dict[str, Any]]:
    """GT depth (T, H, W) metres (0 = none) -> noisy metric depth (T, H, W) float32 (0 = missing) and a record
    with the per-frame scale factors (``noisy / gt`` before the bias field)."""
    depth = np.asarray(depth, np.float32)
    T, H, W = depth.shape
    scales = np.exp(rng.normal(0.0, cfg.scale_sigma, T)).astype(np.float32)
    out = np.empty_like(depth)
    for i in range(T):
        d = depth[i]
        valid = d > 0
        grid = rng.uniform(-1.0, 1.0, (cfg.bias_cells, cfg.bias_cells)).astype(np.float32)
        field = 1.0 + cfg.bias_amplitude * cv2.resize(grid, (W, H), interpolation=cv2.INTER_CUBIC)
        n = 1.0 + cfg.pixel_noise * rng.standard_normal((H, W)).astype(np.float32)
        x = d * scales[i] * field * n
        if cfg.edge_band > 0:
            # flying pixels: near a discontinuity the predicted depth is a blend of both sides
            dmax = cv2.dilate(d, _disk(1))
            dmin = cv2.erode(np.where(valid, d, d.max() + 1.0).astype(np.float32), _disk(1))
            edge = (dmax - dmin) > cfg.edge_threshold * np.maximum(dmin, 1e-3)
            band = cv2.dilate(edge.astype(np.uint8), _disk(cfg.edge_band)) > 0
            blurred = cv2.blur(x, (2 * cfg.edge_band + 3, 2 * cfg.edge_band + 3))
            w = rng.uniform(0.3, 1.0, (H, W)).astype(np.float32)
            x = np.where(band, w * blurred + (1 - w) * x, x)
        if cfg.hole_fraction > 0:
            holes = np.zeros((H, W), np.uint8)
            area = 0.0
            target = cfg.hole_fraction * H * W
            while area < target:
                c = (int(rng.integers(0, W)), int(rng.integers(0, H)))
                axes = (int(rng.integers(2, max(3, W // 20))), int(rng.integers(2, max(3, H // 20))))
                cv2.ellipse(holes, c, axes, float(rng.uniform(0, 180)), 0, 360, 1, -1)
                area += np.pi * axes[0] * axes[1]
            x = np.where(holes > 0, 0.0, x)
        x = np.where(valid & (x < cfg.max_depth), x, 0.0)
        out[i] = np.maximum(x, 0.0)
    return out, {"config": dataclasses.asdict(cfg), "frame_scales": scales.tolist()}


def noisy_masks(
    masks: np.ndarray, rng: np.random.Generator, cfg: MaskNoiseConfig = MaskNoiseConfig()
) -> tuple[np.ndarray, dict[str, Any]]:
    """(T, H, W) bool -> (T, H, W) bool with per-frame dilation/erosion; the record lists the per-frame k."""
    masks = np.asarray(masks, bool)
    out = np.empty_like(masks)
    ks = rng.integers(-cfg.max_erode, cfg.max_dilate + 1, masks.shape[0])
    drops = rng.random(masks.shape[0]) < cfg.drop_prob
    for i, (m, k) in enumerate(zip(masks, ks, strict=True)):
        m8 = m.astype(np.uint8)
        if drops[i]:
            out[i] = False
        elif k > 0:
            out[i] = cv2.dilate(m8, _disk(int(k))) > 0
        elif k < 0:
            out[i] = cv2.erode(m8, _disk(int(-k))) > 0
        else:
            out[i] = m
    return out, {"config": dataclasses.asdict(cfg), "dilate_px": ks.tolist(), "dropped": np.flatnonzero(drops).tolist()}


def inpaint_hand(rgb0: np.ndarray, hand_mask0: np.ndarray, dilate: int = 4, radius: float = 5.0) -> np.ndarray:
    """Hand-less frame 0 (H, W, 3) uint8 by ``cv2.inpaint`` (TELEA) over the hand mask dilated by ``dilate`` px."""
    m = cv2.dilate(np.asarray(hand_mask0, np.uint8), _disk(dilate)) if dilate > 0 else np.asarray(hand_mask0, np.uint8)
    bgr = cv2.cvtColor(np.asarray(rgb0, np.uint8), cv2.COLOR_RGB2BGR)
    return cv2.cvtColor(cv2.inpaint(bgr, m, radius, cv2.INPAINT_TELEA), cv2.COLOR_BGR2RGB)


@dataclasses.dataclass
class Standins:
    """What the foundation models would give for a clip.

    Attributes:
      depth: (T, H, W) float32 metric-depth stand-in, metres, 0 = missing.
      hand_mask, object_mask: (T, H, W) bool predicted masks.
      rgb0_inpainted: (H, W, 3) uint8 hand-less frame 0.
      depth0_inpainted: (H, W) float32 metric-depth stand-in of the hand-less frame 0 (metres, 0 = missing).
      object_mask0_inpainted: (H, W) bool object mask of the hand-less frame 0.
      record: settings and per-frame draws (JSON-serialisable).
    """

    depth: np.ndarray
    hand_mask: np.ndarray
    object_mask: np.ndarray
    rgb0_inpainted: np.ndarray
    depth0_inpainted: np.ndarray
    object_mask0_inpainted: np.ndarray
    record: dict[str, Any]


def make_standins(clip, seed: int, cfg: StandinConfig = StandinConfig()) -> Standins:
    """Applies all stand-ins to a :class:`~vidbot_jax.extraction.synthetic.Clip` (seeded; independent of the
    clip's own seed so that the same render can be re-noised)."""
    rng = np.random.default_rng(seed)
    depth, drec = metric_depth_standin(clip.depth, rng, cfg.depth)
    hand, hrec = noisy_masks(clip.hand_mask, rng, cfg.mask)
    obj, orec = noisy_masks(clip.object_mask, rng, cfg.mask)
    if cfg.inpaint == "clean":
        rgb0 = clip.rgb0_clean.copy()
    elif cfg.inpaint == "cv2":
        rgb0 = inpaint_hand(clip.rgb[0], hand[0], cfg.inpaint_dilate, cfg.inpaint_radius)
    else:
        raise ValueError(f"inpaint must be 'cv2' or 'clean'; got {cfg.inpaint!r}")
    depth0_clean = getattr(clip, "depth0_clean", None)
    mask0_clean = getattr(clip, "object_mask0_clean", None)
    if depth0_clean is not None and mask0_clean is not None:
        # The depth model run on the hand-less frame: frame 0's scale error, its own bias field and noise
        # (a separate stream, so the clip's other draws do not change).
        scale0 = DepthNoiseConfig(**{**dataclasses.asdict(cfg.depth), "scale_sigma": 0.0})
        d0, _ = metric_depth_standin(np.asarray(depth0_clean, np.float32)[None] * drec["frame_scales"][0],
                                     np.random.default_rng([seed, 1]), scale0)
        m0, _ = noisy_masks(np.asarray(mask0_clean, bool)[None], np.random.default_rng([seed, 2]), cfg.mask)
        depth0, mask0, obs_source = d0[0], m0[0], "hand-less render"
    else:
        depth0, mask0 = fill_hand_region(depth[0], obj[0], hand[0], cfg.inpaint_dilate, cfg.inpaint_radius)
        obs_source = "hand region filled"
    record = {"seed": int(seed), "inpaint": cfg.inpaint, "depth": drec, "hand_mask": hrec, "object_mask": orec,
              "observation_frame": obs_source}
    return Standins(depth=depth, hand_mask=hand, object_mask=obj, rgb0_inpainted=rgb0, depth0_inpainted=depth0,
                    object_mask0_inpainted=mask0, record=record)
