"""The manipulated part's rigid motion from its masked depth points, and the contact point's path under it.

A hand-centre label (``labels.hand_centres``) is the median of the *visible* hand points: on a hinged part the
hand turns with the door, its visible side changes, and the centroid drifts 3-10 cm off the path of the point
that is actually held (measured in ``experiments/README.md``). The part itself is a large rigid body that stays
in view, so its motion is better observed:

- every frame's part points (object mask minus hand mask, back-projected) are moved into the observation frame
  with the metric poses, and registered to the observation frame's by trimmed point-to-point ICP
  (:func:`track_part`), each frame starting from the previous frame's estimate;
- the anchor is the part point nearest the observation frame's hand centre (the surface under the hand);
- where the part turns (the largest rotation over the clip is at least ``min_rotation_deg``) the anchor follows
  the part's rigid motion; otherwise (drawers, sliding doors, lifted objects) the part's in-plane translation is
  poorly observed by ICP (a sliding flat panel), so the anchor keeps its offset to the hand centre, turned by the
  part's rotation, and the hand centre carries the translation (:func:`contact_path`).

All host-side numpy (float64), observation-frame camera coordinates, OpenCV axes, metres.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from vidbot_jax.extraction.sfm import sim3_align


def trimmed_icp(src: np.ndarray, dst: np.ndarray, r0: np.ndarray, t0: np.ndarray, iterations: int = 40,
                trim: float = 0.8, tol: float = 1e-5) -> tuple[np.ndarray, np.ndarray]:
    """Point-to-point ICP of (N, 3) ``src`` onto (M, 3) ``dst`` from (r0, t0), keeping the ``trim`` fraction of
    nearest pairs each iteration (the views of the part differ between frames); stops early once an iteration
    moves the points by less than ``tol`` metres (mean). -> (R, t), ``dst ~ R src + t``."""
    tree = cKDTree(dst)
    r, t = r0, t0
    moved = src @ r.T + t
    for _ in range(iterations):
        d, j = tree.query(moved)
        keep = d <= np.quantile(d, trim)
        _, r, t = sim3_align(src[keep], dst[j[keep]], with_scale=False)
        new = src @ r.T + t
        step = float(np.mean(np.linalg.norm(new - moved, axis=1)))
        moved = new
        if step < tol:
            break
    return r, t


def rotation_angle_deg(r: np.ndarray) -> float:
    """The angle of rotation matrix ``r``, degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(r) - 1.0) / 2.0, -1.0, 1.0))))


def track_part(points: list[np.ndarray], obs_frame: int = 0, min_points: int = 50, iterations: int = 40,
               trim: float = 0.8, tol: float = 1e-5) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rigid motion of the part from the observation frame to every frame.

    Args:
      points: T arrays (N_i, 3) of part points, all in the observation frame's camera coordinates.
      obs_frame: the reference frame (its motion is the identity).
      min_points: frames with fewer points keep the previous frame's estimate and are marked invalid.
      iterations / trim / tol: :func:`trimmed_icp`'s, per frame.

    Returns (R (T, 3, 3), t (T, 3), valid (T,) bool): ``p_i ~ R_i p_obs + t_i``.
    Raises ``ValueError`` if the observation frame has fewer than ``min_points`` part points.
    """
    n = len(points)
    if len(points[obs_frame]) < min_points:
        raise ValueError(f"object_mask: the observation frame {obs_frame} has {len(points[obs_frame])} part points "
                         f"with depth; at least {min_points} are needed to track the part")
    rs = np.tile(np.eye(3), (n, 1, 1))
    ts = np.zeros((n, 3))
    valid = np.zeros(n, bool)
    valid[obs_frame] = True
    src = points[obs_frame]
    for order in (range(obs_frame + 1, n), range(obs_frame - 1, -1, -1)):  # outward from the observation frame
        r, t = np.eye(3), np.zeros(3)
        for i in order:
            if len(points[i]) >= min_points:
                r, t = trimmed_icp(src, points[i], r, t, iterations, trim, tol)
                valid[i] = True
            rs[i], ts[i] = r, t
    return rs, ts, valid


def nearest_point(points: np.ndarray, query: np.ndarray) -> np.ndarray:
    """The row of (N, 3) ``points`` nearest (3,) ``query``."""
    return points[int(np.argmin(np.linalg.norm(points - query, axis=1)))]


def contact_path(centres: np.ndarray, rotations: np.ndarray, translations: np.ndarray, anchor: np.ndarray,
                 obs_frame: int = 0, min_rotation_deg: float = 15.0) -> tuple[np.ndarray, bool]:
    """The anchor's path (T, 3) under the part's motion, and whether the part's full rigid motion was used.

    Args:
      centres: (T, 3) hand centres in the observation frame (NaN where none).
      rotations / translations: (T, 3, 3) / (T, 3) from :func:`track_part`.
      anchor: (3,) the held point at the observation frame (on the part's surface).
      min_rotation_deg: below this largest rotation the hand centre carries the translation (see module doc).

    Frames without a hand centre are NaN in the hand-translation case (the caller interpolates them).
    """
    turns = max(rotation_angle_deg(r) for r in rotations) >= min_rotation_deg
    if turns:
        return translations + np.einsum("tij,j->ti", rotations, anchor), True
    offset = anchor - centres[obs_frame]
    return centres + np.einsum("tij,j->ti", rotations, offset), False
