"""Affordance labels from a clip with metric poses and per-frame depth scales (§3.2 "Affordance Extraction").

- Hand centre per frame: the per-coordinate median of the back-projected hand-mask points of frame i (corrected
  depth ``D_i / ds_i``; the mask is eroded first and only its front depth layer is kept, so that flying pixels at
  the hand's silhouette and a dilated mask's background do not vote), moved into the observation frame
  (frame 0) with the metric poses:
  ``p_0 = T_0 T_i^-1 p_i``.
- Trajectory: frames without a hand centre are filled by linear interpolation in time, the sequence is
  Savitzky-Golay smoothed and resampled uniformly in time to H = 80 waypoints. With
  ``LabelConfig.trajectory_source = "part"`` the path is instead that of the part's surface point under the hand,
  moved by the part's rigid motion tracked from its masked depth points (:mod:`vidbot_jax.extraction.part_motion`;
  the default ``"hand"`` is the original's hand-centre path), and the goal points move with it.
- Contact points: hand points of frame 0, uniformly subsampled to Nc = 100; goal points: hand points of the last
  frame with a hand, moved into frame 0, subsampled to Ng = 100.

All host-side numpy (float64); frames: camera frame of the observation frame, OpenCV axes, metres.
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np
from scipy.signal import savgol_filter

from vidbot_jax.extraction import part_motion

TRAJECTORY_SOURCES = ("hand", "part")


@dataclasses.dataclass(frozen=True)
class LabelConfig:
    """Label settings (H, Nc, Ng from the original).

    Attributes:
      horizon: H waypoints.
      num_contact / num_goal: Nc / Ng points.
      savgol_window: Savitzky-Golay window in frames (odd; shrunk to fit short clips).
      savgol_order: polynomial order.
      hand_erode: pixels of erosion of the hand mask before the median.
      min_hand_pixels: fewer (after erosion) and the frame has no hand centre (erosion is undone if it would
        leave fewer than this but the raw mask has enough).
      max_depth: hand points beyond this (metres) are ignored.
      front_window: metres; only mask pixels within this depth behind the mask's 20th depth percentile count
        (background seen through a dilated mask is dropped); None keeps every pixel.
      trajectory_source: ``"hand"`` (the hand centre's path, the original) or ``"part"`` (the held surface
        point's path under the part's tracked rigid motion; needs the object masks).
      part_points: at most this many part points per frame are tracked (uniform subsample).
      part_min_rotation_deg: ``"part"``: a part that turns less than this over the clip is taken to translate
        (the hand centre then carries the translation; see :func:`part_motion.contact_path`).
      part_icp_iterations / part_icp_tol: ``"part"``: ICP iterations per frame at most, and its stopping step
        (metres, mean point motion). 1,000 points, 20 iterations and 0.1 mm label a clip 3-5x faster than 2,000,
        40 and 0.01 mm, and move its trajectory by 0.5-3 cm, as much as another random subsample of the part's
        points does (measured in experiments/README.md).
    """

    horizon: int = 80
    num_contact: int = 100
    num_goal: int = 100
    savgol_window: int = 9
    savgol_order: int = 2
    hand_erode: int = 2
    min_hand_pixels: int = 20
    max_depth: float = 3.0
    front_window: float | None = 0.08
    trajectory_source: str = "hand"
    part_points: int = 1000
    part_min_rotation_deg: float = 15.0
    part_icp_iterations: int = 20
    part_icp_tol: float = 1e-4

    def __post_init__(self):
        if self.trajectory_source not in TRAJECTORY_SOURCES:
            raise ValueError(f"LabelConfig.trajectory_source must be one of {TRAJECTORY_SOURCES}; "
                             f"got {self.trajectory_source!r}")
        if self.part_points < 3:
            raise ValueError(f"LabelConfig.part_points must be >= 3; got {self.part_points}")


@dataclasses.dataclass
class Labels:
    """Extracted labels, observation-frame (frame 0) camera coordinates, metres.

    Attributes:
      trajectory: (H, 3) smoothed, resampled hand-centre trajectory.
      contact: (Nc, 3) contact points.
      goal: (Ng, 3) goal points.
      centres: (T, 3) raw per-frame hand centres in frame 0 (NaN where none).
      hand_valid: (T,) bool frames with a hand centre.
      goal_frame: index of the frame the goal points come from.
      source: where the trajectory came from: ``"hand"``, ``"part_rigid"`` (the part's full rigid motion) or
        ``"part_translation"`` (a part that did not turn: the hand's translation, the part's rotation).
    """

    trajectory: np.ndarray
    contact: np.ndarray
    goal: np.ndarray
    centres: np.ndarray
    hand_valid: np.ndarray
    goal_frame: int
    source: str = "hand"


def _backproject(uv: np.ndarray, z: np.ndarray, K: np.ndarray) -> np.ndarray:
    y = (uv[:, 1] - K[1, 2]) / K[1, 1]
    x = (uv[:, 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
    return np.stack([x * z, y * z, z], -1)


def hand_points(depth: np.ndarray, hand_mask: np.ndarray, K: np.ndarray, cfg: LabelConfig = LabelConfig()
                ) -> np.ndarray:
    """(N, 3) camera-frame points of one frame's hand mask (depth (H, W) metres, 0 = missing)."""
    m = np.asarray(hand_mask, bool)
    if cfg.hand_erode > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * cfg.hand_erode + 1,) * 2)
        me = cv2.erode(m.astype(np.uint8), k) > 0
        good = me & (depth > 0) & (depth < cfg.max_depth)
        if good.sum() < cfg.min_hand_pixels:
            good = m & (depth > 0) & (depth < cfg.max_depth)
    else:
        good = m & (depth > 0) & (depth < cfg.max_depth)
    v, u = np.nonzero(good)
    if v.size < cfg.min_hand_pixels:
        return np.zeros((0, 3))
    z = depth[v, u].astype(np.float64)
    if cfg.front_window is not None:
        # a dilated (or slightly misplaced) mask reaches past the hand's silhouette onto what lies behind it:
        # keep the front layer, a hand's thickness behind the nearest fifth of the mask
        keep = z <= np.quantile(z, 0.2) + cfg.front_window
        if keep.sum() >= cfg.min_hand_pixels:
            v, u, z = v[keep], u[keep], z[keep]
    return _backproject(np.stack([u, v], -1).astype(np.float64), z, K)


def part_points(depth: np.ndarray, object_mask: np.ndarray, hand_mask: np.ndarray, K: np.ndarray,
                rng: np.random.Generator, cfg: LabelConfig = LabelConfig()) -> np.ndarray:
    """(N <= cfg.part_points, 3) camera-frame points of one frame's part: object mask minus hand mask, with depth
    (metres, 0 = missing) below ``cfg.max_depth``; uniformly subsampled."""
    good = np.asarray(object_mask, bool) & ~np.asarray(hand_mask, bool) & (depth > 0) & (depth < cfg.max_depth)
    v, u = np.nonzero(good)
    if v.size > cfg.part_points:
        k = rng.choice(v.size, cfg.part_points, replace=False)
        v, u = v[k], u[k]
    return _backproject(np.stack([u, v], -1).astype(np.float64), depth[v, u].astype(np.float64), K)


def transform(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    return p @ T[:3, :3].T + T[:3, 3]


def hand_centres(depth: np.ndarray, hand_mask: np.ndarray, K: np.ndarray, ds: np.ndarray | None = None,
                 cfg: LabelConfig = LabelConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Per-frame hand centres in each frame's own camera frame: (T, 3) (NaN where none) and (T,) bool."""
    T = depth.shape[0]
    ds = np.ones(T) if ds is None else np.asarray(ds, np.float64)
    out = np.full((T, 3), np.nan)
    for i in range(T):
        pts = hand_points(depth[i] / ds[i], hand_mask[i], K, cfg)
        if len(pts):
            out[i] = np.median(pts, axis=0)
    return out, np.isfinite(out[:, 0])


def smooth_resample(traj: np.ndarray, valid: np.ndarray, horizon: int, window: int, order: int) -> np.ndarray:
    """(T, 3) with (T,) validity -> (H, 3): interpolate gaps in time, Savitzky-Golay, uniform resampling."""
    T = traj.shape[0]
    t = np.arange(T, dtype=np.float64)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        raise ValueError("no frame has a hand centre")
    filled = np.stack([np.interp(t, idx, traj[idx, d]) for d in range(3)], -1)
    # only the span between the first and last hand observation carries information
    lo, hi = idx[0], idx[-1]
    seg = filled[lo:hi + 1]
    n = seg.shape[0]
    w = min(window, n if n % 2 == 1 else n - 1)
    if w > order:
        seg = savgol_filter(seg, w, order, axis=0, mode="interp")
    ts = np.linspace(0.0, n - 1.0, horizon)
    return np.stack([np.interp(ts, np.arange(n), seg[:, d]) for d in range(3)], -1)


def subsample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform subsample of (N, 3) to (n, 3) (with replacement only when N < n; zeros if N == 0)."""
    if len(points) == 0:
        return np.zeros((n, 3))
    idx = rng.choice(len(points), n, replace=len(points) < n)
    return points[idx]


@dataclasses.dataclass
class HandObservations:
    """What the labels need from the images, before the optimizer (depth scale 1).

    Back-projection is linear in depth, so with per-frame factors ``ds`` every quantity below simply divides by
    ``ds_i``: the optimizer never needs the images again (the batched dataset builder relies on this).

    Attributes:
      centres: (T, 3) per-frame hand centre in its own camera frame at ds = 1 (NaN where none).
      valid: (T,) bool frames with a hand centre (and registered).
      contact: (Nc, 3) hand points of the observation frame (its camera frame, ds = 1).
      goal: (Ng, 3) hand points of ``goal_frame`` (that frame's camera frame, ds = 1).
      obs_frame / goal_frame: frame indices.
      part: ``trajectory_source = "part"`` only: T arrays (N_i, 3) of each frame's part points in its own camera
        frame at ds = 1 (empty where unregistered); None otherwise.
    """

    centres: np.ndarray
    valid: np.ndarray
    contact: np.ndarray
    goal: np.ndarray
    obs_frame: int
    goal_frame: int
    part: list[np.ndarray] | None = None


def observe_hands(depth: np.ndarray, hand_mask: np.ndarray, K: np.ndarray, frame_valid: np.ndarray | None = None,
                  obs_frame: int = 0, seed: int = 0, cfg: LabelConfig = LabelConfig(),
                  object_mask: np.ndarray | None = None) -> HandObservations:
    """Hand centres and contact / goal point samples of a clip at depth scale 1 (see :class:`HandObservations`);
    with ``cfg.trajectory_source = "part"`` also the part points of every frame (``object_mask`` (T, H, W) bool).

    Raises ``ValueError`` if the observation frame has no hand, or ``"part"`` is asked without a matching
    ``object_mask``.
    """
    T = depth.shape[0]
    fv = np.ones(T, bool) if frame_valid is None else np.asarray(frame_valid, bool)
    cams, valid = hand_centres(depth, hand_mask, K, None, cfg)
    valid &= fv
    if not valid[obs_frame]:
        raise ValueError(f"no hand in the observation frame {obs_frame}")
    rng = np.random.default_rng(seed)
    contact = subsample(hand_points(depth[obs_frame], hand_mask[obs_frame], K, cfg), cfg.num_contact, rng)
    g = int(np.flatnonzero(valid)[-1])
    goal = subsample(hand_points(depth[g], hand_mask[g], K, cfg), cfg.num_goal, rng)
    part = None
    if cfg.trajectory_source == "part":
        if object_mask is None or np.shape(object_mask) != np.shape(depth):
            raise ValueError(f"object_mask: LabelConfig.trajectory_source='part' needs a (T, H, W) object mask "
                             f"matching depth {np.shape(depth)}; got "
                             f"{None if object_mask is None else np.shape(object_mask)}")
        part = [part_points(depth[i], object_mask[i], hand_mask[i], K, rng, cfg) if fv[i] else np.zeros((0, 3))
                for i in range(T)]
    return HandObservations(centres=cams, valid=valid, contact=contact, goal=goal, obs_frame=int(obs_frame),
                            goal_frame=g, part=part)


def labels_from_hands(h: HandObservations, cam_from_world: np.ndarray, ds: np.ndarray | None = None,
                      cfg: LabelConfig = LabelConfig()) -> Labels:
    """Labels from :class:`HandObservations`, metric poses (T, 4, 4) and depth scales (T,) (None = ones)."""
    T = h.centres.shape[0]
    ds = np.ones(T) if ds is None else np.asarray(ds, np.float64)
    o, g = h.obs_frame, h.goal_frame
    T0 = np.asarray(cam_from_world[o], np.float64)

    def to_obs(i: int, p: np.ndarray) -> np.ndarray:  # frame i's camera coordinates (at ds = 1) -> frame o's
        return transform(T0 @ np.linalg.inv(np.asarray(cam_from_world[i], np.float64)), p / ds[i])

    centres = np.full((T, 3), np.nan)
    for i in np.flatnonzero(h.valid):
        centres[i] = to_obs(i, h.centres[i])
    goal = to_obs(g, h.goal)
    path, path_valid, source = centres, h.valid, "hand"
    if cfg.trajectory_source == "part":
        if h.part is None:
            raise ValueError("LabelConfig.trajectory_source='part' but the hand observations carry no part points "
                             "(observe_hands was run with another LabelConfig)")
        pts = [to_obs(i, h.part[i]) if len(h.part[i]) else h.part[i] for i in range(T)]
        rs, ts, part_valid = part_motion.track_part(pts, o, iterations=cfg.part_icp_iterations,
                                                     tol=cfg.part_icp_tol)
        anchor = part_motion.nearest_point(pts[o], centres[o])
        path, rigid = part_motion.contact_path(centres, rs, ts, anchor, o, cfg.part_min_rotation_deg)
        path_valid = part_valid if rigid else part_valid & h.valid
        source = "part_rigid" if rigid else "part_translation"
        # the goal points keep their place relative to the held point at the goal frame
        goal = goal + (path[g] - centres[g])
    traj = smooth_resample(path[o:], path_valid[o:], cfg.horizon, cfg.savgol_window, cfg.savgol_order)
    return Labels(trajectory=traj, contact=h.contact / ds[o], goal=goal, centres=centres,
                  hand_valid=h.valid.copy(), goal_frame=g, source=source)


def extract_labels(depth: np.ndarray, hand_mask: np.ndarray, K: np.ndarray, cam_from_world: np.ndarray,
                   ds: np.ndarray | None = None, frame_valid: np.ndarray | None = None, obs_frame: int = 0,
                   seed: int = 0, cfg: LabelConfig = LabelConfig(), object_mask: np.ndarray | None = None) -> Labels:
    """Labels of one clip (:func:`observe_hands` then :func:`labels_from_hands`).

    Args:
      depth: (T, H, W) metric depth (stand-in), metres.
      hand_mask: (T, H, W) bool.
      K: (3, 3) intrinsics.
      cam_from_world: (T, 4, 4) metric poses (refined, or eq. 1 only).
      ds: (T,) depth-scale factors (corrected depth = depth / ds); None = ones.
      frame_valid: (T,) registered frames (others get no hand centre).
      obs_frame: the observation frame (labels are in its camera frame).
      seed: subsampling seed.
      object_mask: (T, H, W) bool of the manipulated part (needed by ``cfg.trajectory_source = "part"``).

    Raises ``ValueError`` if the observation frame has no hand (or, for ``"part"``, too few part points).
    """
    h = observe_hands(depth, hand_mask, K, frame_valid, obs_frame, seed, cfg, object_mask)
    return labels_from_hands(h, cam_from_world, ds, cfg)
