"""Pool benchmark runs of one policy over disjoint scenes into one summary (the extended protocol in parts).

The extended protocol is 500 trials per task by default, more than one machine or session may have time for.
Run it in parts with different ``--seed`` (instance seeds ``seed * 1000 + i``, so the parts share no scene),
then pool the parts' ``metrics.json``:

    python experiments/benchmark.py --policy vidbot --protocol extended --seed 2 --out-dir results/ext
    python experiments/benchmark.py --policy vidbot --protocol extended --seed 3 --out-dir results/ext
    python experiments/pool_runs.py results/ext/*/ --protocol extended --out-dir results/ext_pooled

The runs must agree on what was measured (policy, gripper, checkpoint, the executor's settings and the
protocol's per-view trajectories); a trial that appears in two runs (the same task, scene and view, and the
same trial or rank) is refused rather than counted twice. Writes ``<out-dir>/<timestamp>/{metrics.json,
table.md, success.png}`` with the pooled Wilson intervals (trials as independent, as ``benchmark.py``'s) and the
views with at least one success per task, and prints the JSON summary.
"""

from __future__ import annotations

import argparse
import gzip
import json
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

# config entries that must be equal across pooled runs: they change what a trial measures (the release is
# matched by same_release)
MATCHED_CONFIG = ("policy", "gripper", "exec")
RELEASE_CONFIG = ("checkpoint", "release_digest")  # recorded beside MATCHED_CONFIG in a pooled summary


def same_release(cfg: dict, first: dict) -> bool:
    """Whether two runs' learned policies loaded the same release: by ``release_digest`` where both runs
    recorded one (what the release predicts with, whatever folder it was loaded from), else by the folder."""
    a, b = cfg.get("release_digest"), first.get("release_digest")
    if a is not None and b is not None:
        return a == b
    return cfg.get("checkpoint") == first.get("checkpoint")


# ExecConfig fields added after runs were first recorded, with the value those earlier runs used
EXEC_ADDED_DEFAULTS = {"attach_from": "grasp_point", "break_away": True}


def matched_value(cfg: dict, key: str):
    """``cfg[key]`` as compared across runs (an older run's executor settings completed with the value that it
    used for fields added since, ``EXEC_ADDED_DEFAULTS``)."""
    value = cfg.get(key)
    if key == "exec" and isinstance(value, dict):
        value = {**EXEC_ADDED_DEFAULTS, **value}
    return value


def check_matched(cfg: dict, first: dict, keys: tuple[str, ...], src: str, first_src: str) -> None:
    """ValueError naming the first of ``keys`` (or the release) on which ``cfg`` differs from ``first``."""
    for key in keys:
        if matched_value(cfg, key) != matched_value(first, key):
            raise ValueError(f"{src}: config {key!r} is {cfg.get(key)!r} but {first_src} has "
                             f"{first.get(key)!r}; only runs that measure the same thing can be pooled")
    if not same_release(cfg, first):
        raise ValueError(f"{src}: release {cfg.get('checkpoint')!r} (digest {cfg.get('release_digest')}) but "
                         f"{first_src} has {first.get('checkpoint')!r} (digest {first.get('release_digest')}); "
                         "only runs that measure the same thing can be pooled")


def load_metrics(path: str) -> dict:
    """A benchmark run's metrics.json (``path`` the file, gzipped or not, or its run folder)."""
    file = path
    if os.path.isdir(path):
        file = os.path.join(path, "metrics.json")
        if not os.path.isfile(file):  # committed runs are gzipped (experiments/runs/README.md)
            file += ".gz"
    if not os.path.isfile(file):
        raise FileNotFoundError(f"no benchmark metrics at {path!r} (expected a metrics.json[.gz] or its folder)")
    with (gzip.open(file, "rt") if file.endswith(".gz") else open(file)) as f:
        m = json.load(f)
    if "config" not in m or "trials" not in m:
        raise ValueError(f"{file} is not a benchmark run's metrics.json (no 'config' / 'trials')")
    return m


def write_json(path: str, obj) -> None:
    """Writes ``obj`` as indented JSON to ``path``, gzip-compressed where the name ends in ``.gz`` (as the
    records under ``experiments/runs`` are; ``load_metrics`` and ``plot_sample_paths.py`` read them so)."""
    text = json.dumps(obj, indent=1)
    with (gzip.open(path, "wt") if str(path).endswith(".gz") else open(path, "w")) as f:
        f.write(text)


def trial_identity(record: dict, protocol: str) -> tuple:
    """What makes a trial itself: task, scene and view (``record_view``), and trial (paper) or rank (extended)."""
    from envs.protocol import record_view

    return record["task_id"], *record_view(record), record["rank" if protocol == "extended" else "trial"]


def pool(runs: list[dict], protocol: str, sources: list[str] | None = None) -> dict:
    """-> {"config", "records", "sources"} of runs pooled under ``protocol``.

    Raises ValueError when a run lacks the protocol, the runs disagree on a ``MATCHED_CONFIG`` entry (or, for
    the extended protocol, on the trajectories per view), or a trial appears twice.
    """
    if not runs:
        raise ValueError("no runs to pool")
    sources = sources or [f"run {i}" for i in range(len(runs))]
    first = runs[0]["config"]
    records, seen = [], {}
    for run, src in zip(runs, sources, strict=True):
        cfg = run["config"]
        check_matched(cfg, first, MATCHED_CONFIG, src, sources[0])
        if protocol == "extended":
            k, k0 = cfg.get("extended", {}).get("trajectories"), first.get("extended", {}).get("trajectories")
            if k != k0:
                raise ValueError(f"{src}: {k} trajectories per view but {sources[0]} has {k0}")
        if protocol not in run["trials"]:
            raise ValueError(f"{src} has no {protocol!r} trials (it has {sorted(run['trials'])})")
        for r in run["trials"][protocol]:
            ident = trial_identity(r, protocol)
            if ident in seen:
                raise ValueError(f"trial {ident} is in both {seen[ident]} and {src}; pool runs of disjoint "
                                 f"scenes (different --seed)")
            seen[ident] = src
            records.append(r)
    return {"config": first, "records": records, "sources": sources}


def views_with_success(records: list[dict]) -> dict[str, int]:
    """{task_id: how many of its (scene, view) pairs have at least one successful trial}."""
    from envs.protocol import record_view

    hit: dict[str, dict[tuple, bool]] = {}
    for r in records:
        view = record_view(r)
        views = hit.setdefault(r["task_id"], {})
        views[view] = views.get(view, False) or bool(r["success"])
    return {tid: sum(views.values()) for tid, views in hit.items()}


def parse_pool_args(argv, doc: str, experiment: str, default_out: str) -> argparse.Namespace:
    """The pooling scripts' command line: run folders, the protocol to pool, the output folder."""
    ap = argparse.ArgumentParser(description=doc.split("\n")[0])
    ap.add_argument("runs", nargs="+", help=f"{experiment} run folders or their metrics.json")
    ap.add_argument("--protocol", default="extended", choices=("paper", "extended"))
    ap.add_argument("--out-dir", default=default_out, help="'' to write nothing")
    return ap.parse_args(argv)


def main(argv=None) -> dict:
    args = parse_pool_args(argv, __doc__, "benchmark", "results/pooled")
    from envs.protocol import (
        PAPER_TABLE1_TASKS,
        POLICY_PAPER_ROW,
        bar_plot,
        markdown_table,
        new_run_dir,
        results_digest,
        summarize_records,
    )

    runs = [load_metrics(p) for p in args.runs]
    pooled = pool(runs, args.protocol, sources=list(args.runs))
    summary = summarize_records(pooled["records"])
    for tid, n_views in views_with_success(pooled["records"]).items():
        summary["tasks"][tid]["views_with_success"] = n_views
    policy = pooled["config"]["policy"]
    row = POLICY_PAPER_ROW.get(policy)
    paper = PAPER_TABLE1_TASKS[row] if row else None
    md = [f"# Pooled benchmark: {policy}", "",
          markdown_table(summary, paper=paper, title=f"{args.protocol} protocol, {len(runs)} runs pooled "
                                                     f"({summary['n']} trials)"),
          "Views with at least one success (of the task's views): "
          + ", ".join(f"{t} {p['views_with_success']}/{p['views']}" for t, p in summary["tasks"].items()), "",
          "Intervals: 95% Wilson score, trials treated as independent (optimistic: trials of one view and "
          "instance are correlated).", "", "Runs: " + ", ".join(f"{src} (seed {r['config'].get('seed')}, commit "
                                   f"{str(r['config'].get('git', {}).get('commit', '?'))[:7]})"
                                   for src, r in zip(pooled["sources"], runs, strict=True)), ""]
    out = {"config": {"experiment": "pool_runs", "protocol": args.protocol, "policy": policy,
                      "matched": {k: pooled["config"].get(k) for k in (*MATCHED_CONFIG, *RELEASE_CONFIG)},
                      "sources": pooled["sources"], "source_digests": [r.get("digest") for r in runs],
                      "argv": sys.argv[1:] if argv is None else list(argv)},
           "protocols": {args.protocol: summary}, "digest": results_digest({args.protocol: pooled["records"]})}
    if args.out_dir:
        run_dir = new_run_dir(args.out_dir)
        files = {k: os.path.join(run_dir, k) for k in ("metrics.json", "table.md", "success.png")}
        with open(files["table.md"], "w") as f:
            f.write("\n".join(md))
        bar_plot({args.protocol: summary}, files["success.png"], title=f"{policy} success, pooled",
                 paper={args.protocol: paper["mean"]} if paper else None)
        out.update(out_dir=run_dir, files=list(files.values()))
        with open(files["metrics.json"], "w") as f:
            json.dump({**out, "trials": {args.protocol: pooled["records"]}}, f, indent=1)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
