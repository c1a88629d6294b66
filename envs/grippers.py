"""Robot grippers (embodiments) built from primitives.

Grasp frame (all gripper geometry below is expressed in it):
  origin  the grasp point: the centre between the fingertip pads; the executor brings it onto the affordance's
          contact point;
  +z      the approach direction (from the palm towards the object, i.e. along the inward surface normal);
  +x      the finger closing axis; +y = z x x.

Every gripper has the same collision structure, three capsules (palm, jaw A, jaw B), so that all grippers share
one compiled MJX executor (only geom sizes/poses differ); its visual geometry is richer and is what
``gripper_points`` samples for the collision cost of the guidance (J_collide, DESIGN §5).

Dimensions follow the real robots' public specifications; sources in ``assets/README.md`` (## Grippers).
"""

from __future__ import annotations

import dataclasses
import functools

import numpy as np

from envs import prims as P
from envs.prims import Prim

SEG_GRIPPER = 4


@dataclasses.dataclass(frozen=True)
class GripperSpec:
    """A gripper.

    Attributes:
      name: registry key.
      description: one line.
      collision: three capsules (palm, jaw A, jaw B) in the grasp frame (MJX collision proxies).
      visual: primitives for rendering and point sampling, grasp frame.
      mass: kg (the moving mass seen by the Cartesian controller).
      break_force: N, the grasp is released (slip) when the attachment force exceeds it.
      aperture: m, jaw opening used for the pre-shaped grasp.
    """

    name: str
    description: str
    collision: tuple[Prim, Prim, Prim]
    visual: tuple[Prim, ...]
    mass: float
    break_force: float
    aperture: float

    @property
    def jaw_reach(self) -> float:
        """m: how far the jaws' collision capsules reach beyond the grasp point along the approach (+z). Their
        rounded tips touch a flat surface first, so the grasp point stops this far in front of it."""
        reach = -np.inf
        for cap in self.collision[1:]:
            radius, half = cap.size
            axis = P.quat_to_mat(cap.quat)[:, 2]
            for sign in (-1.0, 1.0):
                reach = max(reach, float(np.asarray(cap.pos)[2] + sign * half * axis[2]) + radius)
        return reach


def _franka() -> GripperSpec:
    # Franka Hand: TCP 0.1034 m from the flange, finger base 0.0584 m, palm capsule r 0.04 / half-length 0.06 at
    # 0.03 m (MuJoCo Menagerie mjx_hand.xml), 80 mm stroke, 0.73 kg, 70 N continuous grasp force.
    tcp = 0.1034
    palm_z = 0.03 - tcp
    ap = 0.06
    fx = 0.5 * ap + 0.009
    white, grey = (0.92, 0.92, 0.93, 1.0), (0.25, 0.25, 0.27, 1.0)
    col = (
        P.capsule((-0.06, 0, palm_z), (0.06, 0, palm_z), 0.04),
        P.capsule((-fx, 0, 0.0584 - tcp), (-fx, 0, 0.0), 0.009),
        P.capsule((fx, 0, 0.0584 - tcp), (fx, 0, 0.0), 0.009),
    )
    vis = (
        P.box((0, 0, palm_z + 0.005), (0.1, 0.03, 0.028), rgba=white, seg=SEG_GRIPPER),
        P.cylinder((0, 0, -tcp - 0.01), (0, 0, palm_z - 0.028), 0.04, rgba=grey, seg=SEG_GRIPPER),
        P.box((-fx, 0, -0.02), (0.009, 0.011, 0.026), rgba=white, seg=SEG_GRIPPER),
        P.box((fx, 0, -0.02), (0.009, 0.011, 0.026), rgba=white, seg=SEG_GRIPPER),
        P.box((-fx + 0.006, 0, 0.0), (0.003, 0.01, 0.01), rgba=grey, seg=SEG_GRIPPER),
        P.box((fx - 0.006, 0, 0.0), (0.003, 0.01, 0.01), rgba=grey, seg=SEG_GRIPPER),
    )
    return GripperSpec("franka", "Franka Hand-sized parallel jaw (80 mm stroke, 0.73 kg)", col, vis, 0.73, 70.0, ap)


def _stretch() -> GripperSpec:
    # Stretch 3 gripper (DexWrist 3 + compliant gripper): two long compliant fingers with round pads on a compact
    # ~0.1 m wide servo body; approximate sizes from Hello Robot's hardware guide drawings (see assets/README.md).
    ap = 0.07
    fx = 0.5 * ap + 0.008
    black, yellow = (0.12, 0.12, 0.13, 1.0), (0.95, 0.78, 0.1, 1.0)
    col = (
        P.capsule((-0.035, 0, -0.135), (0.035, 0, -0.135), 0.035),
        P.capsule((-fx, 0, -0.1), (-fx, 0, 0.005), 0.008),
        P.capsule((fx, 0, -0.1), (fx, 0, 0.005), 0.008),
    )
    vis = (
        P.box((0, 0, -0.135), (0.05, 0.03, 0.035), rgba=black, seg=SEG_GRIPPER),
        P.cylinder((0, 0, -0.23), (0, 0, -0.17), 0.03, rgba=black, seg=SEG_GRIPPER),
        P.capsule((-fx, 0, -0.1), (-fx, 0, 0.0), 0.007, rgba=black, seg=SEG_GRIPPER),
        P.capsule((fx, 0, -0.1), (fx, 0, 0.0), 0.007, rgba=black, seg=SEG_GRIPPER),
        P.sphere((-fx + 0.004, 0, 0.0), 0.012, rgba=yellow, seg=SEG_GRIPPER),
        P.sphere((fx - 0.004, 0, 0.0), 0.012, rgba=yellow, seg=SEG_GRIPPER),
    )
    return GripperSpec("stretch", "Stretch 3-like compliant two-finger gripper (0.24 kg)", col, vis, 0.5, 40.0, ap)


def _spot() -> GripperSpec:
    # Spot Arm claw: a wrist cylinder (~0.09 m diameter) ending in a fixed lower jaw and a moving upper jaw, about
    # 0.1 m long; wrist 0.785 kg + finger 0.2 kg (bdaiinstitute/spot_ros2 spot_description), see assets/README.md.
    ap = 0.06
    jx = 0.5 * ap + 0.012
    yellow, black = (0.96, 0.75, 0.05, 1.0), (0.1, 0.1, 0.1, 1.0)
    col = (
        P.capsule((0, 0, -0.25), (0, 0, -0.115), 0.045),
        P.capsule((-jx, 0, -0.1), (-jx, 0, 0.0), 0.012),
        P.capsule((jx, 0, -0.1), (jx, 0, 0.0), 0.012),
    )
    vis = (
        P.cylinder((0, 0, -0.28), (0, 0, -0.1), 0.045, rgba=yellow, seg=SEG_GRIPPER),
        P.box((-jx, 0, -0.05), (0.012, 0.03, 0.05), rgba=black, seg=SEG_GRIPPER),
        P.box((jx, 0, -0.05), (0.012, 0.022, 0.05), rgba=black, seg=SEG_GRIPPER),
        P.box((-jx + 0.008, 0, -0.005), (0.006, 0.028, 0.008), rgba=yellow, seg=SEG_GRIPPER),
        P.box((jx - 0.008, 0, -0.005), (0.006, 0.02, 0.008), rgba=yellow, seg=SEG_GRIPPER),
    )
    return GripperSpec("spot", "Spot Arm-like claw (fixed and moving jaw, ~1 kg)", col, vis, 1.0, 130.0, ap)


GRIPPERS: dict[str, GripperSpec] = {g.name: g for g in (_franka(), _stretch(), _spot())}


def get_gripper(name: str | GripperSpec) -> GripperSpec:
    """Registry lookup; ValueError names the valid grippers."""
    if isinstance(name, GripperSpec):
        return name
    if name not in GRIPPERS:
        raise ValueError(f"unknown gripper {name!r}; valid grippers: {', '.join(GRIPPERS)}")
    return GRIPPERS[name]


@functools.lru_cache(maxsize=32)
def _points(name: str, n: int, seed: int) -> np.ndarray:
    import trimesh

    g = get_gripper(name)
    mesh = trimesh.util.concatenate([P.to_trimesh(p) for p in g.visual])
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, np.float32)


def gripper_points(name: str, n: int = 2048, seed: int = 0) -> np.ndarray:
    """(n, 3) float32 points sampled uniformly (by area) on the gripper's visual surface, grasp frame, metres."""
    if n <= 0:
        raise ValueError(f"n must be positive; got {n}")
    return _points(get_gripper(name).name, int(n), int(seed)).copy()


def grasp_rotation(approach, xp=np):
    """World-from-grasp rotation (3, 3) for an approach direction (3,) (unit or not), numpy or jax.numpy.

    z = approach; the closing axis x is horizontal (perpendicular to world up and z) unless the approach is
    near vertical (|z . up| > 0.95), where x = -world x is used instead.
    """
    z = approach / xp.linalg.norm(approach)
    up = xp.asarray([0.0, 0.0, 1.0], dtype=z.dtype)
    wy = xp.asarray([0.0, 1.0, 0.0], dtype=z.dtype)
    ref = xp.where(xp.abs(xp.dot(z, up)) > 0.95, wy, up)
    x = xp.cross(ref, z)
    x = x / xp.linalg.norm(x)
    y = xp.cross(z, x)
    return xp.stack([x, y, z], axis=-1)
