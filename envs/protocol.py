"""Evaluation protocols beyond ``envs.evaluate``: the extended protocol, Wilson intervals, tables and plots.

The paper protocol (§4.1, ``envs.evaluate.collect_trials``) scores each task on ONE object instance from 3 fixed
views with 5 trials each (15 trials per task), so a per-task success rate moves in steps of 6.7 points and its
95% interval is about +-25 points wide. The *extended* protocol (``collect_extended_trials``) draws more
evidence from the same environments:

- ``instances`` object instances per task, with instance (scene) seeds ``seed * 1000 + i`` for
  ``i = 0 .. instances - 1`` (``INSTANCE_STRIDE`` = 1000). With ``seed = 0`` instance 0 is the paper protocol's
  scene; all evaluation seeds stay below ``envs.demos.DEMO_SEED_OFFSET`` (1,000,000), so they never coincide
  with a training demonstration's scene;
- ``views_per_task`` seeded random viewpoints per instance (``envs.cameras.random_view`` with the generator
  ``np.random.default_rng([task number, instance seed, VIEW_STREAM])``; a view whose oracle contact point does
  not project into the image with a ``VIEW_MARGIN_PX`` margin is redrawn from the same generator, at most
  ``MAX_VIEW_ATTEMPTS`` draws; the camera and the number of draws are recorded in each trial);
- from each view ONE policy call that returns its ``trajectories`` best-ranked trajectories (learned policies,
  ``batched_trials``: ``policy(obs, task, key, trials=1, top_k=trajectories)``; other policies are called
  ``trajectories`` times with keys ``fold_in(call_key, r)``). The call key of (task number t, instance i,
  view j) is ``fold_in(fold_in(fold_in(PRNGKey(seed), t), i), j)``; it does not depend on which other tasks
  are run. Policies that take several observations at once (``policy.many``: the learned ones) get the views
  in groups of ``min(many_group, views_per_task)`` (one compiled shape) with the group key
  ``fold_in(instance key, 10000 + g)``; row j of a group draws with ``predict``'s per-row stream, recorded as
  the trial key ``[group key..., row]``.

Per task that is ``instances * views_per_task * trajectories`` trials (5 x 20 x 5 = 500 by default).

Intervals: ``summarize_with_intervals`` gives 95% Wilson score intervals. They treat trials as independent
Bernoulli draws; trials of one view (and of one instance) are correlated, so the intervals are optimistic,
most so for the "top-k of one draw" trials of the extended protocol. Read them as a lower bound on the
uncertainty. ``experiments/pool_runs.py`` pools runs over disjoint instance seeds into one summary.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import numpy as np

from envs.cameras import CameraView, Observation, observe, random_view
from envs.evaluate import Trial, run_trials
from envs.executor import ExecConfig, validate_affordance
from envs.instance import build_task
from envs.policies import get_policy
from envs.tasks import TASK_IDS, TASKS, parse_tasks

INSTANCE_STRIDE = 1000  # instance seed = seed * INSTANCE_STRIDE + i
DEMO_SEED_OFFSET = 1_000_000  # envs.demos.DEMO_SEED_OFFSET: training scenes start here
VIEW_STREAM = 11  # third entry of the view generator's seed sequence (envs.demos uses 4)
VIEW_MARGIN_PX = 8.0
MAX_VIEW_ATTEMPTS = 20

# Paper figures (success %), Table 1 of the paper (T01..T13 then the average; None: not evaluated).
_T1_ROWS = {
    "GAPartNet": (73.3, 13.3, 66.7, 33.3, 53.3, 53.3, 40.0, 66.7, 60.0, None, None, None, None, 51.1),
    "Where2Act": (86.7, 53.3, 60.0, 0.0, 46.7, 66.7, 60.0, 100.0, 53.3, None, None, None, None, 58.5),
    "Octo*": (93.3, 33.3, 93.3, 66.7, 60.0, 46.7, 80.0, 80.0, 53.3, 100.0, 66.7, 53.3, 73.3, 69.2),
    "VRB": (100.0, 20.0, 100.0, 46.7, 66.7, 53.3, 40.0, 26.7, 46.7, 100.0, 60.0, 46.7, 60.0, 59.0),
    "GFlow": (100.0, 33.3, 100.0, 6.7, 60.0, 53.3, 6.7, 26.7, 73.3, 93.3, 100.0, 60.0, 80.0, 61.0),
    "vidbot": (100.0, 93.3, 100.0, 66.7, 80.0, 86.7, 100.0, 66.7, 86.7, 100.0, 100.0, 66.7, 100.0, 88.2),
}
PAPER_TABLE1_TASKS = {row: {**{f"T{i + 1:02d}": v for i, v in enumerate(vals[:13]) if v is not None},
                            "mean": vals[13]} for row, vals in _T1_ROWS.items()}
PAPER_TABLE1 = {row: vals[13] for row, vals in _T1_ROWS.items()}
# Our policy name -> its row in the paper's Table 1.
POLICY_PAPER_ROW = {"vidbot": "vidbot", "vrb": "VRB", "octo": "Octo*", "octo-diffusion": "Octo*",
                    "where2act": "Where2Act", "gflow": "GFlow", "gapartnet": "GAPartNet"}
TABLE1_BASELINES = {k: v for k, v in PAPER_TABLE1.items() if k != "vidbot"}
ABLATION_TASKS = ("T02", "T04", "T05", "T06", "T09", "T11")
ABLATION_POLICIES = ("vidbot", "vidbot-V1", "vidbot-V2", "vidbot-V3", "vidbot-V4", "vidbot-V5")
PAPER_TABLE2 = {"vidbot": 85.6, "vidbot-V1": 57.8, "vidbot-V2": 73.3, "vidbot-V3": 76.7, "vidbot-V4": 77.8,
                "vidbot-V5": 74.5}
ABLATION_NAMES = {"vidbot": "full", "vidbot-V1": "V1 no coarse goal", "vidbot-V2": "V2 no multi-goal guidance",
                  "vidbot-V3": "V3 no normal guidance", "vidbot-V4": "V4 no collision guidance",
                  "vidbot-V5": "V5 random instead of cost ranking"}


# ------------------------------------------------------------------------------------------------------------
# statistics
# ------------------------------------------------------------------------------------------------------------


def wilson_interval(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion (95% for z = 1.96), as fractions in [0, 1].

    Raises ValueError for n <= 0 or successes outside 0..n.
    """
    n, successes = int(n), int(successes)
    if n <= 0:
        raise ValueError(f"n must be >= 1; got {n}")
    if not 0 <= successes <= n:
        raise ValueError(f"successes must be in 0..{n}; got {successes}")
    p = successes / n
    z2 = z * z
    den = 1.0 + z2 / n
    centre = (p + z2 / (2 * n)) / den
    half = z / den * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n))
    lo = 0.0 if successes == 0 else max(0.0, centre - half)  # exact at the ends (no rounding residue)
    hi = 1.0 if successes == n else min(1.0, centre + half)
    return lo, hi


# ------------------------------------------------------------------------------------------------------------
# the extended protocol
# ------------------------------------------------------------------------------------------------------------


@dataclasses.dataclass
class ExtendedTrial(Trial):
    """A ``Trial`` of the extended protocol (``view`` = -1: a random view; ``trial`` = the rank).

    Extra attributes: instance_index i and instance_seed (``seed * 1000 + i``), view_index j (0 ..
    views_per_task - 1), rank (0 = best-ranked trajectory of the call), camera (``CameraView.to_json()``),
    view_rng (seed sequence of the view generator) and view_attempts (draws until the view was accepted).
    """

    instance_index: int = 0
    instance_seed: int = 0
    view_index: int = 0
    rank: int = 0
    camera: dict = dataclasses.field(default_factory=dict)
    view_rng: list = dataclasses.field(default_factory=list)
    view_attempts: int = 1


def instance_seeds(seed: int, instances: int) -> list[int]:
    """The instance (scene) seeds of the extended protocol: ``seed * 1000 + i``, i < instances."""
    if instances < 1 or instances > INSTANCE_STRIDE:
        raise ValueError(f"instances must be in 1..{INSTANCE_STRIDE}; got {instances}")
    if seed < 0 or seed * INSTANCE_STRIDE + instances > DEMO_SEED_OFFSET:
        raise ValueError(f"seed must be in 0..{DEMO_SEED_OFFSET // INSTANCE_STRIDE - 1} (evaluation scenes stay "
                         f"below the demonstration seeds {DEMO_SEED_OFFSET}); got {seed}")
    return [seed * INSTANCE_STRIDE + i for i in range(instances)]


def _contact_in_view(instance, view: CameraView, margin: float = VIEW_MARGIN_PX) -> bool:
    c, _ = instance.handle_world()
    T = view.cam_from_world.astype(np.float64)
    p = T[:3, :3] @ c + T[:3, 3]
    if p[2] <= 0.05:
        return False
    uv = view.K.astype(np.float64) @ p
    u, v = uv[0] / uv[2], uv[1] / uv[2]
    return bool(margin <= u <= view.width - 1 - margin and margin <= v <= view.height - 1 - margin)


def draw_views(instance, count: int) -> list[tuple[CameraView, int]]:
    """``count`` seeded random views of an instance: [(view, draws used)], generator
    ``default_rng([task number, instance.seed, VIEW_STREAM])`` (module docstring)."""
    rng = np.random.default_rng([int(instance.spec.task_id[1:]), int(instance.seed), VIEW_STREAM])
    out = []
    for j in range(count):
        attempts = 1
        view = random_view(instance.scene, rng)
        while not _contact_in_view(instance, view):
            if attempts == MAX_VIEW_ATTEMPTS:
                raise RuntimeError(f"{instance.spec.task_id} seed {instance.seed} view {j}: no random view in "
                                   f"{MAX_VIEW_ATTEMPTS} draws shows the target")
            attempts += 1
            view = random_view(instance.scene, rng)
        out.append((view, attempts))
    return out


def blank_view_observation(instance, view: CameraView) -> Observation:
    """Camera parameters of ``view`` with empty images (privileged policies, no rendering)."""
    h, w = view.height, view.width
    return Observation(rgb=np.zeros((h, w, 3), np.uint8), depth=np.zeros((h, w), np.float32),
                       seg=np.zeros((h, w), np.int32), K=view.K, cam_from_world=view.cam_from_world,
                       object_bbox=-np.ones(4, np.float32), task_id=instance.spec.task_id,
                       instruction=instance.spec.instruction, view=-1)


def _key_list(key) -> list[int]:
    return [int(x) for x in np.asarray(key).ravel()]


def collect_extended_trials(policy, tasks="all", views_per_task: int = 20, trajectories: int = 5,
                            instances: int = 5, seed: int = 0, gripper: str = "franka",
                            render: bool = True, many_group: int = 5) -> list[ExtendedTrial]:
    """The extended protocol's trials (module docstring): per task ``instances x views_per_task`` policy calls,
    each giving ``trajectories`` ranked trials. Ready for ``envs.evaluate.run_trials``.

    Args:
      policy: a registered policy name (or a policy callable).
      tasks: "all" or comma-separated ids/names (or a list of ids).
      render: render the observations; False passes blank images (privileged policies only).
      many_group: views per call for policies that take several observations at once (``policy.many``).
    """
    if views_per_task < 1:
        raise ValueError(f"views_per_task must be >= 1; got {views_per_task}")
    if trajectories < 1:
        raise ValueError(f"trajectories must be >= 1; got {trajectories}")
    seeds = instance_seeds(seed, instances)
    pol = get_policy(policy) if isinstance(policy, str) else policy
    specs = parse_tasks(tasks) if isinstance(tasks, str) else parse_tasks(",".join(tasks))
    batched = getattr(pol, "batched_trials", False)
    root = jax.random.PRNGKey(seed)
    out: list[ExtendedTrial] = []
    from tqdm.auto import tqdm

    bar = tqdm(total=len(specs) * len(seeds), desc=f"observe + {policy}", unit="instance", mininterval=2.0)
    for spec in specs:
        tnum = int(spec.task_id[1:])
        for i, iseed in enumerate(seeds):
            bar.update(1)
            inst = build_task(spec.task_id, iseed, gripper)
            views = list(draw_views(inst, views_per_task))
            obs_all = [observe(inst, view) if render else blank_view_observation(inst, view) for view, _ in views]
            inst_key = jax.random.fold_in(jax.random.fold_in(root, tnum), i)
            per_view: list[list] = []
            if hasattr(pol, "many"):
                # Views go to the policy in fixed-size groups (one compiled shape); view j's draw uses the
                # group key's row stream, recorded as [group key, row]. Fewer views than a group make the group
                # smaller rather than padded: a row's draw does not depend on the others, so only the work changes.
                group_size = min(many_group, views_per_task)
                for g in range(0, len(obs_all), group_size):
                    group = obs_all[g:g + group_size]
                    pad = group + group[-1:] * (group_size - len(group))
                    gkey = jax.random.fold_in(inst_key, 10_000 + g // group_size)
                    outs = pol.many(pad, inst, gkey, top_k=trajectories)[:len(group)]
                    for row, (o, affs) in enumerate(zip(group, outs, strict=True)):
                        affs = validate_affordance(affs, o.K, o.shape)
                        if affs.batch_shape[0] < trajectories:
                            raise ValueError(f"policy returned {affs.batch_shape[0]} trajectories; {trajectories} "
                                             "were asked for (top_k larger than the number of samples?)")
                        per_view.append([(r, _key_list(gkey) + [row], affs[r:r + 1]) for r in range(trajectories)])
            else:
                for j, obs in enumerate(obs_all):
                    call_key = jax.random.fold_in(inst_key, j)
                    if batched:
                        affs = validate_affordance(pol(obs, inst, call_key, trials=1, top_k=trajectories), obs.K,
                                                   obs.shape)
                        if affs.batch_shape[0] < trajectories:
                            raise ValueError(f"policy returned {affs.batch_shape[0]} trajectories; {trajectories} "
                                             "were asked for (top_k larger than the number of samples?)")
                        rows = [(r, _key_list(call_key), affs[r:r + 1]) for r in range(trajectories)]
                    else:
                        rows = []
                        for r in range(trajectories):
                            k = jax.random.fold_in(call_key, r)
                            rows.append((r, _key_list(k), validate_affordance(pol(obs, inst, k), obs.K,
                                                                              obs.shape)[0:1]))
                    per_view.append(rows)
            for j, ((view, attempts), obs, rows) in enumerate(zip(views, obs_all, per_view, strict=True)):
                cam = np.asarray(obs.cam_from_world)
                for r, k, aff in rows:
                    out.append(ExtendedTrial(
                        task_id=spec.task_id, view=-1, trial=r, key=k, instance=inst, aff=aff,
                        cam_from_world=cam, instance_index=i, instance_seed=iseed, view_index=j, rank=r,
                        camera=view.to_json(), view_rng=[tnum, iseed, VIEW_STREAM], view_attempts=attempts))
    bar.close()
    return out


def run_chunked(trials: list[Trial], backend: str = "mjx", cfg: ExecConfig = ExecConfig(),
                chunk: int | None = None, mesh=None) -> list[dict]:
    """``run_trials`` with at most ``chunk`` rollouts per MJX call (None: one call per template), each call split
    over ``mesh``'s devices when one is given (see ``run_trials``).

    Each template's trials are cut into chunks of exactly ``chunk`` (the last one padded with copies of its last
    trial, whose results are dropped), so every template still compiles once.
    """
    if not chunk or backend != "mjx" or len(trials) <= chunk:
        return run_trials(trials, backend, cfg, mesh=mesh)
    results: list[dict | None] = [None] * len(trials)
    groups: dict[str, list[int]] = {}
    for i, t in enumerate(trials):
        groups.setdefault(t.instance.template, []).append(i)
    for idxs in groups.values():
        for s in range(0, len(idxs), chunk):
            part = idxs[s:s + chunk]
            batch = [trials[i] for i in part] + [trials[part[-1]]] * (chunk - len(part))
            res = run_trials(batch, backend, cfg, parallel=False, mesh=mesh)
            for i, r in zip(part, res, strict=False):
                results[i] = r
    return results


PROTOCOLS = ("paper", "extended")


def parse_protocols(protocol: str) -> list[str]:
    """"paper" | "extended" | "both" -> the protocol names."""
    if protocol == "both":
        return list(PROTOCOLS)
    if protocol not in PROTOCOLS:
        raise ValueError(f"protocol must be 'paper', 'extended' or 'both'; got {protocol!r}")
    return [protocol]


def collect_protocol(policy, protocol: str, tasks="all", seed: int = 0, gripper: str = "franka",
                     render: bool = True, trials: int = 5, views="0,1,2", views_per_task: int = 20,
                     instances: int = 5, trajectories: int = 5) -> list[Trial]:
    """The trials of one protocol: "paper" = ``envs.evaluate.collect_trials(policy, tasks, trials, views, seed,
    gripper, render)`` (what ``vidbot eval`` runs), "extended" = ``collect_extended_trials``."""
    if protocol == "paper":
        from envs.evaluate import collect_trials

        tasks = tasks if isinstance(tasks, str) else ",".join(tasks)
        return collect_trials(policy, tasks, trials, views, seed, gripper, render=render)
    if protocol == "extended":
        return collect_extended_trials(policy, tasks, views_per_task, trajectories, instances, seed, gripper,
                                       render=render)
    raise ValueError(f"protocol must be 'paper' or 'extended'; got {protocol!r}")


def results_digest(records: list[dict]) -> str:
    """sha256 of trial records (keys, seeds, cameras, scores): equal digests = the same numbers."""
    import hashlib
    import json

    return hashlib.sha256(json.dumps(records, sort_keys=True).encode()).hexdigest()


def new_run_dir(out_dir: str) -> str:
    """Creates ``<out_dir>/<timestamp>`` (suffixed -1, -2, ... if it exists) and returns it."""
    import os
    import time

    stamp = time.strftime("%Y%m%d-%H%M%S")
    path, k = os.path.join(out_dir, stamp), 0
    while os.path.exists(path):
        k += 1
        path = os.path.join(out_dir, f"{stamp}-{k}")
    os.makedirs(path)
    return path


def git_state() -> dict:
    """{"commit": HEAD or None, "dirty": bool or None} of the working tree."""
    import os
    import subprocess

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    try:
        head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                              timeout=10).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "status", "--porcelain"], cwd=root, capture_output=True, text=True,
                                    timeout=10).stdout.strip())
        return {"commit": head, "dirty": dirty}
    except Exception:  # noqa: BLE001 - no git: record nothing
        return {"commit": None, "dirty": None}


# ------------------------------------------------------------------------------------------------------------
# summaries
# ------------------------------------------------------------------------------------------------------------


def _task_order(tid: str) -> tuple:
    return (TASK_IDS.index(tid) if tid in TASK_IDS else len(TASK_IDS), tid)


def summarize_with_intervals(trials: list[Trial], results: list[dict], z: float = 1.96) -> dict:
    """Per-task and overall rates with Wilson intervals (fractions in [0, 1]) of trials and their results.

    ``summarize_records`` of the trials' tasks, scenes and views with their results; see there for the keys.
    """
    if len(trials) != len(results):
        raise ValueError(f"{len(trials)} trials but {len(results)} results")
    return summarize_records([{**trial_place(t), **r} for t, r in zip(trials, results, strict=True)], z)


def trial_place(t: Trial) -> dict:
    """Where a trial was taken: task_id, scene_seed, view (and, extended, instance_seed, view_index)."""
    place = {"task_id": t.task_id, "view": t.view, "scene_seed": t.instance.seed}
    if isinstance(t, ExtendedTrial):
        place.update(instance_seed=t.instance_seed, view_index=t.view_index)
    return place


def record_view(r: dict) -> tuple[int, int]:
    """(instance seed, view) of a trial record: the extended protocol's, else the paper protocol's scene/view."""
    return int(r.get("instance_seed", r["scene_seed"])), int(r.get("view_index", r["view"]))


def summarize_records(records: list[dict], z: float = 1.96) -> dict:
    """Per-task and overall rates with Wilson intervals (fractions in [0, 1]) of trial records.

    ``records``: rows of ``trial_records`` (as stored in a benchmark's metrics.json), each with task_id,
    scene_seed, view, success, collision, slip, attached, dof_final (and, extended, instance_seed, view_index).

    Returns {"tasks": {task_id: {"n", "successes", "success_rate", "success_ci", "collision_rate",
    "collision_ci", "slip_rate", "slip_ci", "attach_rate", "dof_final_mean", "instances", "views"}},
    "n", "successes", "mean_success" (mean over tasks of the task success rates), "mean_success_ci" (Wilson
    interval of all trials pooled; equals the mean's when every task has the same n), "pooled_success",
    "collision_rate", "slip_rate", "z"}.
    """
    if not records:
        raise ValueError("no trials to summarize")
    per: dict[str, dict] = {}
    for r in records:
        p = per.setdefault(r["task_id"], {"n": 0, "success": 0, "collision": 0, "slip": 0, "attached": 0,
                                          "dof": [], "inst": set(), "views": set()})
        p["n"] += 1
        for k in ("success", "collision", "slip", "attached"):
            p[k] += int(bool(r[k]))
        p["dof"].append(float(r["dof_final"]))
        cluster = record_view(r)
        p["inst"].add(cluster[0])
        p["views"].add(cluster)
    tasks = {}
    for tid in sorted(per, key=_task_order):
        p = per[tid]
        n = p["n"]
        tasks[tid] = {
            "n": n, "successes": p["success"], "success_rate": p["success"] / n,
            "success_ci": list(wilson_interval(p["success"], n, z)),
            "collision_rate": p["collision"] / n, "collision_ci": list(wilson_interval(p["collision"], n, z)),
            "slip_rate": p["slip"] / n, "slip_ci": list(wilson_interval(p["slip"], n, z)),
            "attach_rate": p["attached"] / n, "dof_final_mean": float(np.mean(p["dof"])),
            "instances": len(p["inst"]), "views": len(p["views"]),
        }
    n_all = sum(p["n"] for p in per.values())
    s_all = sum(p["success"] for p in per.values())
    return {
        "tasks": tasks, "n": n_all, "successes": s_all,
        "mean_success": float(np.mean([p["success_rate"] for p in tasks.values()])),
        "mean_success_ci": list(wilson_interval(s_all, n_all, z)), "pooled_success": s_all / n_all,
        "collision_rate": sum(p["collision"] for p in per.values()) / n_all,
        "slip_rate": sum(p["slip"] for p in per.values()) / n_all, "z": z,
    }


def trial_records(trials: list[Trial], results: list[dict]) -> list[dict]:
    """JSON rows (every seed / key / camera, and the rollout's scores) of trials and their results."""
    rows = []
    for t, r in zip(trials, results, strict=True):
        row = {**trial_place(t), "trial": t.trial, "key": t.key}
        if isinstance(t, ExtendedTrial):
            row.update(instance_index=t.instance_index, rank=t.rank, camera=t.camera, view_rng=t.view_rng,
                       view_attempts=t.view_attempts)
        row.update(r)
        rows.append(row)
    return rows


# ------------------------------------------------------------------------------------------------------------
# tables and plots
# ------------------------------------------------------------------------------------------------------------


def _pct(x: float) -> str:
    return f"{100.0 * x:.1f}"


def _ci(ci) -> str:
    return f"[{100.0 * ci[0]:.1f}, {100.0 * ci[1]:.1f}]"


def markdown_table(summary: dict, paper: dict | None = None, references: dict | None = None,
                   title: str | None = None) -> str:
    """A Markdown table of a ``summarize_with_intervals`` summary: one row per task and a **mean** row.

    Args:
      paper: paper figures in % ({task_id: value} and/or {"mean": value}); a "paper" column shows them.
      references: other reference means in % (e.g. the Table 1 baselines), listed under the table.
    """
    paper = paper or {}
    lines = [f"### {title}", ""] if title else []
    lines += ["| task | name | n | success % [95% CI] | collision % | slip % | paper % |",
              "|---|---|---:|---|---:|---:|---:|"]
    for tid, p in summary["tasks"].items():
        name = TASKS[tid].name if tid in TASKS else ""
        pv = paper.get(tid)
        lines.append(f"| {tid} | {name} | {p['n']} | {_pct(p['success_rate'])} {_ci(p['success_ci'])} | "
                     f"{_pct(p['collision_rate'])} | {_pct(p['slip_rate'])} | "
                     f"{'' if pv is None else f'{pv:.1f}'} |")
    pv = paper.get("mean")
    lines.append(f"| **mean** | | {summary['n']} | **{_pct(summary['mean_success'])}** "
                 f"{_ci(summary['mean_success_ci'])} | {_pct(summary['collision_rate'])} | "
                 f"{_pct(summary['slip_rate'])} | {'' if pv is None else f'{pv:.1f}'} |")
    if references:
        lines += ["", "Reference (paper, mean success %): "
                  + ", ".join(f"{k} {v:.1f}" for k, v in references.items())]
    return "\n".join(lines) + "\n"


def comparison_table(summaries: dict, paper: dict | None = None, title: str | None = None) -> str:
    """A Markdown table with one row per named summary: per-task success %, the mean [95% CI] and the paper's
    mean (``paper``: {name: %})."""
    paper = paper or {}
    tids = sorted({t for s in summaries.values() for t in s["tasks"]}, key=_task_order)
    lines = [f"### {title}", ""] if title else []
    lines += ["| policy | " + " | ".join(tids) + " | mean % [95% CI] | n | paper mean % |",
              "|---|" + "---:|" * len(tids) + "---|---:|---:|"]
    for name, s in summaries.items():
        cells = [_pct(s["tasks"][t]["success_rate"]) if t in s["tasks"] else "" for t in tids]
        pv = paper.get(name)
        lines.append(f"| {name} | " + " | ".join(cells) + f" | **{_pct(s['mean_success'])}** "
                     f"{_ci(s['mean_success_ci'])} | {s['n']} | {'' if pv is None else f'{pv:.1f}'} |")
    return "\n".join(lines) + "\n"


def _bars(ax, summaries: dict, paper: dict | None, title: str | None) -> None:
    tids = sorted({t for s in summaries.values() for t in s["tasks"]}, key=_task_order)
    groups = tids + ["mean"]
    x = np.arange(len(groups), dtype=float)
    k = max(1, len(summaries))
    w = 0.8 / k
    starred = False
    for si, (name, s) in enumerate(summaries.items()):
        vals, lo, hi = [], [], []
        for g in groups:
            if g == "mean":
                v, ci = s["mean_success"], s["mean_success_ci"]
            elif g in s["tasks"]:
                v, ci = s["tasks"][g]["success_rate"], s["tasks"][g]["success_ci"]
            else:
                v, ci = np.nan, (np.nan, np.nan)
            vals.append(100 * v)
            lo.append(max(0.0, 100 * (v - ci[0])))
            hi.append(max(0.0, 100 * (ci[1] - v)))
        off = x + (si - (k - 1) / 2) * w
        ax.bar(off, vals, w, yerr=np.array([lo, hi]), capsize=2, label=name)
        if paper and paper.get(name) is not None:
            ax.plot([off[-1]], [paper[name]], marker="*", color="k", markersize=9, linestyle="none",
                    label=None if starred else "paper mean")
            starred = True
    ax.set_xticks(x, groups, rotation=45 if len(groups) > 8 else 0)
    ax.set_ylim(0, 105)
    ax.set_ylabel("success % (95% Wilson CI)")
    if title:
        ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)
    ax.legend(fontsize=7, ncol=min(k + 1, 4), loc="upper left", bbox_to_anchor=(0, -0.12 if len(groups) > 8
                                                                                   else -0.08))


def bar_plot(summaries: dict, path: str, title: str | None = None, paper: dict | None = None) -> str:
    """Writes a PNG bar plot of per-task success (and the mean) with 95% interval error bars.

    ``summaries``: {name: summary} (one bar per name and task), or {panel title: {name: summary}} for one panel
    per entry (e.g. one per protocol). ``paper``: {name: mean %} drawn as stars on the mean group.
    Returns ``path``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not summaries:
        raise ValueError("no summaries to plot")
    nested = all("tasks" not in v for v in summaries.values())
    panels = summaries if nested else {title: summaries}
    n_groups = max(len({t for s in p.values() for t in s["tasks"]}) + 1 for p in panels.values())
    n_series = max(len(p) for p in panels.values())
    fig, axes = plt.subplots(len(panels), 1, figsize=(max(6.0, 0.35 * n_groups * max(2, n_series)),
                                                      4.2 * len(panels)), squeeze=False)
    for ax, (ptitle, p) in zip(axes[:, 0], panels.items(), strict=True):
        _bars(ax, p, paper, ptitle if nested else title)
    if nested and title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path
