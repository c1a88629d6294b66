"""Where do the model's Table 1 failures come from: the contact point or the trajectory?

For each trial of the paper protocol (the shipped model's best-ranked affordance of a view), executes four
affordances in the same scene (CPU MuJoCo or MJX), swapping the model's parts for the ground truth's
(``envs.policies.oracle_world``: the handle point, its inward normal, the part's true path):

- ``model``: the model's contact, approach and trajectory (the Table 1 rollout);
- ``gt_contact``: the true contact and approach, the model's trajectory (its displacement from its first
  waypoint; the executor always moves the grasp point by ``tau_h - tau_1``);
- ``gt_trajectory``: the model's contact and approach, the true path's displacement;
- ``oracle``: both true;
- ``true_depth_contact``: the model's contact slid along its camera ray to the true grasp point's depth (the
  model's pixel, the true depth), with the model's approach and trajectory: what the contact's depth error
  alone costs (the coarse read-out lifts the contact pixel with a window median of the observed depth, which
  on a protruding handle reads the panel behind it; a grasp commanded behind the handle presses on it).

Also reports, per trial, the contact error (cm), the approach error (degrees) and the trajectory's displacement
error against the true path (waypoint-wise: largest and end-point; geometric: the largest distance from the true
path; cm; see :func:`errors`), all in the observation camera frame.

    python experiments/failure_split.py --tasks T01,T04,T05,T06,T08,T09 --views 0,1,2 --trials 1 --backend cpu

Prints JSON (per task and overall: successes of each variant, median errors); ``--out`` also writes it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))  # pool_runs, also when imported

from pool_runs import write_json  # noqa: E402

VARIANTS = ("model", "gt_contact", "gt_trajectory", "oracle", "true_depth_contact")


def swap(model_aff, gt_aff, variant: str):
    """The affordance of ``variant`` (batch of 1, camera frame) from the model's and the ground truth's."""
    from envs.executor import Affordance

    if variant == "model":
        return model_aff
    if variant == "oracle":
        return gt_aff
    m_c, m_a, m_t = (np.asarray(x, np.float32) for x in (model_aff.contact, model_aff.approach,
                                                          model_aff.trajectory))
    g_c, g_a, g_t = (np.asarray(x, np.float32) for x in (gt_aff.contact, gt_aff.approach, gt_aff.trajectory))
    if variant == "gt_contact":  # the model's displacement, started from the true contact
        return Affordance(g_c, g_a, m_t - m_t[:, :1] + g_c[:, None])
    if variant == "gt_trajectory":
        return Affordance(m_c, m_a, g_t - g_t[:, :1] + m_c[:, None])
    if variant == "true_depth_contact":  # same pixel, the true depth; the model's displacement from there
        c = m_c * (g_c[:, 2:3] / m_c[:, 2:3])
        return Affordance(c, m_a, m_t - m_t[:, :1] + c[:, None])
    raise ValueError(f"variant must be one of {VARIANTS}; got {variant!r}")


def path_deviation(path: np.ndarray, ref: np.ndarray) -> float:
    """Largest distance (same units) of a (H, 3) ``path``'s waypoints from the (M, 3) polyline ``ref``: the
    geometric error, blind to how the path is paced along the way (the waypoint-wise error is not)."""
    a, b = ref[:-1], ref[1:]
    ab = b - a
    t = np.einsum("hmk,mk->hm", path[:, None] - a[None], ab) / np.maximum(np.einsum("mk,mk->m", ab, ab), 1e-18)
    closest = a[None] + np.clip(t, 0.0, 1.0)[..., None] * ab[None]
    return float(np.max(np.min(np.linalg.norm(path[:, None] - closest, axis=-1), axis=1)))


def errors(model_aff, gt_aff) -> dict:
    """Contact (cm), approach (deg) and displacement errors (cm) of a batch-of-1 affordance: waypoint-wise
    (largest, end) and geometric (largest distance from the true path, both started at the origin)."""
    mc, gc = np.asarray(model_aff.contact[0], np.float64), np.asarray(gt_aff.contact[0], np.float64)
    ma, ga = np.asarray(model_aff.approach[0], np.float64), np.asarray(gt_aff.approach[0], np.float64)
    mt, gt = np.asarray(model_aff.trajectory[0], np.float64), np.asarray(gt_aff.trajectory[0], np.float64)
    if mt.shape != gt.shape:
        raise ValueError(f"trajectory shapes differ: model {mt.shape}, ground truth {gt.shape}")
    dm, dg = mt - mt[0], gt - gt[0]
    cos = np.dot(ma, ga) / max(np.linalg.norm(ma) * np.linalg.norm(ga), 1e-12)
    return {"contact_cm": float(100 * np.linalg.norm(mc - gc)),
            "approach_deg": float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))),
            "displacement_max_cm": float(100 * np.max(np.linalg.norm(dm - dg, axis=1))),
            "displacement_end_cm": float(100 * np.linalg.norm(dm[-1] - dg[-1])),
            "path_deviation_cm": float(100 * path_deviation(dm, dg)),
            "path_length_ratio": float(np.linalg.norm(dm[-1]) / max(np.linalg.norm(dg[-1]), 1e-9))}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", default="vidbot")
    ap.add_argument("--tasks", default="T01,T02,T03,T04,T05,T06,T07,T08,T09")
    ap.add_argument("--views", default="0,1,2")
    ap.add_argument("--trials", type=int, default=1, help="independent draws per view (the paper protocol: 5)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", default="cpu", choices=("cpu", "mjx"))
    ap.add_argument("--checkpoint", default=None, help="release folder (default: the shipped one)")
    ap.add_argument("--no-render", action="store_true",
                    help="blank images (privileged policies: oracle, still, line)")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    if args.checkpoint:
        import os

        os.environ["VIDBOT_CHECKPOINT"] = args.checkpoint

    from envs.evaluate import collect_trials, run_trials
    from envs.policies import oracle_affordance
    from envs.tasks import parse_tasks

    rows = []

    def split_task(task_id: str) -> None:
        trials = collect_trials(args.policy, tasks=task_id, trials=args.trials, views=args.views, seed=args.seed,
                                render=not args.no_render)
        gts = [oracle_affordance(t.instance, t.cam_from_world, H=int(np.shape(t.aff.trajectory)[-2]))
               for t in trials]
        results = {}
        for v in VARIANTS:
            swapped = [dataclasses.replace(t, aff=swap(t.aff, g, v)) for t, g in zip(trials, gts, strict=True)]
            results[v] = run_trials(swapped, backend=args.backend)
        for i, (t, g) in enumerate(zip(trials, gts, strict=True)):
            rows.append({"task": t.task_id, "view": t.view, "trial": t.trial, **errors(t.aff, g),
                         **{f"{v}_success": bool(results[v][i]["success"]) for v in VARIANTS},
                         **{f"{v}_slip": bool(results[v][i]["slip"]) for v in VARIANTS}})

    def summary(rs):
        out = {"n": len(rs)}
        for v in VARIANTS:
            out[f"{v}_success"] = int(sum(r[f"{v}_success"] for r in rs))
            out[f"{v}_slip"] = int(sum(r[f"{v}_slip"] for r in rs))
        for k in ("contact_cm", "approach_deg", "displacement_max_cm", "displacement_end_cm", "path_deviation_cm",
                  "path_length_ratio"):
            out[f"median_{k}"] = float(np.median([r[k] for r in rs]))
        return out

    def report() -> dict:
        tasks = sorted({r["task"] for r in rows})
        res = {"what": "model failures split by swapping in the true contact or the true trajectory",
               "config": vars(args), "per_task": {tk: summary([r for r in rows if r["task"] == tk]) for tk in tasks},
               "overall": summary(rows), "rows": rows}
        if args.out:  # rewritten after every task, so that a run cut short keeps what it measured
            write_json(args.out, res)
        return res

    # the tasks one after the other (the model's CPU predict takes minutes per view)
    for spec in parse_tasks(args.tasks):
        split_task(spec.task_id)
        res = report()
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
