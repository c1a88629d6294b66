"""Baseline policies of Table 1 rebuilt in this framework (issue 8), registered for ``vidbot eval --policy NAME``.

- ``vrb``: VRB's contact heatmap (read from the shipped contact predictor, which learns that representation from
  the same hand-contact labels) + its single 2D post-contact direction (:class:`vidbot_jax.baselines.vrb.
  DirectionNet`, ``assets/baselines/vrb``), lifted to 3D by RAM's normal clusters and executed as a straight line
  (:mod:`vidbot_jax.baselines.vrb`). The approach is the inward surface normal at the contact, as for our model.

- ``gapartnet``: a part-pose estimator (joint type, axis, hinge pivot) trained with simulator labels on training
  instances (:mod:`vidbot_jax.baselines.gapartnet`, ``assets/baselines/gapartnet``) driving GAPartNet's heuristic
  motions (slide along the axis, rotate about it) from the standardised contact. Articulated tasks only.

- ``octo`` / ``octo-diffusion``: a transformer policy mapping the observation and instruction to the trajectory,
  no coarse stage and no guidance, with Octo's regression or diffusion action head
  (:mod:`vidbot_jax.baselines.octo`, ``assets/baselines/octo``, ``assets/baselines/octo_diffusion``).

- ``where2act``: per-pixel actionability, direction proposals and an action critic learned from vmapped MJX
  pokes on training instances, labelled by the DoF change (:mod:`vidbot_jax.baselines.where2act`,
  ``assets/baselines/where2act``), executed as a straight line. Articulated tasks only.

- ``gflow``: a point network predicting every object point's 3D flow from the point cloud and instruction,
  trained on simulator flow (:mod:`vidbot_jax.baselines.gflow`, ``assets/baselines/gflow``); the gripper
  follows the flow of the contact.

Each uses our model's contact (the paper's contact standardisation) and the surface normal there as the
approach; ``NAME-nostd`` is the same baseline with its own contact (VRB: its heatmap's peak without the object
mask; GAPartNet: its handle estimate; Octo: its trajectory's first waypoint; GFlow: the object point of largest
predicted flow; Where2Act: its most actionable pixel; predicted points are snapped to the
nearest observed object point, the normal estimated there). Checkpoints: ``$VIDBOT_BASELINES`` or
``assets/baselines/<name>``.
"""

from __future__ import annotations

import functools
import os
import threading
from pathlib import Path

import jax
import jax.numpy as jnp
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


def _load(name: str, path: str | None, module: str | None = None):
    """A baseline's release (``vidbot_jax.baselines.<name>_train.load_release``), cached per folder, parameters
    on the device."""
    import importlib

    d = str(path or baselines_dir() / name)
    with _LOCK:
        if (name, d) not in _CACHE:
            train_module = importlib.import_module(f"vidbot_jax.baselines.{module or name}_train")
            cfg, params, *extra = train_module.load_release(d)
            _CACHE[(name, d)] = (cfg, jax.device_put(params), *extra)
        return _CACHE[(name, d)]


def load_vrb(path: str | None = None):
    """-> (VrbConfig, params, line length m)."""
    return _load("vrb", path)


def load_gapartnet(path: str | None = None):
    """-> (GAPartNetConfig, params, {"hinge": rad, "slide": m} travels)."""
    return _load("gapartnet", path)


def load_octo(path: str | None = None, head: str = "regression"):
    """-> (OctoConfig, params) of the regression (``assets/baselines/octo``) or diffusion head
    (``assets/baselines/octo_diffusion``)."""
    return _load("octo" if head == "regression" else "octo_diffusion", path, "octo")


@functools.partial(jax.jit, static_argnames=("window",))
def _contact_normals(depth, K, points, window: int):
    """Inward-or-outward surface normal (B, 3) at single contact points (B, 3), camera frame."""
    from vidbot_jax.guidance import _estimate_contact_normal

    return jax.vmap(lambda d, k, c: _estimate_contact_normal(d, k, c[None], None, window)[0])(depth, K, points)


@jax.jit
def snap_to_object(depth, K, mask, points):
    """The observed object point nearest each predicted point: depth (B, H, W), K (B, 3, 3), mask (B, H, W),
    points (B, 3) -> (B, 3) camera frame. A baseline's own grasp point is executed on the surface it was
    predicted for (the executor grasps only within millimetres of a surface)."""
    from vidbot_jax import geometry

    def one(d, k, m, p):
        pts = geometry.backproject_depth(d, k).reshape(-1, 3)
        ok = (m & (d > 0)).reshape(-1)
        i = jnp.argmin(jnp.where(ok, jnp.sum((pts - p) ** 2, -1), jnp.inf))
        return pts[i]

    return jax.vmap(one)(depth, K, mask, points)


def coarse_rows(observations, key, rows_per_observation: int):
    """Our coarse model on each row (row r of the flat batch uses ``fold_in(key, r)``) -> (model config, batch,
    CoarsePrediction)."""
    from vidbot_jax import coarse

    cfg, params, _ = load_model(None)
    rows = [model_observation(o, cfg.goal) for o in observations for _ in range(rows_per_observation)]
    batch = jax.tree.map(lambda *a: np.concatenate([np.asarray(x) for x in a]), *rows)
    pred = coarse.predict_coarse(params.goal, params.contact, batch, key, goal_cfg=cfg.goal,
                                 contact_cfg=cfg.contact, readout=cfg.readout)
    return cfg, batch, pred


def load_where2act(path: str | None = None):
    """-> (Where2ActConfig, params, {"opening": m, "closing": m} line lengths)."""
    return _load("where2act", path)


def load_gflow(path: str | None = None):
    """-> (GFlowConfig, params)."""
    return _load("gflow", path)


def standard_contacts(observations, key, rows_per_observation: int):
    """Our model's contacts (the paper's standardisation) for each row -> (batch, contact (B, 3), normal (B, 3))."""
    from vidbot_jax.guidance import _estimate_contact_normal

    cfg, batch, pred = coarse_rows(observations, key, rows_per_observation)
    normal = jax.vmap(lambda d, K, c, v: _estimate_contact_normal(d, K, c, v, cfg.normal_window)[0])(
        batch.depth, batch.K, pred.contact.points, pred.contact.depth_found)
    return batch, np.asarray(pred.contact.best, np.float32), np.asarray(normal, np.float32)


def own_contacts(batch, points, normal_window: int | None = None):
    """A baseline's own grasp points (B, 3), snapped to the observed object -> (contact (B, 3), normal (B, 3))."""
    if normal_window is None:
        normal_window = load_model(None)[0].normal_window
    c = snap_to_object(batch.depth, batch.K, batch.mask, jnp.asarray(points, jnp.float32))
    return np.asarray(c, np.float32), np.asarray(_contact_normals(batch.depth, batch.K, c, normal_window), np.float32)


def gapartnet_affordances(observations, key, rows_per_observation: int = 1, standardise: bool = True
                          ) -> Affordance:
    """GAPartNet for observations sharing an instruction (rows as in :func:`vrb_affordances`); without
    ``standardise`` the grasp point is its own handle estimate."""
    from vidbot_jax.baselines import gapartnet

    opening = gapartnet.is_opening(observations[0].instruction)
    gcfg, gparams, travel = load_gapartnet()
    k_coarse, _ = jax.random.split(key)
    batch, contact, normal = standard_contacts(observations, k_coarse, rows_per_observation)
    if not standardise:
        contact, normal = own_contacts(batch, gapartnet.estimate_handle(gparams, batch, gcfg))
    b = contact.shape[0]
    plan = gapartnet.plan(gparams, batch, contact, normal, np.full((b,), opening), np.float32(travel["slide"]),
                          np.float32(travel["hinge"]), gcfg)
    return Affordance(contact=contact, approach=-normal, trajectory=np.asarray(plan["trajectory"], np.float32))


def _octo_affordances(name: str):
    def affordances(observations, key, rows_per_observation: int = 1, standardise: bool = True) -> Affordance:
        """Octo for observations sharing an instruction (rows as in :func:`vrb_affordances`); without
        ``standardise`` the trajectory starts at Octo's own (surface-snapped) grasp point."""
        from vidbot_jax.baselines import octo

        ocfg, oparams = _load(name, None, "octo")
        k_coarse, k_plan = jax.random.split(key)
        if standardise:
            batch, contact, normal = standard_contacts(observations, k_coarse, rows_per_observation)
            traj = np.asarray(octo.plan(oparams, batch, contact, k_plan, ocfg), np.float32)
        else:
            _, batch, _ = coarse_rows(observations, k_coarse, rows_per_observation)
            traj = np.asarray(octo.plan(oparams, batch, None, k_plan, ocfg, standardise=False), np.float32)
            contact, normal = own_contacts(batch, traj[:, 0])
            traj = traj - traj[:, :1] + contact[:, None]
        return Affordance(contact=contact, approach=-normal, trajectory=traj)

    return affordances


octo_affordances = _octo_affordances("octo")
octo_diffusion_affordances = _octo_affordances("octo_diffusion")


def where2act_affordances(observations, key, rows_per_observation: int = 1, standardise: bool = True
                          ) -> Affordance:
    """Where2Act for observations sharing an instruction (rows as in :func:`vrb_affordances`): the critic's best
    direction at the contact (ours, or without ``standardise`` its own most actionable pixel), as a straight line
    of the primitive's median successful poke length."""
    from vidbot_jax.baselines import where2act

    opening = where2act.is_opening(observations[0].instruction)
    wcfg, wparams, travel = load_where2act()
    k_coarse, k_contact, k_plan = jax.random.split(key, 3)
    batch, contact, normal = standard_contacts(observations, k_coarse, rows_per_observation)
    b = contact.shape[0]
    opening_b = np.full((b,), opening)
    if not standardise:
        own = where2act.propose_contact(wparams, batch, opening_b, k_contact, wcfg)
        contact, normal = np.asarray(own["contact"], np.float32), np.asarray(own["normal"], np.float32)
    length = np.full((b,), travel["opening" if opening else "closing"], np.float32)
    plan = where2act.plan(wparams, batch, contact, opening_b, length, k_plan, wcfg)
    return Affordance(contact=contact, approach=-normal, trajectory=np.asarray(plan["trajectory"], np.float32))


def gflow_affordances(observations, key, rows_per_observation: int = 1, standardise: bool = True) -> Affordance:
    """GFlow for observations sharing an instruction (rows as in :func:`vrb_affordances`): the gripper follows
    the predicted flow of the contact (ours, or without ``standardise`` the point of largest predicted flow)."""
    from vidbot_jax.baselines import gflow

    fcfg, fparams = load_gflow()
    k_coarse, k_plan = jax.random.split(key)
    if standardise:
        batch, contact, _ = standard_contacts(observations, k_coarse, rows_per_observation)
    else:
        _, batch, _ = coarse_rows(observations, k_coarse, rows_per_observation)
        contact = None
    out = gflow.plan(fparams, batch, contact, k_plan, fcfg, use_own_contact=not standardise)
    return Affordance(contact=np.asarray(out["contact"], np.float32), approach=-np.asarray(out["normal"], np.float32),
                      trajectory=np.asarray(out["trajectory"], np.float32))


def vrb_affordances(observations, key, rows_per_observation: int = 1, standardise: bool = True) -> Affordance:
    """VRB for observations sharing an instruction: each observation gets ``rows_per_observation`` rows (row r
    of the flat batch draws its contact and normal samples with ``fold_in(key, r)``) -> camera-frame rows.
    Without ``standardise`` the contact is VRB's own: its heatmap's peak, with no object mask."""
    from vidbot_jax.baselines import vrb

    vcfg, vparams, length = load_vrb()
    k_coarse, k_plan = jax.random.split(key)
    if standardise:
        batch, contact, normal = standard_contacts(observations, k_coarse, rows_per_observation)
    else:
        mcfg, batch, pred = coarse_rows(observations, k_coarse, rows_per_observation)
        peak = jax.vmap(vrb.heatmap_peak_contact)(pred.contact_heatmap, pred.window, batch.depth, batch.K)
        contact = np.asarray(peak, np.float32)
        normal = np.asarray(_contact_normals(batch.depth, batch.K, peak, mcfg.normal_window), np.float32)
    plan = vrb.plan(vparams, batch, contact, k_plan, np.float32(length), vcfg)
    return Affordance(contact=contact, approach=-normal, trajectory=np.asarray(plan["trajectory"], np.float32))


def _make_policy(affordances, standardise: bool = True):
    def policy(observation, task, key, trials: int = 1, top_k: int = 1) -> Affordance:
        del task, top_k  # one trajectory per draw
        return affordances([observation], key, trials, standardise=standardise)

    def many(observations, task, key, top_k: int = 1) -> list[Affordance]:
        del task
        flat = affordances(observations, key, top_k, standardise=standardise)
        return [Affordance(*(getattr(flat, f)[j * top_k:(j + 1) * top_k]
                             for f in ("contact", "approach", "trajectory"))) for j in range(len(observations))]

    policy.batched_trials = True
    policy.many = many
    return policy


# name -> (affordance function, supported tasks or None for all 13)
BASELINES = {
    "vrb": (vrb_affordances, None),
    "gapartnet": (gapartnet_affordances, ARTICULATED_TASKS),  # the paper leaves T10-T13 empty for GAPartNet
    "octo": (octo_affordances, None),
    "octo-diffusion": (octo_diffusion_affordances, None),
    "gflow": (gflow_affordances, None),
    "where2act": (where2act_affordances, ARTICULATED_TASKS),  # the paper leaves T10-T13 empty for Where2Act
}
NO_STANDARDISATION_SUFFIX = "-nostd"  # the same baseline with its own contact instead of our model's

for _name, (_fn, _tasks) in BASELINES.items():
    for _std in (True, False):
        _policy = _make_policy(_fn, standardise=_std)
        if _tasks is not None:
            _policy.supported_tasks = _tasks
        register_policy(_name if _std else _name + NO_STANDARDISATION_SUFFIX)(_policy)
