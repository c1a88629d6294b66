"""How far are the coarse stage's contact and goal from the truth on the benchmark's own scenes?

Runs only ``vidbot_jax.coarse.predict_coarse`` (no diffusion, no execution: about 3 s per view on a 2-core CPU)
on the paper protocol's observations and compares, in the observation camera frame:

- ``contact_cm``: the best contact (the one that conditions the fine model) to the true grasp point (the
  handle point of ``envs.policies.oracle_world``); ``contact_min_cm``: the closest of all contact samples (how
  good the sample set is, whatever the selection);
- ``contact_lateral_cm`` / ``contact_depth_cm``: the best contact's error split into its pixel's (the contact
  slid along its camera ray to the true point's depth, then the distance) and its depth's (signed z error, > 0:
  lifted behind the true point, e.g. onto the panel behind a protruding handle);
- ``goal_cm``: the best goal to the true path's end point;
- ``displacement_cm``: the error of (best goal - best contact) against the true (end - grasp point): what the
  trajectory is asked to do, independent of where it starts.

Each figure is the median over ``--draws`` keys per view. Prints JSON (per view, per task, overall); ``--out``
writes it.

    python experiments/coarse_accuracy.py --tasks T01,T02,T03,T04,T05,T06,T07,T08,T09 --draws 5
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CM_PER_M = 100.0


def view_errors(pred, contact_true: np.ndarray, goal_true: np.ndarray) -> dict:
    """Errors (cm) of one batch-of-1 ``CoarsePrediction`` against the true grasp point and end point (3,)."""
    cb = np.asarray(pred.contact.best[0], np.float64)
    cps = np.asarray(pred.contact.points[0], np.float64)
    gb = np.asarray(pred.goal.best[0], np.float64)
    on_ray = cb * (contact_true[2] / cb[2])
    return {"contact_cm": CM_PER_M * float(np.linalg.norm(cb - contact_true)),
            "contact_lateral_cm": CM_PER_M * float(np.linalg.norm(on_ray - contact_true)),
            "contact_depth_cm": CM_PER_M * float(cb[2] - contact_true[2]),
            "contact_min_cm": CM_PER_M * float(np.min(np.linalg.norm(cps - contact_true, axis=1))),
            "goal_cm": CM_PER_M * float(np.linalg.norm(gb - goal_true)),
            "displacement_cm": CM_PER_M * float(np.linalg.norm((gb - cb) - (goal_true - contact_true)))}


def jitted_coarse_stage(checkpoint: str | None):
    """-> (release config, jitted ``predict(observation, key) -> CoarsePrediction``) of a release folder
    (None: the shipped one)."""
    import jax

    from envs import learned
    from vidbot_jax import coarse

    cfg, params, _ = learned.load_model(checkpoint)
    return cfg, jax.jit(lambda o, k: coarse.predict_coarse(params.goal, params.contact, o, k, goal_cfg=cfg.goal,
                                                           contact_cfg=cfg.contact, readout=cfg.readout))


METRICS = ("contact_cm", "contact_lateral_cm", "contact_depth_cm", "contact_min_cm", "goal_cm", "displacement_cm")


def summarise(rows: list[dict]) -> dict:
    """Medians of each metric over ``rows`` and how many rows have their best contact within 5 cm."""
    out = {"n": len(rows), "contact_within_5cm": int(sum(r["contact_cm"] <= 5.0 for r in rows))}
    for m in METRICS:
        out[f"median_{m}"] = float(np.median([r[m] for r in rows])) if rows else float("nan")
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="T01,T02,T03,T04,T05,T06,T07,T08,T09")
    ap.add_argument("--views", default="0,1,2")
    ap.add_argument("--draws", type=int, default=5, help="keys per view (the figures are their medians)")
    ap.add_argument("--seed", type=int, default=0, help="scene seed (as the benchmark's) and root key")
    ap.add_argument("--checkpoint", default=None, help="release folder (default: the shipped one)")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    if args.draws < 1:
        raise ValueError(f"--draws must be >= 1; got {args.draws}")

    import jax
    from tqdm.auto import tqdm

    from envs import learned
    from envs.cameras import observe
    from envs.evaluate import parse_views
    from envs.instance import build_task
    from envs.policies import oracle_affordance
    from envs.tasks import parse_tasks

    cfg, predict = jitted_coarse_stage(args.checkpoint)
    root = jax.random.PRNGKey(args.seed)
    rows = []
    specs, views = parse_tasks(args.tasks), parse_views(args.views)
    for ti, spec in enumerate(tqdm(specs, desc="coarse accuracy", unit="task")):
        inst = build_task(spec.task_id, args.seed, "franka")
        for v in views:
            ob = observe(inst, v)
            obs = learned.model_observation(ob, cfg.goal)
            gt = oracle_affordance(inst, ob.cam_from_world)
            c_true = np.asarray(gt.contact[0], np.float64)
            g_true = np.asarray(gt.trajectory[0, -1], np.float64)
            per = [view_errors(predict(obs, jax.random.fold_in(jax.random.fold_in(root, ti * 100 + v), k)),
                               c_true, g_true) for k in range(args.draws)]
            rows.append({"task": spec.task_id, "view": v,
                         **{m: float(np.median([p[m] for p in per])) for m in METRICS}})
    per_task = {s.task_id: summarise([r for r in rows if r["task"] == s.task_id]) for s in specs}
    res = {"what": "coarse-stage errors on the benchmark scenes (cm, camera frame; medians over draws)",
           "config": vars(args), "per_task": per_task, "overall": summarise(rows), "rows": rows}
    if args.out:
        Path(args.out).write_text(json.dumps(res, indent=1))
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
