"""Table 1 with every evaluated row: combines the ``metrics.json`` of ``experiments/benchmark.py`` runs (one per
policy: ours and the baselines, possibly from different machines) into one JSON + Markdown table beside the
paper's rows (per task and mean) + a bar plot per protocol.

    python experiments/benchmark.py --policy vidbot --out-dir results/benchmark
    python experiments/benchmark.py --policy vrb --out-dir results/benchmark
    python experiments/table1.py results/benchmark/*/metrics.json --out-dir results/table1

The latest run of each (policy, protocol) wins when several are given.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))


def combine(metrics_files: list[str]) -> dict:
    """-> {protocol: {policy: summary}} from benchmark metrics files, gzipped or not, or their run folders
    (``pool_runs.load_metrics``; later files override earlier ones)."""
    from pool_runs import load_metrics

    out: dict[str, dict] = {}
    for path in metrics_files:
        m = load_metrics(path)
        pol = m["config"]["policy"]
        for proto, summary in m["protocols"].items():
            out.setdefault(proto, {})[pol] = summary
    if not out:
        raise ValueError("no benchmark results in the given files")
    return out


def paper_rows_markdown() -> str:
    """The paper's Table 1 rows as a Markdown table (T01..T13, mean)."""
    from envs.protocol import PAPER_TABLE1_TASKS

    tids = [f"T{i:02d}" for i in range(1, 14)]
    lines = ["| paper row | " + " | ".join(tids) + " | mean |", "|---|" + "---:|" * 14]
    for row, vals in PAPER_TABLE1_TASKS.items():
        cells = [f"{vals[t]:.1f}" if t in vals else "-" for t in tids]
        lines.append(f"| {row} | " + " | ".join(cells) + f" | {vals['mean']:.1f} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("metrics", nargs="+",
                    help="metrics.json[.gz] files (or run folders) of experiments/benchmark.py runs")
    ap.add_argument("--out-dir", default="results/table1")
    args = ap.parse_args(argv)
    from envs.protocol import PAPER_TABLE1, POLICY_PAPER_ROW, bar_plot, comparison_table

    by_proto = combine(args.metrics)
    paper_means = {pol: PAPER_TABLE1[POLICY_PAPER_ROW[pol]] for s in by_proto.values() for pol in s
                   if pol in POLICY_PAPER_ROW}
    md = ["# Table 1: success rates of every evaluated policy", ""]
    for proto, summaries in by_proto.items():
        md.append(comparison_table(summaries, paper=paper_means, title=f"{proto} protocol (ours, measured)"))
    md += ["### The paper's Table 1", "", paper_rows_markdown(),
           "Intervals: 95% Wilson score over the protocol's trials.\n"]
    os.makedirs(args.out_dir, exist_ok=True)
    files = {k: os.path.join(args.out_dir, k) for k in ("table1.json", "table1.md", "table1.png")}
    out = {"protocols": {p: {pol: {"mean_success": s["mean_success"], "mean_success_ci": s["mean_success_ci"],
                                   "tasks": {t: v["success_rate"] for t, v in s["tasks"].items()}, "n": s["n"]}
                             for pol, s in summ.items()} for p, summ in by_proto.items()},
           "paper_means": paper_means, "sources": list(args.metrics), "files": list(files.values())}
    with open(files["table1.json"], "w") as f:
        json.dump(out, f, indent=1)
    with open(files["table1.md"], "w") as f:
        f.write("\n".join(md))
    bar_plot({f"{p} protocol": s for p, s in by_proto.items()}, files["table1.png"], title="Table 1",
             paper=paper_means)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
