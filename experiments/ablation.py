"""The ablation study (Table 2): ``vidbot`` and ``vidbot-V1`` .. ``vidbot-V5`` on the six ablation tasks.

Tasks T02 close slide cabinet, T04 open hinge cabinet, T05 open microwave, T06 pull drawer, T09 open dishwasher,
T11 pick up can; protocols as in ``experiments/benchmark.py`` (paper: 3 views x 5 trials on one scene per task;
extended: instances x random views x ranked trajectories). V1 no coarse goal, V2 no multi-goal guidance, V3 no
normal guidance, V4 no collision guidance, V5 random instead of cost ranking. The paper reports only the average
over the six tasks (full 85.6, V1 57.8, V2 73.3, V3 76.7, V4 77.8, V5 74.5).

All policies' trials execute together (one MJX program per template). Writes
``<out-dir>/<timestamp>/{config.json, metrics.json, table.md, success.png}`` and prints a JSON summary. As in
``benchmark.py``, ``--attach-from`` and ``--break-away`` take comma-separated lists: the trials are collected once
and executed under each setting, one run folder per setting under ``<out-dir>/attach_<value>[_nobreak]``.

    python experiments/ablation.py                                           # GPU, MJX, both protocols
    python experiments/ablation.py --policies oracle,line,still --backend cpu --no-render \\
        --instances 1 --views-per-task 2 --trajectories 2                    # CPU smoke run
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from benchmark import (  # noqa: E402
    add_common_args,
    apply_model_args,
    checkpoint_config,
    collect_all,
    exec_config,
    execute_all,
    protocol_config,
    variant_args,
)

from envs.protocol import ABLATION_POLICIES, ABLATION_TASKS  # noqa: E402
from vidbot_jax import determinism  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policies", default=",".join(ABLATION_POLICIES), help="comma-separated registered policies")
    add_common_args(ap, ",".join(ABLATION_TASKS))
    ap.add_argument("--out-dir", default="results/ablation", help="'' to write nothing")
    args = ap.parse_args(argv)
    determinism.use_deterministic_gpu_ops()  # before the first array operation starts JAX's backends
    apply_model_args(args)

    from envs.protocol import parse_protocols

    policies = [p.strip() for p in args.policies.split(",") if p.strip()]
    if not policies:
        raise SystemExit("--policies is empty")
    protocols = parse_protocols(args.protocol)
    t0 = time.time()
    trials, t_collect = collect_all(policies, protocols, args)
    # the same trials executed under each executor setting
    return [report(a, argv, policies, protocols, trials, t_collect, t0) for a in variant_args(args)][0]


def report(args, argv, policies: list[str], protocols: list[str], trials: dict, t_collect: dict,
           t0: float) -> dict:
    """Executes the collected ``trials`` under ``args``'s executor settings, writes the run (``args.out_dir``)
    and prints and returns its summary."""
    from envs.protocol import (
        ABLATION_NAMES,
        PAPER_TABLE2,
        bar_plot,
        comparison_table,
        git_state,
        markdown_table,
        new_run_dir,
        results_digest,
        summarize_with_intervals,
        trial_records,
    )
    from envs.tasks import parse_tasks

    t1 = time.time()
    results = execute_all(trials, args)
    t_exec = time.time() - t1
    tids = [t.task_id for t in parse_tasks(args.tasks)]
    config = {"experiment": "ablation", "policies": policies, "protocols": protocols, **protocol_config(args),
              "exec": dataclasses.asdict(exec_config(args)), **checkpoint_config(),
              "argv": sys.argv[1:] if argv is None else list(argv), "git": git_state()}
    summaries = {proto: {} for proto in protocols}
    records = {proto: {} for proto in protocols}
    for (pol, proto), tr in trials.items():
        summaries[proto][pol] = summarize_with_intervals(tr, results[(pol, proto)])
        records[proto][pol] = trial_records(tr, results[(pol, proto)])
    paper = {k: v for k, v in PAPER_TABLE2.items() if k in policies}
    md = ["# Ablation (Table 2)", ""]
    if sorted(tids) != sorted(ABLATION_TASKS):
        md.append(f"Note: the paper's means are over {', '.join(ABLATION_TASKS)}; this run has {', '.join(tids)}.\n")
    for proto in protocols:
        n = sum(s["n"] for s in summaries[proto].values())
        md.append(comparison_table(summaries[proto], paper=paper, title=f"{proto} protocol ({n} trials)"))
    md.append("Paper (Table 2, mean success %): "
              + ", ".join(f"{ABLATION_NAMES[k]} {v:.1f}" for k, v in PAPER_TABLE2.items()) + "\n")
    md.append("Intervals: 95% Wilson score, trials treated as independent (optimistic: trials of one view and "
              "instance are correlated).\n")
    md.append("## Per-policy details\n")
    for proto in protocols:
        for pol, s in summaries[proto].items():
            md.append(markdown_table(s, paper={"mean": PAPER_TABLE2[pol]} if pol in PAPER_TABLE2 else None,
                                     title=f"{pol} ({ABLATION_NAMES.get(pol, pol)}), {proto} protocol"))
    out = {"config": config,
           "protocols": {proto: {pol: {"mean_success": s["mean_success"], "mean_success_ci": s["mean_success_ci"],
                                       "n": s["n"], "tasks": {t: p["success_rate"] for t, p in s["tasks"].items()},
                                       "paper_mean": PAPER_TABLE2.get(pol)}
                                 for pol, s in summaries[proto].items()} for proto in protocols},
           "digest": results_digest(records),
           "timing_s": {"collect": {f"{p}/{q}": v for (p, q), v in t_collect.items()}, "execute": t_exec,
                        "total": time.time() - t0}}
    if args.out_dir:
        run_dir = new_run_dir(args.out_dir)
        files = {k: os.path.join(run_dir, k) for k in ("config.json", "metrics.json", "table.md", "success.png")}
        with open(files["config.json"], "w") as f:
            json.dump(config, f, indent=2)
        with open(files["table.md"], "w") as f:
            f.write("\n".join(md))
        bar_plot({f"{proto} protocol": summaries[proto] for proto in protocols}, files["success.png"],
                 title="Ablation (Table 2) success", paper=paper)
        out.update(out_dir=run_dir, files=list(files.values()))
        with open(files["metrics.json"], "w") as f:
            json.dump({**out, "summaries": summaries, "trials": records}, f, indent=1)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
