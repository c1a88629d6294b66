"""The contact-normal estimator's angle error on the benchmark's scenes, per task and window size. JSON.

    python experiments/contact_normal_error.py [--tasks T02,T04,T05,T06,T09] [--seed 3] [--instances 2]
        [--views 4] [--windows 7,15,31] [--radii 0] [--jitter 0.01] [--samples 16] [--size 128x224]
        [--contacts true|predicted] [--checkpoint DIR] [--draws 1]

For each task instance and random view of the extended protocol (``envs.protocol.draw_views``), the true grasp
point is taken as the contact. ``--samples`` points scattered around it (Gaussian, std ``--jitter`` metres)
stand in for the contact predictor's samples. ``guidance.estimate_contact_normal`` then runs on the depth at
the size the model sees (``--size``: the goal predictor's input, 128 x 224 for the shipped release, resized as
``envs.learned.model_observation`` does; ``render``: the rendered 256 x 448), and the result is compared
with the part's true outward normal at the grasp point. Both are in the camera
frame, and the error is sign-free (J_normal is sign-invariant): the angle between the two lines, in degrees.
Each setting is a window (pixels) and a radius (metres; 0: the whole window), keyed ``"<window>/<radius>"``.

The predictions use ``AffordanceConfig.normal_window`` (7 px) and ``normal_radius`` (0). The estimated
normal sets J_normal's direction, the grasp frame of J_collide's hand points, and the executor's approach
(``envs.learned``: approach = -normal). With ``--contacts true`` (the default) the contact is privileged (the
true grasp point), so this measures the estimator, not the contact predictor.

``--contacts predicted`` instead runs a release's coarse stage (``--checkpoint``, default the shipped one;
``--draws`` keys per view) on the model's observation (``envs.learned.model_observation``, so ``--size`` is
the release's goal-predictor input and ``--jitter`` / ``--samples`` do not apply) and takes the normal from
its contact samples and their ``depth_found`` mask, as ``affordance.predict`` does. The error is still
against the part's true normal at the grasp point (the normal of the face the gripper should approach), and
each draw also records how far the best contact is from the grasp point; ``"near"`` pools the draws whose
best contact is within ``--near`` metres of it.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def angle_stats(errors_deg: list[float]) -> dict:
    e = np.asarray(errors_deg)
    return {"median_deg": float(np.median(e)), "mean_deg": float(np.mean(e)), "max_deg": float(np.max(e)),
            "within_10_deg": float(np.mean(e <= 10.0)), "n": len(e)}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", default="T02,T04,T05,T06,T09", help="comma-separated task ids (articulated)")
    ap.add_argument("--seed", type=int, default=3, help="instance seeds seed * 1000 + i (envs.protocol)")
    ap.add_argument("--instances", type=int, default=2)
    ap.add_argument("--views", type=int, default=4, help="random views per instance")
    ap.add_argument("--windows", default="7,15,31", help="odd window sizes in pixels")
    ap.add_argument("--radii", default="0", help="radii in metres (0: the whole window)")
    ap.add_argument("--jitter", type=float, default=0.01, help="std (m) of the contact samples around the grasp")
    ap.add_argument("--samples", type=int, default=16, help="contact samples per view")
    ap.add_argument("--gripper", default="franka")
    ap.add_argument("--size", default="128x224", help="HxW of the depth the normal is taken from, or 'render'")
    ap.add_argument("--contacts", default="true", choices=("true", "predicted"),
                    help="true: samples around the true grasp point; predicted: the release's contact samples")
    ap.add_argument("--checkpoint", default=None, help="release folder for --contacts predicted")
    ap.add_argument("--draws", type=int, default=1, help="coarse-stage keys per view (--contacts predicted)")
    ap.add_argument("--near", type=float, default=0.05, help="m: best contact this close to the grasp = 'near'")
    args = ap.parse_args(argv)
    predicted = args.contacts == "predicted"
    if predicted and args.draws < 1:
        raise SystemExit(f"--draws must be >= 1; got {args.draws}")
    size = None
    if args.size != "render":
        try:
            size = tuple(int(x) for x in args.size.lower().split("x"))
        except ValueError:
            size = ()
        if len(size) != 2 or min(size) < 8:
            raise SystemExit(f"--size: HxW (e.g. 128x224) or 'render' expected; got {args.size}")
    if predicted and args.size != "128x224":
        raise SystemExit("--size does not apply to --contacts predicted (the release's input size is used)")
    if args.jitter < 0 or args.samples < 1 or args.views < 1:
        raise SystemExit("--jitter must be >= 0, --samples and --views >= 1")

    import jax.numpy as jnp
    from tqdm.auto import tqdm

    from vidbot_jax.guidance import check_normal_neighbourhood

    # "window/radius" -> (window px, radius m)
    settings = {f"{int(w)}/{float(r):g}": (int(w), float(r)) for w in args.windows.split(",")
                for r in args.radii.split(",")}
    try:
        for w, r in settings.values():
            check_normal_neighbourhood(w, r)
    except ValueError as e:
        raise SystemExit(f"--windows / --radii: {e}") from None

    from envs.cameras import observe
    from envs.instance import build_task
    from envs.protocol import draw_views, instance_seeds
    from envs.tasks import parse_tasks
    from vidbot_jax.coarse import resize_observation
    from vidbot_jax.guidance import estimate_contact_normal

    if predicted:
        import jax
        from coarse_accuracy import jitted_coarse_stage

        from envs import learned

        cfg, coarse_stage = jitted_coarse_stage(args.checkpoint)
        root = jax.random.PRNGKey(args.seed)
    n_draws = 0  # coarse-stage keys fold_in(root, n), one per draw, over the whole run
    rng = np.random.default_rng(args.seed)
    specs = parse_tasks(args.tasks)
    seeds = instance_seeds(args.seed, args.instances)
    errors: dict[str, dict[str, list[float]]] = {s.task_id: {key: [] for key in settings} for s in specs}
    near: dict[str, dict[str, list[float]]] = {s.task_id: {key: [] for key in settings} for s in specs}
    contact_cm: dict[str, list[float]] = {s.task_id: [] for s in specs}
    bar = tqdm(total=len(specs) * len(seeds), desc="render + estimate", unit="instance")
    for spec in specs:
        for iseed in seeds:
            inst = build_task(spec.task_id, iseed, args.gripper)
            grasp, normal = inst.handle_world()
            for view, _ in draw_views(inst, args.views):
                obs = observe(inst, view)
                T = np.asarray(obs.cam_from_world, np.float64)
                c, n = T[:3, :3] @ grasp + T[:3, 3], T[:3, :3] @ normal
                n = n / np.linalg.norm(n)
                if predicted:
                    mobs = learned.model_observation(obs, cfg.goal)
                    depth, K = mobs.depth[0], mobs.K[0]  # model_observation is a batch of one
                    draws = []
                    for _ in range(args.draws):
                        pc = coarse_stage(mobs, jax.random.fold_in(root, n_draws)).contact
                        n_draws += 1
                        draws.append((pc.points[0], pc.depth_found[0], np.asarray(pc.best[0], np.float64)))
                else:
                    pts = c + args.jitter * rng.standard_normal((args.samples, 3))
                    depth, K = obs.depth, obs.K
                    if size is not None and tuple(depth.shape) != size:
                        _, depth, K, _ = resize_observation(obs.rgb, depth, K, size[0], size[1])
                    draws = [(jnp.asarray(pts, jnp.float32), None, c)]
                depth, K = jnp.asarray(depth), jnp.asarray(K)
                for pts, valid, best in draws:
                    dist = float(np.linalg.norm(best - c))
                    contact_cm[spec.task_id].append(100.0 * dist)
                    for key, (w, r) in settings.items():
                        est = np.asarray(estimate_contact_normal(depth, K, pts, valid, window=w, radius=r),
                                         np.float64)
                        cos = abs(float(est @ n)) / max(float(np.linalg.norm(est)), 1e-12)
                        err = float(np.degrees(np.arccos(min(cos, 1.0))))
                        errors[spec.task_id][key].append(err)
                        if dist <= args.near:
                            near[spec.task_id][key].append(err)
            bar.update(1)
    bar.close()
    pooled = {key: sum((per[key] for per in errors.values()), []) for key in settings}
    out = {"config": vars(args),
           "per_task": {t: {key: angle_stats(e) for key, e in per.items()} for t, per in errors.items()},
           "all": {key: angle_stats(e) for key, e in pooled.items()}}
    if predicted:
        pooled_near = {key: sum((per[key] for per in near.values()), []) for key in settings}
        all_cm = sum(contact_cm.values(), [])
        out["best_contact_cm"] = {t: float(np.median(v)) for t, v in contact_cm.items()} | {
            "all": float(np.median(all_cm))}
        out["near"] = {key: angle_stats(e) if e else {"n": 0} for key, e in pooled_near.items()}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
