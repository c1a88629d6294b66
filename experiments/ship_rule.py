"""A release candidate against the shipped release, by a rule fixed before the candidate's runs.

The candidate ships when, in every group of paired runs, it is not below the shipped release by a significant
paired difference: not (it lost more trials than it won and the exact two-sided McNemar p < ``--alpha``). Runs of
one group (e.g. the extended protocol's seeds 0 and 1) are pooled trial by trial before the test, so the group
is judged once. Exit code 0: ship; 1: do not ship; 2: bad input (runs of other trials, a missing protocol).

    python experiments/ship_rule.py \\
      --pair table1 paper experiments/runs/table1_paper_h200_2026-12-24_s46_det_jaw_tips OUT/table1_paper/jaw_tips \\
      --pair extended extended SHIPPED/seed0/jaw_tips OUT/extended_seed0/jaw_tips \\
      --pair extended extended SHIPPED/seed1/jaw_tips OUT/extended_seed1/jaw_tips
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from compare_runs import run_records  # noqa: E402
from pool_ablation import paired_comparison  # noqa: E402

DEFAULT_ALPHA = 0.05  # the two-sided level the rule was declared with (experiments/README, fifty-third session)


def judge(groups: dict[str, dict], alpha: float = DEFAULT_ALPHA) -> dict:
    """groups: {name: {"protocol", "shipped": [records], "candidate": [records]}} ->
    {"ship": bool, "alpha", "groups": {name: {"shipped_pct", "candidate_pct", "trials", "lost", "won",
    "p_two_sided", "significantly_below"}}}. ValueError unless each group's two sides hold the same trials."""
    if not groups:
        raise ValueError("no groups to judge: give at least one --pair")
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"--alpha must be in (0, 1); got {alpha}")
    out = {"alpha": alpha, "groups": {}}
    for name, g in groups.items():
        test = paired_comparison(g["shipped"], g["candidate"], g["protocol"], name=f"the candidate of {name!r}")
        t = test["trial_test"]
        below = t["b"] > t["c"] and t["p_two_sided"] < alpha
        out["groups"][name] = {
            "protocol": g["protocol"], "trials": test["trials"],
            "shipped_pct": 100.0 * sum(bool(r["success"]) for r in g["shipped"]) / test["trials"],
            "candidate_pct": 100.0 * sum(bool(r["success"]) for r in g["candidate"]) / test["trials"],
            "lost": t["b"], "won": t["c"], "p_two_sided": t["p_two_sided"], "significantly_below": below}
    out["ship"] = not any(g["significantly_below"] for g in out["groups"].values())
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pair", nargs=4, action="append", default=[],
                    metavar=("GROUP", "PROTOCOL", "SHIPPED_RUN", "CANDIDATE_RUN"),
                    help="one paired run; runs of the same GROUP are pooled (PROTOCOL: paper or extended)")
    ap.add_argument("--alpha", type=float, default=DEFAULT_ALPHA, help="two-sided level of the McNemar test")
    ap.add_argument("--out", default="", help="also write the verdict as JSON here")
    args = ap.parse_args(argv)
    groups: dict[str, dict] = {}
    try:
        for name, protocol, shipped, candidate in args.pair:
            if protocol not in ("paper", "extended"):
                raise ValueError(f"--pair {name}: PROTOCOL must be paper or extended; got {protocol!r}")
            g = groups.setdefault(name, {"protocol": protocol, "shipped": [], "candidate": []})
            if g["protocol"] != protocol:
                raise ValueError(f"--pair {name}: group mixes protocols {g['protocol']!r} and {protocol!r}")
            g["shipped"] += run_records(shipped, protocol)
            g["candidate"] += run_records(candidate, protocol)
        verdict = judge(groups, args.alpha)
    except (ValueError, FileNotFoundError) as e:
        print(f"ship_rule: {e}", file=sys.stderr)
        return 2
    verdict["pairs"] = args.pair
    text = json.dumps(verdict, indent=1)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    return 0 if verdict["ship"] else 1


if __name__ == "__main__":
    sys.exit(main())
