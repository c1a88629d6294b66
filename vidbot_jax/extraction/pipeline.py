"""One clip end to end: SfM result + foundation-model outputs -> metric poses, depth scales, labels, quality.

Host side (numpy) prepares fixed-shape, padded arrays (:class:`OptimInputs`); the optimizer (:func:`optimize`:
eq. 1, reference frame, eq. 2) is one jitted function of those arrays, and :func:`optimize_batch` is its
``vmap`` over a leading clip axis (clips padded to the same frame count, ``frame_valid`` masking the padding).
Labels and the quality filter run on the host afterwards.
"""

from __future__ import annotations

import dataclasses
from functools import partial
from typing import Any

import cv2
import jax
import numpy as np
from flax import struct

from vidbot_jax.extraction import labels as labels_lib
from vidbot_jax.extraction import quality as quality_lib
from vidbot_jax.extraction.refine import RefineConfig, RefineResult, refine_poses
from vidbot_jax.extraction.scale import ScaleConfig, ScaleResult, estimate_global_scale
from vidbot_jax.extraction.sfm import SfmResult, camera_centres

Array = jax.Array


@dataclasses.dataclass(frozen=True)
class ExtractionConfig:
    """All extraction settings.

    Attributes:
      scale / refine / labels / quality: the stage configs.
      max_obs_per_frame: landmark observations kept per frame (M, padding size for eq. 1).
      static_dilate: hand and object masks are dilated by this many pixels before they define the static region
        (DESIGN §6: "hand and object masks dilated").
      refine_enabled: run eq. 2 (False = eq. 1 only; both label sets are computed by :func:`extract` anyway).
      depth_cap_hand_factor: eq. 2's depth cap is ``max(refine.max_depth, factor * median hand depth)``. The
        original's 1.25 m suits egocentric video (hands at ~0.5 m, where the cap stays 1.25 m); a third-person
        camera 1.5-2 m from a cabinet would otherwise keep no pixel at all. None = always ``refine.max_depth``.
    """

    scale: ScaleConfig = ScaleConfig()
    refine: RefineConfig = RefineConfig()
    labels: labels_lib.LabelConfig = labels_lib.LabelConfig()
    quality: quality_lib.QualityConfig = quality_lib.QualityConfig()
    max_obs_per_frame: int = 512
    static_dilate: int = 5
    refine_enabled: bool = True
    depth_cap_hand_factor: float | None = 1.5


@struct.dataclass
class OptimInputs:
    """Padded per-clip arrays for the optimizer (T frames, M observations per frame).

    Attributes:
      depth: (T, H, W) float32 metric-depth stand-in, metres, 0 = missing.
      static: (T, H, W) bool static region.
      K: (3, 3) float32.
      cam_from_world: (T, 4, 4) float32 SfM poses (SfM units).
      obs_uv: (T, M, 2) float32 landmark pixels (integer-centred).
      obs_xyz: (T, M, 3) float32 landmark positions, SfM world frame.
      obs_valid: (T, M) bool.
      frame_valid: (T,) bool registered and not padding.
      depth_cap: () float32 eq. 2's depth cap for this clip, metres.
    """

    depth: Array
    static: Array
    K: Array
    cam_from_world: Array
    obs_uv: Array
    obs_xyz: Array
    obs_valid: Array
    frame_valid: Array
    depth_cap: Array


@struct.dataclass
class OptimOutputs:
    """Optimizer outputs (see :class:`ScaleResult` and :class:`RefineResult` for the fields' meaning).

    Attributes:
      scale: eq. 1 result.
      cam_from_world_eq1: (T, 4, 4) metric poses from eq. 1 alone (SfM translation x s_g).
      refine: eq. 2 result (its ``cam_from_world`` are the refined metric poses, ``ds`` the depth scales).
    """

    scale: ScaleResult
    cam_from_world_eq1: Array
    refine: RefineResult


def static_mask(hand_mask: np.ndarray, object_mask: np.ndarray, dilate: int) -> np.ndarray:
    """(T, H, W) bool: not hand and not object, both dilated by ``dilate`` pixels."""
    dyn = np.asarray(hand_mask, bool) | np.asarray(object_mask, bool)
    if dilate > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * dilate + 1,) * 2)
        dyn = np.stack([cv2.dilate(m.astype(np.uint8), k) > 0 for m in dyn])
    return ~dyn


def prepare_inputs(sfm: SfmResult, depth: np.ndarray, hand_mask: np.ndarray, object_mask: np.ndarray,
                   cfg: ExtractionConfig = ExtractionConfig(), pad_to: int | None = None,
                   extra_dynamic: np.ndarray | None = None) -> OptimInputs:
    """Host-side packing of one clip (numpy arrays; ``pad_to`` pads the frame axis with invalid frames)."""
    T = depth.shape[0]
    dyn_obj = object_mask if extra_dynamic is None else (np.asarray(object_mask, bool) | extra_dynamic)
    static = static_mask(hand_mask, dyn_obj, cfg.static_dilate)
    uv, xyz, ov = sfm.per_frame_observations(cfg.max_obs_per_frame)
    depth = np.where(np.isfinite(depth), depth, 0.0).astype(np.float32)
    fv = np.asarray(sfm.registered, bool).copy()
    cfw = np.asarray(sfm.cam_from_world, np.float32)
    cap = cfg.refine.max_depth
    hand_d = depth[np.asarray(hand_mask, bool) & (depth > 0)]
    if cfg.depth_cap_hand_factor is not None and hand_d.size:
        cap = max(cap, cfg.depth_cap_hand_factor * float(np.median(hand_d)))
    if pad_to is not None and pad_to > T:
        p = pad_to - T

        def pad(a, value=0):
            return np.concatenate([a, np.full((p,) + a.shape[1:], value, a.dtype)], 0)

        depth, static, uv, xyz = pad(depth), pad(static, False), pad(uv), pad(xyz)
        ov, fv = pad(ov, False), pad(fv, False)
        cfw = np.concatenate([cfw, np.tile(np.eye(4, dtype=np.float32), (p, 1, 1))], 0)
    return OptimInputs(depth=depth, static=static, K=np.asarray(sfm.K, np.float32), cam_from_world=cfw,
                       obs_uv=uv, obs_xyz=xyz, obs_valid=ov, frame_valid=fv, depth_cap=np.float32(cap))


def _optimize(inp: OptimInputs, scale_cfg: ScaleConfig, refine_cfg: RefineConfig) -> OptimOutputs:
    sc = estimate_global_scale(inp.cam_from_world, inp.obs_xyz, inp.obs_uv, inp.obs_valid, inp.depth, inp.static,
                               inp.frame_valid, scale_cfg)
    metric = inp.cam_from_world.at[:, :3, 3].multiply(sc.s_g)
    rf = refine_poses(inp.depth, inp.static, inp.K, metric, sc.ref_frame, inp.frame_valid, refine_cfg,
                      max_depth=inp.depth_cap)
    return OptimOutputs(scale=sc, cam_from_world_eq1=metric, refine=rf)


@partial(jax.jit, static_argnames=("scale_cfg", "refine_cfg"))
def optimize(inp: OptimInputs, scale_cfg: ScaleConfig = ScaleConfig(),
             refine_cfg: RefineConfig = RefineConfig()) -> OptimOutputs:
    """Eq. 1 + reference frame + eq. 2 for one clip (jitted)."""
    return _optimize(inp, scale_cfg, refine_cfg)


@partial(jax.jit, static_argnames=("scale_cfg", "refine_cfg"))
def optimize_batch(inp: OptimInputs, scale_cfg: ScaleConfig = ScaleConfig(),
                   refine_cfg: RefineConfig = RefineConfig()) -> OptimOutputs:
    """:func:`optimize` vmapped over a leading clip axis of every field of ``inp``."""
    return jax.vmap(lambda x: _optimize(x, scale_cfg, refine_cfg))(inp)


def stack_inputs(items: list[OptimInputs]) -> OptimInputs:
    """Stacks same-shape :class:`OptimInputs` along a new leading clip axis."""
    return jax.tree_util.tree_map(lambda *xs: np.stack(xs), *items)


@dataclasses.dataclass
class ExtractionResult:
    """Everything :func:`extract` derives for a clip (numpy).

    Attributes:
      labels_eq1: labels from eq. 1 alone (None if they could not be formed).
      labels: labels from eq. 1 + eq. 2 (the dataset's labels; None if they could not be formed).
      quality: :func:`vidbot_jax.extraction.quality.assess` output.
      s_g: metres per SfM unit. ref_frame: k. ds: (T,) depth scales.
      cam_from_world_eq1 / cam_from_world: (T, 4, 4) metric poses without / with eq. 2.
      K: (3, 3). obs_frame: the labels' frame. info: diagnostics (JSON-serialisable).
    """

    labels_eq1: labels_lib.Labels | None
    labels: labels_lib.Labels | None
    quality: dict[str, Any]
    s_g: float
    ref_frame: int
    ds: np.ndarray
    cam_from_world_eq1: np.ndarray
    cam_from_world: np.ndarray
    K: np.ndarray
    obs_frame: int
    info: dict[str, Any]


def finish(out: OptimOutputs, sfm: SfmResult, depth: np.ndarray | None, hand_mask: np.ndarray | None, T: int,
           cfg: ExtractionConfig = ExtractionConfig(), seed: int = 0,
           hands: labels_lib.HandObservations | None = None,
           object_mask: np.ndarray | None = None) -> ExtractionResult:
    """Host-side labels and quality from one clip's optimizer outputs (padding stripped to ``T`` frames).

    The hand observations come from ``hands`` (:func:`vidbot_jax.extraction.labels.observe_hands`, computed
    before the optimizer, e.g. in a worker process) or are computed here from ``depth``, ``hand_mask`` (and
    ``object_mask``, which ``LabelConfig.trajectory_source = "part"`` needs).
    """
    o = jax.tree_util.tree_map(lambda x: np.asarray(x), out)
    fv = np.asarray(sfm.registered, bool)
    reg = np.flatnonzero(fv)
    obs_frame = int(reg[0]) if reg.size else 0
    ds = o.refine.ds[:T].astype(np.float64) if cfg.refine_enabled else np.ones(T)
    P1 = o.cam_from_world_eq1[:T].astype(np.float64)
    P2 = o.refine.cam_from_world[:T].astype(np.float64) if cfg.refine_enabled else P1
    K = np.asarray(sfm.K, np.float64)
    errors = []
    if hands is None:
        try:
            hands = labels_lib.observe_hands(depth, hand_mask, K, fv, obs_frame, seed, cfg.labels, object_mask)
        except ValueError as e:
            errors.append(str(e))
    l1 = l2 = None
    if hands is not None:
        try:
            l1 = labels_lib.labels_from_hands(hands, P1, np.ones(T), cfg.labels)
            l2 = labels_lib.labels_from_hands(hands, P2, ds, cfg.labels)
        except ValueError as e:
            errors.append(str(e))
    hv = l2.hand_valid if l2 is not None else np.zeros(T, bool)
    mad = quality_lib.landmark_log_mad(o.scale.d_sfm[:T], o.scale.d_metric[:T], o.scale.weight[:T])
    q = quality_lib.assess(float(o.refine.data_rmse), o.refine.frame_count[:T], fv, int(o.scale.ref_frame),
                           o.scale.consistent[:T], ds, hv, cfg.quality, landmark_mad=mad,
                           mean_depth_m=float(o.refine.mean_depth))
    if l2 is None:
        q["passed"] = False
        q["reasons"] = q["reasons"] + ["no_labels"]
    info = {
        "s_init": float(o.scale.s_init), "s_g": float(o.scale.s_g), "ref_frame": int(o.scale.ref_frame),
        "eq1_loss": [float(x) for x in o.scale.loss[[0, -1]]],
        "eq2_rmse_initial_cm": float(o.refine.initial_rmse) * 100, "eq2_rmse_final_cm": float(o.refine.data_rmse) * 100,
        "ds": [float(x) for x in ds], "label_errors": errors,
        "num_registered": int(fv.sum()), "sfm_backend": sfm.backend,
        "label_source": None if l2 is None else l2.source,
    }
    return ExtractionResult(labels_eq1=l1, labels=l2, quality=q, s_g=float(o.scale.s_g),
                            ref_frame=int(o.scale.ref_frame), ds=ds, cam_from_world_eq1=P1, cam_from_world=P2, K=K,
                            obs_frame=obs_frame, info=info)


def extract(sfm: SfmResult, depth: np.ndarray, hand_mask: np.ndarray, object_mask: np.ndarray,
            cfg: ExtractionConfig = ExtractionConfig(), seed: int = 0, pad_to: int | None = None,
            extra_dynamic: np.ndarray | None = None) -> ExtractionResult:
    """One clip: pack, optimize (jitted), labels, quality.

    Args:
      sfm: SfM result (any backend).
      depth: (T, H, W) metric depth (stand-in or files), metres, 0/NaN = missing.
      hand_mask / object_mask: (T, H, W) bool.
      pad_to: pad the frame axis (so that clips of different lengths share one compiled optimizer).
      extra_dynamic: optional (T, H, W) bool of other moving regions excluded from the static set.
    """
    T = depth.shape[0]
    inp = prepare_inputs(sfm, depth, hand_mask, object_mask, cfg, pad_to, extra_dynamic)
    out = optimize(inp, cfg.scale, cfg.refine)
    return finish(out, sfm, np.where(np.isfinite(depth), depth, 0.0), hand_mask, T, cfg, seed,
                  object_mask=object_mask)


# ----------------------------------------------------------------------------------------------------------
# Evaluation against ground truth (synthetic clips)
# ----------------------------------------------------------------------------------------------------------


def gauge_alignment(est_cfw: np.ndarray, gt_cfw: np.ndarray, mask: np.ndarray, with_scale: bool
                    ) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, G, t) with ``x_gt = s G x_est + t``: G from the chordal mean of the rotations (camera centres alone
    constrain it poorly on a short handheld path), then s (optional) and t from the centres."""
    Re, Rg = est_cfw[mask, :3, :3], gt_cfw[mask, :3, :3]
    U, _, Vt = np.linalg.svd(np.einsum("tji,tjk->ik", Rg, Re))
    G = U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt
    ce, cg = camera_centres(est_cfw[mask]) @ G.T, camera_centres(gt_cfw[mask])
    xs, xd = ce - ce.mean(0), cg - cg.mean(0)
    s = float((xs * xd).sum() / max((xs * xs).sum(), 1e-18)) if with_scale else 1.0
    return s, G, cg.mean(0) - s * ce.mean(0)


def ate(est_cfw: np.ndarray, gt_cfw: np.ndarray, mask: np.ndarray) -> float:
    """Absolute trajectory error (RMSE of camera centres, metres) after a rigid (no scale) alignment, so a
    wrong metric scale counts."""
    s, G, t = gauge_alignment(est_cfw, gt_cfw, mask, with_scale=False)
    ce = camera_centres(est_cfw[mask]) @ G.T * s + t
    return float(np.sqrt(np.mean(np.sum((ce - camera_centres(gt_cfw[mask])) ** 2, -1))))


def oracle_labels(clip, cfg: ExtractionConfig = ExtractionConfig(), seed: int = 0) -> labels_lib.Labels:
    """Labels from GT depth, GT hand mask and GT poses with the same estimator (the target of the extraction)."""
    return labels_lib.extract_labels(clip.depth, clip.hand_mask, clip.K, clip.cam_from_world, None, None, 0, seed,
                                     cfg.labels, object_mask=clip.object_mask)


def landmark_scale(sfm: SfmResult, gt_depth: np.ndarray, static: np.ndarray) -> float:
    """True metres per SfM unit at the scene: median of GT depth / SfM depth over static landmark observations.
    (The Sim(3) scale of the camera centres is ill-conditioned for a 5 cm handheld drift; the landmarks are
    what eq. 1 measures.)"""
    T, H, W = gt_depth.shape
    uv = np.round(sfm.obs_uv).astype(int)
    ok = (uv[:, 0] >= 0) & (uv[:, 0] < W) & (uv[:, 1] >= 0) & (uv[:, 1] < H) & sfm.registered[sfm.obs_frame]
    f, p, uv = sfm.obs_frame[ok], sfm.obs_point[ok], uv[ok]
    P = np.asarray(sfm.cam_from_world, np.float64)
    z = np.einsum("nj,nj->n", P[f, 2, :3], sfm.points[p]) + P[f, 2, 3]
    d = gt_depth[f, uv[:, 1], uv[:, 0]]
    good = (d > 0) & (z > 0) & static[f, uv[:, 1], uv[:, 0]]
    return float(np.median(d[good] / z[good])) if good.any() else float("nan")


def evaluate(result: ExtractionResult, clip, sfm: SfmResult, gt: labels_lib.Labels | None = None,
             cfg: ExtractionConfig = ExtractionConfig()) -> dict[str, Any]:
    """Errors of one extraction against a synthetic clip's ground truth (metres and ratios; JSON-ready).

    ``scale_err``: |s_g / s_true - 1| with s_true from :func:`landmark_scale` (``scale_err_cameras``: with the
    Sim(3) scale of the camera centres instead).
    ``ate_eq1_m`` / ``ate_eq2_m``: camera ATE of the metric poses. ``traj_mean_*`` / ``traj_end_*``: mean and
    end-point waypoint error of the H-point trajectory in frame 0 against :func:`oracle_labels`.
    """
    gt = oracle_labels(clip, cfg) if gt is None else gt
    m = np.asarray(sfm.registered, bool)
    s_cam, _, _ = gauge_alignment(np.asarray(sfm.cam_from_world, np.float64), clip.cam_from_world, m, True)
    s_true = landmark_scale(sfm, clip.depth, static_mask(clip.hand_mask, clip.object_mask, cfg.static_dilate))
    if not np.isfinite(s_true):
        s_true = s_cam
    out = {"scale_err": abs(result.s_g / s_true - 1.0), "scale_err_cameras": abs(result.s_g / s_cam - 1.0),
           "s_true": s_true, "s_g": result.s_g,
           "ate_eq1_m": ate(result.cam_from_world_eq1, clip.cam_from_world, m),
           "ate_eq2_m": ate(result.cam_from_world, clip.cam_from_world, m)}
    for name, lab in (("eq1", result.labels_eq1), ("eq2", result.labels)):
        if lab is None or result.obs_frame != 0:
            out[f"traj_mean_{name}_m"] = float("nan")
            out[f"traj_end_{name}_m"] = float("nan")
            continue
        d = np.linalg.norm(lab.trajectory - gt.trajectory, axis=-1)
        out[f"traj_mean_{name}_m"] = float(d.mean())
        out[f"traj_end_{name}_m"] = float(d[-1])
    return out
