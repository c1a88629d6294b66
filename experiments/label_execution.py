"""How well do the training labels themselves execute? An upper bound for any model of them.

Renders demonstration clips (``envs.demos``), extracts their labels with ground-truth depth and camera poses
(``vidbot_jax.extraction.labels.extract_labels``: no SfM or depth error, only what labelling a hand from video
costs: the hand centre is the median of its visible points, not the grasp point), and executes each label
trajectory from the true grasp point in the clip's own scene with the benchmark's executor (CPU MuJoCo).
A model that reproduced its labels exactly would score at most this.

    python experiments/label_execution.py --tasks T01,T04,T05,T06,T08,T09,T02 --seeds 3 [--trajectory part]
    python experiments/label_execution.py --pipeline --seeds 10       # labels as `vidbot build-dataset` takes them

Prints JSON (per rollout and per task: success, slip, peak grasp force, and the label's geometric error: its
largest distance from the grasp point's true path, both started at the origin). With ``--pipeline`` every rollout
also carries the clip's quality measures (``extraction.quality.assess``), and ``by_quality`` tells, for each
measure, how it ranks with the label's error and how the labels on its better half execute against the worse
half: whether a stricter filter on it would have kept better labels (§3.2 filters by the final loss).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


# the measures of `extraction.quality.assess` recorded per clip, each with the direction that is better
QUALITY_MEASURES = {"quality": "low", "rmse_rel": "low", "log_ds_std": "low", "landmark_mad": "low",
                    "refined_frame_fraction": "high", "hand_frame_fraction": "high", "ref_consistent": "high"}


def true_grasp_path(inst, dofs: np.ndarray, cam_from_world: np.ndarray, per_frame: int = 8) -> np.ndarray:
    """(M, 3) path of the oracle grasp point (camera frame, metres) over a demo's per-frame DoFs ``dofs``,
    interpolated ``per_frame`` times between frames so the polyline follows a hinge's arc."""
    qs = np.concatenate([np.linspace(a, b, per_frame, endpoint=False) for a, b in zip(dofs[:-1], dofs[1:], strict=True)]
                        + [dofs[-1:]])
    pts = np.stack([inst.handle_world(float(q))[0] for q in qs])
    return pts @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]


def rank_correlation(x: np.ndarray, y: np.ndarray) -> float:
    """Spearman's rank correlation (tied values share their mean rank; nan below 3 points or for a constant
    input, where no ranking exists)."""
    from scipy.stats import rankdata

    if len(x) < 3:
        return float("nan")
    rx, ry = rankdata(x), rankdata(y)
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def by_quality(rollouts: list[dict]) -> dict:
    """Per quality measure: its rank correlation with the label's path deviation (positive: the measure grows
    with the error), and success / slip / median deviation of the better and the worse half of the clips.

    The halves are split at the median, moved to the nearest edge of a run of tied values so that no value lies
    in both (with many ties they are unequal); a measure with a single value has no halves (``"constant"``).
    """
    out = {}
    for name, better in QUALITY_MEASURES.items():
        rs = [(r, r["quality"][name]) for r in rollouts if r["quality"].get(name) is not None]
        if len(rs) < 2:
            continue
        v = np.array([x for _, x in rs], np.float64)
        d = np.array([r["path_deviation_cm"] for r, _ in rs])
        key = v if better == "low" else -v
        order = np.argsort(key, kind="stable")
        edges = [k for k in range(1, len(v)) if key[order[k - 1]] != key[order[k]]]
        entry = {"better": better, "rank_corr_with_deviation": rank_correlation(v, d), "constant": not edges}
        if edges:
            k = min(edges, key=lambda e: abs(e - len(v) / 2))
            entry |= {h: {"n": len(ix), "success": int(sum(rs[i][0]["success"] for i in ix)),
                          "slip": int(sum(rs[i][0]["slip"] for i in ix)),
                          "median_path_deviation_cm": float(np.median(d[ix])),
                          "measure_range": [float(v[ix].min()), float(v[ix].max())]}
                      for h, ix in (("better_half", order[:k]), ("worse_half", order[k:]))}
        out[name] = entry
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="T01,T04,T05,T06,T08,T09,T02")
    ap.add_argument("--seeds", type=int, default=3, help="demonstration seeds 0..N-1 per task")
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--width", type=int, default=336)
    ap.add_argument("--trajectory", default="hand", choices=("hand", "part"),
                    help="LabelConfig.trajectory_source: the hand centre's path (the original) or the held part "
                         "point's path under the part's tracked motion")
    ap.add_argument("--pipeline", action="store_true",
                    help="labels from the dataset builder's full extraction (noisy depth and mask stand-ins, SfM, "
                         "eq. 1-2; `vidbot build-dataset --source demos`, clip seeds from --seed) instead of GT "
                         "depth and poses")
    ap.add_argument("--seed", type=int, default=0, help="--pipeline: the dataset's root seed")
    ap.add_argument("--close-to-stop", action="store_true",
                    help="closing demonstrations push the part shut against its stop (DemoConfig.close_to_stop)")
    ap.add_argument("--out", default="", help="also write the JSON here")
    args = ap.parse_args(argv)

    from failure_split import path_deviation
    from tqdm import tqdm

    from envs.demos import DemoConfig, dataset_source, make_demo
    from envs.executor import Affordance, ExecConfig, execute_cpu
    from envs.instance import build_task
    from envs.tasks import get_task
    from vidbot_jax.data import build
    from vidbot_jax.extraction.labels import LabelConfig, extract_labels

    tasks = [get_task(t.strip()).task_id for t in args.tasks.split(",") if t.strip()]
    options = {"num_frames": args.frames, "height": args.height, "width": args.width,
               "close_to_stop": args.close_to_stop}
    cfg = DemoConfig(**options)
    rollouts, skipped = [], []
    for task, seed in tqdm([(t, s) for t in tasks for s in range(args.seeds)], desc="label execution"):
        if args.pipeline:
            # clip `seed` of a one-task demos dataset: exactly what `vidbot build-dataset` would label
            bcfg = build.BuildConfig(num_clips=args.seeds, seed=args.seed, source="demos", pycolmap_fraction=0.0,
                                     source_options=options | {"tasks": [task]}, label_trajectory=args.trajectory)
            res = build.process_clip(seed, bcfg)
            if res["status"] != "ok":
                skipped.append({"task": task, "seed": seed, "reason": res.get("reason"), "detail": res.get("detail")})
                continue
            clip = dataset_source(seed, build.clip_seeds(args.seed, seed)[0], options | {"tasks": [task]})
            c = clip.meta.get("trimmed_to_contact", 0)
            traj, source = res["sample"]["trajectory"], res["meta"]["extraction"]["label_source"]
            quality = {k: res["meta"]["quality"][k] for k in QUALITY_MEASURES}
        else:
            clip = make_demo(task, seed, cfg)
            c = clip.meta["contact_frame"]
            lab = extract_labels(clip.depth[c:], clip.hand_mask[c:], clip.K, clip.cam_from_world[c:],
                                 cfg=LabelConfig(trajectory_source=args.trajectory), object_mask=clip.object_mask[c:])
            traj, source = lab.trajectory, lab.source
            quality = None
        inst = build_task(task, clip.meta["scene_seed"])
        # the observation (contact) frame's camera: frame 0 of a trimmed pipeline clip, frame c of a full one
        cam = np.asarray(clip.cam_from_world[0 if args.pipeline else c])
        grasp, normal = inst.handle_world(clip.meta["dof"][c])
        normal = normal / np.linalg.norm(normal)
        aff = Affordance(contact=(cam[:3, :3] @ grasp + cam[:3, 3])[None].astype(np.float32),
                         approach=(-(cam[:3, :3] @ normal))[None].astype(np.float32),
                         trajectory=np.asarray(traj, np.float32)[None])
        r = execute_cpu(inst, aff, cam, ExecConfig())
        true_path = true_grasp_path(inst, np.asarray(clip.meta["dof"])[c:], cam)
        label = np.asarray(traj, np.float64)
        rollouts.append({"task": task, "seed": seed, "source": source, "success": bool(r.success[0]),
                         "slip": bool(r.slip[0]),
                         "collision": bool(r.collision[0]), "dof_initial": float(inst.q0),
                         "dof_final": float(r.dof_final[0]), "max_force_n": float(r.max_force[0]),
                         "path_deviation_cm": 100 * path_deviation(label - label[0], true_path - true_path[0])}
                        | ({} if quality is None else {"quality": quality}))
    per_task = {}
    for t in tasks:
        rs = [r for r in rollouts if r["task"] == t]
        per_task[t] = {"n": len(rs), "success": sum(r["success"] for r in rs), "slip": sum(r["slip"] for r in rs),
                       "median_max_force_n": float(np.median([r["max_force_n"] for r in rs]))}
    labels_from = "the dataset builder's extraction" if args.pipeline else "GT depth and poses"
    out = {"what": f"demonstration labels ({labels_from}) executed from the true grasp point in their own scenes",
           "config": vars(args), "per_task": per_task,
           "success": sum(r["success"] for r in rollouts), "slip": sum(r["slip"] for r in rollouts),
           "n": len(rollouts), "skipped": skipped,
           "median_path_deviation_cm": float(np.median([r["path_deviation_cm"] for r in rollouts]))
           if rollouts else None}
    if args.pipeline:
        out["by_quality"] = by_quality(rollouts)
    out["rollouts"] = rollouts
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return out


if __name__ == "__main__":
    main()
