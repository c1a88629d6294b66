"""Per-clip quality and the filter (§3.2: "filter clips by the final optimisation loss").

The quality score is eq. 2's final RMS residual over all correspondences (centimetres; lower is better). The
filter also rejects clips whose optimisation was not constrained enough to trust, each with a named reason:

- ``loss``: final RMS residual above ``max_rmse_rel`` of the correspondences' mean depth (a metric-depth
  model's errors grow with depth, so a fixed number in cm would reject every distant third-person view);
- ``few_frames``: fewer than ``min_frame_fraction`` of the frames registered and refined with enough
  correspondences;
- ``few_hand_frames``: the hand centre was found in fewer than ``min_hand_fraction`` of the frames;
- ``inconsistent_reference``: the reference frame has fewer than ``min_consistent`` consistent landmarks
  (eq. 1 did not find a frame whose metric depth agrees with the scaled SfM);
- ``scale_spread``: per-frame depth-scale corrections spread more than ``max_log_ds_std`` (log std), i.e.
  eq. 2 had to bend frames far more than a metric-depth model's per-frame error;
- ``sfm_inconsistent``: within a frame, the landmarks' log(metric depth / SfM depth) deviate from the frame's
  median by more than ``max_landmark_mad`` (median absolute deviation). A metric-depth model's error is mostly
  one factor per frame, so a good SfM gives ~0.01 here; a broken reconstruction (a wrong focal length, a
  flipped or merged model) gives 0.1-0.5 (measured: 0.0125 on good pycolmap clips, 0.19 on the one failed
  reconstruction of 50).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np


@dataclasses.dataclass(frozen=True)
class QualityConfig:
    max_rmse_rel: float = 0.04
    min_frame_fraction: float = 0.5
    min_hand_fraction: float = 0.5
    min_consistent: int = 10
    max_log_ds_std: float = 0.3
    min_correspondences: int = 50
    max_landmark_mad: float = 0.06


def assess(
    data_rmse_m: float,
    frame_count: np.ndarray,
    frame_valid: np.ndarray,
    ref_frame: int,
    consistent: np.ndarray,
    ds: np.ndarray,
    hand_valid: np.ndarray,
    cfg: QualityConfig = QualityConfig(),
    landmark_mad: float | None = None,
    mean_depth_m: float = 1.0,
) -> dict[str, Any]:
    """Returns ``{"quality": rmse_cm, "passed": bool, "reasons": [...], ...measures}``.

    Args:
      data_rmse_m: eq. 2 final RMS residual, metres.
      frame_count: (T,) correspondences per frame at the end of eq. 2 (0 for k and padding).
      frame_valid: (T,) registered, non-padding frames.
      ref_frame: k.
      consistent: (T,) consistent landmarks per frame from eq. 1.
      ds: (T,) depth-scale factors.
      hand_valid: (T,) frames with a hand centre.
      landmark_mad: see ``sfm_inconsistent`` (:func:`landmark_log_mad`); None skips that test.
      mean_depth_m: mean depth of eq. 2's correspondences (``loss`` is judged relative to it).
    """
    fv = np.asarray(frame_valid, bool)
    n = int(fv.sum())
    refined = (np.asarray(frame_count) >= cfg.min_correspondences) & fv
    refined[ref_frame] = fv[ref_frame]
    frac_frames = float(refined.sum()) / max(len(fv), 1)
    frac_hand = float(np.asarray(hand_valid, bool)[fv].sum()) / max(n, 1)
    log_ds = np.log(np.asarray(ds, np.float64)[fv])
    ds_std = float(log_ds.std()) if log_ds.size else 0.0
    rmse_cm = float(data_rmse_m) * 100.0
    rel = float(data_rmse_m) / max(float(mean_depth_m), 1e-6)
    reasons = []
    if not np.isfinite(rmse_cm) or not rel <= cfg.max_rmse_rel:
        reasons.append("loss")
    if frac_frames < cfg.min_frame_fraction:
        reasons.append("few_frames")
    if frac_hand < cfg.min_hand_fraction:
        reasons.append("few_hand_frames")
    if int(np.asarray(consistent)[ref_frame]) < cfg.min_consistent:
        reasons.append("inconsistent_reference")
    if ds_std > cfg.max_log_ds_std:
        reasons.append("scale_spread")
    if landmark_mad is not None and not landmark_mad <= cfg.max_landmark_mad:
        reasons.append("sfm_inconsistent")
    return {"quality": rmse_cm, "rmse_rel": rel, "passed": not reasons, "reasons": reasons,
            "refined_frame_fraction": frac_frames,
            "landmark_mad": None if landmark_mad is None else float(landmark_mad),
            "hand_frame_fraction": frac_hand, "log_ds_std": ds_std,
            "ref_consistent": int(np.asarray(consistent)[ref_frame]), "config": dataclasses.asdict(cfg)}


def landmark_log_mad(d_sfm: np.ndarray, d_metric: np.ndarray, weight: np.ndarray) -> float:
    """Median over landmarks of |log(D / d_sfm) - that frame's median| ((T, M) arrays from eq. 1); inf if none."""
    lr = np.log(np.maximum(d_metric, 1e-9)) - np.log(np.maximum(d_sfm, 1e-12))
    devs = [np.abs(lr[i][weight[i]] - np.median(lr[i][weight[i]])) for i in range(lr.shape[0]) if weight[i].any()]
    return float(np.median(np.concatenate(devs))) if devs else float("inf")


class ClipSkipped(ValueError):
    """A clip that cannot give labels; ``reason`` is a short machine-readable code for the skip report."""

    def __init__(self, reason: str, detail: str = ""):
        super().__init__(f"{reason}: {detail}" if detail else reason)
        self.reason = reason
        self.detail = detail


MIN_FRAMES = 3  # two frames give no trajectory worth smoothing and a degenerate SfM


def check_inputs(depth: np.ndarray, hand_mask: np.ndarray, object_mask: np.ndarray, min_frames: int = MIN_FRAMES,
                 min_hand_fraction: float = 0.5, min_hand_pixels: int = 20) -> None:
    """Raises :class:`ClipSkipped` for inputs that cannot be extracted (before any SfM or optimisation).

    Reasons: ``too_few_frames`` (fewer than ``min_frames``: two frames give no trajectory worth smoothing and
    a degenerate SfM), ``depth_all_invalid`` (no finite positive depth anywhere, e.g. all NaN),
    ``no_hand`` (no hand in the first frame, or in fewer than ``min_hand_fraction`` of the frames),
    ``empty_object_mask`` (no object pixels in the first frame).
    """
    T = int(np.shape(depth)[0])
    if T < min_frames:
        raise ClipSkipped("too_few_frames", f"{T} frames; need at least {min_frames}")
    d = np.asarray(depth)
    if not np.any(np.isfinite(d) & (d > 0)):
        raise ClipSkipped("depth_all_invalid", "no finite positive depth in any frame (all NaN / zero)")
    hand_px = np.asarray(hand_mask, bool).reshape(T, -1).sum(1)
    if hand_px[0] < min_hand_pixels:
        raise ClipSkipped("no_hand", f"{int(hand_px[0])} hand pixels in the first frame")
    frac = float(np.mean(hand_px >= min_hand_pixels))
    if frac < min_hand_fraction:
        raise ClipSkipped("no_hand", f"hand visible in {frac:.0%} of the frames")
    if not np.asarray(object_mask, bool)[0].any():
        raise ClipSkipped("empty_object_mask", "no object pixels in the first frame")
