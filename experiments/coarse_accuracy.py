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
  trajectory is asked to do, independent of where it starts;
- ``contact_pixel_depth_cm`` / ``contact_window_front_cm``: the best contact pixel's own depth, and the
  nearest depth in the read-out window around it (``ReadoutConfig.depth_window``), minus the true point's
  (> 0: behind it);
- ``contact_box_u`` / ``true_box_u``: the horizontal position of the best contact's pixel / the true grasp
  point's pixel in the object's box (0: its left edge, 1: its right edge), and ``box_u_error``, the distance
  between the two (in box widths): a contact predictor that puts its mass on one side of the part whatever
  the handle shows up here.

Each figure is the median over ``--draws`` keys per view. Prints JSON (per view, per task, overall); ``--out``
writes it, and ``--figure`` writes a PNG of every view (first draw): the part mask tinted, the contact samples
(yellow), the best contact (red ring) and the true grasp point (green cross).

``--protocol paper`` (default) takes the paper protocol's views of the scene ``--seed``; ``--protocol
extended`` takes ``--instances`` instances (seeds ``seed * 1000 + i``) with ``--views-per-instance`` random
views each (``envs.protocol.draw_views``, as the extended benchmark draws them).

    python experiments/coarse_accuracy.py --tasks T01,T02,T03,T04,T05,T06,T07,T08,T09 --draws 5
    python experiments/coarse_accuracy.py --protocol extended --seed 3 --instances 2 --views-per-instance 4 \
        --tasks T02,T04,T05,T06,T09 --figure contacts.png
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))  # pool_runs, also when imported

from pool_runs import write_json  # noqa: E402

CM_PER_M = 100.0
KEYS_PER_TASK = 100  # view keys fold_in(root, task index * KEYS_PER_TASK + view key index)


def view_errors(pred, contact_true: np.ndarray, goal_true: np.ndarray, K: np.ndarray, bbox: np.ndarray,
                depth: np.ndarray | None = None, window: int = 5) -> dict:
    """Errors (cm) of one batch-of-1 ``CoarsePrediction`` against the true grasp point and end point (3,), and
    the in-box positions (box widths) of the best contact and the grasp point; ``K`` (3, 3), ``bbox`` (4,) and
    the optional ``depth`` (H, W) metres are the model observation's. With ``depth``, also the best contact
    pixel's own depth and the nearest depth in the ``window`` x ``window`` pixels around it, each minus the true
    point's (cm; > 0: behind it), to tell a contact pixel off a protruding handle from a read-out that looks past
    it."""
    cb = np.asarray(pred.contact.best[0], np.float64)
    cps = np.asarray(pred.contact.points[0], np.float64)
    gb = np.asarray(pred.goal.best[0], np.float64)
    on_ray = cb * (contact_true[2] / cb[2])
    u0, _, u1, _ = (float(x) for x in np.asarray(bbox, np.float64))
    box_u = (float(pred.contact.best_uv[0][0]) - u0) / max(u1 - u0, 1e-6)
    p = np.asarray(K, np.float64) @ contact_true
    true_u = (p[0] / p[2] - u0) / max(u1 - u0, 1e-6)
    return {"contact_box_u": box_u, "true_box_u": float(true_u), "box_u_error": abs(box_u - float(true_u)),
            "contact_cm": CM_PER_M * float(np.linalg.norm(cb - contact_true)),
            "contact_lateral_cm": CM_PER_M * float(np.linalg.norm(on_ray - contact_true)),
            "contact_depth_cm": CM_PER_M * float(cb[2] - contact_true[2]),
            "contact_min_cm": CM_PER_M * float(np.min(np.linalg.norm(cps - contact_true, axis=1))),
            "goal_cm": CM_PER_M * float(np.linalg.norm(gb - goal_true)),
            "displacement_cm": CM_PER_M * float(np.linalg.norm((gb - cb) - (goal_true - contact_true))),
            **({} if depth is None else _pixel_depths(pred, contact_true, depth, window))}


def _pixel_depths(pred, contact_true: np.ndarray, depth: np.ndarray, window: int) -> dict:
    d = np.asarray(depth, np.float64)
    h, w = d.shape
    u, v = (int(np.clip(np.round(float(x)), 0, n - 1)) for x, n in zip(pred.contact.best_uv[0], (w, h), strict=True))
    r = window // 2
    patch = d[max(v - r, 0):v + r + 1, max(u - r, 0):u + r + 1]
    patch = patch[patch > 0]
    z = float(contact_true[2])
    return {"contact_pixel_depth_cm": CM_PER_M * (d[v, u] - z) if d[v, u] > 0 else float("nan"),
            "contact_window_front_cm": CM_PER_M * (float(patch.min()) - z) if patch.size else float("nan")}


def add_view_arguments(ap: argparse.ArgumentParser, draws: int, draws_help: str) -> None:
    """The options that pick the benchmark views and the coarse-stage keys (this script's, and
    ``contact_attachment.py``'s)."""
    ap.add_argument("--tasks", default="T01,T02,T03,T04,T05,T06,T07,T08,T09")
    ap.add_argument("--views", default="0,1,2", help="the paper protocol's views (--protocol paper)")
    ap.add_argument("--draws", type=int, default=draws, help=draws_help)
    ap.add_argument("--seed", type=int, default=0, help="scene seed (as the benchmark's) and root key")
    ap.add_argument("--checkpoint", default=None, help="release folder (default: the shipped one)")
    ap.add_argument("--out", default="")
    ap.add_argument("--protocol", default="paper", choices=("paper", "extended"))
    ap.add_argument("--instances", type=int, default=2, help="instances per task (--protocol extended)")
    ap.add_argument("--views-per-instance", type=int, default=4, help="random views (--protocol extended)")


def check_view_arguments(args: argparse.Namespace) -> None:
    """ValueError naming the option where :func:`add_view_arguments`' options are out of range."""
    if args.draws < 1:
        raise ValueError(f"--draws must be >= 1; got {args.draws}")
    if args.views_per_instance < 1:
        raise ValueError(f"--views-per-instance must be >= 1; got {args.views_per_instance}")
    if args.protocol == "extended" and args.instances * args.views_per_instance > KEYS_PER_TASK:
        raise ValueError(f"--instances x --views-per-instance must be <= {KEYS_PER_TASK} (each task's views take "
                         f"keys task * {KEYS_PER_TASK} + index); got {args.instances * args.views_per_instance}")


def task_views(task_id: str, args: argparse.Namespace):
    """Yields (scene seed, task instance, view, key index) of one task: the paper protocol's ``--views`` of scene
    ``--seed`` (key index: the view number), or (extended) ``--instances`` instances (seeds ``seed * 1000 + i``)
    with ``--views-per-instance`` random views each, drawn as the extended benchmark draws them
    (``envs.protocol.draw_views``; key index: the view's position within the task)."""
    from envs.evaluate import parse_views
    from envs.instance import build_task
    from envs.protocol import draw_views, instance_seeds

    if args.protocol == "paper":
        inst = build_task(task_id, args.seed, "franka")
        for v in parse_views(args.views):
            yield args.seed, inst, v, v
        return
    i = 0
    for iseed in instance_seeds(args.seed, args.instances):
        inst = build_task(task_id, iseed, "franka")
        for v, _ in draw_views(inst, args.views_per_instance):
            yield iseed, inst, v, i
            i += 1


def view_key(root, task_index: int, key_index: int, draw: int):
    """The coarse-stage key of one draw of a view: ``fold_in(fold_in(root, task * KEYS_PER_TASK + index), draw)``."""
    import jax

    return jax.random.fold_in(jax.random.fold_in(root, task_index * KEYS_PER_TASK + key_index), draw)


def jitted_coarse_stage(checkpoint: str | None, contact_depth: str | None = None):
    """-> (release config, jitted ``predict(observation, key) -> CoarsePrediction``) of a release folder
    (None: the shipped one); ``contact_depth`` overrides the release's ``ReadoutConfig.contact_depth``."""
    import dataclasses

    import jax

    from envs import learned
    from vidbot_jax import coarse

    cfg, params, _ = learned.load_model(checkpoint)
    readout = cfg.readout if contact_depth is None else dataclasses.replace(cfg.readout, contact_depth=contact_depth)
    return cfg, jax.jit(lambda o, k: coarse.predict_coarse(params.goal, params.contact, o, k, goal_cfg=cfg.goal,
                                                           contact_cfg=cfg.contact, readout=readout))


METRICS = ("contact_cm", "contact_lateral_cm", "contact_depth_cm", "contact_min_cm", "goal_cm", "displacement_cm",
           "contact_box_u", "true_box_u", "box_u_error", "contact_pixel_depth_cm", "contact_window_front_cm")


def contact_tile(obs, pred, contact_true: np.ndarray, label: str, scale: int = 2) -> np.ndarray:
    """(scale H, scale W, 3) uint8: the model observation with the part mask tinted, the contact samples
    (yellow), the best contact (red ring), the true grasp point (green cross) and ``label``."""
    import cv2

    img = np.asarray(obs.rgb[0]).astype(np.float32)
    mask = np.asarray(obs.mask[0])
    img[mask] = 0.6 * img[mask] + 0.4 * np.array([60.0, 90.0, 255.0])
    h, w = mask.shape
    img = cv2.resize(np.clip(img, 0, 255).astype(np.uint8), (scale * w, scale * h))
    for u, v in np.asarray(pred.contact.uv[0]):
        cv2.circle(img, (int(scale * u), int(scale * v)), scale, (255, 230, 0), -1)
    bu, bv = np.asarray(pred.contact.best_uv[0])
    cv2.circle(img, (int(scale * bu), int(scale * bv)), 3 * scale, (230, 0, 0), max(1, scale // 2 + 1))
    p = np.asarray(obs.K[0], np.float64) @ contact_true
    cv2.drawMarker(img, (int(scale * p[0] / p[2]), int(scale * p[1] / p[2])), (0, 220, 0), cv2.MARKER_CROSS,
                   7 * scale, max(1, scale // 2 + 1))
    cv2.putText(img, label, (3, 6 + 6 * scale), cv2.FONT_HERSHEY_SIMPLEX, 0.2 + 0.17 * scale, (255, 255, 255),
                1 + scale // 2)
    return img


def save_tiles(tiles: list[np.ndarray], path: str, columns: int) -> None:
    """Write equal-sized tiles as a grid PNG, ``columns`` per row (a short last row is padded black)."""
    from vidbot_jax.viz import save_png

    columns = max(1, min(columns, len(tiles)))
    blank = np.zeros_like(tiles[0])
    rows = [tiles[i:i + columns] + [blank] * (columns - len(tiles[i:i + columns]))
            for i in range(0, len(tiles), columns)]
    save_png(path, np.concatenate([np.concatenate(r, axis=1) for r in rows], axis=0))


def summarise(rows: list[dict]) -> dict:
    """Medians of each metric over ``rows`` and how many rows have their best contact within 5 cm."""
    out = {"n": len(rows), "contact_within_5cm": int(sum(r["contact_cm"] <= 5.0 for r in rows))}
    for m in METRICS:
        vals = [r[m] for r in rows if m in r]  # the pixel-depth metrics need the depth (view_errors)
        out[f"median_{m}"] = float(np.nanmedian(vals)) if vals else float("nan")
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_view_arguments(ap, draws=5, draws_help="keys per view (the figures are their medians)")
    ap.add_argument("--figure", default="", help="PNG of every view's contacts (first draw)")
    ap.add_argument("--figure-scale", type=int, default=2, help="the figure's pixels per model-input pixel")
    args = ap.parse_args(argv)
    check_view_arguments(args)
    if args.figure_scale < 1:
        raise ValueError(f"--figure-scale must be >= 1; got {args.figure_scale}")

    import jax
    from tqdm.auto import tqdm

    from envs import learned
    from envs.cameras import observe
    from envs.policies import oracle_affordance
    from envs.tasks import parse_tasks

    cfg, predict = jitted_coarse_stage(args.checkpoint)
    root = jax.random.PRNGKey(args.seed)
    rows = []
    specs = parse_tasks(args.tasks)
    tiles = []
    for ti, spec in enumerate(tqdm(specs, desc="coarse accuracy", unit="task")):
        for scene_seed, inst, v, key_index in task_views(spec.task_id, args):
            ob = observe(inst, v)
            obs = learned.model_observation(ob, cfg.goal)
            gt = oracle_affordance(inst, ob.cam_from_world)
            c_true = np.asarray(gt.contact[0], np.float64)
            g_true = np.asarray(gt.trajectory[0, -1], np.float64)
            K, bbox = np.asarray(obs.K[0]), np.asarray(obs.bbox[0])
            preds = [predict(obs, view_key(root, ti, key_index, k)) for k in range(args.draws)]
            per = [view_errors(pr, c_true, g_true, K, bbox, np.asarray(obs.depth[0]), cfg.readout.depth_window)
                   for pr in preds]
            rows.append({"task": spec.task_id, "scene_seed": scene_seed, "view": key_index,
                         **{m: float(np.nanmedian([p[m] for p in per])) for m in METRICS}})
            if args.figure:
                label = f"{spec.task_id} {scene_seed}/{key_index} {per[0]['contact_cm']:.0f} cm"
                tiles.append(contact_tile(obs, preds[0], c_true, label, args.figure_scale))
    if args.figure:
        save_tiles(tiles, args.figure, columns=len(rows) // len(specs))
    per_task = {s.task_id: summarise([r for r in rows if r["task"] == s.task_id]) for s in specs}
    res = {"what": "coarse-stage errors on the benchmark scenes (cm, camera frame; medians over draws)",
           "config": vars(args), "per_task": per_task, "overall": summarise(rows), "rows": rows}
    if args.out:
        write_json(args.out, res)
    print(json.dumps(res, indent=1))
    return res


if __name__ == "__main__":
    main()
