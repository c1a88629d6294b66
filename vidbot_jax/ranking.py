"""Ranking the N guided samples of one observation (§3.3.3: the agent executes the best-ranked one).

``cost`` is the paper's rule: the lowest final guidance cost J first. Two alternatives:

- ``consensus``, mode-seeking: the sample whose displacement path lies closest, on average, to the others'
  first (the set's medoid), so that an atypical sample, which guidance may have pushed to a low cost, is not
  the one executed;
- ``kinematic``: the sample whose displacement path lies closest to a line or a circular arc first. A grasp
  point held on a one-DoF part (a drawer, a sliding or hinged door) can only move along one of the two; the
  rest of a path has to drag the part, and the grasp's force grows with that distance until it slips.

With ``pool`` k > 0 only the k lowest-cost samples compete (consensus is then measured among them); the rest
follow in cost order.

Distances are between displacement paths ``tau - tau_1`` (the executor moves the grasp point by them), RMS over
the H waypoints, in metres.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array

RANKINGS = ("cost", "consensus", "kinematic")


def check_ranking(method: str, pool: int) -> None:
    """Raises ValueError for an unknown ``method`` or a negative ``pool``."""
    if method not in RANKINGS:
        raise ValueError(f"ranking must be one of {RANKINGS}; got {method!r}")
    if int(pool) != pool or pool < 0:
        raise ValueError(f"ranking_pool must be an integer >= 0 (0: all samples); got {pool!r}")


def pairwise_path_distance(trajectories: Array) -> Array:
    """(N, H, 3) trajectories -> (N, N) RMS distance (m) between their displacement paths."""
    d = trajectories - trajectories[:, :1]
    diff = d[:, None] - d[None, :]
    return jnp.sqrt(jnp.mean(jnp.sum(diff * diff, axis=-1), axis=-1) + 1e-12) * (1.0 - jnp.eye(d.shape[0]))


def consensus_distance(trajectories: Array, member: Array | None = None) -> Array:
    """(N, H, 3) trajectories -> (N,) each one's mean distance (m) to the other samples; with ``member`` (N,)
    bool, to the other members only (non-members get +inf)."""
    n = trajectories.shape[0]
    member = jnp.ones((n,), bool) if member is None else member
    dist = pairwise_path_distance(trajectories)
    others = member[None, :] & ~jnp.eye(n, dtype=bool)
    mean = jnp.sum(jnp.where(others, dist, 0.0), axis=1) / jnp.maximum(jnp.sum(others, axis=1), 1)
    return jnp.where(member, mean, jnp.inf)


def kinematic_residual(trajectory: Array) -> Array:
    """(H, 3) trajectory -> () RMS distance (m) of its waypoints from the best-fitting line or circle (the
    smaller of the two; the circle lies in the waypoints' best-fitting plane, an algebraic least-squares fit)."""
    x = trajectory - jnp.mean(trajectory, axis=0)
    _, _, vt = jnp.linalg.svd(x, full_matrices=False)
    along = x @ vt[0]
    line = jnp.sqrt(jnp.mean(jnp.sum((x - along[:, None] * vt[0]) ** 2, axis=-1)))
    p = x @ vt[:2].T  # (H, 2) in the best plane
    off = x @ vt[2]
    # |p - c|^2 = r^2  <=>  2 p.c + (r^2 - |c|^2) = |p|^2: linear least squares in (c, r^2 - |c|^2)
    a = jnp.concatenate([2.0 * p, jnp.ones_like(p[:, :1])], axis=1)
    b = jnp.sum(p * p, axis=1)
    sol = jnp.linalg.solve(a.T @ a + 1e-12 * jnp.eye(3), a.T @ b)
    c, r2 = sol[:2], sol[2] + jnp.sum(sol[:2] ** 2)
    radial = jnp.linalg.norm(p - c, axis=1) - jnp.sqrt(jnp.maximum(r2, 0.0))
    circle = jnp.sqrt(jnp.mean(radial ** 2 + off ** 2))
    return jnp.minimum(line, jnp.where(jnp.isfinite(circle), circle, jnp.inf))


def rank_order(total_cost: Array, trajectories: Array, method: str = "cost", pool: int = 0) -> Array:
    """(N,) costs and (N, H, 3) trajectories -> (N,) sample indices, best first (see the module docstring)."""
    check_ranking(method, pool)
    by_cost = jnp.argsort(total_cost)
    if method == "cost":
        return by_cost
    n = total_cost.shape[0]
    k = n if pool == 0 else min(int(pool), n)
    member = jnp.zeros((n,), bool).at[by_cost[:k]].set(True)
    if method == "consensus":
        score = consensus_distance(trajectories, member)
    else:
        score = jax.vmap(kinematic_residual)(trajectories)
    # members by consensus, then everyone else by cost: a stable sort on (not member, consensus or cost rank)
    cost_rank = jnp.zeros((n,), jnp.float32).at[by_cost].set(jnp.arange(n, dtype=jnp.float32))
    key = jnp.where(member, score, cost_rank)
    return jnp.lexsort((key, ~member))
