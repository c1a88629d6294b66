"""How well do the training labels themselves execute? An upper bound for any model of them.

Renders demonstration clips (``envs.demos``), extracts their labels with ground-truth depth and camera poses
(``vidbot_jax.extraction.labels.extract_labels``: no SfM or depth error, only what labelling a hand from video
costs: the hand centre is the median of its visible points, not the grasp point), and executes each label
trajectory from the true grasp point in the clip's own scene with the benchmark's executor (CPU MuJoCo).
A model that reproduced its labels exactly would score at most this.

    python experiments/label_execution.py --tasks T01,T04,T05,T06,T08,T09,T02 --seeds 3

Prints JSON (per rollout and per task: success, slip, peak grasp force).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="T01,T04,T05,T06,T08,T09,T02")
    ap.add_argument("--seeds", type=int, default=3, help="demonstration seeds 0..N-1 per task")
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--width", type=int, default=336)
    ap.add_argument("--out", default="", help="also write the JSON here")
    args = ap.parse_args(argv)

    from tqdm import tqdm

    from envs.demos import DemoConfig, make_demo
    from envs.executor import Affordance, ExecConfig, execute_cpu
    from envs.instance import build_task
    from envs.tasks import get_task
    from vidbot_jax.extraction.labels import extract_labels

    tasks = [get_task(t.strip()).task_id for t in args.tasks.split(",") if t.strip()]
    cfg = DemoConfig(num_frames=args.frames, height=args.height, width=args.width)
    rollouts = []
    for task, seed in tqdm([(t, s) for t in tasks for s in range(args.seeds)], desc="label execution"):
        clip = make_demo(task, seed, cfg)
        c = clip.meta["contact_frame"]
        lab = extract_labels(clip.depth[c:], clip.hand_mask[c:], clip.K, clip.cam_from_world[c:])
        inst = build_task(task, clip.meta["scene_seed"])
        cam = np.asarray(clip.cam_from_world[c])
        grasp, normal = inst.handle_world(clip.meta["dof"][c])
        normal = normal / np.linalg.norm(normal)
        aff = Affordance(contact=(cam[:3, :3] @ grasp + cam[:3, 3])[None].astype(np.float32),
                         approach=(-(cam[:3, :3] @ normal))[None].astype(np.float32),
                         trajectory=lab.trajectory[None].astype(np.float32))
        r = execute_cpu(inst, aff, cam, ExecConfig())
        rollouts.append({"task": task, "seed": seed, "success": bool(r.success[0]), "slip": bool(r.slip[0]),
                         "collision": bool(r.collision[0]), "dof_initial": float(inst.q0),
                         "dof_final": float(r.dof_final[0]), "max_force_n": float(r.max_force[0])})
    per_task = {}
    for t in tasks:
        rs = [r for r in rollouts if r["task"] == t]
        per_task[t] = {"n": len(rs), "success": sum(r["success"] for r in rs), "slip": sum(r["slip"] for r in rs),
                       "median_max_force_n": float(np.median([r["max_force_n"] for r in rs]))}
    out = {"what": "demonstration labels (GT depth and poses) executed from the true grasp point in their own scenes",
           "config": vars(args), "per_task": per_task,
           "success": sum(r["success"] for r in rollouts), "slip": sum(r["slip"] for r in rollouts),
           "n": len(rollouts), "rollouts": rollouts}
    text = json.dumps(out, indent=1)
    print(text)
    if args.out:
        Path(args.out).write_text(text)
    return out


if __name__ == "__main__":
    main()
