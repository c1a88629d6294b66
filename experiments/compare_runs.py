"""Paired comparison of benchmark runs made on the same trials (e.g. two releases, same seed and protocol).

Each run after the first is tested against the first on the trials they share by identity (task, scene, view,
trial or rank): exact McNemar over trials, sign test over views (``pool_ablation.paired_comparison``). Writes
a Markdown table (per task success %, trials won each way, p) and a grouped bar plot of per-task success.

    python experiments/compare_runs.py --labels shipped,candidate RUN_A RUN_B --out-dir results/compare
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from pool_ablation import paired_comparison  # noqa: E402
from pool_runs import load_metrics  # noqa: E402


def run_records(path: str, protocol: str) -> list[dict]:
    m = load_metrics(path)
    if protocol not in m["trials"]:
        raise ValueError(f"{path}: no {protocol!r} trials (has {sorted(m['trials'])})")
    return m["trials"][protocol]


def compare(runs: list[list[dict]], labels: list[str], protocol: str) -> dict:
    """-> {"labels", "per_task": {label: {task: %}}, "mean": {label: % (mean over tasks, as the benchmark's)},
    "paired": {label: test vs the first}}."""
    if len(runs) < 2 or len(runs) != len(labels):
        raise ValueError(f"need at least two runs and one label each; got {len(runs)} runs, {len(labels)} labels")
    from envs.protocol import summarize_records

    out = {"labels": labels, "per_task": {}, "mean": {}, "paired": {}}
    for lab, recs in zip(labels, runs, strict=True):
        summary = summarize_records(recs)  # the benchmark's own per-task rates and mean over tasks
        out["per_task"][lab] = {t: 100.0 * v["success_rate"] for t, v in summary["tasks"].items()}
        out["mean"][lab] = 100.0 * summary["mean_success"]
    for lab, recs in zip(labels[1:], runs[1:], strict=True):
        out["paired"][lab] = paired_comparison(runs[0], recs, protocol)
    return out


def _tasks(result: dict) -> list[str]:
    return sorted({t for v in result["per_task"].values() for t in v})


def table(result: dict) -> str:
    labels = result["labels"]
    tasks = _tasks(result)
    lines = ["| run | " + " | ".join(tasks) + " | mean % | trials won: first / this | p, trials | views won | "
             "p, views |", "|---|" + "---:|" * len(tasks) + "---:|---|---:|---|---:|"]
    for lab in labels:
        cells = " | ".join(f"{result['per_task'][lab].get(t, float('nan')):.1f}" for t in tasks)
        p = result["paired"].get(lab)
        tail = ("| | | | |" if p is None else
                f"| {p['trial_test']['b']} / {p['trial_test']['c']} | {p['trial_test']['p_two_sided']:.4f} | "
                f"{p['view_test']['b']} / {p['view_test']['c']} | {p['view_test']['p_two_sided']:.3f} |")
        lines.append(f"| {lab} | {cells} | **{result['mean'][lab]:.1f}** {tail}")
    note = "p: two-sided exact tests against the first run (McNemar over trials, sign test over views)."
    return "\n".join(lines) + f"\n\n{note}\n"


def plot(result: dict, path: str, title: str) -> None:
    import matplotlib
    import numpy as np

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = result["labels"]
    tasks = _tasks(result) + ["mean"]
    x = np.arange(len(tasks))
    w = 0.8 / len(labels)
    fig, ax = plt.subplots(figsize=(max(8.0, 0.75 * len(tasks) * len(labels) / 2 + 4), 3.8))
    for i, lab in enumerate(labels):
        vals = [result["per_task"][lab].get(t, 0.0) for t in tasks[:-1]] + [result["mean"][lab]]
        ax.bar(x + (i - (len(labels) - 1) / 2) * w, vals, w, label=f"{lab} ({result['mean'][lab]:.1f} %)")
    ax.set_xticks(x, tasks)
    ax.set_ylabel("success %")
    ax.set_ylim(0, 105)
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("runs", nargs="+", help="benchmark run folders or metrics.json[.gz]; the first is the reference")
    ap.add_argument("--labels", default="", help="comma-separated, one per run (default: run 0, run 1, ...)")
    ap.add_argument("--protocol", default="paper", choices=("paper", "extended"))
    ap.add_argument("--title", default="")
    ap.add_argument("--out-dir", default="results/compare", help="'' to write nothing")
    args = ap.parse_args(argv)
    labels = args.labels.split(",") if args.labels else [f"run {i}" for i in range(len(args.runs))]
    result = compare([run_records(p, args.protocol) for p in args.runs], labels, args.protocol)
    result["runs"] = args.runs
    md = table(result)
    print(md)
    if args.out_dir:
        out = os.path.join(args.out_dir, time.strftime("%Y%m%d-%H%M%S"))
        os.makedirs(out, exist_ok=True)
        with open(os.path.join(out, "compare.json"), "w") as f:
            json.dump(result, f, indent=1)
        with open(os.path.join(out, "compare.md"), "w") as f:
            f.write(md)
        plot(result, os.path.join(out, "compare.png"), args.title or f"{args.protocol} protocol, paired runs")
        print(json.dumps({"files": [os.path.join(out, n) for n in ("compare.json", "compare.md", "compare.png")]}))
    return result


if __name__ == "__main__":
    main()
