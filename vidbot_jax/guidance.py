"""Guidance costs of §3.3.3 (eqs. 6-8), verb presets, contact normals and hand-model point clouds.

All costs take a batch of trajectories ``traj`` (..., H, 3) in the observation camera frame (OpenCV axes,
metres), waypoint 0 being the contact/start point, and return one cost per trajectory (...,). Nothing is
averaged over the batch, so the gradient of each sample's cost is independent of how many samples are drawn
(the original averaged over N samples, which shrank per-sample gradients by 1/N).

Differences from the original implementation, on purpose (DESIGN §5):
- costs are per sample, never averaged across the batch;
- ``goal_cost`` uses the true last waypoint ``traj[..., H-1, :]`` (the original dropped it);
- the out-of-volume TSDF value used by ``collision_cost`` is an explicit argument (original: 0).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from vidbot_jax import geometry, tsdf

Array = jax.Array


# ----------------------------------------------------------------------------------------------------------
# Validation
# ----------------------------------------------------------------------------------------------------------


def check_trajectories(traj, name: str = "traj") -> None:
    """Trajectories must be (..., H, 3) with H >= 2 and (when concrete) finite."""
    shape = np.shape(traj)
    if len(shape) < 2 or shape[-1] != 3 or shape[-2] < 2:
        raise ValueError(f"{name} must have shape (..., H, 3) with H >= 2 waypoints; got {tuple(shape)}")
    geometry.check_finite(traj, name)


def _check_point_set(points, name: str) -> None:
    shape = np.shape(points)
    if len(shape) != 2 or shape[-1] != 3:
        raise ValueError(f"{name} must have shape (N, 3); got {tuple(shape)}")
    if shape[0] == 0:
        raise ValueError(f"{name} is empty: at least one point is required")


def _check_mask(mask, n: int, name: str) -> None:
    if mask is None:
        return
    if np.shape(mask) != (n,):
        raise ValueError(f"{name} must have shape ({n},); got {tuple(np.shape(mask))}")
    if geometry._is_concrete(mask) and not bool(np.any(np.asarray(mask))):
        raise ValueError(f"{name} marks every point invalid: the point set is empty")


# ----------------------------------------------------------------------------------------------------------
# Costs
# ----------------------------------------------------------------------------------------------------------


def _min_sq_dist(x: Array, points: Array, valid: Array | None) -> Array:
    """min_n ||points_n - x||^2 for x (..., 3), points (N, 3) -> (...,)."""
    d2 = jnp.sum((x[..., None, :] - points) ** 2, axis=-1)
    if valid is not None:
        d2 = jnp.where(valid, d2, jnp.inf)
    return jnp.min(d2, axis=-1)


def goal_cost(traj: Array, goals: Array, goal_valid: Array | None = None) -> Array:
    """J_goal (eq. 6): min over goal candidates of ||g_n - tau_H||^2 (m^2), tau_H the last waypoint.

    Args:
      traj: (..., H, 3).
      goals: (G, 3) goal candidates, G >= 1.
      goal_valid: optional (G,) bool mask for padded goal sets (fixed shapes under jit).
    """
    check_trajectories(traj)
    _check_point_set(goals, "goals")
    _check_mask(goal_valid, goals.shape[0], "goal_valid")
    return _min_sq_dist(traj[..., -1, :], goals, goal_valid)


def contact_cost(traj: Array, contacts: Array, contact_valid: Array | None = None) -> Array:
    """J_contact: min over contact candidates of ||c_n - tau_1||^2 (m^2), tau_1 the first waypoint.

    The analogue of J_goal at the start; zero weight in the paper's presets because the sampler pins the
    start to the best contact (inpainting). Useful when sampling without inpainting.
    """
    check_trajectories(traj)
    _check_point_set(contacts, "contacts")
    _check_mask(contact_valid, contacts.shape[0], "contact_valid")
    return _min_sq_dist(traj[..., 0, :], contacts, contact_valid)


def path_cost(traj: Array, path: Array, path_valid: Array | None = None) -> Array:
    """J_path: sum over the H waypoints of ||tau_h - p_h||^2 (m^2) to a reference path ``p``: test-time
    guidance toward a remembered interaction (§4.5), each waypoint pulled toward its counterpart as J_goal
    pulls the end point toward a goal. Not one of the paper's costs; zero unless a scene carries a path.

    Args:
      traj: (..., H, 3).
      path: (H, 3) the reference path, waypoint-aligned with ``traj`` (camera frame, metres).
      path_valid: optional () bool: False gives cost 0 (a batch row without a reference path).
    """
    check_trajectories(traj)
    if np.shape(path) != np.shape(traj)[-2:]:
        raise ValueError(f"path must have shape {tuple(np.shape(traj)[-2:])} (H, 3) like the trajectories; got "
                         f"{tuple(np.shape(path))}")
    cost = jnp.sum((traj - path) ** 2, axis=(-2, -1))
    return cost if path_valid is None else jnp.where(path_valid, cost, 0.0)


def _displacements(traj: Array, stop_start_gradient: bool) -> Array:
    """tau_h - tau_1 for h = 2..H: (..., H-1, 3)."""
    start = traj[..., :1, :]
    if stop_start_gradient:
        start = jax.lax.stop_gradient(start)
    return traj[..., 1:, :] - start


def collision_penalty(vals: Array, truncation: Array, margin: float, margin_m: float = 0.0) -> Array:
    """relu(margin - v) of normalised TSDF values v (eq. 7, the original's scale: the margin is a fraction of
    the volume's truncation, 30 voxels: 72 cm on the benchmark views' 32^3 frustum cube).

    ``margin_m > 0`` sets the margin in metres instead: the values are rescaled as if the volume were truncated
    at ``margin_m / margin`` metres, so a point pays only within ``margin_m`` of a surface (or behind it), with
    the same cost at the surface (``margin``) and ``margin / margin_m`` per metre inside. Exact where the volume's
    values are unclipped (|sdf| < truncation); beyond it a point is free (v = 1) as before."""
    if margin_m > 0:
        vals = vals * (truncation * (margin / margin_m))
    return jax.nn.relu(margin - vals)


def collision_cost(
    traj: Array,
    hand_points: Array,
    volume: tsdf.TSDFVolume,
    *,
    margin: float = 0.2,
    outside_value: float = 0.0,
    stop_start_gradient: bool = True,
    margin_m: float = 0.0,
) -> Array:
    """J_collide (eq. 7): mean over waypoints h >= 2 and hand points of relu(margin - TSDF(p_i + tau_h - tau_1)).

    Args:
      traj: (..., H, 3).
      hand_points: (P, 3) surface points of the hand model (gripper, plus the held object for pick tasks)
        placed at the grasp pose, i.e. at waypoint 1, in the camera frame.
      volume: guidance TSDF in the camera frame (normally ``unknown_free=False``).
      margin: normalised TSDF value below which a point is penalised (original 0.2).
      outside_value: TSDF value assumed outside the volume (original 0: penalised).
      stop_start_gradient: treat tau_1 as a constant (the start is not optimised, §3.3.3).
      margin_m: metres; > 0 puts the margin this far from surfaces (``collision_penalty``); 0: the original's.
    """
    check_trajectories(traj)
    _check_point_set(hand_points, "hand_points")
    disp = _displacements(traj, stop_start_gradient)
    pts = hand_points + disp[..., :, None, :]  # (..., H-1, P, 3)
    vals = tsdf.query(volume, pts, outside_value=outside_value)
    return jnp.mean(collision_penalty(vals, volume.truncation, margin, margin_m), axis=(-2, -1))


@struct.dataclass
class CollisionField:
    """c(d) = mean_i relu(margin - TSDF(p_i + d)) tabulated for displacements d on a cube grid (metres).

    J_collide = mean_{h >= 2} c(tau_h - tau_1), since every hand point moves by the same displacement. The table
    is computed once per observation; trilinear interpolation between its nodes replaces the 2048-point sum at
    every waypoint. ``values[i, j, k]`` is c at ``origin + (i, j, k) * spacing`` (nodes, not cell centres).
    """

    values: Array  # (R, R, R)
    origin: Array  # (3,)
    spacing: Array  # ()


def collision_field(hand_points: Array, volume: tsdf.TSDFVolume, half_extent: Array, resolution: int = 32, *,
                    margin: float = 0.2, outside_value: float = 0.0, margin_m: float = 0.0) -> CollisionField:
    """Tabulates c(d) for d in [-half_extent, half_extent]^3 (pure jnp; one lax.map over the first axis)."""
    half_extent = jnp.asarray(half_extent, jnp.float32)
    spacing = 2.0 * half_extent / (resolution - 1)
    ticks = -half_extent + spacing * jnp.arange(resolution, dtype=jnp.float32)
    gy, gz = jnp.meshgrid(ticks, ticks, indexing="ij")

    def plane(x):
        d = jnp.stack([jnp.full_like(gy, x), gy, gz], -1).reshape(-1, 3)  # (R*R, 3)
        vals = tsdf.query(volume, hand_points[None] + d[:, None], outside_value=outside_value)
        return jnp.mean(collision_penalty(vals, volume.truncation, margin, margin_m), axis=-1).reshape(
            resolution, resolution)

    values = jax.lax.map(plane, ticks)
    return CollisionField(values=values, origin=jnp.full((3,), -half_extent), spacing=spacing)


def collision_cost_field(traj: Array, field: CollisionField, *, stop_start_gradient: bool = True) -> Array:
    """J_collide from a :class:`CollisionField` (displacements beyond the table are clamped to its faces)."""
    check_trajectories(traj)
    disp = _displacements(traj, stop_start_gradient)
    r = field.values.shape[0]
    lo, hi = field.origin, field.origin + (r - 1) * field.spacing
    disp = jnp.clip(disp, lo, hi)
    # Nodes at origin + i * spacing are the cell centres of a grid starting half a cell lower.
    vals = tsdf.trilinear(field.values, field.origin - 0.5 * field.spacing, field.spacing, disp)
    return jnp.mean(vals, axis=-1)


def safe_unit(v: Array, eps: float = 1e-9) -> Array:
    """v / |v| with a finite value (0) and finite gradient at v = 0."""
    sq = jnp.sum(v * v, axis=-1, keepdims=True)
    nonzero = sq > eps * eps
    inv = jax.lax.rsqrt(jnp.where(nonzero, sq, 1.0))
    return jnp.where(nonzero, v * inv, 0.0)


NORMAL_SIGNS = ("waypoint", "trajectory")


def softened_unit(v: Array, scale: float) -> Array:
    """v / sqrt(|v|^2 + scale^2): the unit vector where |v| >> scale, shrinking to 0 below it, with a gradient
    bounded by 1 / scale (``safe_unit``'s grows as 1 / |v|)."""
    return v * jax.lax.rsqrt(jnp.sum(v * v, axis=-1, keepdims=True) + scale * scale)


def normal_cost(traj: Array, normal: Array, *, stop_start_gradient: bool = True, sign: str = "waypoint",
                soften: float = 0.0) -> Array:
    """J_normal (eq. 7): the mean over h >= 2 of ||unit(tau_h - tau_1) - s n||^2, s in {-1, 1}.

    ``sign``: "waypoint" takes the best s for each waypoint (eq. 7 as the paper typesets it, min inside the
    sum), so a waypoint may move along -n while the rest move along +n at no cost; "trajectory" takes one s
    for the whole trajectory (min outside the mean, as DESIGN §5 records the original's code), so a start
    against the trajectory's own direction along n costs up to 4 per waypoint.

    ``soften`` (metres, 0: off, eq. 7): each displacement's direction is ``softened_unit(d, soften)`` instead
    of d / |d|. The direction of a displacement of |d| has a gradient of about 1 / |d|, so without it the
    first waypoints, a few millimetres from the start, take the largest guidance steps (measured in
    experiments/README.md, thirty-ninth session: a jump along n at the start of the path).

    Zero for a trajectory moving along +n or -n (without ``soften``). A zero-length displacement contributes
    ||s n||^2 = 1 with a finite (zero) gradient.

    Args:
      traj: (..., H, 3).
      normal: (3,) unit surface normal at the contact.
    """
    check_trajectories(traj)
    geometry.check_last_dim(normal, 3, "normal")
    check_normal_sign(sign)
    if soften < 0:
        raise ValueError(f"soften must be >= 0 (metres); got {soften}")
    n = safe_unit(normal)
    d = _displacements(traj, stop_start_gradient)
    u = softened_unit(d, soften) if soften > 0 else safe_unit(d)
    plus = jnp.sum((u - n) ** 2, axis=-1)
    minus = jnp.sum((u + n) ** 2, axis=-1)
    if sign == "trajectory":
        return jnp.minimum(jnp.mean(plus, axis=-1), jnp.mean(minus, axis=-1))
    return jnp.mean(jnp.minimum(plus, minus), axis=-1)


def check_normal_sign(sign: str) -> None:
    if sign not in NORMAL_SIGNS:
        raise ValueError(f"normal_sign must be one of {NORMAL_SIGNS}; got {sign!r}")


# ----------------------------------------------------------------------------------------------------------
# Weighted sum
# ----------------------------------------------------------------------------------------------------------


@struct.dataclass
class GuidanceWeights:
    """lambda_g, lambda_c, lambda_n (eq. 8), the contact term's weight and J_path's (which acts only where a
    scene carries a reference path). Leaves are traced: changing a weight does not recompile a jitted
    sampler."""

    goal: float = 100.0
    collide: float = 200.0
    normal: float = 200.0
    contact: float = 0.0
    path: float = 100.0


@dataclasses.dataclass(frozen=True)
class CostOptions:
    """Static options of the costs (hashable; pass as a static argument)."""

    collision_margin: float = 0.2
    # metres: J_collide's margin from surfaces instead of the fraction of the TSDF truncation above (0 = the
    # original's scale, 72 cm on a 32^3 frustum cube; see collision_penalty)
    collision_margin_m: float = 0.0
    outside_value: float = 0.0
    stop_start_gradient: bool = True
    # "exact": query every hand point at every waypoint (eq. 7 as written). "field": look J_collide's per-waypoint
    # term up in a table of displacements precomputed once per observation (GuidanceScene.collision_field), 40 x
    # 79 lookups per step instead of 40 x 79 x 2048 (an interpolation of the same function; see CollisionField).
    collision: str = "exact"
    # J_normal's sign choice (normal_cost): "waypoint" per waypoint (the paper's eq. 7 as typeset; the shipped
    # release's measured setting), "trajectory" one per trajectory (the original's code, DESIGN §5)
    normal_sign: str = "waypoint"
    # metres: J_normal's softened directions (normal_cost's ``soften``; 0 = eq. 7 as written)
    normal_soften: float = 0.0

    def __post_init__(self):
        if self.collision not in ("exact", "field"):
            raise ValueError(f"collision must be 'exact' or 'field'; got {self.collision!r}")
        check_normal_sign(self.normal_sign)
        if not (np.isfinite(self.collision_margin_m) and self.collision_margin_m >= 0):
            raise ValueError(f"collision_margin_m must be a finite number >= 0 (metres); got {self.collision_margin_m}")
        if self.normal_soften < 0:
            raise ValueError(f"normal_soften must be >= 0 (metres); got {self.normal_soften}")


@struct.dataclass
class GuidanceScene:
    """Everything the costs need about one observation (camera frame, metres).

    Attributes:
      goals: (G, 3) goal candidates; goal_valid (G,) marks real ones (padding for fixed shapes).
      contacts: (C, 3) contact candidates; contact_valid (C,).
      normal: (3,) surface normal at the contact.
      hand_points: (P, 3) hand-model points at the grasp pose.
      volume: guidance TSDF.
      collision_field: optional precomputed J_collide table (used with ``CostOptions(collision="field")``).
      path: optional (H, 3) reference path for J_path; path_valid () bool switches it per observation.
    """

    goals: Array
    goal_valid: Array
    contacts: Array
    contact_valid: Array
    normal: Array
    hand_points: Array
    volume: tsdf.TSDFVolume
    collision_field: CollisionField | None = None
    path: Array | None = None
    path_valid: Array | None = None


def make_scene(
    goals: Array,
    contacts: Array,
    normal: Array,
    hand_points: Array,
    volume: tsdf.TSDFVolume,
    goal_valid: Array | None = None,
    contact_valid: Array | None = None,
) -> GuidanceScene:
    """Validates inputs and builds a :class:`GuidanceScene` (masks default to all valid)."""
    _check_point_set(goals, "goals")
    _check_point_set(contacts, "contacts")
    _check_point_set(hand_points, "hand_points")
    geometry.check_last_dim(normal, 3, "normal")
    _check_mask(goal_valid, np.shape(goals)[0], "goal_valid")
    _check_mask(contact_valid, np.shape(contacts)[0], "contact_valid")
    for arr, name in ((goals, "goals"), (contacts, "contacts"), (normal, "normal"), (hand_points, "hand_points")):
        geometry.check_finite(arr, name)
    gv = jnp.ones(np.shape(goals)[0], bool) if goal_valid is None else jnp.asarray(goal_valid, bool)
    cv = jnp.ones(np.shape(contacts)[0], bool) if contact_valid is None else jnp.asarray(contact_valid, bool)
    return GuidanceScene(
        goals=jnp.asarray(goals, jnp.float32), goal_valid=gv,
        contacts=jnp.asarray(contacts, jnp.float32), contact_valid=cv,
        normal=jnp.asarray(normal, jnp.float32), hand_points=jnp.asarray(hand_points, jnp.float32),
        volume=volume,
    )


def total_cost(
    traj: Array,
    scene: GuidanceScene,
    weights: GuidanceWeights = GuidanceWeights(),
    options: CostOptions = CostOptions(),
) -> tuple[Array, dict[str, Array]]:
    """J (eq. 8) per trajectory and the unweighted per-term costs.

    Returns: (total (...,), {"goal", "collide", "normal", "contact"} each (...,), and "path" where the scene
    carries a reference path). Ranking is ``jnp.argsort(total)`` (lowest first).
    """
    if options.collision == "field":
        if scene.collision_field is None:
            raise ValueError("scene.collision_field is None but CostOptions(collision='field') was asked for")
        collide = collision_cost_field(traj, scene.collision_field, stop_start_gradient=options.stop_start_gradient)
    else:
        collide = collision_cost(
            traj, scene.hand_points, scene.volume, margin=options.collision_margin,
            outside_value=options.outside_value, stop_start_gradient=options.stop_start_gradient,
            margin_m=options.collision_margin_m,
        )
    terms = {
        "goal": goal_cost(traj, scene.goals, scene.goal_valid),
        "collide": collide,
        "normal": normal_cost(traj, scene.normal, stop_start_gradient=options.stop_start_gradient,
                              sign=options.normal_sign, soften=options.normal_soften),
        "contact": contact_cost(traj, scene.contacts, scene.contact_valid),
    }
    total = (
        weights.goal * terms["goal"] + weights.collide * terms["collide"] + weights.normal * terms["normal"]
        + weights.contact * terms["contact"]
    )
    if scene.path is not None:
        terms["path"] = path_cost(traj, scene.path, scene.path_valid)
        total = total + weights.path * terms["path"]
    return total, terms


# ----------------------------------------------------------------------------------------------------------
# Verb presets (DESIGN §5)
# ----------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class GuidancePreset:
    """Guidance settings for a family of verbs."""

    name: str
    goal: float
    collide: float
    normal: float
    contact: float = 0.0
    tsdf_resolution: int = 32
    include_object_points: bool = False

    @property
    def weights(self) -> GuidanceWeights:
        return GuidanceWeights(goal=self.goal, collide=self.collide, normal=self.normal, contact=self.contact)


ARTICULATE = GuidancePreset("articulate", goal=100.0, collide=200.0, normal=200.0, tsdf_resolution=32)
PICK = GuidancePreset("pick", goal=100.0, collide=200.0, normal=10.0, tsdf_resolution=128,
                      include_object_points=True)

ARTICULATE_VERBS = ("open", "close", "pull", "push", "press", "slide", "turn")
PICK_VERBS = ("pick", "take", "get", "put", "place", "drop", "lift")


def verb_of(instruction: str) -> str:
    """The first known verb in an instruction ("open the microwave" -> "open"); "other" if none."""
    if not isinstance(instruction, str) or not instruction.strip():
        raise ValueError(f"instruction must be a non-empty string; got {instruction!r}")
    for word in instruction.lower().replace(",", " ").split():
        if word in ARTICULATE_VERBS or word in PICK_VERBS:
            return word
    return "other"


def preset_for_verb(verb: str) -> GuidancePreset:
    """open/close/pull/push/press -> ARTICULATE; pick/take/get/put/place/drop/other -> PICK (original)."""
    return ARTICULATE if verb.lower() in ARTICULATE_VERBS else PICK


def preset_for_instruction(instruction: str) -> GuidancePreset:
    return preset_for_verb(verb_of(instruction))


# ----------------------------------------------------------------------------------------------------------
# Contact normal from depth (PCA + 2-means, no Open3D)
# ----------------------------------------------------------------------------------------------------------


def _patch_normals(points: Array, valid: Array, uv: Array, window: int, centres: Array | None = None,
                   radius: float = 0.0) -> tuple[Array, Array]:
    """PCA normals of the (window x window) neighbourhoods of pixels uv (C, 2) in the point map (H, W, 3).

    ``radius > 0`` (metres) with ``centres`` (C, 3): only the window's points within ``radius`` of the centre
    count (a radius neighbourhood, as a point-cloud normal estimate would take, bounded by the window)."""
    h, w = valid.shape
    r = window // 2
    offs = jnp.arange(-r, r + 1)
    du, dv = jnp.meshgrid(offs, offs, indexing="xy")
    ui = jnp.round(uv[:, 0]).astype(jnp.int32)[:, None, None] + du
    vi = jnp.round(uv[:, 1]).astype(jnp.int32)[:, None, None] + dv
    ok = (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    ui, vi = jnp.clip(ui, 0, w - 1), jnp.clip(vi, 0, h - 1)
    P = points[vi, ui].reshape(uv.shape[0], -1, 3)
    m = (ok & valid[vi, ui]).reshape(uv.shape[0], -1)
    if radius > 0:
        if centres is None:
            raise ValueError("radius > 0 needs the neighbourhoods' centres")
        m = m & (jnp.sum((P - centres[:, None, :]) ** 2, -1) <= radius**2)
    m = m.astype(points.dtype)
    cnt = jnp.sum(m, -1, keepdims=True)
    mu = jnp.sum(P * m[..., None], 1) / jnp.maximum(cnt, 1.0)
    X = (P - mu[:, None]) * m[..., None]
    cov = jnp.einsum("cni,cnj->cij", X, X) / jnp.maximum(cnt[..., None], 1.0)
    _, vecs = jnp.linalg.eigh(cov)
    n = vecs[..., 0]  # eigenvector of the smallest eigenvalue
    # Face the camera (at the origin): n . mu < 0.
    n = jnp.where(jnp.sum(n * mu, -1, keepdims=True) > 0, -n, n)
    good = cnt[:, 0] >= 3
    return n, good


def _two_means(x: Array, valid: Array, iters: int = 10) -> tuple[Array, Array]:
    """2-means on unit vectors (C, 3). Returns (centres (2, 3), counts (2,))."""
    wv = valid.astype(x.dtype)
    mean = jnp.sum(x * wv[:, None], 0) / jnp.maximum(jnp.sum(wv), 1.0)
    far = jnp.argmax(jnp.where(valid, jnp.sum((x - mean) ** 2, -1), -1.0))
    c1 = x[far]
    c0 = x[jnp.argmax(jnp.where(valid, jnp.sum((x - c1) ** 2, -1), -1.0))]
    centres = jnp.stack([c0, c1])

    def step(centres, _):
        d = jnp.sum((x[:, None] - centres[None]) ** 2, -1)
        a = jax.nn.one_hot(jnp.argmin(d, -1), 2, dtype=x.dtype) * wv[:, None]
        cnt = jnp.sum(a, 0)
        new = jnp.einsum("ck,ci->ki", a, x) / jnp.maximum(cnt[:, None], 1.0)
        return jnp.where(cnt[:, None] > 0, new, centres), cnt

    centres, cnts = jax.lax.scan(step, centres, None, length=iters)
    return centres, cnts[-1]


def check_normal_neighbourhood(window: int, radius: float, prefix: str = "") -> None:
    """ValueError unless ``window`` is an odd integer >= 3 (pixels) and ``radius`` a finite number >= 0 (metres);
    ``prefix`` goes before the names in the message (e.g. ``"normal_"`` for the config's fields)."""
    if window < 3 or window % 2 == 0:
        raise ValueError(f"{prefix}window must be an odd integer >= 3 (pixels); got {window}")
    if not (np.isfinite(radius) and radius >= 0):
        raise ValueError(f"{prefix}radius must be a finite number >= 0 (metres); got {radius}")


def estimate_contact_normal(
    depth: Array, K: Array, contacts: Array, contact_valid: Array | None = None, window: int = 7,
    radius: float = 0.0,
) -> Array:
    """Surface normal at the contact region (camera frame, unit, facing the camera).

    PCA normals of the depth points around each contact sample's pixel, 2-means clustered; the centre of the
    larger cluster is returned (the original's strategy, without Open3D).

    Raises ``ValueError`` (outside jit) if no contact sample has valid depth around it.

    Args:
      depth: (H, W) metres, 0 = missing.
      K: (3, 3).
      contacts: (C, 3) contact samples in the camera frame.
      contact_valid: optional (C,) mask.
      window: odd neighbourhood size in pixels.
      radius: metres; > 0 keeps only the window's points within this distance of each contact sample
        (0: the whole window).
    """
    geometry.check_depth(depth)
    geometry.check_intrinsics(K)
    _check_point_set(contacts, "contacts")
    _check_mask(contact_valid, np.shape(contacts)[0], "contact_valid")
    check_normal_neighbourhood(window, radius)
    normal, ok = _estimate_contact_normal(
        jnp.asarray(depth, jnp.float32), jnp.asarray(K, jnp.float32), jnp.asarray(contacts, jnp.float32),
        None if contact_valid is None else jnp.asarray(contact_valid, bool), window, float(radius),
    )
    if geometry._is_concrete(ok) and not bool(ok):
        raise ValueError("contacts: no valid depth around any contact sample's pixel (all depth 0 or off-image)")
    return normal


@partial(jax.jit, static_argnames=("window", "radius"))
def _estimate_contact_normal(depth, K, contacts, contact_valid, window, radius=0.0):
    points = geometry.backproject_depth(depth, K)
    uv, front = geometry.project(contacts, K)
    n, good = _patch_normals(points, depth > 0, uv, window, contacts, radius)
    valid = good & front
    if contact_valid is not None:
        valid = valid & contact_valid
    centres, counts = _two_means(n, valid)
    best = centres[jnp.argmax(counts)]
    return safe_unit(best), jnp.any(valid)


def orient_normal_along_motion(normal: Array, contact: Array, goal: Array) -> Array:
    """Flips ``normal`` so that it points along the contact -> goal motion (the sign the original took from
    the goal depth change). J_normal is sign-invariant; this matters for the approach direction."""
    s = jnp.sign(jnp.sum((goal - contact) * normal))
    return normal * jnp.where(s == 0, 1.0, s)


# ----------------------------------------------------------------------------------------------------------
# Hand-model point clouds
# ----------------------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Primitive:
    """A primitive of a hand model, in the grasp frame (metres).

    kind: "box" (size = half extents (3,)), "capsule" (size = (radius, half_length), axis = local z),
    "sphere" (size = (radius,)). pos (3,), quat_wxyz (4,).
    """

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quat_wxyz: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)


def _primitive_mesh(p: Primitive):
    import trimesh

    if p.kind == "box":
        m = trimesh.creation.box(extents=2.0 * np.asarray(p.size, float))
    elif p.kind == "capsule":
        m = trimesh.creation.capsule(height=2.0 * p.size[1], radius=p.size[0], count=[16, 16])
    elif p.kind == "sphere":
        m = trimesh.creation.icosphere(subdivisions=2, radius=p.size[0])
    else:
        raise ValueError(f"primitive kind must be 'box', 'capsule' or 'sphere'; got {p.kind!r}")
    T = np.eye(4)
    T[:3, :3] = np.asarray(geometry.quat_wxyz_to_matrix(jnp.asarray(p.quat_wxyz, jnp.float32)))
    T[:3, 3] = p.pos
    m.apply_transform(T)
    return m


def sample_surface_points(shape, n: int = 2048, seed: int = 0) -> np.ndarray:
    """Samples ``n`` points uniformly by area on a hand model's surface.

    Args:
      shape: a ``trimesh.Trimesh`` or a sequence of :class:`Primitive` (the gripper's collision shapes, grasp
        frame).
      n: number of points (2048 in the original).
      seed: sampling seed (recorded by callers).

    Returns: (n, 3) float32 points in the shape's frame.
    """
    import trimesh

    if n <= 0:
        raise ValueError(f"n must be positive; got {n}")
    if isinstance(shape, trimesh.Trimesh):
        mesh = shape
    elif isinstance(shape, Sequence) and len(shape) > 0 and all(isinstance(p, Primitive) for p in shape):
        mesh = trimesh.util.concatenate([_primitive_mesh(p) for p in shape])
    else:
        raise ValueError("shape must be a trimesh.Trimesh or a non-empty sequence of guidance.Primitive")
    if mesh.area <= 0:
        raise ValueError("shape has zero surface area")
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, np.float32)


def grasp_frame(contact: Array, approach: Array, up_hint: Array | None = None) -> Array:
    """cam_from_grasp (4, 4): origin at the contact, +z along ``approach`` (gripper -> object), +x as close
    as possible to ``up_hint`` x z (default: the camera's -y, "up" in OpenCV), +y = z x x."""
    z = safe_unit(approach)
    hint = jnp.array([0.0, -1.0, 0.0], jnp.float32) if up_hint is None else up_hint
    # If hint is parallel to z, fall back to the camera x axis.
    alt = jnp.array([1.0, 0.0, 0.0], jnp.float32)
    hint = jnp.where(jnp.abs(jnp.sum(safe_unit(hint) * z)) > 0.99, alt, hint)
    x = safe_unit(jnp.cross(hint, z))
    y = jnp.cross(z, x)
    return geometry.make_transform(jnp.stack([x, y, z], axis=-1), contact)


def place_points(points: Array, cam_from_frame: Array) -> Array:
    """Moves (P, 3) points from a frame (e.g. the grasp frame) into the camera frame."""
    return geometry.transform_points(cam_from_frame, points)
