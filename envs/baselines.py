"""Baseline policies of Table 1 rebuilt in this framework (issue 8), registered for ``vidbot eval --policy NAME``.

- ``vrb``: VRB's contact heatmap (read from the shipped contact predictor, which learns that representation from
  the same hand-contact labels) + its single 2D post-contact direction (:class:`vidbot_jax.baselines.vrb.
  DirectionNet`, ``assets/baselines/vrb``), lifted to 3D by RAM's normal clusters and executed as a straight line
  (:mod:`vidbot_jax.baselines.vrb`). The approach is the inward surface normal at the contact, as for our model.

Checkpoints: ``$VIDBOT_BASELINES`` or ``assets/baselines/<name>``.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import jax
import numpy as np

from envs.executor import Affordance
from envs.learned import load_model, model_observation
from envs.policies import register_policy

BASELINES_ENV = "VIDBOT_BASELINES"
_LOCK = threading.Lock()
_CACHE: dict = {}


def baselines_dir() -> Path:
    root = os.environ.get(BASELINES_ENV)
    if root:
        return Path(root)
    from vidbot_jax.pretrained import default_release_dir

    return default_release_dir().parent / "baselines"


def load_vrb(path: str | None = None):
    """-> (VrbConfig, params, line length m), cached per folder."""
    from vidbot_jax.baselines.vrb_train import load_release

    d = str(path or baselines_dir() / "vrb")
    with _LOCK:
        if d not in _CACHE:
            cfg, params, length = load_release(d)
            _CACHE[d] = (cfg, jax.device_put(params), length)
        return _CACHE[d]


def vrb_affordances(observations, key, rows_per_observation: int = 1) -> Affordance:
    """VRB for observations sharing an instruction: each observation gets ``rows_per_observation`` rows (row r
    of the flat batch draws its contact and normal samples with ``fold_in(key, r)``) -> camera-frame rows."""
    from vidbot_jax import coarse
    from vidbot_jax.baselines import vrb
    from vidbot_jax.guidance import _estimate_contact_normal

    cfg, params, _ = load_model(None)
    vcfg, vparams, length = load_vrb()
    rows = [model_observation(o, cfg.goal) for o in observations for _ in range(rows_per_observation)]
    batch = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *rows)
    k_coarse, k_plan = jax.random.split(key)
    pred = coarse.predict_coarse(params.goal, params.contact, batch, k_coarse, goal_cfg=cfg.goal,
                                 contact_cfg=cfg.contact, readout=cfg.readout)
    contact = pred.contact.best
    plan = vrb.plan(vparams, batch, contact, k_plan, np.float32(length), vcfg)
    normal = jax.vmap(lambda d, K, c, v: _estimate_contact_normal(d, K, c, v, cfg.normal_window)[0])(
        batch.depth, batch.K, pred.contact.points, pred.contact.depth_found)
    return Affordance(contact=np.asarray(contact, np.float32), approach=-np.asarray(normal, np.float32),
                      trajectory=np.asarray(plan["trajectory"], np.float32))


def _vrb_policy(observation, task, key, trials: int = 1, top_k: int = 1) -> Affordance:
    del task, top_k  # one straight line per draw
    return vrb_affordances([observation], key, trials)


def _vrb_many(observations, task, key, top_k: int = 1) -> list[Affordance]:
    del task
    flat = vrb_affordances(observations, key, top_k)
    return [Affordance(*(getattr(flat, f)[j * top_k:(j + 1) * top_k] for f in ("contact", "approach", "trajectory")))
            for j in range(len(observations))]


_vrb_policy.batched_trials = True
_vrb_policy.many = _vrb_many
register_policy("vrb")(_vrb_policy)
