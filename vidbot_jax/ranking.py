"""Ranking the N guided samples of one observation (§3.3.3: the agent executes the best-ranked one).

``cost`` is the paper's rule: the lowest final guidance cost J first. ``consensus`` is a mode-seeking
alternative: the sample whose displacement path lies closest, on average, to the others' first (the set's
medoid), so that an atypical sample, which guidance may have pushed to a low cost, is not the one executed.
With ``pool`` k > 0 only the k lowest-cost samples compete on consensus (measured among themselves); the rest
follow in cost order.

Distances are between displacement paths ``tau - tau_1`` (the executor moves the grasp point by them), RMS over
the H waypoints, in metres.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

Array = jax.Array

RANKINGS = ("cost", "consensus")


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


def rank_order(total_cost: Array, trajectories: Array, method: str = "cost", pool: int = 0) -> Array:
    """(N,) costs and (N, H, 3) trajectories -> (N,) sample indices, best first (see the module docstring)."""
    check_ranking(method, pool)
    by_cost = jnp.argsort(total_cost)
    if method == "cost":
        return by_cost
    n = total_cost.shape[0]
    k = n if pool == 0 else min(int(pool), n)
    member = jnp.zeros((n,), bool).at[by_cost[:k]].set(True)
    score = consensus_distance(trajectories, member)
    # members by consensus, then everyone else by cost: a stable sort on (not member, consensus or cost rank)
    cost_rank = jnp.zeros((n,), jnp.float32).at[by_cost].set(jnp.arange(n, dtype=jnp.float32))
    key = jnp.where(member, score, cost_rank)
    return jnp.lexsort((key, ~member))
