"""Synthetic human-demonstration clips with known ground truth, rendered with MuJoCo (no ``envs`` dependency).

A static textured room (floor, table, walls, clutter; multi-scale noise textures so that SIFT finds features),
a box "object" and a kinematic "hand" proxy (ellipsoid palm, capsule fingers and thumb, a wrist stub; skin tone
varied) that is in contact with the object at frame 0 and then pushes, pulls or lifts it. A handheld camera
drifts 5-30 cm over the clip, rotates a few degrees and shakes. Everything is kinematic (mocap bodies and
``mj_forward``), so a clip is deterministic given its seed.

This is the pipeline's ground truth for unit tests and ``experiments/extraction_accuracy.py``; ``envs/demos.py``
produces the same :class:`Clip` from the benchmark's task scenes.

Frames and units: world z up, metres; ``cam_from_world`` (T, 4, 4) OpenCV axes; ``K`` in the integer-centred
pixel convention of :mod:`vidbot_jax.geometry`; depth is z-depth in metres.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Any

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from vidbot_jax import geometry

os.environ.setdefault("MUJOCO_GL", "egl")

SEG_STATIC, SEG_HAND, SEG_OBJECT = 0, 1, 2

SKIN_TONES = (
    (0.96, 0.80, 0.69), (0.90, 0.72, 0.60), (0.80, 0.60, 0.47), (0.67, 0.48, 0.36),
    (0.55, 0.38, 0.26), (0.42, 0.29, 0.20), (0.33, 0.22, 0.15),
)


@dataclasses.dataclass
class Clip:
    """A rendered demonstration clip.

    Attributes:
      rgb: (T, H, W, 3) uint8.
      depth: (T, H, W) float32 GT z-depth, metres (0 = no surface).
      hand_mask: (T, H, W) bool GT hand (palm, fingers, wrist).
      object_mask: (T, H, W) bool GT manipulated object / part.
      K: (3, 3) float64 intrinsics (integer pixel centres).
      cam_from_world: (T, 4, 4) float64 GT camera poses (OpenCV).
      hand_world: (T, 3) GT palm centre, world frame, metres.
      object_world: (T, 3) GT object centre, world frame.
      rgb0_clean: (H, W, 3) uint8 frame 0 rendered without the hand (the "perfect inpainting").
      instruction: the language description.
      meta: seed and every sampled parameter (JSON-serialisable).
      dynamic_mask: optional (T, H, W) bool of other moving things (e.g. an articulated part's door); counted as
        non-static by the oracle, never as hand.
      depth0_clean: optional (H, W) float32 GT z-depth of frame 0 without the hand (what a depth model sees in the
        inpainted frame; metres, 0 = no surface).
      object_mask0_clean: optional (H, W) bool GT object mask of frame 0 without the hand (no hand-shaped hole).
    """

    rgb: np.ndarray
    depth: np.ndarray
    hand_mask: np.ndarray
    object_mask: np.ndarray
    K: np.ndarray
    cam_from_world: np.ndarray
    hand_world: np.ndarray
    object_world: np.ndarray
    rgb0_clean: np.ndarray
    instruction: str
    meta: dict[str, Any]
    dynamic_mask: np.ndarray | None = None
    depth0_clean: np.ndarray | None = None
    object_mask0_clean: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        return int(self.rgb.shape[1]), int(self.rgb.shape[2])


@dataclasses.dataclass(frozen=True)
class SyntheticConfig:
    """Clip generator settings (the ranges are sampled per clip from the seed)."""

    num_frames: int = 40
    height: int = 256
    width: int = 256
    fovy_deg: tuple[float, float] = (52.0, 64.0)
    cam_distance: tuple[float, float] = (0.55, 0.8)  # camera to look-at point, metres
    cam_elevation_deg: tuple[float, float] = (25.0, 50.0)
    cam_azimuth_deg: tuple[float, float] = (-35.0, 35.0)  # 0 = looking along +y
    drift: tuple[float, float] = (0.05, 0.30)  # total handheld drift over the clip, metres
    look_jitter: float = 0.04  # smooth look-at wander (gives a few degrees of rotation), metres
    roll_deg: float = 3.0
    shake_pos: float = 0.0015  # per-frame shake, metres (std)
    shake_rot_deg: float = 0.25
    motion: tuple[str, ...] = ("push", "pull", "lift")
    displacement: tuple[float, float] = (0.10, 0.25)  # object displacement, metres
    texture_size: int = 512
    num_clutter: tuple[int, int] = (3, 6)
    shadows: bool = False  # shadows cost ~15x render time (DESIGN §10) and move with the hand


# ----------------------------------------------------------------------------------------------------------
# Textures
# ----------------------------------------------------------------------------------------------------------


def noise_texture(rng: np.random.Generator, size: int = 512, base: np.ndarray | None = None) -> np.ndarray:
    """(size, size, 3) uint8 multi-scale colour noise with random blobs and strokes (SIFT-friendly)."""
    base = rng.uniform(0.25, 0.85, 3) if base is None else np.asarray(base, float)
    img = np.zeros((size, size, 3), np.float32)
    amp_total = 0.0
    for cells, amp in ((4, 1.0), (8, 0.8), (16, 0.7), (32, 0.6), (64, 0.45), (128, 0.3)):
        grid = rng.random((cells, cells, 3)).astype(np.float32)
        img += amp * cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        amp_total += amp
    img = img / amp_total
    img = (img - img.mean()) / (img.std() + 1e-6)
    out = np.clip(base[None, None, :] + 0.18 * img, 0.0, 1.0)
    out = (out * 255).astype(np.uint8)
    for _ in range(int(rng.integers(30, 70))):
        colour = tuple(int(c) for c in rng.integers(0, 256, 3))
        c = tuple(int(x) for x in rng.integers(0, size, 2))
        if rng.random() < 0.6:
            cv2.circle(out, c, int(rng.integers(2, max(3, size // 24))), colour, -1, lineType=cv2.LINE_AA)
        else:
            d = tuple(int(x) for x in rng.integers(0, size, 2))
            cv2.line(out, c, d, colour, int(rng.integers(1, 5)), lineType=cv2.LINE_AA)
    return out


def _png(img: np.ndarray) -> bytes:
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
    assert ok
    return buf.tobytes()


# ----------------------------------------------------------------------------------------------------------
# Rotations
# ----------------------------------------------------------------------------------------------------------


def look_at_cv(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0), roll: float = 0.0) -> np.ndarray:
    """R_world_cam (3, 3) of an OpenCV camera at ``eye`` looking at ``target`` (roll in radians about z)."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, float))
    if np.linalg.norm(x) < 1e-6:
        x = np.cross(z, np.array([0.0, 1.0, 0.0]))
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    c, s = math.cos(roll), math.sin(roll)
    return R @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


# Host-side float64 rotations via SciPy: the jnp versions in geometry cost a dispatch per call here.


def mat_to_quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(3, 3) -> MuJoCo quaternion (w, x, y, z)."""
    q_xyzw = Rotation.from_matrix(np.asarray(R, np.float64)).as_quat()
    return np.concatenate([q_xyzw[3:], q_xyzw[:3]])


def _axis_angle(axis, angle) -> np.ndarray:
    return Rotation.from_rotvec(np.asarray(axis, np.float64) * float(angle)).as_matrix()


# ----------------------------------------------------------------------------------------------------------
# Smooth random signals
# ----------------------------------------------------------------------------------------------------------


def min_jerk(t: np.ndarray) -> np.ndarray:
    """Minimum-jerk profile 0 -> 1 on t in [0, 1]."""
    t = np.clip(t, 0.0, 1.0)
    return t**3 * (10 - 15 * t + 6 * t * t)


def smooth_noise(rng: np.random.Generator, n: int, dims: int, knots: int = 5) -> np.ndarray:
    """(n, dims) smooth zero-mean noise of unit-ish amplitude (cubic interpolation of random knots)."""
    from scipy.interpolate import CubicSpline

    kt = np.linspace(0.0, 1.0, knots)
    kv = rng.normal(size=(knots, dims))
    kv -= kv.mean(0, keepdims=True)
    return CubicSpline(kt, kv, axis=0)(np.linspace(0.0, 1.0, n))


# ----------------------------------------------------------------------------------------------------------
# Scene
# ----------------------------------------------------------------------------------------------------------


def hand_geoms_xml(rgba: str, prefix: str = "hand", extra: str = "", curl: float = 0.012) -> str:
    """MJCF geoms of the hand proxy in its body frame: x = finger direction, z = palm normal (towards the
    touched surface), palm centre at the origin. Palm, 4 fingers (tips bent by ``curl`` metres towards the
    surface), thumb, wrist stub. ``extra`` is appended to every geom (e.g. ``contype="0" group="0"``)."""
    a = f'rgba="{rgba}" {extra}'
    g = [f'<geom name="{prefix}_palm" type="ellipsoid" size="0.045 0.04 0.014" {a}/>']
    for j, (y, length) in enumerate(((-0.027, 0.055), (-0.009, 0.07), (0.009, 0.068), (0.027, 0.055))):
        g.append(
            f'<geom name="{prefix}_finger{j}" type="capsule" fromto="0.04 {y} 0 {0.04 + length} {y} {curl}" '
            f'size="0.0085" {a}/>'
        )
    g.append(f'<geom name="{prefix}_thumb" type="capsule" fromto="0.0 0.038 0.004 0.04 0.07 0.016" size="0.0095" '
             f'{a}/>')
    g.append(f'<geom name="{prefix}_wrist" type="capsule" fromto="-0.04 0 -0.003 -0.10 0 -0.008" size="0.025" '
             f'{a}/>')
    return "\n".join(g)


def _box_geom(name, pos, size, material, quat=(1, 0, 0, 0)) -> str:
    p = " ".join(f"{x:.5f}" for x in pos)
    s = " ".join(f"{x:.5f}" for x in size)
    q = " ".join(f"{x:.6f}" for x in quat)
    return f'<geom name="{name}" type="box" pos="{p}" size="{s}" quat="{q}" material="{material}"/>'


def build_scene(rng: np.random.Generator, cfg: SyntheticConfig) -> tuple[str, dict[str, bytes], dict[str, Any]]:
    """Samples a room. Returns (MJCF xml, in-memory assets, scene parameters)."""
    assets: dict[str, bytes] = {}
    mats = []
    for name in ("floor", "table", "wall", "wall2", "object", "clutter0", "clutter1", "clutter2"):
        assets[f"{name}.png"] = _png(noise_texture(rng, cfg.texture_size))
        # planes take 2d textures (texrepeat per metre with texuniform); boxes take cube textures (the same
        # image on every face), a 2d texture on a box is smeared along the box's thin axis.
        kind = "2d" if name in ("floor", "wall", "wall2") else "cube"
        rep = {"floor": 1.5, "wall": 1.2, "wall2": 1.2}.get(name, 1.0)
        mats.append(
            f'<texture name="tex_{name}" type="{kind}" file="{name}.png"/>'
            f'<material name="mat_{name}" texture="tex_{name}" texuniform="{str(kind == "2d").lower()}" '
            f'texrepeat="{rep} {rep}" specular="0" shininess="0" reflectance="0"/>'
        )
    table_half = (rng.uniform(0.45, 0.7), rng.uniform(0.35, 0.5))
    wall_y = table_half[1] + rng.uniform(0.0, 0.1)
    wall_x = -(table_half[0] + rng.uniform(0.0, 0.2)) * rng.choice([-1.0, 1.0])
    obj_half = rng.uniform(0.03, 0.06, 3)
    obj_half[2] = rng.uniform(0.035, 0.07)
    obj_xy = np.array([rng.uniform(-0.12, 0.12), rng.uniform(-0.12, 0.08)])
    static = [
        '<geom name="floor" type="plane" size="4 4 0.1" pos="0 0 -0.75" material="mat_floor"/>',
        _box_geom("table", (0, 0, -0.02), (table_half[0], table_half[1], 0.02), "mat_table"),
        # walls are planes facing the room (plane normal = local +z)
        f'<geom name="wall_back" type="plane" size="2 1.3 0.1" pos="0 {wall_y:.5f} 0.5" '
        f'quat="0.70710678 0.70710678 0 0" material="mat_wall"/>',
        f'<geom name="wall_side" type="plane" size="2 1.3 0.1" pos="{wall_x:.5f} 0 0.5" '
        f'quat="0.5 {0.5 * np.sign(wall_x):.1f} {-0.5 * np.sign(wall_x):.1f} -0.5" material="mat_wall2"/>',
    ]
    clutter = []
    for i in range(int(rng.integers(cfg.num_clutter[0], cfg.num_clutter[1] + 1))):
        for _ in range(50):
            xy = np.array([rng.uniform(-table_half[0] + 0.05, table_half[0] - 0.05),
                           rng.uniform(-table_half[1] + 0.05, wall_y - 0.05)])
            # keep clutter away from the object's path
            if np.linalg.norm(xy - obj_xy) > 0.28:
                break
        half = rng.uniform(0.02, 0.09, 3)
        half[2] = rng.uniform(0.02, 0.15)
        yaw = rng.uniform(0, np.pi)
        quat = (math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2))
        clutter.append(_box_geom(f"clutter{i}", (xy[0], xy[1], half[2]), half, f"mat_clutter{i % 3}", quat))
    skin = np.array(SKIN_TONES[int(rng.integers(len(SKIN_TONES)))]) * rng.uniform(0.9, 1.1)
    skin_rgba = " ".join(f"{x:.3f}" for x in np.clip(skin, 0, 1)) + " 1"
    light_dir = np.array([rng.uniform(-0.5, 0.5), rng.uniform(0.1, 0.6), -1.0])
    light_dir /= np.linalg.norm(light_dir)
    shadow = 2048 if cfg.shadows else 0
    xml = f"""
<mujoco model="vidbot_synthetic_demo">
  <compiler angle="radian"/>
  <option timestep="0.01"/>
  <visual>
    <global offwidth="{max(cfg.width, 64)}" offheight="{max(cfg.height, 64)}"/>
    <quality shadowsize="{shadow}"/>
    <map znear="0.005" zfar="25"/>
    <headlight ambient="0.38 0.38 0.38" diffuse="0.12 0.12 0.12" specular="0 0 0"/>
  </visual>
  <statistic extent="2" center="0 0 0"/>
  <default><geom contype="0" conaffinity="0"/></default>
  <asset>
    {"".join(mats)}
  </asset>
  <worldbody>
    <light directional="true" pos="0 0 3" dir="{light_dir[0]:.4f} {light_dir[1]:.4f} {light_dir[2]:.4f}"
           diffuse="0.55 0.55 0.55" specular="0 0 0" castshadow="{str(cfg.shadows).lower()}"/>
    {"".join(static)}
    {"".join(clutter)}
    <camera name="cam" pos="0 -0.8 0.5" fovy="60"/>
    <body name="object" mocap="true" pos="{obj_xy[0]:.5f} {obj_xy[1]:.5f} {obj_half[2]:.5f}">
      <geom name="object_box" type="box" size="{obj_half[0]:.5f} {obj_half[1]:.5f} {obj_half[2]:.5f}"
            material="mat_object"/>
    </body>
    <body name="hand" mocap="true" pos="0 0 -5">
      {hand_geoms_xml(skin_rgba)}
    </body>
  </worldbody>
</mujoco>"""
    params = {
        "table_half": list(map(float, table_half)),
        "wall_y": float(wall_y),
        "wall_x": float(wall_x),
        "object_half": obj_half.tolist(),
        "object_xy": obj_xy.tolist(),
        "skin_rgb": np.clip(skin, 0, 1).tolist(),
        "num_clutter": len(clutter),
    }
    return xml, assets, params


def _hand_frame(normal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """R_world_hand with z = palm normal (towards the touched surface), fingers roughly up/forward."""
    z = normal / np.linalg.norm(normal)
    up = np.array([0.0, 0.0, 1.0])
    if abs(z @ up) > 0.9:  # palm facing down: fingers forward (+y)
        up = np.array([0.0, 1.0, 0.0])
    x = up - (up @ z) * z
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=1)
    return R @ _axis_angle([0, 0, 1], rng.uniform(-0.5, 0.5))


def sample_motion(rng: np.random.Generator, cfg: SyntheticConfig, params: dict) -> dict[str, Any]:
    """Hand and object trajectories (world, metres) for the interaction, starting in contact at frame 0."""
    T = cfg.num_frames
    motion = str(rng.choice(list(cfg.motion)))
    half = np.array(params["object_half"])
    obj0 = np.array([*params["object_xy"], half[2]])
    dist = rng.uniform(*cfg.displacement)
    if motion == "lift":
        # grasp from the side facing the camera-ish, lift up and a little sideways
        side = np.array([rng.uniform(-0.6, 0.6), -1.0, 0.0])
        side /= np.linalg.norm(side)
        normal = -side
        delta = np.array([rng.uniform(-0.08, 0.08), rng.uniform(-0.05, 0.05), dist])
        bump_dir = np.zeros(3)
        instruction = "pick up the box"
    else:
        ang = rng.uniform(-0.7, 0.7)
        direction = np.array([math.sin(ang), math.cos(ang), 0.0])  # away from the camera side
        if motion == "pull":
            direction = -direction
            instruction = "pull the box"
        else:
            instruction = "push the box"
        normal = direction if motion == "push" else -direction
        delta = direction * dist
        bump_dir = np.cross(np.array([0.0, 0.0, 1.0]), direction) * rng.uniform(-0.03, 0.03)
    # contact point on the box face the palm touches, palm centre ~1.5 cm off it
    extent = np.abs(normal) @ half
    hand0 = obj0 - normal * (extent + 0.016)
    hand0[2] = min(max(hand0[2], 0.03), obj0[2] + half[2] * 0.6)
    R_hand = _hand_frame(normal, rng)
    t = np.linspace(0.0, 1.0, T)
    # human-like speed profile: a start delay, a time warp and an end hold
    t0, t1 = rng.uniform(0.0, 0.12), 1.0 - rng.uniform(0.0, 0.15)
    gamma = rng.uniform(0.75, 1.35)
    prog = min_jerk(np.clip((t - t0) / (t1 - t0), 0, 1) ** gamma)
    path = prog[:, None] * delta[None, :] + np.sin(np.pi * prog)[:, None] * bump_dir[None, :]
    if motion == "lift":
        path[:, :2] = (prog**1.5)[:, None] * delta[None, :2]  # lift first, then move sideways
    jitter = smooth_noise(rng, T, 3, knots=9) * 0.003
    jitter -= jitter[:1]
    hand = hand0[None] + path + jitter
    obj = obj0[None] + (hand - hand0[None])
    wobble = smooth_noise(rng, T, 3, knots=5) * np.deg2rad(4.0)
    wobble -= wobble[:1]
    R_hands = np.stack([R_hand @ _axis_angle(w, 1.0) for w in wobble])
    return {"motion": motion, "instruction": instruction, "hand": hand, "object": obj, "R_hand": R_hands,
            "displacement": delta.tolist(), "speed": {"t0": t0, "t1": t1, "gamma": gamma}}


def sample_camera(rng: np.random.Generator, cfg: SyntheticConfig, target: np.ndarray) -> tuple[np.ndarray, dict]:
    """(T, 4, 4) world_from_cam OpenCV poses of a handheld camera around ``target``."""
    dist = rng.uniform(*cfg.cam_distance)
    el = np.deg2rad(rng.uniform(*cfg.cam_elevation_deg))
    az = np.deg2rad(rng.uniform(*cfg.cam_azimuth_deg))
    view = np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), -math.sin(el)])
    poses, info = handheld_path(rng, cfg, target - dist * view, target)
    info.update({"distance": dist, "elevation_deg": float(np.rad2deg(el)), "azimuth_deg": float(np.rad2deg(az))})
    return poses, info


def handheld_path(rng: np.random.Generator, cfg: SyntheticConfig, eye0: np.ndarray, target: np.ndarray
                  ) -> tuple[np.ndarray, dict]:
    """(T, 4, 4) world_from_cam poses of a handheld camera starting at ``eye0`` looking at ``target``: a smooth
    drift of ``cfg.drift`` metres in total (mostly sideways / up-down), a wandering look-at point and roll
    (a few degrees), and per-frame shake."""
    T = cfg.num_frames
    eye0, target = np.asarray(eye0, float), np.asarray(target, float)
    view = (target - eye0) / np.linalg.norm(target - eye0)
    drift_total = rng.uniform(*cfg.drift)
    u = rng.normal(size=3)
    u -= 0.5 * (u @ view) * view  # mostly sideways / up-down, some forward-back
    u /= np.linalg.norm(u)
    prog = min_jerk(np.linspace(0, 1, T) ** rng.uniform(0.8, 1.25))
    curve = smooth_noise(rng, T, 3, knots=4)
    curve -= curve[:1]
    eyes = eye0[None] + drift_total * (prog[:, None] * u[None] + 0.25 * curve)
    look = target[None] + cfg.look_jitter * smooth_noise(rng, T, 3, knots=4)
    roll = np.deg2rad(cfg.roll_deg) * smooth_noise(rng, T, 1, knots=4)[:, 0]
    shake_p = rng.normal(size=(T, 3)) * cfg.shake_pos
    shake_r = rng.normal(size=(T, 3)) * np.deg2rad(cfg.shake_rot_deg)
    k = np.array([0.25, 0.5, 0.25])  # hand shake is not white: light temporal smoothing
    for a in (shake_p, shake_r):
        for d in range(3):
            a[:, d] = np.convolve(np.pad(a[:, d], 1, mode="edge"), k, mode="valid")
    poses = np.zeros((T, 4, 4))
    for i in range(T):
        R = look_at_cv(eyes[i], look[i], roll=roll[i]) @ _axis_angle(shake_r[i], 1.0)
        poses[i, :3, :3] = R
        poses[i, :3, 3] = eyes[i] + shake_p[i]
        poses[i, 3, 3] = 1.0
    info = {"drift_m": drift_total,
            "path_length_m": float(np.linalg.norm(np.diff(poses[:, :3, 3], axis=0), axis=1).sum()),
            "eye0": eye0.tolist(), "target": target.tolist()}
    return poses, info


class ClipRenderer:
    """Renders RGB, z-depth and geom ids of a MuJoCo model from a posed OpenCV camera, in two GL passes.

    A colour pass, then one segmentation pass whose depth buffer is read together with its ids. ``mujoco.Renderer``
    takes its depth from a segmentation-flagged render too, so the depth is that render's, from one pass fewer (and
    one scene update instead of three). Rendering is most of a demonstration clip's build time.
    """

    def __init__(self, model, height: int, width: int, camera: str = "cam", hidden_groups: tuple[int, ...] = ()):
        import mujoco

        self.mj = mujoco
        self.model = model
        self.data = mujoco.MjData(model)
        self.cam_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if self.cam_id < 0:
            raise ValueError(f"the model has no camera named {camera!r}")
        buffer_hw = (model.vis.global_.offheight, model.vis.global_.offwidth)
        if height > buffer_hw[0] or width > buffer_hw[1]:
            raise ValueError(f"image {height}x{width} exceeds the model's offscreen buffer {buffer_hw[0]}x"
                             f"{buffer_hw[1]} (<visual><global offheight=... offwidth=.../>)")
        self.camera = camera
        self.height, self.width = int(height), int(width)
        self.option = mujoco.MjvOption()
        for g in hidden_groups:  # e.g. the benchmark's gripper (group 3) in a human demonstration
            self.option.geomgroup[g] = 0
        self._view = mujoco.MjvCamera()
        self._view.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._view.fixedcamid = self.cam_id
        self._gl = mujoco.GLContext(self.width, self.height)
        self._gl.make_current()
        self._scene = mujoco.MjvScene(model, maxgeom=10000)
        self._context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_150.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._context)
        # reversed z (far = 0) keeps depth precision at range
        self._context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)
        self._ids = np.empty((self.height, self.width, 3), np.uint8)
        self._zbuf = np.empty((self.height, self.width), np.float32)

    def set_camera(self, world_from_cam: np.ndarray, fovy_deg: float) -> None:
        R_mj = world_from_cam[:3, :3] @ np.diag([1.0, -1.0, -1.0])
        self.model.cam_pos[self.cam_id] = world_from_cam[:3, 3]
        self.model.cam_quat[self.cam_id] = mat_to_quat_wxyz(R_mj)
        self.model.cam_fovy[self.cam_id] = fovy_deg

    def _metric_depth(self, zbuf: np.ndarray) -> np.ndarray:
        """Reversed-z buffer values (1 = near plane, 0 = far plane) -> z-depth in metres (float64 inversion)."""
        extent = self.model.stat.extent
        near = float(np.float32(self.model.vis.map.znear * extent))
        far = float(np.float32(self.model.vis.map.zfar * extent))
        return (far * near / (near + zbuf.astype(np.float64) * (far - near))).astype(np.float32)

    def render_all(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(rgb (H, W, 3) uint8, depth (H, W) float32 m, geom id (H, W) int32, -1 = none) for the current data."""
        mj = self.mj
        # kinematics only: everything here is posed, nothing is simulated
        mj.mj_kinematics(self.model, self.data)
        mj.mj_camlight(self.model, self.data)
        self._gl.make_current()
        scene = self._scene
        mj.mjv_updateScene(self.model, self.data, self.option, None, self._view, mj.mjtCatBit.mjCAT_ALL.value, scene)
        mj.mjr_render(self._rect, scene, self._context)
        mj.mjr_readPixels(self._rgb, None, self._rect, self._context)
        flags = scene.flags.copy()
        try:
            scene.flags[mj.mjtRndFlag.mjRND_SEGMENT] = True
            scene.flags[mj.mjtRndFlag.mjRND_IDCOLOR] = True
            mj.mjr_render(self._rect, scene, self._context)
            mj.mjr_readPixels(self._ids, self._zbuf, self._rect, self._context)
        finally:
            np.copyto(scene.flags, flags)
        # GL rows run bottom-up; the id colour of a pixel is 1 + the scene index of its geom (0: background)
        rgb = np.ascontiguousarray(self._rgb[::-1])
        code = self._ids[::-1].astype(np.int64)
        code = code[..., 0] + (code[..., 1] << 8) + (code[..., 2] << 16)
        lut = np.full(scene.ngeom + 1, -1, np.int32)
        geom_type = int(mj.mjtObj.mjOBJ_GEOM)
        for g in scene.geoms[:scene.ngeom]:
            if g.segid >= 0 and g.objtype == geom_type:
                lut[g.segid + 1] = g.objid
        known = code <= scene.ngeom
        geom = np.where(known, lut[np.where(known, code, 0)], -1)
        depth = self._metric_depth(self._zbuf[::-1])
        far = self.model.vis.map.zfar * self.model.stat.extent
        depth[(depth >= 0.999 * far) | (geom < 0)] = 0.0
        return rgb, depth, geom

    def cam_from_world(self) -> np.ndarray:
        return geometry.cam_from_world_mujoco(self.data.cam_xpos[self.cam_id], self.data.cam_xmat[self.cam_id])

    def close(self) -> None:
        if self._context is not None:
            self._gl.make_current()
            self._context.free()
            self._context = None
            self._gl.free()


def _in_view(K, cam_from_world, pts_world, h, w, margin=8) -> np.ndarray:
    pc = pts_world @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = pc[:, 2]
    u = K[0, 0] * pc[:, 0] / np.maximum(z, 1e-6) + K[0, 2]
    v = K[1, 1] * pc[:, 1] / np.maximum(z, 1e-6) + K[1, 2]
    return (z > 0.1) & (u > margin) & (u < w - margin) & (v > margin) & (v < h - margin)


def make_clip(seed: int, cfg: SyntheticConfig = SyntheticConfig()) -> Clip:
    """Samples and renders one synthetic demonstration clip (deterministic in ``seed``)."""
    import mujoco

    rng = np.random.default_rng(seed)
    xml, assets, params = build_scene(rng, cfg)
    model = mujoco.MjModel.from_xml_string(xml, assets)
    motion = sample_motion(rng, cfg, params)
    target = 0.5 * (motion["hand"][0] + motion["hand"][-1]) + np.array([0.0, 0.0, -0.02])
    fovy = float(rng.uniform(*cfg.fovy_deg))
    K = np.asarray(geometry.intrinsics_from_fovy(fovy, cfg.height, cfg.width), np.float64)
    for _attempt in range(20):
        world_from_cam, cam_info = sample_camera(rng, cfg, target)
        ok = all(
            _in_view(K, np.linalg.inv(world_from_cam[i]), np.stack([motion["hand"][i], motion["object"][i]]),
                     cfg.height, cfg.width).all()
            for i in range(cfg.num_frames)
        )
        if ok:
            break
    rend = ClipRenderer(model, cfg.height, cfg.width)
    hand_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "hand")
    obj_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    hand_geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] == hand_body])
    obj_geoms = np.array([g for g in range(model.ngeom) if model.geom_bodyid[g] == obj_body])
    hand_mocap, obj_mocap = model.body_mocapid[hand_body], model.body_mocapid[obj_body]
    T, H, W = cfg.num_frames, cfg.height, cfg.width
    rgb = np.zeros((T, H, W, 3), np.uint8)
    depth = np.zeros((T, H, W), np.float32)
    hand_mask = np.zeros((T, H, W), bool)
    obj_mask = np.zeros((T, H, W), bool)
    cam_from_world = np.zeros((T, 4, 4))
    try:
        for i in range(T):
            rend.data.mocap_pos[hand_mocap] = motion["hand"][i]
            rend.data.mocap_quat[hand_mocap] = mat_to_quat_wxyz(motion["R_hand"][i])
            rend.data.mocap_pos[obj_mocap] = motion["object"][i]
            rend.set_camera(world_from_cam[i], fovy)
            rgb[i], depth[i], geom = rend.render_all()
            hand_mask[i] = np.isin(geom, hand_geoms)
            obj_mask[i] = np.isin(geom, obj_geoms)
            cam_from_world[i] = rend.cam_from_world()
        # frame 0 without the hand: the "perfect inpainting" option
        rend.data.mocap_pos[hand_mocap] = np.array([0.0, 0.0, -5.0])
        rend.data.mocap_pos[obj_mocap] = motion["object"][0]
        rend.set_camera(world_from_cam[0], fovy)
        rgb0_clean, depth0_clean, geom0 = rend.render_all()
    finally:
        rend.close()
    meta = {
        "generator": "vidbot_jax.extraction.synthetic",
        "seed": int(seed),
        "config": dataclasses.asdict(cfg),
        "scene": params,
        "camera": {"fovy_deg": fovy, **cam_info},
        "motion": {"type": motion["motion"], "displacement": motion["displacement"], "speed": motion["speed"]},
        "task": f"synthetic_{motion['motion']}",
    }
    return Clip(rgb=rgb, depth=depth, hand_mask=hand_mask, object_mask=obj_mask, K=K,
                cam_from_world=cam_from_world, hand_world=motion["hand"], object_world=motion["object"],
                rgb0_clean=rgb0_clean, instruction=motion["instruction"], meta=meta, depth0_clean=depth0_clean,
                object_mask0_clean=np.isin(geom0, obj_geoms))


# ----------------------------------------------------------------------------------------------------------
# Analytic scene (no rendering): exact depth and masks for unit tests and benchmarks
# ----------------------------------------------------------------------------------------------------------


def analytic_scene(seed: int, num_frames: int = 10, height: int = 96, width: int = 128, fovy_deg: float = 60.0,
                   drift: float = 0.15, hand_radius: float = 0.05) -> dict[str, np.ndarray]:
    """Ray-cast clip of a room (floor, back wall, side wall, static spheres) with a moving sphere "hand".

    Depth is exact, so correspondences between frames are known; no MuJoCo, no textures (so no SfM: pair it
    with :func:`vidbot_jax.extraction.sfm.fast_sfm`).

    Returns a dict: ``depth`` (T, H, W) float32 metres, ``hand_mask`` / ``object_mask`` (T, H, W) bool (the
    object is one of the static spheres, touched by the hand at frame 0), ``K`` (3, 3), ``cam_from_world``
    (T, 4, 4), ``hand_world`` (T, 3).
    """
    rng = np.random.default_rng(seed)
    T, H, W = num_frames, height, width
    K = np.asarray(geometry.intrinsics_from_fovy(fovy_deg, H, W), np.float64)
    planes = [(np.array([0.0, 0.0, 1.0]), 0.0), (np.array([0.0, -1.0, 0.0]), -1.0), (np.array([1.0, 0.0, 0.0]), -0.7)]
    spheres = [(np.array([rng.uniform(-0.3, 0.3), rng.uniform(0.3, 0.8), 0.0]), rng.uniform(0.05, 0.12))
               for _ in range(4)]
    obj_c = np.array([rng.uniform(-0.05, 0.05), rng.uniform(0.35, 0.45), 0.05])
    obj = (obj_c, 0.05)
    t = np.linspace(0.0, 1.0, T)
    hand0 = obj_c + np.array([0.05 + hand_radius, -0.02, 0.01])  # touching the object from the side
    move = rng.normal(size=3) * np.array([0.1, 0.1, 0.05])
    hand = hand0[None] + min_jerk(t)[:, None] * move[None]
    target = np.array([0.0, 0.45, 0.05])
    eye0 = np.array([rng.uniform(-0.15, 0.15), -0.25, rng.uniform(0.45, 0.6)])
    u = rng.normal(size=3)
    u /= np.linalg.norm(u)
    cfw = np.zeros((T, 4, 4))
    for i in range(T):
        eye = eye0 + drift * t[i] * u
        R = look_at_cv(eye, target + 0.02 * np.sin(3 * t[i] + np.arange(3)))  # a few degrees of rotation
        cfw[i] = np.eye(4)
        cfw[i, :3, :3] = R.T
        cfw[i, :3, 3] = -R.T @ eye
    v, uu = np.meshgrid(np.arange(H, dtype=np.float64), np.arange(W, dtype=np.float64), indexing="ij")
    rays_c = np.stack([(uu - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(uu)], -1)
    depth = np.zeros((T, H, W), np.float32)
    hand_mask = np.zeros((T, H, W), bool)
    obj_mask = np.zeros((T, H, W), bool)
    for i in range(T):
        R_wc = cfw[i, :3, :3].T
        c = -R_wc @ cfw[i, :3, 3]
        d = rays_c @ R_wc.T  # world directions with camera z-component 1: ray parameter = z-depth
        best = np.full((H, W), np.inf)
        label = np.zeros((H, W), np.int8)
        for n, off in planes:
            den = d @ n
            with np.errstate(divide="ignore", invalid="ignore"):
                tt = (off - n @ c) / den
            tt = np.where((np.abs(den) > 1e-9) & (tt > 0), tt, np.inf)
            upd = tt < best
            best, label = np.where(upd, tt, best), np.where(upd, 0, label)
        for k, (cen, r) in enumerate(spheres + [obj, (hand[i], hand_radius)]):
            oc = c - cen
            a = np.sum(d * d, -1)
            b = 2.0 * (d @ oc)
            cc = oc @ oc - r * r
            disc = b * b - 4 * a * cc
            with np.errstate(invalid="ignore"):
                tt = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2 * a)
            tt = np.where((disc > 0) & (tt > 0), tt, np.inf)
            upd = tt < best
            lab = 1 if k == len(spheres) + 1 else (2 if k == len(spheres) else 0)
            best, label = np.where(upd, tt, best), np.where(upd, lab, label)
        depth[i] = np.where(np.isfinite(best), best, 0.0)
        hand_mask[i] = label == 1
        obj_mask[i] = label == 2
    return {"depth": depth, "hand_mask": hand_mask, "object_mask": obj_mask, "K": K, "cam_from_world": cfw,
            "hand_world": hand}


# ----------------------------------------------------------------------------------------------------------
# Dataset sources: (clip index, seed, options) -> Clip, named "module:function" by the dataset builder
# ----------------------------------------------------------------------------------------------------------


def dataset_source(index: int, seed: int, options: dict[str, Any]) -> Clip:
    """Rendered MuJoCo clip (``options``: any :class:`SyntheticConfig` field, e.g. num_frames, height, width)."""
    fields = {f.name for f in dataclasses.fields(SyntheticConfig)}
    cfg = SyntheticConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in options.items() if k in fields})
    clip = make_clip(seed, cfg)
    clip.meta["index"] = int(index)
    return clip


dataset_source.option_names = frozenset(f.name for f in dataclasses.fields(SyntheticConfig))


def analytic_source(index: int, seed: int, options: dict[str, Any]) -> Clip:
    """Ray-cast clip (:func:`analytic_scene`) with a shaded RGB: no rendering context, for tests and quick runs.
    ``options``: num_frames, height, width, hand_radius."""
    T, H, W = int(options.get("num_frames", 8)), int(options.get("height", 48)), int(options.get("width", 64))
    a = analytic_scene(seed, T, H, W, hand_radius=float(options.get("hand_radius", 0.05)))
    rng = np.random.default_rng(seed)
    base = rng.uniform(60, 200, 3)
    shade = np.clip(a["depth"] / max(float(a["depth"].max()), 1e-6), 0, 1)[..., None]
    rgb = (base[None, None, None] * (1.2 - 0.6 * shade)).astype(np.uint8)
    rgb[a["hand_mask"]] = (220, 170, 140)
    rgb[a["object_mask"]] = (40, 90, 200)
    clean = rgb[0].copy()
    clean[a["hand_mask"][0]] = rgb[0][~a["hand_mask"][0]].mean(0).astype(np.uint8)
    meta = {"generator": "vidbot_jax.extraction.synthetic.analytic_source", "seed": int(seed), "index": int(index),
            "task": "analytic_move", "options": dict(options)}
    return Clip(rgb=rgb, depth=a["depth"], hand_mask=a["hand_mask"], object_mask=a["object_mask"], K=a["K"],
                cam_from_world=a["cam_from_world"], hand_world=a["hand_world"], object_world=a["hand_world"],
                rgb0_clean=clean, instruction="move the ball", meta=meta)


analytic_source.option_names = frozenset({"num_frames", "height", "width", "hand_radius"})
