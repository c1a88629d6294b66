"""Baseline policies of Table 1 rebuilt in this framework (issue 8), registered for ``vidbot eval --policy NAME``.

- ``vrb``: VRB's contact heatmap (read from the shipped contact predictor, which learns that representation from
  the same hand-contact labels) + its single 2D post-contact direction (:class:`vidbot_jax.baselines.vrb.
  DirectionNet`, ``assets/baselines/vrb``), lifted to 3D by RAM's normal clusters and executed as a straight line
  (:mod:`vidbot_jax.baselines.vrb`). The approach is the inward surface normal at the contact, as for our model.

- ``gapartnet``: a part-pose estimator (joint type, axis, hinge pivot) trained with simulator labels on training
  instances (:mod:`vidbot_jax.baselines.gapartnet`, ``assets/baselines/gapartnet``) driving GAPartNet's heuristic
  motions (slide along the axis, rotate about it) from the standardised contact. Articulated tasks only.

- ``octo``: a transformer policy regressing the trajectory from the observation and instruction, no coarse stage
  and no guidance (:mod:`vidbot_jax.baselines.octo`, ``assets/baselines/octo``).

All use our model's contact (the paper's contact standardisation) and the inward surface normal there as the
approach. Checkpoints: ``$VIDBOT_BASELINES`` or ``assets/baselines/<name>``.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path

import jax
import numpy as np

from envs.executor import Affordance
from envs.learned import load_model, model_observation
from envs.part_labels import ARTICULATED_TASKS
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


def _load(name: str, path: str | None):
    """A baseline's release (``vidbot_jax.baselines.<name>_train.load_release``), cached per folder, parameters
    on the device."""
    import importlib

    d = str(path or baselines_dir() / name)
    with _LOCK:
        if (name, d) not in _CACHE:
            cfg, params, *extra = importlib.import_module(f"vidbot_jax.baselines.{name}_train").load_release(d)
            _CACHE[(name, d)] = (cfg, jax.device_put(params), *extra)
        return _CACHE[(name, d)]


def load_vrb(path: str | None = None):
    """-> (VrbConfig, params, line length m)."""
    return _load("vrb", path)


def load_gapartnet(path: str | None = None):
    """-> (GAPartNetConfig, params, {"hinge": rad, "slide": m} travels)."""
    return _load("gapartnet", path)


def load_octo(path: str | None = None):
    """-> (OctoConfig, params)."""
    return _load("octo", path)


def standard_contacts(observations, key, rows_per_observation: int):
    """Our model's contacts (the paper's standardisation) for each row -> (batch, contact (B, 3), normal (B, 3))."""
    from vidbot_jax import coarse
    from vidbot_jax.guidance import _estimate_contact_normal

    cfg, params, _ = load_model(None)
    rows = [model_observation(o, cfg.goal) for o in observations for _ in range(rows_per_observation)]
    batch = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *rows)
    pred = coarse.predict_coarse(params.goal, params.contact, batch, key, goal_cfg=cfg.goal,
                                 contact_cfg=cfg.contact, readout=cfg.readout)
    normal = jax.vmap(lambda d, K, c, v: _estimate_contact_normal(d, K, c, v, cfg.normal_window)[0])(
        batch.depth, batch.K, pred.contact.points, pred.contact.depth_found)
    return batch, np.asarray(pred.contact.best, np.float32), np.asarray(normal, np.float32)


def gapartnet_affordances(observations, key, rows_per_observation: int = 1) -> Affordance:
    """GAPartNet for observations sharing an instruction (rows as in :func:`vrb_affordances`)."""
    from vidbot_jax.baselines import gapartnet

    opening = gapartnet.is_opening(observations[0].instruction)
    gcfg, gparams, travel = load_gapartnet()
    k_coarse, _ = jax.random.split(key)
    batch, contact, normal = standard_contacts(observations, k_coarse, rows_per_observation)
    b = contact.shape[0]
    plan = gapartnet.plan(gparams, batch, contact, normal, np.full((b,), opening), np.float32(travel["slide"]),
                          np.float32(travel["hinge"]), gcfg)
    return Affordance(contact=contact, approach=-normal, trajectory=np.asarray(plan["trajectory"], np.float32))


def octo_affordances(observations, key, rows_per_observation: int = 1) -> Affordance:
    """Octo-style regression for observations sharing an instruction (rows as in :func:`vrb_affordances`)."""
    from vidbot_jax.baselines import octo

    ocfg, oparams = load_octo()
    k_coarse, _ = jax.random.split(key)
    batch, contact, normal = standard_contacts(observations, k_coarse, rows_per_observation)
    traj = octo.plan(oparams, batch, contact, ocfg)
    return Affordance(contact=contact, approach=-normal, trajectory=np.asarray(traj, np.float32))


def vrb_affordances(observations, key, rows_per_observation: int = 1) -> Affordance:
    """VRB for observations sharing an instruction: each observation gets ``rows_per_observation`` rows (row r
    of the flat batch draws its contact and normal samples with ``fold_in(key, r)``) -> camera-frame rows."""
    from vidbot_jax.baselines import vrb

    vcfg, vparams, length = load_vrb()
    k_coarse, k_plan = jax.random.split(key)
    batch, contact, normal = standard_contacts(observations, k_coarse, rows_per_observation)
    plan = vrb.plan(vparams, batch, contact, k_plan, np.float32(length), vcfg)
    return Affordance(contact=contact, approach=-normal, trajectory=np.asarray(plan["trajectory"], np.float32))


def _make_policy(affordances):
    def policy(observation, task, key, trials: int = 1, top_k: int = 1) -> Affordance:
        del task, top_k  # one trajectory per draw
        return affordances([observation], key, trials)

    def many(observations, task, key, top_k: int = 1) -> list[Affordance]:
        del task
        flat = affordances(observations, key, top_k)
        return [Affordance(*(getattr(flat, f)[j * top_k:(j + 1) * top_k]
                             for f in ("contact", "approach", "trajectory"))) for j in range(len(observations))]

    policy.batched_trials = True
    policy.many = many
    return policy


register_policy("vrb")(_make_policy(vrb_affordances))
_gapartnet = _make_policy(gapartnet_affordances)
_gapartnet.supported_tasks = ARTICULATED_TASKS  # the paper leaves T10-T13 empty for GAPartNet
register_policy("gapartnet")(_gapartnet)
register_policy("octo")(_make_policy(octo_affordances))
