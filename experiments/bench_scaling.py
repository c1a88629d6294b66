"""Scaling over the GPUs of one host (issue 10): training throughput and benchmark-sweep throughput on 1, 2, 4, ...
devices, with the scaling efficiency against one device. Prints JSON.

    python experiments/bench_scaling.py [--devices 1,2,4,8] [--parts train,sweep] [--mode strong|weak] [--small]

- train: the contact predictor's jitted data-parallel step (``vidbot_jax.train.sharding``), median step time after
  compilation. ``strong``: the global batch ``--batch`` is fixed and split over k devices; ``weak``: ``--batch``
  per device. samples/s_k / (k x samples/s_1) is the efficiency.
- sweep: oracle affordances on the drawer and the microwave (T06, T05) executed under MJX with the rollouts split
  over k devices (``envs.executor.execute_mjx(mesh=)``, as ``experiments/benchmark.py --devices k``). ``strong``:
  ``--rollouts`` in all; ``weak``: per device. rollouts/s_k / (k x rollouts/s_1) is the efficiency.

On a CPU, force host devices to smoke-test it:
``XLA_FLAGS=--xla_force_host_platform_device_count=2 python experiments/bench_scaling.py --small``.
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

import jax  # noqa: E402
import numpy as np  # noqa: E402
from bench_coarse import NUM_SCENES, bench_train  # noqa: E402

from vidbot_jax import coarse  # noqa: E402
from vidbot_jax.train import sharding, synthetic_coarse  # noqa: E402
from vidbot_jax.train.coarse_step import CoarseTask  # noqa: E402


def device_counts(text: str | None, available: int) -> list[int]:
    """"1,2,4" -> [1, 2, 4]; None -> 1 and the powers of two up to ``available``. ValueError past ``available``."""
    if text is None:
        counts = [1] + [2 ** i for i in range(1, 8) if 2 ** i <= available]
        return sorted(set(counts + [available]))
    counts = sorted({int(x) for x in text.split(",")})
    if counts[0] < 1 or counts[-1] > available:
        raise ValueError(f"--devices must lie in 1..{available} (the visible devices); got {text!r}")
    return counts


def efficiency(rows: list[dict], rate: str) -> None:
    """Adds ``speedup`` and ``efficiency`` (rate_k / (k rate_1)) to rows sorted by ``devices``."""
    base = rows[0][rate] / rows[0]["devices"]
    for r in rows:
        r["speedup"] = r[rate] / rows[0][rate]
        r["efficiency"] = r[rate] / (r["devices"] * base)


def bench_sweep(counts: list[int], rollouts: int, mode: str, repeats: int) -> list[dict]:
    from envs.protocol import collect_protocol, run_chunked

    # One set of oracle trials (2 tasks x 3 views x 5 trajectories), tiled to the sweep size.
    base = collect_protocol("oracle", "paper", "T05,T06", seed=0, render=False, trials=5, views="0,1,2")
    rows = []
    for k in counts:
        n = rollouts * (k if mode == "weak" else 1)
        trials = [base[i % len(base)] for i in range(n)]
        mesh = sharding.data_mesh(jax.local_devices()[:k]) if k > 1 else None
        t = time.perf_counter()
        first = run_chunked(trials, "mjx", mesh=mesh)
        compile_s = time.perf_counter() - t
        ts = []
        for _ in range(repeats):
            t = time.perf_counter()
            res = run_chunked(trials, "mjx", mesh=mesh)
            ts.append(time.perf_counter() - t)
        wall = float(np.median(ts))
        rows.append({"devices": k, "rollouts": n, "first_call_s": compile_s, "wall_s": wall,
                     "rollouts_per_s": n / wall, "success_rate": float(np.mean([r["success"] for r in res])),
                     "same_as_first_call": [r["success"] for r in res] == [r["success"] for r in first]})
    efficiency(rows, "rollouts_per_s")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--devices", default=None, help="device counts, e.g. 1,2,4 (default: 1 and powers of two)")
    ap.add_argument("--parts", default="train,sweep")
    ap.add_argument("--mode", default="strong", choices=("strong", "weak"))
    ap.add_argument("--batch", type=int, default=None, help="train: global (strong) or per-device (weak) batch")
    ap.add_argument("--rollouts", type=int, default=None, help="sweep: total (strong) or per-device (weak)")
    ap.add_argument("--repeats", type=int, default=10)
    ap.add_argument("--small", action="store_true", help="CPU smoke sizes")
    args = ap.parse_args()
    counts = device_counts(args.devices, len(jax.local_devices()))
    parts = set(args.parts.split(","))
    if parts - {"train", "sweep"}:
        raise SystemExit(f"unknown --parts {sorted(parts - {'train', 'sweep'})}")
    batch = args.batch or (8 if args.small else 64)
    rollouts = args.rollouts or (8 if args.small else 4096)
    dev = jax.devices()[0]
    out: dict = {"device": str(dev.device_kind), "platform": dev.platform, "visible_devices": len(jax.devices()),
                 "jax": jax.__version__, "date": time.strftime("%Y-%m-%d"), "mode": args.mode, "small": args.small}
    if "train" in parts:
        contact = coarse.tiny_contact_config() if args.small else coarse.ContactConfig()
        hw = (64, 112) if args.small else coarse.GOAL_INPUT_HW
        syn = synthetic_coarse.SyntheticConfig(height=hw[0], width=hw[1])
        ds, _ = synthetic_coarse.make_samples(NUM_SCENES, 0, syn, text_encoder=synthetic_coarse.random_text_encoder())
        task = CoarseTask("contact", contact=contact)
        rows = []
        for k in counts:
            b = batch * (k if args.mode == "weak" else 1)
            r = bench_train(task, ds, b, args.repeats, mesh=sharding.data_mesh(jax.local_devices()[:k]))
            rows.append({key: r[key] for key in ("devices", "batch", "compile_s", "step_ms_median", "samples_per_s",
                                                 "recompiled")})
        efficiency(rows, "samples_per_s")
        out["train_contact"] = {"config": dataclasses.asdict(contact) if args.small else "ContactConfig()",
                                "rows": rows}
    if "sweep" in parts:
        out["sweep"] = bench_sweep(counts, rollouts, args.mode, max(1, args.repeats // 5))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
