"""The benchmark tasks as RL environments shaped like MuJoCo Playground's ``MjxEnv``.

``env = AffordanceEnv("T06")``; ``state = jax.jit(env.reset)(rng)``; ``state = jax.jit(env.step)(state, action)``.
Both are pure functions of their inputs, so ``jax.vmap`` over rngs / states batches them, and brax/Playground
training code that expects ``reset(rng) -> State``, ``step(state, action) -> State`` with ``State(data, obs,
reward, done, metrics, info)`` and the ``observation_size`` / ``action_size`` / ``dt`` properties runs unchanged.

Action (4,), in [-1, 1]: the first three components move the gripper's Cartesian target by up to
``action_scale`` metres per control step (world frame); the fourth is the grasp toggle (> 0 = close: attach if the
grasp point is within the executor's attachment tolerance of the target part; <= 0 = open: release). The gripper
orientation is fixed per environment (the oracle approach of the task). Slip (grasp force above the gripper's
break-away force) releases the grasp as in the executor.

Observation (18,): grasp point - handle point (3), gripper velocity (3), attached (1), normalised DoF progress
(1), goal - DoF (1), handle point (3), controller target (3), grasp point (3); world frame, metres.

Reward: ``10 * progress gain - 0.5 * |grasp - handle| (while not attached) - 1 * collision + 5 * success``,
progress = (dof - q0) / (goal - q0). ``done`` is set on success or collision.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from envs import prims as P
from envs.executor import ExecConfig, _quat_conj, _quat_mul, mjx, put_model  # mjx: imported quietly there
from envs.grippers import grasp_rotation
from envs.instance import build_task
from envs.policies import oracle_world


@struct.dataclass
class State:
    """Environment state (Playground layout): MJX data, observation, reward, done, metrics, info."""

    data: mjx.Data
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: dict[str, jax.Array]
    info: dict[str, Any]


class AffordanceEnv:
    """One benchmark task as an RL environment (see module docstring).

    Args:
      task: task id ("T06").
      seed: scene seed.
      gripper: gripper name.
      episode_length: steps after which ``info["truncation"]`` is set (wrappers reset on done).
      action_scale: metres per step at |action| = 1.
      n_substeps: physics steps per control step.
      start_noise: m, uniform noise on the initial gripper position around the oracle pre-grasp.
    """

    def __init__(self, task: str = "T06", seed: int = 0, gripper: str = "franka", episode_length: int = 200,
                 action_scale: float = 0.02, n_substeps: int = 2, start_noise: float = 0.03,
                 cfg: ExecConfig = ExecConfig()):
        self.instance = inst = build_task(task, seed, gripper)
        self.spec = inst.spec
        self.episode_length = int(episode_length)
        self.action_scale = float(action_scale)
        self.n_substeps = int(n_substeps)
        self.start_noise = float(start_noise)
        self.cfg = cfg
        c, a, _ = oracle_world(inst)
        self._pregrasp = np.asarray(c - cfg.approach_dist * a, np.float32)
        m = inst.mj_model
        self._mj_model = m
        mx = put_model(m)
        q = np.asarray(P.mat_to_quat(grasp_rotation(a.astype(np.float64), xp=np)), np.float32)
        self._mjx_model = mx.replace(body_quat=mx.body_quat.at[inst.grip_body].set(q))
        self._ta = jax.tree_util.tree_map(jnp.asarray, inst.arrays)
        self._handle_local = jnp.asarray(inst.handle_local, jnp.float32)
        self._q0 = float(inst.q0)
        self._goal = float(self.spec.goal)

    # ---- Playground-style properties ----
    @property
    def mj_model(self):
        return self._mj_model

    @property
    def mjx_model(self) -> mjx.Model:
        return self._mjx_model

    @property
    def dt(self) -> float:
        return float(self._mj_model.opt.timestep) * self.n_substeps

    @property
    def observation_size(self) -> int:
        return 18

    @property
    def action_size(self) -> int:
        return 4

    # ---- helpers ----
    def _dof(self, d):
        return d.qpos[self._ta.dof_qadr] - self._ta.dof_offset

    def _progress(self, dof):
        return (dof - self._q0) / (self._goal - self._q0)

    def _handle(self, d):
        b = self._ta.part_body
        return d.xmat[b] @ self._handle_local + d.xpos[b]

    def _obs(self, d, attached):
        gp = d.xpos[self.instance.grip_body]
        h = self._handle(d)
        gq = self.instance.grip_qadr
        dof = self._dof(d)
        return jnp.concatenate([gp - h, d.qvel[gq:gq + 3], attached[None].astype(jnp.float32),
                                self._progress(dof)[None], (self._goal - dof)[None], h, d.ctrl[:3], gp])

    # ---- API ----
    def reset(self, rng: jax.Array) -> State:
        """Initial state: the gripper near the oracle pre-grasp (uniform noise), grasp open."""
        m = self._mjx_model
        gq = self.instance.grip_qadr
        p0 = jnp.asarray(self._pregrasp) + jax.random.uniform(rng, (3,), minval=-1.0, maxval=1.0) * self.start_noise
        d = mjx.make_data(m)
        d = d.replace(qpos=self._ta.qpos_init.at[gq:gq + 3].set(p0), ctrl=p0)
        d = mjx.kinematics(m, d)  # poses for the observation; the first step runs the full pipeline
        attached = jnp.zeros((), bool)
        zero = jnp.zeros((), jnp.float32)
        metrics = {"success": zero, "dof": self._dof(d), "attached": zero, "collision": zero, "slip": zero}
        info = {"rng": rng, "step": jnp.zeros((), jnp.int32), "attached": attached, "eq_data": m.eq_data,
                "truncation": zero}
        return State(d, self._obs(d, attached), zero, zero, metrics, info)

    def step(self, state: State, action: jax.Array) -> State:
        """One control step (``n_substeps`` physics steps)."""
        ta, cfg = self._ta, self.cfg
        d = state.data
        action = jnp.clip(action, -1.0, 1.0)
        target = d.ctrl[:3] + action[:3] * self.action_scale
        want = action[3] > 0.0
        gb = self.instance.grip_body
        gp = d.xpos[gb]
        xp_, xm = d.xpos[ta.part_body], d.xmat[ta.part_body]
        local = xm.T @ (gp - xp_)
        sdf = P.sdf_prims(local, ta.prims, xp=jnp)
        near = (cfg.attach_distance(sdf, ta.jaw_reach) <= cfg.attach_tol) & (sdf >= -cfg.attach_depth)
        was = state.info["attached"]
        now = want & ~was & near
        eq_data = state.info["eq_data"]
        ge = ta.grasp_eq
        z3 = jnp.zeros(3, gp.dtype)
        if self.instance.attach == "weld":
            rel = _quat_mul(_quat_conj(d.xquat[gb]), d.xquat[ta.part_body])
            row = eq_data[ge].at[:11].set(jnp.concatenate([local, z3, rel, jnp.ones(1, gp.dtype)]))
        else:
            row = eq_data[ge].at[:6].set(jnp.concatenate([z3, local]))
        eq_data = jnp.where(now, eq_data.at[ge].set(row), eq_data)
        att = (was | now) & want
        m = self._mjx_model.replace(eq_data=eq_data)
        d = d.replace(ctrl=target, eq_active=d.eq_active.at[ge].set(att))
        dof_prev = self._dof(d)

        def sub(carry, _):
            d, att, slip, coll = carry
            d = mjx.step(m, d.replace(eq_active=d.eq_active.at[ge].set(att)))
            f = jnp.linalg.norm(jax.lax.dynamic_slice(d.efc_force, (ta.efc_row0,), (3,)))
            s = att & (f > ta.break_force)
            con = d._impl.contact
            g0, g1 = con.geom[:, 0], con.geom[:, 1]
            rob = ta.robot_mask[g0] | ta.robot_mask[g1]
            obj = (ta.object_mask[g0] & ~ta.support_mask[g1]) | (ta.object_mask[g1] & ~ta.support_mask[g0])
            hit = jnp.any((con.dist < -cfg.collision_depth) & (rob | (obj & att)))
            return (d, att & ~s, slip | s, coll | hit), None

        fal = jnp.zeros((), bool)
        (d, att, slip, coll), _ = jax.lax.scan(sub, (d, att, fal, fal), None, length=self.n_substeps)
        dof = self._dof(d)
        success = (dof >= ta.success_lo) & (dof <= ta.success_hi) & ~coll
        dist = jnp.linalg.norm(d.xpos[gb] - self._handle(d))
        reward = (10.0 * (self._progress(dof) - self._progress(dof_prev)) - 0.5 * dist * (~att)
                  - 1.0 * coll + 5.0 * success).astype(jnp.float32)
        done = (success | coll).astype(jnp.float32)
        step = state.info["step"] + 1
        info = {**state.info, "step": step, "attached": att, "eq_data": eq_data,
                "truncation": (step >= self.episode_length).astype(jnp.float32)}
        metrics = {"success": success.astype(jnp.float32), "dof": dof, "attached": att.astype(jnp.float32),
                   "collision": coll.astype(jnp.float32), "slip": slip.astype(jnp.float32)}
        nan = jnp.any(jnp.isnan(d.qpos))
        done = jnp.maximum(done, nan.astype(jnp.float32))
        return State(d, self._obs(d, att), reward, done, metrics, info)
