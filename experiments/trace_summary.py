"""Summarises a JAX profiler trace (``jax.profiler.trace(dir, create_perfetto_trace=True)``) per device op.

    python experiments/trace_summary.py TRACE_DIR [--top 40]        # prints JSON

For each line of each device (a trace process named ``/device:...``, one entry per thread: a GPU's streams,
its "XLA Ops" and "XLA Modules" lines; on the CPU, the XLA thunk threads of ``/host:CPU``) it reports the number
of op executions, the summed op time, the span from the first op's start to the last op's end, and so the share
of the span the device spent in ops (1 - that share is idle time between ops: launch latency or host waits),
plus the ``top`` HLO ops by summed time with their counts. Used by
``bench_sampling.py --profile-dir`` to see where one observation's sampling time goes.
"""

from __future__ import annotations

import argparse
import collections
import glob
import gzip
import json
import os


def _load_events(trace_dir: str) -> list[dict]:
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "perfetto_trace.json.gz"), recursive=True))
    if not files:
        raise FileNotFoundError(f"trace_dir {trace_dir!r}: no perfetto_trace.json.gz below it (was the trace taken "
                                "with create_perfetto_trace=True?)")
    with gzip.open(files[-1], "rt") as f:
        data = json.load(f)
    return data["traceEvents"] if isinstance(data, dict) else data


def summarize(trace_dir: str, top: int = 40) -> dict:
    """Per-device op statistics of the newest trace under ``trace_dir`` (times in microseconds)."""
    events = _load_events(trace_dir)
    names = {e["pid"]: e["args"]["name"] for e in events if e.get("ph") == "M" and e.get("name") == "process_name"}
    threads = {(e["pid"], e.get("tid")): e["args"]["name"] for e in events
               if e.get("ph") == "M" and e.get("name") == "thread_name"}
    per_device: dict[str, list[dict]] = collections.defaultdict(list)
    for e in events:
        if e.get("ph") != "X" or "dur" not in e:
            continue
        proc = names.get(e.get("pid"), "")
        args = e.get("args") or {}
        on_device = proc.startswith("/device:")
        on_cpu_thunk = proc.startswith("/host:CPU") and "hlo_op" in args
        if on_device or on_cpu_thunk:
            # A GPU's trace has several lines (streams, "XLA Ops", "XLA Modules") over the same time: one each.
            per_device[f"{proc} | {threads.get((e['pid'], e.get('tid')), e.get('tid'))}"].append(e)
    out = {}
    for proc, evs in per_device.items():
        by_op: dict[str, list[float]] = collections.defaultdict(lambda: [0, 0.0])
        for e in evs:
            op = (e.get("args") or {}).get("hlo_op") or e["name"]
            by_op[op][0] += 1
            by_op[op][1] += float(e["dur"])
        start = min(float(e["ts"]) for e in evs)
        end = max(float(e["ts"]) + float(e["dur"]) for e in evs)
        busy = sum(v[1] for v in by_op.values())
        ranked = sorted(by_op.items(), key=lambda kv: -kv[1][1])[:top]
        out[proc] = {"op_executions": len(evs), "op_time_us": busy, "span_us": end - start,
                     "busy_share": busy / max(end - start, 1e-9),
                     "top_ops": [{"op": k, "count": v[0], "total_us": v[1], "mean_us": v[1] / v[0]}
                                 for k, v in ranked]}
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("trace_dir")
    ap.add_argument("--top", type=int, default=40)
    args = ap.parse_args()
    print(json.dumps(summarize(args.trace_dir, args.top), indent=2))


if __name__ == "__main__":
    main()
