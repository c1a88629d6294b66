"""The affordance executor: camera-frame affordances -> gripper rollouts -> success / collision / slip.

Protocol (DESIGN §7): the gripper starts 0.2 m back from the contact point along the approach direction (the
inward surface normal) with its grasp frame's z axis along that direction (``envs.grippers.grasp_rotation``);
it approaches the contact, settles, and the grasp is attempted: it attaches only if the grasp point lies within
``attach_tol`` outside / ``attach_depth`` inside the target part's surface (signed distance to the part's grasp
primitives; with ``ExecConfig.attach_from = "jaw_tips"`` the outside tolerance is measured from the jaws' tips,
which reach ``GripperSpec.jaw_reach`` beyond the grasp point), as a ``connect`` equality (a point attachment
the part can turn in) for articulated parts or a ``weld`` for free objects. The gripper then follows the H
waypoints ``c + (tau_h - tau_1)`` at constant orientation, interpolated over ``steps_per_waypoint`` control steps
each, and holds the last one. The attachment is released for good (slip) when its constraint force exceeds the
gripper's break-away force (unless ``ExecConfig.break_away`` is False: the paper's environments' attachment).

The gripper is a Cartesian impedance controller: position actuators on three world-aligned slide joints (stiffness
``envs.scene.GRIP_KP``, damping ``GRIP_DAMPING``), orientation rigid. A trajectory that drags a part off its
arc or line therefore builds up force in the grasp until it slips, like a real position-controlled arm.

Scores per rollout: success (the task predicate on the final DoF, and no collision), collision (a penetrating
contact, deeper than ``collision_depth``, between the gripper, or the held object while held, and any geom other
than the target; the object's initial resting contacts are exempt), slip, attached, final / min / max DoF and
the peak grasp force.

Two backends run the same model: ``execute_mjx`` (jit + vmap over rollouts + lax.scan over control steps; the
per-task models of one template are stacked and gathered per rollout, so any mix of tasks, views and grippers is
one compiled program) and ``execute_cpu`` (plain ``mujoco.mj_step``). They agree on the oracle rollouts
(tests/test_envs_executor.py).

Known pitfall (DESIGN §10): on a 2-core CPU, ``jit(vmap(scan(mjx.step)))`` was seen to hang at batch >= 256;
keep CPU batches <= 64 (tests use <= 16). Compiling one template takes ~20-40 s on such a CPU.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import os
import sys
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from flax import struct
from jax.sharding import Mesh

from envs import prims as P
from envs.grippers import grasp_rotation
from envs.instance import TaskArrays, TaskInstance
from vidbot_jax.train import sharding

# mujoco.mjx announces on stdout that its optional Warp backend is missing; stdout is where our scripts print
# JSON, so the notice goes to stderr.
with contextlib.redirect_stdout(sys.stderr):
    from mujoco import mjx

H_DEFAULT = 80
ATTACH_FROM = ("grasp_point", "jaw_tips")


@dataclasses.dataclass(frozen=True)
class ExecConfig:
    """Executor timing and tolerances (static under jit). Times in control steps of ``scene.TIMESTEP``."""

    approach_dist: float = 0.2  # m
    approach_steps: int = 25
    settle_steps: int = 15
    steps_per_waypoint: int = 2
    hold_steps: int = 30
    attach_tol: float = 0.006  # m outside the surface
    attach_depth: float = 0.03  # m inside the surface
    collision_depth: float = 0.001  # m of penetration that counts as a collision
    # what attach_tol is measured from: "jaw_tips" (default since 2026-12-24), the grasp point less the gripper's
    # jaw reach (envs.grippers.GripperSpec.jaw_reach), or "grasp_point" (every run recorded before then): the
    # jaws' rounded tips touch a flat part 9-13 mm before the grasp point could, so from the grasp point a flat
    # panel attaches only when pressed into it
    attach_from: str = "jaw_tips"
    # True: the attachment is released for good (slip) when its force passes the gripper's break_force, as a real
    # gripper's hold gives; False: it never is, as in the environments the paper built on (DESIGN §7: they attach
    # the gripper to the part), so a path that leaves the part's arc or line drags the part by its projection
    # (max_force still records how hard); the protocol's default is True
    break_away: bool = True

    def __post_init__(self):
        if self.attach_from not in ATTACH_FROM:
            raise ValueError(f"attach_from must be one of {ATTACH_FROM}; got {self.attach_from!r}")

    def attach_distance(self, sdf, jaw_reach):
        """The distance that ``attach_tol`` bounds, from the grasp point's signed distance to the part (m)."""
        return sdf - jaw_reach if self.attach_from == "jaw_tips" else sdf

    def n_steps(self, H: int) -> int:
        return self.approach_steps + self.settle_steps + (H - 1) * self.steps_per_waypoint + self.hold_steps

    @property
    def attach_step(self) -> int:
        return self.approach_steps + self.settle_steps


@struct.dataclass
class Affordance:
    """A batch of affordances in the observation camera frame (OpenCV axes, metres).

    Attributes:
      contact: (..., 3) contact point c.
      approach: (..., 3) approach direction (unit; the inward surface normal at c, the way the gripper moves).
      trajectory: (..., H, 3) waypoints tau; the gripper's grasp point follows c + (tau_h - tau_1).
    """

    contact: Any
    approach: Any
    trajectory: Any

    @property
    def batch_shape(self) -> tuple:
        return tuple(np.shape(self.contact)[:-1])

    def __getitem__(self, idx) -> Affordance:
        return Affordance(self.contact[idx], self.approach[idx], self.trajectory[idx])


@struct.dataclass
class RolloutResult:
    """Scores of a batch of rollouts (leading batch dims); ``qpos`` (..., T, nq) only when recorded."""

    success: Any
    collision: Any
    slip: Any
    attached: Any
    dof_final: Any
    dof_min: Any
    dof_max: Any
    max_force: Any
    attach_sdf: Any
    qpos: Any = None

    def to_numpy(self) -> RolloutResult:
        return jax.tree_util.tree_map(np.asarray, self)


# ------------------------------------------------------------------------------------------------------------
# validation (host side, concrete arrays)
# ------------------------------------------------------------------------------------------------------------


def validate_affordance(aff: Affordance, K=None, image_size: tuple[int, int] | None = None) -> Affordance:
    """Checks shapes and values of a (batch of) affordance(s); returns it with a leading batch dim.

    Raises ValueError naming the argument: wrong shapes, NaN/inf values, a zero approach vector, or (when ``K``
    and ``image_size`` = (H, W) are given) a contact point behind the camera or outside the image frustum.
    """
    c = np.asarray(aff.contact, np.float64)
    a = np.asarray(aff.approach, np.float64)
    tau = np.asarray(aff.trajectory, np.float64)
    if c.ndim == 1:
        c, a, tau = c[None], a[None], tau[None]
    if c.ndim != 2 or c.shape[-1] != 3:
        raise ValueError(f"contact must have shape (3,) or (N, 3); got {np.shape(aff.contact)}")
    n = c.shape[0]
    if a.shape != (n, 3):
        raise ValueError(f"approach must have shape {(n, 3)} like contact; got {np.shape(aff.approach)}")
    if tau.ndim != 3 or tau.shape[0] != n or tau.shape[2] != 3 or tau.shape[1] < 2:
        raise ValueError(f"trajectory must have shape (N={n}, H>=2, 3); got {np.shape(aff.trajectory)}")
    for name, x in (("contact", c), ("approach", a), ("trajectory", tau)):
        if not np.all(np.isfinite(x)):
            raise ValueError(f"{name} contains NaN or inf values")
    if np.any(np.linalg.norm(a, axis=-1) < 1e-6):
        raise ValueError("approach must be a non-zero direction")
    if K is not None and image_size is not None:
        hgt, wid = image_size
        K = np.asarray(K, np.float64)
        z = c[:, 2]
        uv = (K @ c.T).T
        with np.errstate(divide="ignore", invalid="ignore"):
            u, v = uv[:, 0] / z, uv[:, 1] / z
        bad = (z <= 1e-6) | (u < -0.5) | (u > wid - 0.5) | (v < -0.5) | (v > hgt - 0.5)
        if bad.any():
            i = int(np.nonzero(bad)[0][0])
            raise ValueError(f"contact point {c[i].round(4).tolist()} (camera frame) is outside the image frustum "
                             f"({wid}x{hgt}); {int(bad.sum())} of {n} contacts are")
    return Affordance(c.astype(np.float32), a.astype(np.float32), tau.astype(np.float32))


# ------------------------------------------------------------------------------------------------------------
# world-frame plan (shared by both backends)
# ------------------------------------------------------------------------------------------------------------


def _smooth(s, xp):
    return s * s * (3 - 2 * s)


def plan_targets(contact_w, approach_w, traj_w, cfg: ExecConfig, xp=jnp):
    """Controller targets (T, 3) world for one rollout: approach, settle, waypoints, hold (numpy or jax)."""
    a = approach_w / xp.linalg.norm(approach_w)
    p0 = contact_w - cfg.approach_dist * a
    s = _smooth(xp.arange(1, cfg.approach_steps + 1, dtype=contact_w.dtype) / cfg.approach_steps, xp)
    app = p0[None] + (contact_w - p0)[None] * s[:, None]
    settle = xp.broadcast_to(contact_w, (cfg.settle_steps, 3))
    wp = contact_w[None] + (traj_w - traj_w[0:1])
    H = traj_w.shape[0]
    k = cfg.steps_per_waypoint
    frac = (xp.arange(k, dtype=contact_w.dtype) + 1) / k  # (k,)
    seg = wp[:-1, None, :] + (wp[1:] - wp[:-1])[:, None, :] * frac[None, :, None]  # (H-1, k, 3)
    follow = seg.reshape((H - 1) * k, 3)
    hold = xp.broadcast_to(wp[-1], (cfg.hold_steps, 3))
    return xp.concatenate([app, settle, follow, hold], axis=0), p0


def to_world(aff_c, aff_a, aff_tau, cam_from_world, xp=jnp):
    """Camera-frame (c, a, tau) -> world frame, given a (4, 4) cam_from_world."""
    R, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    c = R.T @ (aff_c - t)
    a = R.T @ aff_a
    tau = (aff_tau - t) @ R  # row-wise R^T (x - t)
    return c, a, tau


# ------------------------------------------------------------------------------------------------------------
# MJX backend
# ------------------------------------------------------------------------------------------------------------


def _canonical(mx: mjx.Model) -> mjx.Model:
    """Zeroes static fields that differ between scenes but are unused here (hfield bounds), so that all scenes
    of a template share one compiled program."""
    return mx.tree_replace({"_impl.geom_rbound_hfield": np.zeros_like(mx._impl.geom_rbound_hfield)})


def put_model(m: mujoco.MjModel) -> mjx.Model:
    """``mjx.put_model`` + canonicalisation (see ``_canonical``)."""
    return _canonical(mjx.put_model(m))


@dataclasses.dataclass
class TemplateBatch:
    """The tasks of one template, stacked for the MJX executor.

    Attributes:
      instances: the task instances (index = task index of the batch).
      model: mjx.Model with leaves that differ across tasks stacked on axis 0 (others shared).
      model_axes: matching tree of 0 / None (vmap in_axes).
      arrays: stacked TaskArrays (axis 0 = task).
      template: "articulated" | "free"; grip_body, grip_qadr: static ids.
    """

    instances: list
    model: mjx.Model
    model_axes: Any
    arrays: TaskArrays
    template: str
    grip_body: int
    grip_qadr: int
    weld: bool

    def randomize(self, **fields) -> TemplateBatch:
        """A copy with model fields replaced by per-task values (domain randomisation).

        Each keyword is an ``mjx.Model`` field (``"dof_damping"``, ``"geom_friction"``, ``"body_mass"``, ...) with
        a leading axis of ``len(instances)``. For per-rollout randomisation build the batch from the same instance
        repeated B times and pass ``task_idx = arange(B)``. Fields that were already batched keep the compiled
        program; newly batched ones compile a new one.
        """
        m, axes = self.model, self.model_axes
        n = len(self.instances)
        for k, v in fields.items():
            v = jnp.asarray(v)
            if v.ndim == 0 or v.shape[0] != n:
                raise ValueError(f"{k} needs a leading axis of {n} (one value per task); got shape {v.shape}")
            ref = getattr(m, k)
            want = ref.shape[1:] if getattr(axes, k) == 0 else ref.shape
            if v.shape[1:] != want:
                raise ValueError(f"{k} has per-task shape {v.shape[1:]}; expected {want}")
            m = m.tree_replace({k: v.astype(ref.dtype)})
            axes = axes.tree_replace({k: 0})
        return dataclasses.replace(self, model=m, model_axes=axes)

    def gather(self, task_idx, mesh: Mesh | None = None) -> tuple[mjx.Model, Any, TaskArrays]:
        """Per-rollout model (batched leaves gathered by ``task_idx`` (B,)), in_axes, per-rollout arrays.

        ``mesh``: a 1-D device mesh (``vidbot_jax.train.sharding.data_mesh``): per-rollout leaves are split along
        the rollout axis over its devices (B must divide), shared leaves replicated. None: all on one device."""
        idx = jnp.asarray(task_idx)
        m = jax.tree_util.tree_map(lambda x, ax: x if ax is None else x[idx], self.model, self.model_axes)
        arrays = jax.tree_util.tree_map(lambda x: jnp.asarray(x)[idx], self.arrays)
        if mesh is not None:
            split, rep = sharding.batch_sharding(mesh), sharding.replicated(mesh)
            m = jax.tree_util.tree_map(lambda x, ax: jax.device_put(x, rep if ax is None else split), m,
                                       self.model_axes)
            return m, self.model_axes, jax.device_put(arrays, split)
        # commit every leaf to one device: jit keys its cache on committed-ness, and a mix (e.g. after
        # ``randomize``) would recompile the same program
        dev = jax.devices()[0]
        m, arrays = jax.device_put((m, arrays), dev)
        return m, self.model_axes, arrays


def stack_models(models: list[mjx.Model]) -> tuple[mjx.Model, Any]:
    """Stacks mjx Models of one template: differing jax leaves get a task axis, equal ones stay shared.

    Raises ValueError naming the static fields if the models do not share one structure.
    """
    defs = [jax.tree_util.tree_structure(m) for m in models]
    if any(d != defs[0] for d in defs[1:]):
        bad = []
        for f in dataclasses.fields(models[0]):
            a0 = getattr(models[0], f.name)
            for m in models[1:]:
                a = getattr(m, f.name)
                if isinstance(a0, np.ndarray) and not np.array_equal(a0, a):
                    bad.append(f.name)
                    break
        raise ValueError(f"models do not share a structure (static fields differ: {sorted(set(bad)) or '?'})")
    leaves = [jax.tree_util.tree_leaves(m) for m in models]
    out, axes = [], []
    for xs in zip(*leaves, strict=True):
        x0 = np.asarray(xs[0])
        if all(np.shape(x) == x0.shape and np.array_equal(np.asarray(x), x0) for x in xs[1:]):
            out.append(xs[0])
            axes.append(None)
        else:
            out.append(jnp.stack([jnp.asarray(x) for x in xs]))
            axes.append(0)
    return jax.tree_util.tree_unflatten(defs[0], out), jax.tree_util.tree_unflatten(defs[0], axes)


def make_template_batch(instances: list[TaskInstance]) -> TemplateBatch:
    """Stacks task instances of one template (e.g. all articulated tasks, any seeds/grippers)."""
    if not instances:
        raise ValueError("instances is empty")
    tmpl = {i.template for i in instances}
    if len(tmpl) != 1:
        raise ValueError(f"instances mix templates {sorted(tmpl)}; batch each template separately")
    models = [put_model(i.mj_model) for i in instances]
    model, axes = stack_models(models)
    arrays = jax.tree_util.tree_map(lambda *xs: np.stack(xs), *[i.arrays for i in instances])
    return TemplateBatch(instances=list(instances), model=model, model_axes=axes, arrays=arrays,
                         template=tmpl.pop(), grip_body=instances[0].grip_body, grip_qadr=instances[0].grip_qadr,
                         weld=instances[0].attach == "weld")


def _quat_mul(a, b):
    w1, x1, y1, z1 = a[0], a[1], a[2], a[3]
    w2, x2, y2, z2 = b[0], b[1], b[2], b[3]
    return jnp.stack([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                      w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def _quat_conj(q):
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def _rollout_mjx(m: mjx.Model, ta: TaskArrays, contact, approach, traj, cam_from_world, *, cfg: ExecConfig,
                 grip_body: int, grip_qadr: int, weld: bool, record: bool):
    """One rollout under MJX (to be vmapped). Inputs in the camera frame; see module docstring."""
    from vidbot_jax.geometry import matrix_to_quat_wxyz

    c, a, tau = to_world(contact, approach, traj, cam_from_world)
    targets, p0 = plan_targets(c, a, tau, cfg)
    q_grip = matrix_to_quat_wxyz(grasp_rotation(a, xp=jnp))
    m = m.replace(body_quat=m.body_quat.at[grip_body].set(q_grip))
    d = mjx.make_data(m)
    qpos = ta.qpos_init.at[grip_qadr:grip_qadr + 3].set(p0)
    d = d.replace(qpos=qpos, ctrl=p0)  # no mjx.forward: the first step computes it (halves compile time)
    ge = ta.grasp_eq
    prims = ta.prims
    t_att = cfg.attach_step

    def dof_of(d):
        return d.qpos[ta.dof_qadr] - ta.dof_offset

    def step(carry, k):
        d, eq_data, att, slipped, collided, fmax, dmin, dmax, attached, asdf = carry
        gp = d.xpos[grip_body]
        xp_, xm = d.xpos[ta.part_body], d.xmat[ta.part_body]
        local = xm.T @ (gp - xp_)
        sdf = P.sdf_prims(local, prims, xp=jnp)
        ok = (cfg.attach_distance(sdf, ta.jaw_reach) <= cfg.attach_tol) & (sdf >= -cfg.attach_depth)
        now = (k == t_att) & ok
        z3 = jnp.zeros(3, gp.dtype)
        if weld:  # data: anchor on body2 (object frame), anchor on body1 (gripper), relpose quat, torquescale
            rel = _quat_mul(_quat_conj(d.xquat[grip_body]), d.xquat[ta.part_body])
            row = eq_data[ge].at[:11].set(jnp.concatenate([local, z3, rel, jnp.ones(1, gp.dtype)]))
        else:  # connect data: anchor on body1 (gripper frame), anchor on body2 (part frame)
            row = eq_data[ge].at[:6].set(jnp.concatenate([z3, local]))
        eq_data = jnp.where(now, eq_data.at[ge].set(row), eq_data)
        att = att | now
        attached = attached | now
        asdf = jnp.where(k == t_att, sdf, asdf)
        d = d.replace(ctrl=targets[k], eq_active=d.eq_active.at[ge].set(att))
        d = mjx.step(m.replace(eq_data=eq_data), d)
        f = jnp.linalg.norm(jax.lax.dynamic_slice(d.efc_force, (ta.efc_row0,), (3,)))
        f = jnp.where(att, f, 0.0)
        slip_now = att & (f > ta.break_force) & cfg.break_away
        slipped = slipped | slip_now
        att = att & ~slip_now
        con = d._impl.contact
        g0, g1 = con.geom[:, 0], con.geom[:, 1]
        pen = con.dist < -cfg.collision_depth
        rob = ta.robot_mask[g0] | ta.robot_mask[g1]
        obj = (ta.object_mask[g0] & ~ta.support_mask[g1]) | (ta.object_mask[g1] & ~ta.support_mask[g0])
        hit = jnp.any(pen & (rob | (obj & att)))
        collided = collided | hit
        dof = dof_of(d)
        carry = (d, eq_data, att, slipped, collided, jnp.maximum(fmax, f), jnp.minimum(dmin, dof),
                 jnp.maximum(dmax, dof), attached, asdf)
        return carry, (d.qpos if record else None)

    f0 = jnp.zeros((), d.qpos.dtype)
    dof0 = dof_of(d)
    fal = jnp.zeros((), bool)
    carry = (d, m.eq_data, fal, fal, fal, f0, dof0, dof0, fal, f0 + 1e3)
    carry, qs = jax.lax.scan(step, carry, jnp.arange(targets.shape[0]))
    d, _, att, slipped, collided, fmax, dmin, dmax, attached, asdf = carry
    dof = dof_of(d)
    ok = (dof >= ta.success_lo) & (dof <= ta.success_hi) & ~collided
    return RolloutResult(success=ok, collision=collided, slip=slipped, attached=attached, dof_final=dof,
                         dof_min=dmin, dof_max=dmax, max_force=fmax, attach_sdf=asdf, qpos=qs)


def _make_exec(model_axes):
    """Builds the jitted batch executor for a given model in_axes tree (one per TemplateBatch)."""

    @functools.partial(jax.jit, static_argnames=("cfg", "grip_body", "grip_qadr", "weld", "record"))
    def run(m, ta, contact, approach, traj, cam_from_world, *, cfg, grip_body, grip_qadr, weld, record):
        fn = functools.partial(_rollout_mjx, cfg=cfg, grip_body=grip_body, grip_qadr=grip_qadr, weld=weld,
                               record=record)
        return jax.vmap(fn, in_axes=(model_axes, 0, 0, 0, 0, 0))(m, ta, contact, approach, traj, cam_from_world)

    return run


_EXEC_CACHE: dict = {}


def _exec_for(batch: TemplateBatch):
    key = jax.tree_util.tree_structure(batch.model_axes, is_leaf=lambda x: x is None), tuple(
        jax.tree_util.tree_leaves(batch.model_axes, is_leaf=lambda x: x is None))
    fn = _EXEC_CACHE.get(key)
    if fn is None:
        fn = _make_exec(batch.model_axes)
        _EXEC_CACHE[key] = fn
    return fn


def execute_mjx(batch: TemplateBatch, task_idx, aff: Affordance, cam_from_world, cfg: ExecConfig = ExecConfig(),
                record: bool = False, mesh: Mesh | None = None) -> RolloutResult:
    """Runs B rollouts under MJX (one jitted vmap(scan(mjx.step)) program per template).

    Args:
      batch: the template's stacked tasks.
      task_idx: (B,) int index into ``batch.instances`` per rollout.
      aff: Affordance with leading dim B, camera frame (validate with ``validate_affordance`` first).
      cam_from_world: (B, 4, 4) per-rollout observation extrinsics.
      cfg: ExecConfig; record: also return qpos (B, T, nq).
      mesh: split the rollouts over this 1-D device mesh (``sharding.data_mesh()``: every visible device of this
        host); the batch is padded to a multiple of its size with copies of the last rollout, whose results are
        dropped. Every rollout is independent, so the split program computes what the one-device program does.

    Returns: RolloutResult with leading dim B (jax arrays).
    """
    task_idx = np.asarray(task_idx, np.int32).reshape(-1)
    run = _exec_for(batch)
    statics = dict(cfg=cfg, grip_body=batch.grip_body, grip_qadr=batch.grip_qadr, weld=batch.weld, record=record)
    per_rollout = (aff.contact, aff.approach, aff.trajectory, cam_from_world)
    if mesh is not None and mesh.devices.size > 1:
        b = len(task_idx)
        pad = -b % mesh.devices.size

        def padded(x):
            x = np.asarray(x)
            return np.concatenate([x, np.repeat(x[-1:], pad, axis=0)]) if pad else x

        m, axes, ta = batch.gather(padded(task_idx), mesh)
        split = sharding.batch_sharding(mesh)
        args = (m, ta) + tuple(jax.device_put(padded(np.asarray(x, np.float32)), split) for x in per_rollout)
        return jax.tree_util.tree_map(lambda x: x[:b], run(*args, **statics))
    m, axes, ta = batch.gather(task_idx)
    dev = jax.devices()[0]
    args = (m, ta) + tuple(jax.device_put(jnp.asarray(x, jnp.float32), dev) for x in per_rollout)
    folder = export_dir()
    if folder is None:
        return run(*args, **statics)
    return _call_exported(folder, run, args, statics)


# ------------------------------------------------------------------------------------------------------------
# warm starts: the traced executor is exported (jax.export) next to the persistent compilation cache
# ------------------------------------------------------------------------------------------------------------

_EXPORTED: dict = {}


def export_dir() -> str | None:
    """Where exported executors are kept: ``$VIDBOT_EXEC_CACHE``, else ``<jax_compilation_cache_dir>/vidbot_exec``
    when a persistent compilation cache is configured, else None (plain jit). Needs the ``flatbuffers``
    package (``jax.export`` serialization); without it the executor is traced on every start.

    With it, a warm start loads the serialized StableHLO (no Python tracing of MJX, which takes ~10 s per
    template on a slow CPU) and XLA finds the compiled binary in the persistent cache.
    """
    import importlib.util

    if importlib.util.find_spec("flatbuffers") is None:  # jax.export serialization needs it
        return None
    d = os.environ.get("VIDBOT_EXEC_CACHE")
    if d:
        return d
    cd = jax.config.jax_compilation_cache_dir
    return os.path.join(cd, "vidbot_exec") if cd else None


def _stable_repr(x, out: list) -> None:
    if dataclasses.is_dataclass(x) and not isinstance(x, type):
        out.append(type(x).__name__)
        for f in dataclasses.fields(x):
            out.append(f.name)
            _stable_repr(getattr(x, f.name), out)
    elif isinstance(x, np.ndarray):
        out.append(f"np{x.dtype}{x.shape}")
        out.append(hashlib.sha1(np.ascontiguousarray(x).tobytes()).hexdigest())
    elif isinstance(x, jax.Array):
        out.append(f"jax{x.dtype}{x.shape}")
    elif isinstance(x, tuple | list):
        out.append(f"seq{len(x)}")
        for v in x:
            _stable_repr(v, out)
    elif isinstance(x, dict):
        for k in sorted(x):
            out.append(str(k))
            _stable_repr(x[k], out)
    else:
        out.append(repr(x))


def _export_key(args, statics) -> str:
    parts = [jax.__version__, mujoco.__version__, jax.default_backend(), str(jax.devices()[0].device_kind)]
    _stable_repr(args, parts)
    _stable_repr(statics, parts)
    return hashlib.sha1("\n".join(parts).encode()).hexdigest()


def _call_exported(folder: str, run, args, statics):
    flat, in_tree = jax.tree_util.tree_flatten(args)
    n_out = 9 + (1 if statics["record"] else 0)
    key = _export_key(args, statics)
    fn = _EXPORTED.get(key)
    if fn is None:
        path = os.path.join(folder, key + ".jaxexport")
        exp = None
        if os.path.exists(path):
            try:
                with open(path, "rb") as f:
                    exp = jax.export.deserialize(bytearray(f.read()))
            except Exception:  # noqa: BLE001 - stale or foreign file: re-export
                exp = None
        if exp is None:
            def flat_fn(*leaves):
                r = run(*jax.tree_util.tree_unflatten(in_tree, leaves), **statics)
                return tuple(getattr(r, f.name) for f in dataclasses.fields(r))[:n_out]

            try:
                exp = jax.export.export(jax.jit(flat_fn))(*[jax.ShapeDtypeStruct(x.shape, x.dtype) for x in flat])
                os.makedirs(folder, exist_ok=True)
                tmp = f"{path}.{os.getpid()}.tmp"
                with open(tmp, "wb") as f:
                    f.write(exp.serialize())
                os.replace(tmp, path)
            except Exception:  # noqa: BLE001 - export unsupported here: plain jit
                _EXPORTED[key] = None
                return run(*args, **statics)
        fn = exp.call
        _EXPORTED[key] = fn
    if fn is None:
        return run(*args, **statics)
    outs = fn(*flat)
    return RolloutResult(*outs[:9], qpos=outs[9] if n_out == 10 else None)


# ------------------------------------------------------------------------------------------------------------
# CPU backend (plain MuJoCo)
# ------------------------------------------------------------------------------------------------------------


def execute_cpu(instance: TaskInstance, aff: Affordance, cam_from_world, cfg: ExecConfig = ExecConfig(),
                record: bool = False) -> RolloutResult:
    """Same rollouts as ``execute_mjx`` on plain MuJoCo (``mujoco.mj_step``), one after the other.

    Args:
      instance: the task instance.
      aff: Affordance with leading dim B (camera frame).
      cam_from_world: (4, 4) or (B, 4, 4).

    Returns: RolloutResult of numpy arrays with leading dim B.
    """
    m = instance.mj_model
    ta = instance.arrays
    c_all = np.asarray(aff.contact, np.float64).reshape(-1, 3)
    B = c_all.shape[0]
    a_all = np.asarray(aff.approach, np.float64).reshape(B, 3)
    tau_all = np.asarray(aff.trajectory, np.float64).reshape(B, -1, 3)
    T_all = np.asarray(cam_from_world, np.float64)
    if T_all.ndim == 2:
        T_all = np.broadcast_to(T_all, (B, 4, 4))
    gb, gq = instance.grip_body, instance.grip_qadr
    pb, ge = int(ta.part_body), int(ta.grasp_eq)
    prims = {k: np.asarray(v, np.float64) for k, v in ta.prims.items()}
    prims["type"] = np.asarray(ta.prim_type)
    weld = instance.attach == "weld"
    body_quat0 = m.body_quat[gb].copy()
    eq_data0 = m.eq_data.copy()
    robot, objm, sup = np.asarray(ta.robot_mask), np.asarray(ta.object_mask), np.asarray(ta.support_mask)
    keys = ("success", "collision", "slip", "attached", "dof_final", "dof_min", "dof_max", "max_force", "attach_sdf")
    res = {k: [] for k in keys}
    qrec = []
    d = mujoco.MjData(m)
    try:
        for b in range(B):
            c, a, tau = to_world(c_all[b], a_all[b], tau_all[b], T_all[b], xp=np)
            targets, p0 = plan_targets(c, a, tau, cfg, xp=np)
            m.body_quat[gb] = P.mat_to_quat(grasp_rotation(a, xp=np))
            m.eq_data[:] = eq_data0
            mujoco.mj_resetData(m, d)
            d.qpos[:] = instance.qpos_init
            d.qpos[gq:gq + 3] = p0
            d.ctrl[:] = p0
            mujoco.mj_forward(m, d)
            att = attached = slipped = collided = False
            fmax, asdf = 0.0, 1e3
            dof = instance.dof_of(d.qpos)
            dmin = dmax = dof
            qs = []
            for k in range(targets.shape[0]):
                if k == cfg.attach_step:
                    R, x = d.xmat[pb].reshape(3, 3), d.xpos[pb]
                    local = R.T @ (d.xpos[gb] - x)
                    asdf = float(P.sdf_prims(local, prims, xp=np))
                    if -cfg.attach_depth <= asdf and cfg.attach_distance(asdf, float(ta.jaw_reach)) <= cfg.attach_tol:
                        if weld:
                            qg = d.xquat[gb].copy()
                            qg[1:] *= -1
                            rel = np.zeros(4)
                            mujoco.mju_mulQuat(rel, qg, d.xquat[pb])
                            m.eq_data[ge, :11] = np.concatenate([local, np.zeros(3), rel, [1.0]])
                        else:
                            m.eq_data[ge, 3:6] = local
                            m.eq_data[ge, 0:3] = 0.0
                        att = attached = True
                d.eq_active[ge] = 1 if att else 0
                d.ctrl[:] = targets[k]
                mujoco.mj_step(m, d)
                f = 0.0
                if att:
                    rows = np.nonzero((d.efc_type[:d.nefc] == int(mujoco.mjtConstraint.mjCNSTR_EQUALITY))
                                      & (d.efc_id[:d.nefc] == ge))[0]
                    if rows.size:
                        f = float(np.linalg.norm(d.efc_force[rows[:3]]))
                    if cfg.break_away and f > float(ta.break_force):
                        slipped, att = True, False
                fmax = max(fmax, f)
                if d.ncon:
                    g = d.contact.geom[:d.ncon]
                    pen = d.contact.dist[:d.ncon] < -cfg.collision_depth
                    rob = robot[g[:, 0]] | robot[g[:, 1]]
                    obj = (objm[g[:, 0]] & ~sup[g[:, 1]]) | (objm[g[:, 1]] & ~sup[g[:, 0]])
                    if np.any(pen & (rob | (obj & att))):
                        collided = True
                dof = instance.dof_of(d.qpos)
                dmin, dmax = min(dmin, dof), max(dmax, dof)
                if record:
                    qs.append(d.qpos.copy())
            ok = (float(ta.success_lo) <= dof <= float(ta.success_hi)) and not collided
            for k_, v in zip(keys, (ok, collided, slipped, attached, dof, dmin, dmax, fmax, asdf), strict=True):
                res[k_].append(v)
            if record:
                qrec.append(np.stack(qs))
    finally:
        m.body_quat[gb] = body_quat0
        m.eq_data[:] = eq_data0
    out = {k: np.asarray(v) for k, v in res.items()}
    return RolloutResult(**out, qpos=np.stack(qrec) if record else None)


def execute(task, aff: Affordance, cam_from_world, gripper: str = "franka", seed: int = 0, backend: str = "mjx",
            K=None, image_size: tuple[int, int] | None = None, cfg: ExecConfig = ExecConfig(),
            record: bool = False) -> RolloutResult:
    """Convenience entry: executes a batch of camera-frame affordances on one task with one gripper.

    Args:
      task: a task id ("T05") or a ``TaskInstance``.
      aff: Affordance with a leading batch dim (or a single one); validated (shapes, NaN, and the image frustum
        when ``K`` and ``image_size`` = (H, W) are given).
      cam_from_world: (4, 4) or (B, 4, 4).
      backend: "mjx" or "cpu"/"mujoco".

    Returns: RolloutResult (numpy) with leading dim B.
    """
    from envs.instance import build_task

    inst = task if isinstance(task, TaskInstance) else build_task(task, seed, gripper)
    aff = validate_affordance(aff, K, image_size)
    B = aff.contact.shape[0]
    T = np.asarray(cam_from_world, np.float32)
    T = np.broadcast_to(T, (B, 4, 4)) if T.ndim == 2 else T
    if backend in ("cpu", "mujoco"):
        return execute_cpu(inst, aff, T, cfg, record)
    if backend != "mjx":
        raise ValueError(f"unknown backend {backend!r}; valid: mjx, cpu, mujoco")
    return execute_mjx(make_template_batch([inst]), np.zeros(B, np.int32), aff, T, cfg, record).to_numpy()


def grasp_quat(approach_world) -> np.ndarray:
    """(4,) wxyz world orientation of the gripper for an approach direction (world)."""
    return np.asarray(P.mat_to_quat(grasp_rotation(np.asarray(approach_world, np.float64), xp=np)))
