"""Every one of the model's N sampled trajectories per view, measured against the true path and executed.

Table 1 executes only the best-ranked of the N trajectories a ``predict`` call draws. This diagnostic asks
what the other N - 1 hold: for each view of the paper protocol (the first trial's key, as Table 1 draws it),
it executes all N ranked samples from the model's own contact (CPU MuJoCo, ``envs.executor.execute_cpu``) and
measures each one's displacement against the true path's (``envs.policies.oracle_affordance``):

- ``direction_cos``: the cosine between the sample's and the true path's chord (end point - start);
  ``normal_cos`` / ``true_normal_cos``: the sample's / the true chord's cosine with the contact normal that
  J_normal uses;
- ``length_ratio``: the chord lengths' ratio;
- ``path_deviation_cm``: the largest distance of the sample's waypoints from the true path, both started at the
  origin (``failure_split.path_deviation``);
- ``backtrack_cm``: how far the sample first moves against the true chord; ``along_cm`` / ``lateral_cm``: its
  progress along the true chord and its distance from the chord's line at every eighth of the horizon (and
  ``true_along_cm``, the true path's progress);
- the rollout's success, slip, collision, attachment, final DoF and peak grasp force;
- ``displacement_mm``: the sample's displacement itself, every fourth waypoint (whole mm);
- with ``--attach-from grasp_point,jaw_tips``, the rollout fields again under each further executor setting.

Per view it then reports whether the sample set holds a success at all (an oracle ranking's ceiling), the
rank of the first success, how well the ranking cost and the geometric errors separate the successes, and
whether the sample that another ranking rule (``vidbot_jax.ranking``: consensus, kinematic; over all N or
the k cheapest) would execute succeeds (``{rule}_pool{k}_success``).

    JAX_PLATFORMS=cpu MUJOCO_GL=egl python experiments/sample_paths.py --tasks T02,T07,T08 --out s.json

Prints JSON; ``--out`` also writes it (rewritten after every view, so a run cut short keeps what it measured).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from pool_runs import write_json  # noqa: E402

ARTICULATED = "T01,T02,T03,T04,T05,T06,T07,T08,T09"
ROLLOUT_FIELDS = ("success", "slip", "collision", "attached", "dof_final", "max_force")


WEIGHT_TERMS = ("goal", "collide", "normal")


def add_weight_scale_args(ap: argparse.ArgumentParser) -> None:
    """``--{goal,collide,normal}-weight-scale``: factors on the verb preset's guidance weights."""
    for term in WEIGHT_TERMS:
        ap.add_argument(f"--{term}-weight-scale", type=float, default=None,
                        help=f"factor on the verb preset's {term} weight (AffordanceConfig.{term}_weight_scale)")


def release_config_with(args, cost_options: dict | None = None):
    """The release's own AffordanceConfig with the given weight-scale arguments and cost options replaced, or
    None when nothing is replaced (predict then uses the release's settings as they are)."""
    import dataclasses

    from envs.learned import load_model

    scales = {f"{t}_weight_scale": getattr(args, f"{t}_weight_scale") for t in WEIGHT_TERMS
              if getattr(args, f"{t}_weight_scale") is not None}
    changes = cost_options or {}
    if not (scales or changes):
        return None
    cfg, _, _ = load_model(args.checkpoint)
    return dataclasses.replace(cfg, **scales, sampler=dataclasses.replace(
        cfg.sampler, cost_options=dataclasses.replace(cfg.sampler.cost_options, **changes)))


def sample_geometry(traj: np.ndarray, true_traj: np.ndarray, normal: np.ndarray) -> dict:
    """(H, 3) sampled and (H, 3) true trajectories and the (3,) contact normal (same frame, metres) -> the
    sample's displacement errors."""
    from failure_split import path_deviation

    dm, dg = traj - traj[0], true_traj - true_traj[0]
    cm, cg = dm[-1], dg[-1]
    lm, lg = float(np.linalg.norm(cm)), float(np.linalg.norm(cg))
    u = cg / max(lg, 1e-12)
    along = dm @ u  # (H,) progress along the true chord
    lateral = np.linalg.norm(dm - along[:, None] * u, axis=1)
    every = max(1, (len(dm) - 1) // 8)
    return {"direction_cos": float(np.dot(cm, cg) / max(lm * lg, 1e-12)),
            "normal_cos": float(np.dot(cm, normal) / max(lm * float(np.linalg.norm(normal)), 1e-12)),
            "true_normal_cos": float(np.dot(cg, normal) / max(lg * float(np.linalg.norm(normal)), 1e-12)),
            "length_ratio": lm / max(lg, 1e-12),
            "path_deviation_cm": 100.0 * path_deviation(dm, dg),
            "backtrack_cm": float(-100.0 * min(along.min(), 0.0)),
            "along_cm": [round(100.0 * float(a), 1) for a in along[::every]],
            "lateral_cm": [round(100.0 * float(a), 1) for a in lateral[::every]],
            "true_along_cm": [round(100.0 * float(a), 1) for a in (dg @ u)[::every]]}


RANKING_POOLS = (0, 5, 10, 20)  # vidbot_jax.ranking's other rules over all samples (0) or the k cheapest
OTHER_RANKINGS = ("consensus", "kinematic")


def ranking_picks(cost: np.ndarray, traj: np.ndarray) -> dict[str, int]:
    """(N,) costs and (N, H, 3) trajectories of one view -> the index of the sample each other ranking
    (``OTHER_RANKINGS`` x ``RANKING_POOLS``) would execute."""
    from vidbot_jax.ranking import rank_order

    return {f"{m}_pool{k}": int(rank_order(cost, traj, m, k)[0]) for m in OTHER_RANKINGS for k in RANKING_POOLS}


def displacement_mm(traj: np.ndarray, every: int = 4) -> list[list[int]]:
    """(H, 3) trajectory -> its displacement from the first waypoint at every ``every``-th waypoint and the last
    (camera frame, whole mm): enough to try other ranking rules on the record without re-running it."""
    d = traj - traj[0]
    idx = sorted(set(range(0, len(d), every)) | {len(d) - 1})
    return [[int(round(1000.0 * float(x))) for x in d[i]] for i in idx]


def view_summary(rows: list[dict], picks: dict[str, int] | None = None) -> dict:
    """One view's samples (ranked best first) -> whether any succeeds and what separates the successes;
    ``picks`` (name -> row index) adds whether another ranking's choice succeeds (``<name>_success``)."""
    succ = np.array([r["success"] for r in rows])
    out = {"n": len(rows), "successes": int(succ.sum()), "best_ranked_success": bool(succ[0]),
           **{f"{name}_success": bool(succ[i]) for name, i in (picks or {}).items()},
           "first_success_rank": int(np.argmax(succ)) if succ.any() else None,
           "right_direction": int(sum(r["direction_cos"] > 0.7 for r in rows)),
           "best_ranked_direction_cos": rows[0]["direction_cos"]}
    if succ.any() and not succ.all():
        for k in ("total_cost", "path_deviation_cm", "direction_cos"):
            v = np.array([r[k] for r in rows])
            out[f"median_{k}_success"] = float(np.median(v[succ]))
            out[f"median_{k}_failure"] = float(np.median(v[~succ]))
        for k in rows[0].get("costs", {}):  # the unweighted guidance terms (guidance.total_cost)
            v = np.array([r["costs"][k] for r in rows])
            out[f"median_cost_{k}_success"] = float(np.median(v[succ]))
            out[f"median_cost_{k}_failure"] = float(np.median(v[~succ]))
    return out


def main(argv=None) -> dict:
    from benchmark import attach_from_list, break_away_list, executor_variants

    from envs.executor import ExecConfig

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default=ARTICULATED)
    ap.add_argument("--views", default="0,1,2")
    ap.add_argument("--seed", type=int, default=0, help="scene seed (Table 1's paper protocol: 0)")
    ap.add_argument("--checkpoint", default=None, help="release folder (default: the shipped one)")
    ap.add_argument("--ablation", default="full", help="full or a Table 2 variant (V1..V5)")
    ap.add_argument("--normal-sign", default=None, choices=("waypoint", "trajectory"),
                    help="J_normal's sign choice instead of the release's (guidance.normal_cost)")
    ap.add_argument("--normal-soften", type=float, default=None,
                    help="J_normal's softening (metres) instead of the release's (guidance.normal_cost)")
    ap.add_argument("--collision-margin-m", type=float, default=None,
                    help="J_collide's margin in metres instead of the release's (guidance.collision_penalty)")
    add_weight_scale_args(ap)
    ap.add_argument("--attach-from", default=ExecConfig.attach_from, type=attach_from_list,
                    help="executor attach reference(s), comma-separated (ExecConfig.attach_from); the first fills "
                         "the record's outcome fields, each other one a sub-record per sample named after it")
    ap.add_argument("--break-away", default="on", type=break_away_list,
                    help="on, off or on,off (ExecConfig.break_away): with off the grasp never slips; each "
                         "attach reference x each value is one executor setting, named <attach>[_nobreak]")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    from vidbot_jax.determinism import use_deterministic_gpu_ops

    use_deterministic_gpu_ops()  # before the first array operation starts JAX's backends

    import jax

    from envs.cameras import observe
    from envs.evaluate import paper_view_key, parse_views
    from envs.executor import execute_cpu
    from envs.instance import build_task
    from envs.learned import predict_observation, to_env_affordance
    from envs.policies import oracle_affordance
    from envs.tasks import parse_tasks

    changes = {k: v for k, v in (("normal_sign", args.normal_sign), ("normal_soften", args.normal_soften),
                                 ("collision_margin_m", args.collision_margin_m)) if v is not None}
    base_config = release_config_with(args, changes)
    settings = {name.removeprefix("attach_"): ExecConfig(attach_from=a, break_away=b)
                for name, a, b in executor_variants(args)}
    specs = parse_tasks(args.tasks)
    views = parse_views(args.views)
    root = jax.random.PRNGKey(args.seed)
    res: dict = {"what": "all N ranked samples per view, measured against the true path and executed (CPU)",
                 "config": vars(args), "views": []}
    t0 = time.time()
    for spec in specs:
        inst = build_task(spec.task_id, args.seed, "franka")
        for v in views:
            obs = observe(inst, v)
            view_key = paper_view_key(root, spec.task_id, v)
            aff = predict_observation(obs, view_key, trials=1, checkpoint=args.checkpoint,
                                      ablation=args.ablation, base_config=base_config)
            n = int(np.shape(aff.trajectories)[1])
            env_aff = to_env_affordance(aff, top_k=n)  # all N ranked samples from the view's contact
            traj = np.asarray(env_aff.trajectory)  # (N, H, 3)
            normal = -np.asarray(env_aff.approach[0])
            runs = {m: execute_cpu(inst, env_aff, np.asarray(obs.cam_from_world), cfg) for m, cfg in settings.items()}
            modes = list(settings)
            outcome = {k: np.asarray(getattr(runs[modes[0]], k)) for k in ROLLOUT_FIELDS}
            also = {m: {k: np.asarray(getattr(runs[m], k)) for k in ROLLOUT_FIELDS} for m in modes[1:]}
            gt = np.asarray(oracle_affordance(inst, obs.cam_from_world, H=traj.shape[1]).trajectory[0])
            cost = np.asarray(aff.total_cost[0])
            terms = {k: np.asarray(v[0]) for k, v in aff.costs.items()}
            rows = [{"rank": j, "total_cost": float(cost[j]), "costs": {k: float(v[j]) for k, v in terms.items()},
                     **sample_geometry(traj[j], gt, normal), "displacement_mm": displacement_mm(traj[j]),
                     **{k: v[j].item() for k, v in outcome.items()},
                     **{m: {k: v[j].item() for k, v in o.items()} for m, o in also.items()}} for j in range(n)]
            summ = view_summary(rows, ranking_picks(cost, traj))
            for m, o in also.items():  # the same samples under another executor setting
                summ[f"{m}_successes"] = int(o["success"].sum())
                summ[f"{m}_best_ranked_success"] = bool(o["success"][0])
                summ[f"{m}_attached"] = int(o["attached"].sum())
            res["views"].append({"task": spec.task_id, "view": v, **summ, "samples": rows})
            print(json.dumps({"task": spec.task_id, "view": v, **summ, "elapsed_s": round(time.time() - t0)}),
                  flush=True)
            if args.out:
                write_json(args.out, res)
    vs = res["views"]
    res["overall"] = {"views": len(vs), "best_ranked_success": sum(v["best_ranked_success"] for v in vs),
                      "views_with_a_success": sum(v["successes"] > 0 for v in vs),
                      **{f"{m}_pool{k}_success": sum(v[f"{m}_pool{k}_success"] for v in vs)
                         for m in OTHER_RANKINGS for k in RANKING_POOLS},
                      "samples": sum(v["n"] for v in vs), "sample_successes": sum(v["successes"] for v in vs),
                      **{f"{m}_{k}": sum(v[f"{m}_{k}"] for v in vs) for m in list(settings)[1:]
                         for k in ("successes", "best_ranked_success", "attached")},
                      "wall_s": round(time.time() - t0)}
    if args.out:
        write_json(args.out, res)
    print(json.dumps(res["overall"]))
    return res


if __name__ == "__main__":
    main()
