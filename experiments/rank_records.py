"""Ranking rules and executor settings compared offline on ``sample_paths.py`` records.

A ``sample_paths.py`` record holds, per view, every one of the N samples executed (with ``--attach-from
grasp_point,jaw_tips``, under both attach settings) and each sample's displacement. This script asks, per view,
which sample each ranking rule of ``vidbot_jax.ranking`` would execute and whether it succeeds, under each
attach setting, and counts the views won and lost against the paper's cost ranking (and against
``grasp_point``). A view whose contact attached under ``grasp_point`` is unchanged under ``jaw_tips`` (the test is
only looser and every sample of a view shares its contact and approach), so ``grasp_point``-only records of
such views count for both; a view that did not attach needs a ``jaw_tips`` record. A view recorded twice (same
seed, task, view) keeps its last record, with ``jaw_tips`` outcomes where any record has them.

    python experiments/rank_records.py experiments/runs/sample_paths_2026-12-24/{ranking,attach}_*.json.gz

Prints JSON (per view, totals, discordant views); ``--out`` also writes it.
"""

from __future__ import annotations

import argparse
import gzip
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))  # pool_runs, also when imported

from pool_runs import write_json  # noqa: E402

RULES = {"cost": ("cost", 0), "consensus": ("consensus", 0), "consensus_pool20": ("consensus", 20),
         "kinematic": ("kinematic", 0), "kinematic_pool10": ("kinematic", 10), "kinematic_pool20": ("kinematic", 20)}
MODES = ("grasp_point", "jaw_tips")


def load(path: str) -> dict:
    opener = gzip.open if path.endswith(".gz") else open
    with opener(path, "rt") as f:
        return json.load(f)


def collect(paths: list[str]) -> dict:
    """-> {(seed, task, view): {"cost", "displacement", "grasp_point", "jaw_tips" (or None)}}."""
    views: dict = {}
    for p in paths:
        rec = load(p)
        seed = rec["config"]["seed"]
        for v in rec["views"]:
            s = v["samples"]
            if "displacement_mm" not in s[0]:
                raise ValueError(f"{p}: {v['task']} view {v['view']} has no displacement_mm (recorded before it)")
            key = (seed, v["task"], v["view"])
            old = views.get(key, {})
            gp = np.array([x["success"] for x in s])
            jt = np.array([x["jaw_tips"]["success"] for x in s]) if "jaw_tips" in s[0] else old.get("jaw_tips")
            if jt is None and all(x["attached"] for x in s):
                jt = gp
            views[key] = {"cost": np.array([x["total_cost"] for x in s]),
                          "displacement": np.array([x["displacement_mm"] for x in s], float) / 1000.0,
                          "grasp_point": gp, "jaw_tips": jt}
    return views


def compare(views: dict) -> dict:
    from vidbot_jax.ranking import rank_order

    rows, totals = [], {m: {r: 0 for r in (*RULES, "samples", "views_with_a_success")} for m in MODES}
    discord = {m: {r: [0, 0] for r in RULES} for m in MODES}
    counted = {m: 0 for m in MODES}
    for key in sorted(views):
        v = views[key]
        picks = {name: int(rank_order(v["cost"], v["displacement"], a, k)[0]) for name, (a, k) in RULES.items()}
        row = {"seed": key[0], "task": key[1], "view": key[2]}
        for m in MODES:
            s = v[m]
            if s is None:
                continue
            counted[m] += 1
            row[m] = {name: bool(s[i]) for name, i in picks.items()} | {"samples": int(s.sum())}
            for name in RULES:
                totals[m][name] += row[m][name]
                if row[m][name] != row[m]["cost"]:
                    discord[m][name][int(row[m][name])] += 1
            totals[m]["samples"] += int(s.sum())
            totals[m]["views_with_a_success"] += bool(s.any())
        rows.append(row)
    both = [r for r in rows if all(m in r for m in MODES)]
    attach = {"won": sum(r["jaw_tips"]["cost"] and not r["grasp_point"]["cost"] for r in both),
              "lost": sum(r["grasp_point"]["cost"] and not r["jaw_tips"]["cost"] for r in both), "views": len(both)}
    return {"views": rows, "views_counted": counted, "best_ranked_successes": totals,
            "against_cost_lost_won": discord, "jaw_tips_against_grasp_point": attach}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("records", nargs="+", help="sample_paths.py records (.json or .json.gz)")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    res = compare(collect(args.records))
    text = json.dumps({k: v for k, v in res.items() if k != "views"}, indent=1)
    print(text)
    if args.out:
        write_json(args.out, res)
    return res


if __name__ == "__main__":
    main()
