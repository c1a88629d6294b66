"""Does the contact predictor find the hand's traces in its inputs instead of the part?

A training sample's observation is the demonstration's contact frame with the hand removed. If the removal
leaves traces (a hand-shaped hole in the object mask, the hand's depth, a cv2-inpainting smear), a predictor can
learn to find them, and fails on test scenes, which have none. This script renders demonstration clips
(``envs.demos``, scene seeds disjoint from the benchmark's) and runs the coarse stage on the same frame built
five ways, from training-like (cv2 inpainting, the frame's depth with the hand, the object mask with the hand's
hole: what the datasets before the eleventh session held) to test-like (the hand-less render, its depth and its
full part mask: what the benchmark's scenes look like). Per variant it reports, medians over draws:

- ``to_hand_cm``: the best contact's pixel distance to the hand's mask, in cm at the hand's depth (0 = on the
  hand: where the demonstrator touched);
- ``to_grasp_cm``: the best contact (3D) to the part's true grasp point at the contact frame.

A predictor that needs the hand's traces is good in the first variant and poor in the last.

    python experiments/input_shortcut.py --tasks T01,T02,T04,T05,T06,T07,T08,T09 --seeds 1,2 [--checkpoint DIR]
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from pool_runs import write_json  # noqa: E402

CM_PER_M = 100.0
VARIANTS = ("train_like", "clean_depth", "clean_mask", "clean_depth_and_mask", "test_like")
# (rgb, depth, mask) of each variant: "cv2" / "clean" rgb; "hand" / "clean" depth; "holed" / "clean" mask
RECIPES = {"train_like": ("cv2", "hand", "holed"), "clean_depth": ("cv2", "clean", "holed"),
           "clean_mask": ("cv2", "hand", "clean"), "clean_depth_and_mask": ("cv2", "clean", "clean"),
           "test_like": ("clean", "clean", "clean")}


def variant_inputs(clip, seed: int) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(rgb, depth, mask) per variant for a demo clip's frame 0, with the stand-ins' depth and mask noise."""
    from vidbot_jax.extraction import noise

    depth_hand, rec = noise.metric_depth_standin(clip.depth[:1], np.random.default_rng(seed))
    # the hand-less frame gets the same scale error as frame 0 (as the dataset builder does)
    scale0 = noise.DepthNoiseConfig(scale_sigma=0.0)
    depth_clean, _ = noise.metric_depth_standin(clip.depth0_clean[None] * rec["frame_scales"][0],
                                                np.random.default_rng([seed, 1]), scale0)
    mask_holed, _ = noise.noisy_masks(clip.object_mask[:1], np.random.default_rng([seed, 2]))
    mask_clean, _ = noise.noisy_masks(clip.object_mask0_clean[None], np.random.default_rng([seed, 2]))
    hand, _ = noise.noisy_masks(clip.hand_mask[:1], np.random.default_rng([seed, 3]))
    rgbs = {"cv2": noise.inpaint_hand(clip.rgb[0], hand[0]), "clean": clip.rgb0_clean}
    depths = {"hand": depth_hand[0], "clean": depth_clean[0]}
    masks = {"holed": mask_holed[0], "clean": mask_clean[0]}
    return {v: (rgbs[r], depths[d], masks[m]) for v, (r, d, m) in RECIPES.items()}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="T01,T02,T04,T05,T06,T07,T08,T09")
    ap.add_argument("--seeds", default="1,2", help="demo seeds (scene seeds DEMO_SEED_OFFSET + seed)")
    ap.add_argument("--draws", type=int, default=3)
    ap.add_argument("--checkpoint", default=None, help="release folder (default: the shipped one)")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    if args.draws < 1:
        raise ValueError(f"--draws must be >= 1; got {args.draws}")

    import cv2
    import jax
    from coarse_accuracy import jitted_coarse_stage
    from tqdm.auto import tqdm

    from envs import demos
    from envs.instance import build_task
    from vidbot_jax import coarse

    cfg, predict = jitted_coarse_stage(args.checkpoint)
    tasks, seeds = args.tasks.split(","), [int(s) for s in args.seeds.split(",")]
    rows = []
    for t in tqdm(tasks, desc="input shortcut", unit="task"):
        for s in seeds:
            clip = demos.dataset_source(0, s, {"tasks": [t]})
            inst = build_task(t, demos.DEMO_SEED_OFFSET + s)
            cfw = clip.cam_from_world[0]
            grasp = cfw[:3, :3] @ inst.handle_world(clip.meta["motion"]["q0"])[0] + cfw[:3, 3]
            hand = clip.hand_mask[0]
            px_to_hand = cv2.distanceTransform((~hand).astype(np.uint8), cv2.DIST_L2, 5)
            cm_per_px = CM_PER_M * float(np.median(clip.depth[0][hand])) / float(clip.K[0, 0])
            h, w = hand.shape
            for name, (rgb, depth, mask) in variant_inputs(clip, s).items():
                r, d, K, m = rgb, depth, clip.K, mask
                if (h, w) != (cfg.goal.height, cfg.goal.width):
                    r, d, K, m = coarse.resize_observation(rgb, depth, clip.K, cfg.goal.height, cfg.goal.width,
                                                           mask)
                obs = coarse.make_observation(r, d, K, clip.instruction, mask=m, goal_cfg=cfg.goal)
                to_hand, to_grasp = [], []
                for k in range(args.draws):
                    c = np.asarray(predict(obs, jax.random.PRNGKey(1000 * s + k)).contact.best[0], np.float64)
                    uv = clip.K @ c
                    u = int(np.clip(round(uv[0] / uv[2]), 0, w - 1))
                    v = int(np.clip(round(uv[1] / uv[2]), 0, h - 1))
                    to_hand.append(float(px_to_hand[v, u]) * cm_per_px)
                    to_grasp.append(CM_PER_M * float(np.linalg.norm(c - grasp)))
                rows.append({"task": t, "seed": s, "variant": name, "to_hand_cm": float(np.median(to_hand)),
                             "to_grasp_cm": float(np.median(to_grasp))})
    by = collections.defaultdict(list)
    for r in rows:
        by[r["variant"]].append(r)
    summary = {v: {"n": len(by[v]), "median_to_hand_cm": float(np.median([r["to_hand_cm"] for r in by[v]])),
                   "on_hand_within_2cm": int(sum(r["to_hand_cm"] <= 2.0 for r in by[v])),
                   "median_to_grasp_cm": float(np.median([r["to_grasp_cm"] for r in by[v]]))}
               for v in VARIANTS if by[v]}
    res = {"what": "coarse contact on demo frames built training-like ... test-like (cm; medians over draws)",
           "config": vars(args), "recipes": RECIPES, "summary": summary, "rows": rows}
    if args.out:
        write_json(args.out, res)
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
