"""Inputs from real data: EPIC-Fields JSON, COLMAP model folders, depth and mask files, clip folders.

Conventions at this boundary (DESIGN §2, §10):
- COLMAP / EPIC-Fields pixel centres are at +0.5; ours at integers: principal points and keypoints are shifted
  by -0.5 on import.
- Poses are world -> camera (``cam_from_world``), COLMAP quaternions (qw, qx, qy, qz) + translation.
- OPENCV distortion (k1, k2, p1, p2; also SIMPLE_RADIAL / RADIAL / FULL_OPENCV) is undone: keypoints through
  pycolmap's ``cam_from_img``, images / depth / masks through :class:`Undistorter` (``cv2.remap``; bilinear for
  RGB, nearest for depth and masks), all into a pinhole camera with the same fx, fy, cx, cy.
- Depth files: ``.npy`` in metres, ``.png`` (uint16) in millimetres; 0 (or NaN in .npy) = missing.
  Mask files: ``.png``, nonzero = inside.

EPIC-Fields JSON (one per video)::

    {"camera": {"model": "OPENCV", "width": 456, "height": 256, "params": [fx, fy, cx, cy, k1, k2, p1, p2]},
     "images": {"frame_0000000001.jpg": [qw, qx, qy, qz, tx, ty, tz], ...}      # dict form
           or [[qw, qx, qy, qz, tx, ty, tz, "frame_0000000001.jpg"], ...]      # older list form
     "points": [[x, y, z, r, g, b], ...]}

EPIC-Fields carries no per-image observations, so landmarks are observed where they project inside the image in
front of the camera (eq. 1's median initialisation and trimming absorb the occluded ones).

Clip folder (what ``envs/demos.py`` writes and ``vidbot extract`` reads)::

    meta.json              instruction, frame names, seeds, generator and stand-in settings
    rgb/000000.png ...     frames (any cv2-readable image; sorted by name)
    depth/000000.png|.npy  metric depth per frame (stand-in or a user's model)
    hand_mask/000000.png   object_mask/000000.png
    rgb0_inpainted.png     optional hand-less first frame (else cv2.inpaint)
    depth0_inpainted.png|.npy   optional depth of the hand-less first frame (the model input; else filled)
    object_mask0_inpainted.png  optional object mask of the hand-less first frame (else closed over the hand)
    sfm/epic_fields.json or sfm/colmap/{cameras,images,points3D}.{bin,txt}   optional SfM (else pycolmap)
    gt/*.npy               scoring only: depth, cam_from_world, K, hand_world, hand_mask, object_mask
"""

from __future__ import annotations

import glob
import json
import os
from typing import Any

import cv2
import numpy as np

from vidbot_jax.extraction.sfm import SfmResult

PINHOLE_MODELS = ("PINHOLE", "SIMPLE_PINHOLE")
_QUAT_TOL = 1e-3


# ----------------------------------------------------------------------------------------------------------
# Cameras and distortion
# ----------------------------------------------------------------------------------------------------------


def camera_intrinsics(model: str, params) -> tuple[np.ndarray, np.ndarray]:
    """COLMAP camera (model name, params) -> (K (3, 3) in OUR pixel convention, OpenCV distortion (5,)
    k1, k2, p1, p2, k3)."""
    p = [float(x) for x in params]
    dist = np.zeros(5)
    if model == "SIMPLE_PINHOLE":
        f, cx, cy = p[:3]
        fx = fy = f
    elif model == "PINHOLE":
        fx, fy, cx, cy = p[:4]
    elif model == "SIMPLE_RADIAL":
        f, cx, cy, k1 = p[:4]
        fx = fy = f
        dist[0] = k1
    elif model == "RADIAL":
        f, cx, cy, k1, k2 = p[:5]
        fx = fy = f
        dist[:2] = (k1, k2)
    elif model in ("OPENCV", "FULL_OPENCV"):
        fx, fy, cx, cy, k1, k2, p1, p2 = p[:8]
        dist[:4] = (k1, k2, p1, p2)
        if model == "FULL_OPENCV":
            dist[4] = p[8]  # k3 (k4-k6 of the rational model are not supported)
    else:
        raise ValueError(f"unsupported camera model {model!r}")
    K = np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])
    return K, dist


class Undistorter:
    """Maps images of a distorted camera to the pinhole camera with the same K (cv2 convention = ours)."""

    def __init__(self, K: np.ndarray, dist: np.ndarray, width: int, height: int):
        self.K = np.asarray(K, np.float64)
        self.dist = np.asarray(dist, np.float64)
        self.size = (int(width), int(height))
        self.identity = not np.any(self.dist)
        if not self.identity:
            self.map1, self.map2 = cv2.initUndistortRectifyMap(self.K, self.dist, None, self.K, self.size,
                                                               cv2.CV_32FC1)

    def image(self, img: np.ndarray) -> np.ndarray:
        return img if self.identity else cv2.remap(img, self.map1, self.map2, cv2.INTER_LINEAR)

    def nearest(self, img: np.ndarray) -> np.ndarray:
        """Depth maps and masks: nearest neighbour (never blend across a depth edge or a mask border)."""
        if self.identity:
            return img
        is_bool = img.dtype == np.bool_
        src = img.astype(np.uint8) if is_bool else img
        out = cv2.remap(src, self.map1, self.map2, cv2.INTER_NEAREST)
        return out.astype(bool) if is_bool else out

    def points(self, uv: np.ndarray) -> np.ndarray:
        """(N, 2) distorted pixels (ours) -> undistorted pixels (ours)."""
        if self.identity or len(uv) == 0:
            return np.asarray(uv, np.float64)
        out = cv2.undistortPoints(np.asarray(uv, np.float64).reshape(-1, 1, 2), self.K, self.dist, P=self.K)
        return out.reshape(-1, 2)


def _pose_from_qt(q_wxyz, t, frame: str) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    q = np.asarray(q_wxyz, np.float64)
    t = np.asarray(t, np.float64)
    if q.shape != (4,) or t.shape != (3,) or not (np.all(np.isfinite(q)) and np.all(np.isfinite(t))):
        raise ValueError(f"frame {frame!r}: pose must be 4 finite quaternion and 3 translation values")
    n = np.linalg.norm(q)
    if abs(n - 1.0) > _QUAT_TOL:
        raise ValueError(f"frame {frame!r}: bad quaternion {q.tolist()} (norm {n:.6f}, expected a unit quaternion)")
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(np.concatenate([q[1:], q[:1]]) / n).as_matrix()  # scipy is (x, y, z, w)
    T[:3, 3] = t
    return T


def parse_epic_images(images) -> dict[str, tuple[list[float], list[float]]]:
    """Both forms of EPIC-Fields "images" -> {frame name: (q_wxyz, t)}. Raises ValueError naming a bad entry."""
    out = {}
    if isinstance(images, dict):
        for name, v in images.items():
            if not isinstance(v, list | tuple) or len(v) != 7:
                raise ValueError(f"frame {name!r}: expected [qw, qx, qy, qz, tx, ty, tz], got {v!r}")
            out[str(name)] = (list(v[:4]), list(v[4:7]))
    elif isinstance(images, list):
        for k, v in enumerate(images):
            if not isinstance(v, list | tuple) or len(v) != 8:
                raise ValueError(f"images[{k}]: expected [qw, qx, qy, qz, tx, ty, tz, frame_name], got {v!r}")
            if isinstance(v[-1], str):
                name, vals = v[-1], v[:7]
            elif isinstance(v[0], str):  # tolerate the name first
                name, vals = v[0], v[1:]
            else:
                raise ValueError(f"images[{k}]: no frame name in {v!r}")
            out[name] = (list(vals[:4]), list(vals[4:7]))
    else:
        raise ValueError(f"'images' must be a dict or a list; got {type(images).__name__}")
    return out


def observations_by_projection(K: np.ndarray, cam_from_world: np.ndarray, registered: np.ndarray,
                               points: np.ndarray, height: int, width: int, min_depth: float = 1e-6
                               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Landmarks observed where they project inside the image in front of the camera:
    (obs_frame (N,), obs_point (N,), obs_uv (N, 2))."""
    f_all, p_all, uv_all = [], [], []
    for i in np.flatnonzero(registered):
        pc = points @ cam_from_world[i, :3, :3].T + cam_from_world[i, :3, 3]
        z = pc[:, 2]
        front = z > min_depth
        u = K[0, 0] * pc[:, 0] / np.where(front, z, 1.0) + K[0, 2]
        v = K[1, 1] * pc[:, 1] / np.where(front, z, 1.0) + K[1, 2]
        ok = front & (u >= -0.5) & (u <= width - 0.5) & (v >= -0.5) & (v <= height - 0.5)
        idx = np.flatnonzero(ok)
        f_all.append(np.full(idx.size, i))
        p_all.append(idx)
        uv_all.append(np.stack([u[idx], v[idx]], -1))

    def cat(xs, shape):
        return np.concatenate(xs) if xs else np.zeros(shape)

    return (cat(f_all, (0,)).astype(np.int32), cat(p_all, (0,)).astype(np.int32),
            cat(uv_all, (0, 2)).astype(np.float32))


def load_epic_fields(path_or_dict: str | dict, frame_names: list[str] | None = None
                     ) -> tuple[SfmResult, Undistorter]:
    """EPIC-Fields JSON -> (:class:`SfmResult` with ``backend='epic_fields'``, the :class:`Undistorter` for
    the clip's images / depth / masks).

    Args:
      path_or_dict: the JSON file or its parsed content.
      frame_names: the clip's frames in order (a clip is a short segment of the video). None = every frame of
        the file, sorted by name. A requested frame missing from the file raises ``ValueError`` naming it.

    Raises ``ValueError`` naming the frame for a bad quaternion (not unit norm, NaN) or a missing frame.
    """
    data = path_or_dict
    if not isinstance(data, dict):
        with open(path_or_dict) as f:
            data = json.load(f)
    for key in ("camera", "images"):
        if key not in data:
            raise ValueError(f"EPIC-Fields data has no {key!r} entry")
    cam = data["camera"]
    K, dist = camera_intrinsics(cam["model"], cam["params"])
    W, H = int(cam["width"]), int(cam["height"])
    images = parse_epic_images(data["images"])
    names = sorted(images) if frame_names is None else list(frame_names)
    missing = [n for n in names if n not in images]
    if missing:
        raise ValueError(f"frame {missing[0]!r} is missing from the EPIC-Fields images"
                         + (f" (and {len(missing) - 1} more)" if len(missing) > 1 else ""))
    cfw = np.stack([_pose_from_qt(*images[n], frame=n) for n in names])
    raw = data.get("points") or []
    pts = np.asarray(raw, np.float64).reshape(-1, 6)[:, :3] if raw else np.zeros((0, 3))
    reg = np.ones(len(names), bool)
    of, op, ouv = observations_by_projection(K, cfw, reg, pts, H, W)
    res = SfmResult(K=K, cam_from_world=cfw, registered=reg, points=pts, obs_frame=of, obs_point=op, obs_uv=ouv,
                    backend="epic_fields", info={"camera_model": cam["model"], "distortion": dist.tolist(),
                                                 "frame_names": names, "num_points": int(len(pts))})
    return res, Undistorter(K, dist, W, H)


def load_colmap_model(path: str, frame_names: list[str] | None = None) -> tuple[SfmResult, Undistorter]:
    """A COLMAP sparse model folder (``cameras``, ``images``, ``points3D`` as .bin or .txt) -> (SfmResult with
    ``backend='colmap_model'``, Undistorter). Distorted keypoints are undistorted into the pinhole camera.

    ``frame_names`` as in :func:`load_epic_fields` (None = every image of the model sorted by name; a missing
    one raises ``ValueError`` naming it). Only single-camera models are supported.
    """
    import pycolmap

    rec = pycolmap.Reconstruction(path)
    cams = list(rec.cameras.values())
    if len(cams) != 1:
        raise ValueError(f"{path}: expected one camera, found {len(cams)}")
    cam = cams[0]
    K, dist = camera_intrinsics(cam.model_name, cam.params)
    und = Undistorter(K, dist, cam.width, cam.height)
    by_name = {rec.image(i).name: i for i in rec.reg_image_ids()}
    names = sorted(by_name) if frame_names is None else list(frame_names)
    missing = [n for n in names if n not in by_name]
    if missing:
        raise ValueError(f"frame {missing[0]!r} is missing from the COLMAP model at {path}")
    index = {n: i for i, n in enumerate(names)}
    T = len(names)
    cfw = np.tile(np.eye(4), (T, 1, 1))
    reg = np.zeros(T, bool)
    pid_map: dict[int, int] = {}
    pts, of, op, ouv = [], [], [], []
    for n in names:
        img = rec.image(by_name[n])
        i = index[n]
        cfw[i, :3, :] = np.asarray(img.cam_from_world().matrix(), np.float64)
        reg[i] = True
        xy, ids = [], []
        for p2d in img.points2D:
            if p2d.has_point3D():
                xy.append(np.asarray(p2d.xy, np.float64) - 0.5)
                ids.append(p2d.point3D_id)
        if not ids:
            continue
        uv = und.points(np.asarray(xy))
        for pid, u in zip(ids, uv, strict=True):
            if pid not in pid_map:
                pid_map[pid] = len(pts)
                pts.append(np.asarray(rec.point3D(pid).xyz, np.float64))
            of.append(i)
            op.append(pid_map[pid])
            ouv.append(u)
    res = SfmResult(K=K, cam_from_world=cfw, registered=reg, points=np.asarray(pts).reshape(-1, 3),
                    obs_frame=np.asarray(of, np.int32), obs_point=np.asarray(op, np.int32),
                    obs_uv=np.asarray(ouv, np.float32).reshape(-1, 2), backend="colmap_model",
                    info={"camera_model": cam.model_name, "distortion": dist.tolist(), "frame_names": names,
                          "num_points": len(pts)})
    return res, und


# ----------------------------------------------------------------------------------------------------------
# Depth, masks, images
# ----------------------------------------------------------------------------------------------------------


def load_depth(path: str) -> np.ndarray:
    """(H, W) float32 metres; 0 = missing. ``.npy`` holds metres (NaN/inf -> 0); ``.png`` uint16 millimetres."""
    if path.endswith(".npy"):
        d = np.load(path).astype(np.float32)
        return np.where(np.isfinite(d) & (d > 0), d, 0.0).astype(np.float32)
    if path.endswith(".png"):
        d = cv2.imread(path, cv2.IMREAD_UNCHANGED)
        if d is None:
            raise ValueError(f"cannot read depth image {path}")
        if d.dtype != np.uint16:
            raise ValueError(f"{path}: a depth PNG must be 16-bit millimetres; got {d.dtype}")
        return d.astype(np.float32) / 1000.0
    raise ValueError(f"{path}: depth must be .npy (metres) or .png (uint16 millimetres)")


def save_depth_png(path: str, depth: np.ndarray) -> None:
    """Writes metres as uint16 millimetres (0 = missing; clipped at 65.535 m)."""
    mm = np.clip(np.round(np.nan_to_num(depth) * 1000.0), 0, 65535).astype(np.uint16)
    cv2.imwrite(path, mm)


def load_mask(path: str) -> np.ndarray:
    m = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if m is None:
        raise ValueError(f"cannot read mask {path}")
    return m > 0


def load_rgb(path: str) -> np.ndarray:
    im = cv2.imread(path, cv2.IMREAD_COLOR)
    if im is None:
        raise ValueError(f"cannot read image {path}")
    return cv2.cvtColor(im, cv2.COLOR_BGR2RGB)


def save_rgb(path: str, rgb: np.ndarray) -> None:
    cv2.imwrite(path, cv2.cvtColor(np.asarray(rgb, np.uint8), cv2.COLOR_RGB2BGR))


def _by_stem(folder: str) -> dict[str, str]:
    out = {}
    for p in sorted(glob.glob(os.path.join(folder, "*"))):
        out.setdefault(os.path.splitext(os.path.basename(p))[0], p)
    return out


def read_clip_folder(folder: str) -> dict[str, Any]:
    """Reads a clip folder (layout in the module docstring).

    Returns a dict with ``frame_names`` (list), ``rgb`` (T, H, W, 3) uint8, ``depth`` (T, H, W) float32 m,
    ``hand_mask`` / ``object_mask`` (T, H, W) bool, ``rgb0_inpainted`` (H, W, 3) or None, ``depth0_inpainted``
    (H, W) float32 m or None, ``object_mask0_inpainted`` (H, W) bool or None, ``meta`` (dict),
    ``sfm_path`` (an EPIC-Fields JSON or a COLMAP folder, or None), ``gt`` (dict of arrays, may be empty).
    A frame without its depth or mask file raises ``ValueError`` naming the frame.
    """
    meta = {}
    if os.path.exists(os.path.join(folder, "meta.json")):
        with open(os.path.join(folder, "meta.json")) as f:
            meta = json.load(f)
    rgb_files = _by_stem(os.path.join(folder, "rgb"))
    if not rgb_files:
        raise ValueError(f"{folder}: no frames under rgb/")
    stems = sorted(rgb_files)
    depth_files = _by_stem(os.path.join(folder, "depth"))
    hand_files = _by_stem(os.path.join(folder, "hand_mask"))
    obj_files = _by_stem(os.path.join(folder, "object_mask"))
    for s in stems:
        for kind, files in (("depth", depth_files), ("hand_mask", hand_files), ("object_mask", obj_files)):
            if s not in files:
                raise ValueError(f"frame {s!r}: no {kind} file in {folder}/{kind}/")
    rgb = np.stack([load_rgb(rgb_files[s]) for s in stems])
    depth = np.stack([load_depth(depth_files[s]) for s in stems])
    hand = np.stack([load_mask(hand_files[s]) for s in stems])
    obj = np.stack([load_mask(obj_files[s]) for s in stems])
    inp = os.path.join(folder, "rgb0_inpainted.png")
    d0_files = [os.path.join(folder, f"depth0_inpainted{e}") for e in (".npy", ".png")]
    d0_file = next((f for f in d0_files if os.path.exists(f)), None)
    m0_file = os.path.join(folder, "object_mask0_inpainted.png")
    sfm_path = None
    for cand in (os.path.join(folder, "sfm", "epic_fields.json"), os.path.join(folder, "sfm", "colmap")):
        if os.path.exists(cand):
            sfm_path = cand
            break
    gt = {}
    for p in glob.glob(os.path.join(folder, "gt", "*.npy")):
        gt[os.path.splitext(os.path.basename(p))[0]] = np.load(p)
    depth0_inp = load_depth(d0_file) if d0_file else None
    mask0_inp = load_mask(m0_file) if os.path.exists(m0_file) else None
    for name, arr in (("depth0_inpainted", depth0_inp), ("object_mask0_inpainted", mask0_inp)):
        if arr is not None and arr.shape != depth.shape[1:]:
            raise ValueError(f"{folder}/{name}: shape {arr.shape}, expected the frames' {depth.shape[1:]}")
    return {"frame_names": [os.path.basename(rgb_files[s]) for s in stems], "rgb": rgb, "depth": depth,
            "hand_mask": hand, "object_mask": obj, "rgb0_inpainted": load_rgb(inp) if os.path.exists(inp) else None,
            "depth0_inpainted": depth0_inp, "object_mask0_inpainted": mask0_inp, "meta": meta, "sfm_path": sfm_path,
            "gt": gt}


def write_clip_folder(folder: str, clip, standins, extra_meta: dict | None = None, write_gt: bool = True) -> None:
    """Writes a synthetic clip and its stand-ins as a clip folder (depth as uint16 mm PNG)."""
    for sub in ("rgb", "depth", "hand_mask", "object_mask") + (("gt",) if write_gt else ()):
        os.makedirs(os.path.join(folder, sub), exist_ok=True)
    names = []
    for i in range(clip.num_frames):
        name = f"{i:06d}.png"
        names.append(name)
        save_rgb(os.path.join(folder, "rgb", name), clip.rgb[i])
        save_depth_png(os.path.join(folder, "depth", name), standins.depth[i])
        cv2.imwrite(os.path.join(folder, "hand_mask", name), standins.hand_mask[i].astype(np.uint8) * 255)
        cv2.imwrite(os.path.join(folder, "object_mask", name), standins.object_mask[i].astype(np.uint8) * 255)
    save_rgb(os.path.join(folder, "rgb0_inpainted.png"), standins.rgb0_inpainted)
    save_depth_png(os.path.join(folder, "depth0_inpainted.png"), standins.depth0_inpainted)
    cv2.imwrite(os.path.join(folder, "object_mask0_inpainted.png"),
                standins.object_mask0_inpainted.astype(np.uint8) * 255)
    meta = {"instruction": clip.instruction, "frame_names": names, "clip": clip.meta, "standins": standins.record}
    meta.update(extra_meta or {})
    with open(os.path.join(folder, "meta.json"), "w") as f:
        json.dump(meta, f, indent=1)
    if write_gt:
        for key, val in (("depth", clip.depth.astype(np.float16)), ("cam_from_world", clip.cam_from_world),
                         ("K", clip.K), ("hand_world", clip.hand_world), ("hand_mask", clip.hand_mask),
                         ("object_mask", clip.object_mask)):
            np.save(os.path.join(folder, "gt", f"{key}.npy"), val)
