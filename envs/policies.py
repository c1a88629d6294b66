"""Pluggable affordance policies for ``vidbot eval``, and the ground-truth ones.

A policy is a callable ``policy(observation, task, key) -> Affordance`` returning a batch (leading dim >= 1,
ranked best first) of affordances in the observation's camera frame; ``task`` is the ``TaskInstance`` (its
``.spec`` is the ``TaskSpec`` with the instruction; only privileged policies such as the oracle read its ground
truth). The evaluator calls it once per (view, trial) with its own key and executes the first affordance.

Built in:
- ``oracle``: the simulator's ground truth: contact = the handle point, approach = its inward normal, and the
  true trajectory of that point (the arc about the hinge axis, the line of a slide, a vertical lift for free
  objects) to the task goal, H = 80 waypoints with a smooth (smoothstep) time profile;
- ``still``: the oracle contact with a constant trajectory (must score 0%);
- ``line``: the oracle contact and a straight line to the oracle's end point (fails on hinge tasks by slipping).

Register learned policies with ``register_policy("vidbot")(fn)``.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from envs.executor import H_DEFAULT, Affordance

PolicyFn = Callable[..., Affordance]
# registered by envs.baselines on first use; each also as NAME-nostd (its own contact instead of our model's)
BASELINE_NAMES = ("vrb", "gapartnet", "octo", "octo-diffusion", "where2act", "gflow")
POLICIES: dict[str, PolicyFn] = {}


def register_policy(name: str):
    """Decorator registering ``fn(observation, task, key) -> Affordance`` under ``name``."""

    def deco(fn: PolicyFn) -> PolicyFn:
        POLICIES[name] = fn
        return fn

    return deco


def get_policy(name: str) -> PolicyFn:
    if name.startswith("vidbot") and name not in POLICIES:
        import envs.learned  # noqa: F401  (registers the learned policies; imports vidbot_jax)
    if name.removesuffix("-nostd") in BASELINE_NAMES and name not in POLICIES:
        import envs.baselines  # noqa: F401  (registers the Table 1 baselines)
    if name not in POLICIES:
        raise ValueError(f"unknown policy {name!r}; valid policies: {', '.join(sorted(POLICIES))}")
    return POLICIES[name]


def _profile(H: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, H)
    return s * s * (3 - 2 * s)


def oracle_world(instance, H: int = H_DEFAULT, kind: str = "arc") -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ground-truth (contact (3,), approach (3,), trajectory (H, 3)) in the world frame.

    kind: "arc" (the true path), "line" (straight to the true end point) or "still" (no motion).
    """
    spec = instance.spec
    c, n_out = instance.handle_world()
    s = _profile(H)
    if instance.attach == "connect":
        q = instance.q0 + (spec.goal - instance.q0) * s
        tau = np.stack([instance.handle_world(qi)[0] for qi in q])
    else:
        tau = c[None] + np.outer(s, [0.0, 0.0, spec.goal])
    if kind == "line":
        tau = c[None] + np.outer(s, tau[-1] - c)
    elif kind == "still":
        tau = np.repeat(c[None], H, axis=0)
    elif kind != "arc":
        raise ValueError(f"kind must be 'arc', 'line' or 'still'; got {kind!r}")
    return c, -n_out / np.linalg.norm(n_out), tau


def world_to_camera(c, a, tau, cam_from_world) -> Affordance:
    """World-frame (c, a, tau) -> a batch-of-1 camera-frame Affordance."""
    T = np.asarray(cam_from_world, np.float64)
    R, t = T[:3, :3], T[:3, 3]
    return Affordance(contact=(R @ c + t)[None].astype(np.float32), approach=(R @ a)[None].astype(np.float32),
                      trajectory=(tau @ R.T + t)[None].astype(np.float32))


def oracle_affordance(instance, cam_from_world, H: int = H_DEFAULT, kind: str = "arc") -> Affordance:
    """The oracle affordance in a camera frame (batch of 1)."""
    return world_to_camera(*oracle_world(instance, H, kind), cam_from_world)


@register_policy("oracle")
def oracle_policy(observation, task, key=None) -> Affordance:
    return oracle_affordance(task, observation.cam_from_world, kind="arc")


@register_policy("still")
def still_policy(observation, task, key=None) -> Affordance:
    return oracle_affordance(task, observation.cam_from_world, kind="still")


@register_policy("line")
def line_policy(observation, task, key=None) -> Affordance:
    return oracle_affordance(task, observation.cam_from_world, kind="line")
