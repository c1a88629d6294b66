"""Pool ablation runs (Table 2) over disjoint scenes, and compare each ablation with the full model pairwise.

The extended protocol's Table 2 is 3,000 trials per policy, run in parts with different ``--seed`` (instance
seeds ``seed * 1000 + i``, so the parts share no scene):

    python experiments/ablation.py --protocol extended --views-per-task 3 --instances 2 --seed 1 --out-dir R
    python experiments/ablation.py --protocol extended --views-per-task 3 --instances 2 --seed 2 --out-dir R
    python experiments/pool_ablation.py R/*/ --out-dir results/ablation_pooled

Every policy of one run sees the same scenes, views and ranks, so the comparison with the full model is paired:
for each ablation, the trials only the full model solved (b) against those only the ablation solved (c), with
the exact McNemar test (binomial, n = b + c, p = 1/2; one-sided: "the ablation is worse"). Trials of one view
share a scene and are correlated, so the same test is also given over views (a sign test on the views where the
two policies' success counts differ), which is the conservative one. The runs must agree on what was measured
(tasks, gripper, checkpoint, the executor's settings, trajectories per view); a trial that appears twice for one
policy is refused. The policies may differ between runs: each policy's trials are collected from its own keys and
scenes whatever else runs beside it (the execution maps over trials; no lane reads another), so Table 2's rows can
be run in separate calls on the same ``--seed`` and paired afterwards (the full model with V2 and V4 in one run,
V1, V3 and V5 in another); an ablation is compared with the full model only on identical trials, and one that does
not cover the full model's trials (nor they its) is refused by name. Writes ``<out-dir>/<timestamp>/{metrics.json,
table.md, success.png}`` and prints JSON.
"""

from __future__ import annotations

import json
import os
import sys
from math import comb

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from pool_runs import RELEASE_CONFIG, check_matched, load_metrics, parse_pool_args, trial_identity  # noqa: E402

FULL = "vidbot"
# what must agree across pooled runs, and the release (pool_runs.same_release); not the policies (module doc)
MATCHED_CONFIG = ("tasks", "gripper", "exec")


def binomial_tail(k: int, n: int) -> float:
    """P(X >= k) for X ~ Binomial(n, 1/2) (1.0 when n = 0)."""
    if not 0 <= k <= n:
        raise ValueError(f"k must be in [0, n]; got k={k}, n={n}")
    return sum(comb(n, i) for i in range(k, n + 1)) / 2 ** n


def exact_mcnemar(b: int, c: int) -> dict:
    """Exact McNemar test of b (only the first policy succeeded) against c (only the second did).

    -> {"b", "c", "p_one_sided" (P(X >= b): evidence that the first is better), "p_two_sided"}.
    """
    if b < 0 or c < 0:
        raise ValueError(f"discordant counts must be >= 0; got b={b}, c={c}")
    n = b + c
    return {"b": b, "c": c, "p_one_sided": binomial_tail(b, n),
            "p_two_sided": min(1.0, 2 * binomial_tail(max(b, c), n))}


def pool_policies(runs: list[dict], protocol: str, sources: list[str]) -> dict[str, list[dict]]:
    """{policy: trial records} of ablation runs pooled under ``protocol``; ValueError on mismatch or overlap."""
    if not runs:
        raise ValueError("no runs to pool")
    first = runs[0]["config"]
    pooled: dict[str, list[dict]] = {}
    seen: dict[str, dict[tuple, str]] = {}
    for run, src in zip(runs, sources, strict=True):
        cfg = run["config"]
        if cfg.get("experiment") != "ablation":
            raise ValueError(f"{src} is not an ablation run (experiment {cfg.get('experiment')!r}); benchmark "
                             "runs of one policy are pooled by experiments/pool_runs.py")
        check_matched(cfg, first, MATCHED_CONFIG, src, sources[0])
        if protocol == "extended":
            k, k0 = cfg.get("extended", {}).get("trajectories"), first.get("extended", {}).get("trajectories")
            if k != k0:
                raise ValueError(f"{src}: {k} trajectories per view but {sources[0]} has {k0}")
        if protocol not in run["trials"]:
            raise ValueError(f"{src} has no {protocol!r} trials (it has {sorted(run['trials'])})")
        for pol, records in run["trials"][protocol].items():
            for r in records:
                ident = trial_identity(r, protocol)
                if ident in seen.setdefault(pol, {}):
                    raise ValueError(f"{pol}: trial {ident} is in both {seen[pol][ident]} and {src}; pool runs "
                                     f"of disjoint scenes (different --seed)")
                seen[pol][ident] = src
                pooled.setdefault(pol, []).append(r)
    return pooled


def paired_comparison(full: list[dict], ablation: list[dict], protocol: str, name: str = "the ablation") -> dict:
    """The exact McNemar test over paired trials and the sign test over views (full model first); ValueError
    naming ``name`` unless the two were run on the same trials."""
    from envs.protocol import record_view

    a = {trial_identity(r, protocol): bool(r["success"]) for r in full}
    o = {trial_identity(r, protocol): bool(r["success"]) for r in ablation}
    if a.keys() != o.keys():
        raise ValueError(f"the full model and {name} were not run on the same trials: "
                         f"{len(a.keys() - o.keys())} of the full model's trials are not in {name}'s and "
                         f"{len(o.keys() - a.keys())} of {name}'s not in the full model's (pool the same seeds "
                         "for both)")
    b = sum(a[k] and not o[k] for k in a)
    c = sum(o[k] and not a[k] for k in a)
    views: dict[tuple, list[int]] = {}
    for r in full:
        views.setdefault((r["task_id"], *record_view(r)), [0, 0])[0] += int(bool(r["success"]))
    for r in ablation:
        views[(r["task_id"], *record_view(r))][1] += int(bool(r["success"]))
    vb = sum(f > x for f, x in views.values())
    vc = sum(x > f for f, x in views.values())
    return {"trials": len(a), "views": len(views), "trial_test": exact_mcnemar(b, c),
            "view_test": exact_mcnemar(vb, vc)}


def paired_table(paired: dict[str, dict]) -> str:
    lines = ["### Paired against the full model", "",
             "| ablation | trials | only full / only ablation | p (one-sided) | p (two-sided) | views | views full "
             "better / worse | p (one-sided) |", "|---|---:|---|---:|---:|---:|---|---:|"]
    for pol, p in paired.items():
        t, v = p["trial_test"], p["view_test"]
        lines.append(f"| {pol} | {p['trials']} | {t['b']} / {t['c']} | {t['p_one_sided']:.4f} | "
                     f"{t['p_two_sided']:.4f} | {p['views']} | {v['b']} / {v['c']} | {v['p_one_sided']:.4f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    args = parse_pool_args(argv, __doc__, "ablation", "results/ablation_pooled")
    from envs.protocol import (
        ABLATION_NAMES,
        PAPER_TABLE2,
        bar_plot,
        comparison_table,
        new_run_dir,
        results_digest,
        summarize_records,
    )

    runs = [load_metrics(p) for p in args.runs]
    pooled = pool_policies(runs, args.protocol, list(args.runs))
    summaries = {pol: summarize_records(recs) for pol, recs in pooled.items()}
    paired = ({pol: paired_comparison(pooled[FULL], recs, args.protocol, pol)
               for pol, recs in pooled.items() if pol != FULL} if FULL in pooled else {})
    paper = {k: v for k, v in PAPER_TABLE2.items() if k in pooled}
    n = sum(s["n"] for s in summaries.values())
    md = ["# Ablation (Table 2), pooled", "",
          comparison_table(summaries, paper=paper, title=f"{args.protocol} protocol, {len(runs)} runs pooled "
                                                           f"({n} trials)"),
          paired_table(paired) if paired else "",
          "Paper (Table 2, mean success %): "
          + ", ".join(f"{ABLATION_NAMES[k]} {v:.1f}" for k, v in PAPER_TABLE2.items()) + "\n",
          "Intervals: 95% Wilson score, trials treated as independent (optimistic: trials of one view and "
          "instance are correlated). The view test counts each view once.\n",
          "Runs: " + ", ".join(f"{src} (seed {r['config'].get('seed')}, digest {str(r.get('digest'))[:8]})"
                               for src, r in zip(args.runs, runs, strict=True)), ""]
    out = {"config": {"experiment": "pool_ablation", "protocol": args.protocol,
                      "matched": {k: runs[0]["config"].get(k) for k in (*MATCHED_CONFIG, *RELEASE_CONFIG)},
                      "policies": list(pooled),
                      "sources": list(args.runs), "source_digests": [r.get("digest") for r in runs],
                      "argv": sys.argv[1:] if argv is None else list(argv)},
           "protocols": {args.protocol: {pol: {"mean_success": s["mean_success"],
                                               "mean_success_ci": s["mean_success_ci"], "n": s["n"],
                                               "successes": s["successes"],
                                               "tasks": {t: p["success_rate"] for t, p in s["tasks"].items()},
                                               "paper_mean": PAPER_TABLE2.get(pol)}
                                         for pol, s in summaries.items()}},
           "paired": paired, "digest": results_digest({args.protocol: pooled})}
    if args.out_dir:
        run_dir = new_run_dir(args.out_dir)
        files = {k: os.path.join(run_dir, k) for k in ("metrics.json", "table.md", "success.png")}
        with open(files["table.md"], "w") as f:
            f.write("\n".join(md))
        bar_plot({f"{args.protocol} protocol, pooled": summaries}, files["success.png"],
                 title="Ablation (Table 2) success, pooled", paper=paper)
        out.update(out_dir=run_dir, files=list(files.values()))
        with open(files["metrics.json"], "w") as f:
            json.dump({**out, "summaries": summaries, "trials": {args.protocol: pooled}}, f, indent=1)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
