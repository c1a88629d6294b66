"""Does the grasp attach from the coarse stage's contact and approach? The contact's depth read-out, executed.

For each benchmark view, runs the release's coarse stage (``coarse.predict_coarse``, as ``coarse_accuracy.py``
does, with its view keys) and the release's contact normal (``guidance.estimate_contact_normal`` with the
release's window and radius, on the model's input depth), and executes on CPU MuJoCo the affordance made of the
best contact, the approach -normal and the true path's displacement started at that contact. The trajectory is
the truth, so what is measured is whether the model's contact and approach get hold of the part:

- ``median``: the contact lifted with the read-out window's robust median (``ReadoutConfig.contact_depth``,
  the release's default);
- ``front``: the same pixel lifted with the nearest valid depth in that window (``contact_depth = "front"``);
- ``true_depth``: the same pixel at the true grasp point's depth (an oracle for the depth alone).

The three share the contact pixel and the normal (the normal is taken from the median read-out's samples, as
in the release), so they differ only in the contact's depth. Reports, per task and variant: attached,
success, the grasp point's signed distance to the part at the attach step (cm; > 0 outside, the executor
attaches within ``ExecConfig.attach_tol`` outside and ``attach_depth`` inside), and the contact's depth error.

    JAX_PLATFORMS=cpu MUJOCO_GL=egl python experiments/contact_attachment.py --protocol extended --seed 3 \
        --instances 2 --views-per-instance 4 --tasks T01,T02,T03,T04,T05,T06,T07,T08,T09 --draws 2
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from pool_runs import write_json  # noqa: E402

VARIANTS = ("median", "front", "true_depth")
CM_PER_M = 100.0


def variant_contacts(c_median: np.ndarray, c_front: np.ndarray, c_true: np.ndarray) -> dict[str, np.ndarray]:
    """The three variants' contacts (3,) (camera frame, metres): ``true_depth`` slides the median read-out's
    contact along its camera ray to the true point's depth."""
    if c_median[2] <= 0:
        raise ValueError(f"the contact must lie in front of the camera (z > 0); got z = {c_median[2]}")
    return {"median": c_median, "front": c_front, "true_depth": c_median * (c_true[2] / c_median[2])}


def attachment_affordance(contact: np.ndarray, normal: np.ndarray, true_trajectory: np.ndarray):
    """(batch of 1) Affordance: ``contact`` (3,), approach -``normal`` (3,), and the true (H, 3) path's
    displacement started at the contact."""
    from envs.executor import Affordance

    t = np.asarray(true_trajectory, np.float32)
    c = np.asarray(contact, np.float32)
    return Affordance(contact=c[None], approach=-np.asarray(normal, np.float32)[None],
                      trajectory=(t - t[:1] + c[None])[None])


def summarise(rows: list[dict]) -> dict:
    out = {"n": len(rows)}
    for v in VARIANTS:
        rs = [r[v] for r in rows]
        out[v] = {"attached": sum(r["attached"] for r in rs), "success": sum(r["success"] for r in rs),
                  "attach_sdf_cm_median": float(np.median([r["attach_sdf_cm"] for r in rs])) if rs else None,
                  "depth_error_cm_median": float(np.median([r["depth_error_cm"] for r in rs])) if rs else None}
    return out


def main(argv=None) -> dict:
    from coarse_accuracy import add_view_arguments, check_view_arguments, jitted_coarse_stage, task_views, view_key

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_view_arguments(ap, draws=2, draws_help="coarse-stage keys per view")
    args = ap.parse_args(argv)
    check_view_arguments(args)

    import jax
    from tqdm.auto import tqdm

    from envs import learned
    from envs.cameras import observe
    from envs.executor import Affordance, execute_cpu
    from envs.policies import oracle_affordance
    from envs.tasks import parse_tasks
    from vidbot_jax import guidance

    cfg, predict_median = jitted_coarse_stage(args.checkpoint, contact_depth="median")
    _, predict_front = jitted_coarse_stage(args.checkpoint, contact_depth="front")
    root = jax.random.PRNGKey(args.seed)
    rows = []
    specs = parse_tasks(args.tasks)
    for ti, spec in enumerate(tqdm(specs, desc="contact attachment", unit="task")):
        for scene_seed, inst, v, key_index in task_views(spec.task_id, args):
            ob = observe(inst, v)
            obs = learned.model_observation(ob, cfg.goal)
            gt = oracle_affordance(inst, ob.cam_from_world)
            c_true = np.asarray(gt.contact[0], np.float64)
            affs, meta = [], []
            for k in range(args.draws):
                key = view_key(root, ti, key_index, k)
                pm, pf = predict_median(obs, key), predict_front(obs, key)
                normal = guidance.estimate_contact_normal(
                    obs.depth[0], obs.K[0], pm.contact.points[0], pm.contact.depth_found[0],
                    window=cfg.normal_window, radius=cfg.normal_radius)
                cs = variant_contacts(np.asarray(pm.contact.best[0], np.float64),
                                      np.asarray(pf.contact.best[0], np.float64), c_true)
                for name in VARIANTS:
                    affs.append(attachment_affordance(cs[name], np.asarray(normal), gt.trajectory[0]))
                    meta.append((k, name, CM_PER_M * (cs[name][2] - c_true[2])))
            batch = Affordance(contact=np.concatenate([a.contact for a in affs]),
                               approach=np.concatenate([a.approach for a in affs]),
                               trajectory=np.concatenate([a.trajectory for a in affs]))
            res = execute_cpu(inst, batch, ob.cam_from_world)
            per_draw: dict[int, dict] = {}
            for j, (k, name, dz) in enumerate(meta):
                per_draw.setdefault(k, {})[name] = {
                    "attached": bool(res.attached[j]), "success": bool(res.success[j]),
                    "attach_sdf_cm": float(CM_PER_M * res.attach_sdf[j]), "depth_error_cm": float(dz)}
            for k, r in per_draw.items():
                rows.append({"task": spec.task_id, "scene_seed": scene_seed,
                             "view": key_index, "draw": k, **r})
    per_task = {s.task_id: summarise([r for r in rows if r["task"] == s.task_id]) for s in specs}
    out = {"what": "the coarse stage's contact + approach executed with the true path, per contact-depth "
                   "read-out (CPU MuJoCo)", "config": vars(args), "per_task": per_task,
           "overall": summarise(rows), "rows": rows}
    if args.out:
        write_json(args.out, out)
    print(json.dumps({k: out[k] for k in ("config", "per_task", "overall")}, indent=1))
    return out


if __name__ == "__main__":
    main()
