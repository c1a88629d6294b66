"""Does the fine stage follow its goal? The N samples' chords against the goal and the true path (no rollouts).

For each view of the paper protocol (Table 1's first trial key, as ``sample_paths.py`` draws it) this draws the
N samples of one ``predict`` call with the predicted goal and, with ``--true-goal``, a second time with the
*true chord* as the goal: the predicted contact plus the true path's displacement, which replaces the fine
model's goal condition and every J_goal candidate (``envs.learned.predict_observation(goal_point=...)``). Both
draws share the key, so they differ only in the goal. Per draw it reports (camera frame):

- the goal's own direction against the true chord (``goal_dir_cos``), its length against the true one
  (``goal_len_ratio``) and its cosine with the contact normal that J_normal uses (``goal_normal_cos``);
- the samples' chords (end point - start): their cosine with the true chord and with the normal, and their
  length against the true chord's and against the goal's (medians over the N; ``best_*``: the best-ranked one).

A fine stage that follows its goal has ``samples_goal_cos`` near 1 and ``samples_goal_len_ratio`` near 1 for
any goal; ``--ablation V3`` (no J_normal) and the weight factors separate the guidance terms from the network.
It takes no rollouts, so a view costs two ``predict`` calls (about 2.5 min each on a 2-core CPU).

    JAX_PLATFORMS=cpu MUJOCO_GL=egl python experiments/goal_following.py --tasks T02 --views 0,1,2 --true-goal

Prints one JSON line per view and a summary; ``--out`` writes all of it.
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
from sample_paths import add_weight_scale_args, release_config_with  # noqa: E402


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.maximum(n, 1e-12)


def chord_summary(trajectories: np.ndarray, contact: np.ndarray, goal: np.ndarray, normal: np.ndarray,
                  true_chord: np.ndarray) -> dict:
    """(N, H, 3) ranked samples (best first), the (3,) contact and goal they were drawn for, the (3,) contact
    normal and the (3,) true displacement (same frame, metres) -> the goal's and the samples' chord measures."""
    traj = np.asarray(trajectories, float)
    if traj.ndim != 3 or traj.shape[-1] != 3 or traj.shape[1] < 2:
        raise ValueError(f"trajectories must be (N, H >= 2, 3); got {traj.shape}")
    true_len = float(np.linalg.norm(true_chord))
    if not np.isfinite(true_len) or true_len <= 0:
        raise ValueError(f"true_chord must be a finite non-zero displacement; got {true_chord}")
    u, n = _unit(np.asarray(true_chord, float)), _unit(np.asarray(normal, float))
    gd = np.asarray(goal, float) - np.asarray(contact, float)
    g_len = float(np.linalg.norm(gd))
    ug = _unit(gd)
    ch = traj[:, -1] - traj[:, 0]
    lens = np.linalg.norm(ch, axis=1)
    uc = _unit(ch)
    cos, ncos, gcos = uc @ u, uc @ n, uc @ ug

    def med(x):
        return round(float(np.median(x)), 3)

    return {"goal_dir_cos": round(float(ug @ u), 3), "goal_len_ratio": round(g_len / true_len, 3),
            "goal_normal_cos": round(float(ug @ n), 3),
            "samples_true_cos": med(cos), "samples_len_ratio": med(lens / true_len), "samples_normal_cos": med(ncos),
            "samples_goal_cos": med(gcos),
            "samples_goal_len_ratio": med(lens / g_len) if g_len > 0 else None,
            "best_true_cos": round(float(cos[0]), 3), "best_len_ratio": round(float(lens[0] / true_len), 3)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="T02")
    ap.add_argument("--views", default="0,1,2")
    ap.add_argument("--seed", type=int, default=0, help="scene seed (Table 1's paper protocol: 0)")
    ap.add_argument("--checkpoint", default=None, help="release folder (default: the shipped one)")
    ap.add_argument("--ablation", default="full", help="full or a Table 2 variant (V1..V5)")
    ap.add_argument("--true-goal", action="store_true",
                    help="also draw with the predicted contact + the true displacement as the goal")
    add_weight_scale_args(ap)
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    from vidbot_jax.determinism import use_deterministic_gpu_ops

    use_deterministic_gpu_ops()  # before the first array operation starts JAX's backends

    import jax

    from envs.cameras import observe
    from envs.evaluate import paper_view_key, parse_views
    from envs.instance import build_task
    from envs.learned import predict_observation
    from envs.policies import oracle_affordance
    from envs.tasks import parse_tasks

    base_config = release_config_with(args)
    specs = parse_tasks(args.tasks)
    views = parse_views(args.views)
    root = jax.random.PRNGKey(args.seed)
    res: dict = {"what": "the fine stage's sample chords against its goal and the true path (no rollouts)",
                 "config": vars(args), "views": []}
    t0 = time.time()
    for spec in specs:
        inst = build_task(spec.task_id, args.seed, "franka")
        for v in views:
            obs = observe(inst, v)
            key = paper_view_key(root, spec.task_id, v)
            true = np.asarray(oracle_affordance(inst, obs.cam_from_world).trajectory[0])
            chord = true[-1] - true[0]
            row = {"task": spec.task_id, "view": v, "true_len_cm": round(float(np.linalg.norm(chord)) * 100, 1)}
            aff = predict_observation(obs, key, checkpoint=args.checkpoint, ablation=args.ablation,
                                      base_config=base_config)
            contact = np.asarray(aff.contact[0])
            row["contact_error_cm"] = round(float(np.linalg.norm(contact - true[0])) * 100, 1)
            draws = {"predicted_goal": aff}
            if args.true_goal:
                draws["true_goal"] = predict_observation(obs, key, checkpoint=args.checkpoint,
                                                         ablation=args.ablation, base_config=base_config,
                                                         goal_point=contact + chord)
            for name, a in draws.items():
                row[name] = chord_summary(np.asarray(a.trajectories[0]), np.asarray(a.contact[0]),
                                          np.asarray(a.goal[0]), np.asarray(a.normal[0]), chord)
            row["elapsed_s"] = round(time.time() - t0)
            res["views"].append(row)
            print(json.dumps(row), flush=True)
            if args.out:
                write_json(args.out, res)
    summary = {}
    for name in ("predicted_goal", "true_goal"):
        rows = [r[name] for r in res["views"] if name in r]
        if rows:
            summary[name] = {k: round(float(np.median([r[k] for r in rows if r[k] is not None])), 3)
                             for k in rows[0] if any(r[k] is not None for r in rows)}
    res["summary"] = {"views": len(res["views"]), **summary, "wall_s": round(time.time() - t0)}
    if args.out:
        write_json(args.out, res)
    print(json.dumps(res["summary"]))
    return res


if __name__ == "__main__":
    main()
