"""Benchmark of the coarse stage: train-step time at batch 64 and inference latency. Prints JSON.

    python experiments/bench_coarse.py [--batch 64] [--repeats 20] [--dtype float32|bfloat16] [--small]
        [--parts train_goal,train_contact,infer] [--out bench.json]

- train step (goal and contact, default configs: 256x448 observations, 256x256 crops): the jitted, data-parallel
  step over all visible devices (labels are computed inside the step from the label points), median wall time
  over ``repeats`` steps after compilation, rotating among several batches; samples/s; compile time;
- inference: ``predict_coarse`` (both networks + the GMM read-out + lifting), at batch 1 and ``--infer-batch``;
- each timed function is checked not to recompile on new inputs of the same shapes (``recompiled``);
- parameter counts and float32 sizes of both models.
``--small``: tiny models and 64x112 images, batch 8, for a CPU smoke run.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import platform
import time

import jax
import numpy as np

from vidbot_jax import coarse
from vidbot_jax.train import batches, sharding, synthetic_coarse
from vidbot_jax.train.coarse_step import CoarseTask, TrainConfig, setup
from vidbot_jax.train.optim import OptimConfig

# Distinct scenes rendered; the benchmark batches are drawn from them (rendering 64 full-size scenes on the
# host would only time the renderer).
NUM_SCENES = 16


def _median_ms(ts: list[float]) -> float:
    return float(np.median(ts) * 1e3)


def bench_train(task: CoarseTask, ds: batches.CoarseDataset, batch: int, repeats: int, mesh=None) -> dict:
    """``mesh``: the devices the step is split over (default: all visible)."""
    cfg = TrainConfig(batch_size=batch, steps=repeats + 1, optim=OptimConfig(warmup_steps=1, total_steps=10_000))
    mesh, state, step = setup(task, cfg, mesh)
    rng = np.random.default_rng(0)
    host = [ds.batch(rng.integers(0, len(ds), batch)) for _ in range(3)]
    dev = [sharding.shard_batch(b, mesh) for b in host]
    t = time.perf_counter()
    state, m = step(state, dev[0])
    jax.block_until_ready(m)
    compile_s = time.perf_counter() - t
    size = step._cache_size()
    ts = []
    with jax.log_compiles(True):  # any recompilation in the timed loop shows on stderr
        for i in range(repeats):
            t = time.perf_counter()
            state, m = step(state, dev[(i + 1) % len(dev)])
            jax.block_until_ready(m)
            ts.append(time.perf_counter() - t)
    # Including the host -> device transfer of a fresh batch (what a training loop pays per step).
    t = time.perf_counter()
    state, m = step(state, sharding.shard_batch(host[1], mesh))
    jax.block_until_ready(m)
    with_transfer = time.perf_counter() - t
    ms = _median_ms(ts)
    return {"batch": batch, "devices": int(mesh.devices.size), "compile_s": compile_s, "step_ms_median": ms,
            "step_ms_min": float(np.min(ts) * 1e3), "step_ms_with_host_batch": with_transfer * 1e3,
            "samples_per_s": batch / (ms / 1e3), "loss": float(m["loss"]),
            "recompiled": step._cache_size() != size, "param_count": coarse.param_count(state.params)}


def bench_infer(goal_cfg, contact_cfg, ds: batches.CoarseDataset, batch: int, repeats: int) -> dict:
    key = jax.random.PRNGKey(0)
    gp = jax.jit(lambda k: coarse.init_goal(goal_cfg, k))(key)
    cp = jax.jit(lambda k: coarse.init_contact(contact_cfg, k))(key)
    rng = np.random.default_rng(1)
    obs = [batches.to_device(ds.batch(rng.integers(0, len(ds), batch))).obs for _ in range(3)]

    def run(o, i):
        return coarse.predict_coarse(gp, cp, o, jax.random.PRNGKey(i), goal_cfg=goal_cfg, contact_cfg=contact_cfg)

    t = time.perf_counter()
    jax.block_until_ready(run(obs[0], 0))
    compile_s = time.perf_counter() - t
    size = coarse.predict_coarse._cache_size()
    ts = []
    with jax.log_compiles(True):
        for i in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(run(obs[(i + 1) % len(obs)], i + 1))
            ts.append(time.perf_counter() - t)
    return {"batch": batch, "compile_s": compile_s, "latency_ms_median": _median_ms(ts),
            "latency_ms_min": float(np.min(ts) * 1e3), "per_sample_ms": _median_ms(ts) / batch,
            "recompiled": coarse.predict_coarse._cache_size() != size}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=None, help="train batch (default 64; 8 with --small)")
    ap.add_argument("--infer-batch", type=int, default=16)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"], help="compute dtype")
    ap.add_argument("--small", action="store_true", help="CPU smoke sizes")
    ap.add_argument("--parts", default="train_goal,train_contact,infer",
                    help="comma-separated subset of train_goal, train_contact, infer (to split long runs)")
    ap.add_argument("--out", help="also write the JSON here")
    args = ap.parse_args()
    batch = args.batch or (8 if args.small else 64)

    if args.small:
        hw = (64, 112)
        goal_cfg = dataclasses.replace(coarse.tiny_goal_config(*hw), dtype=args.dtype)
        contact_cfg = dataclasses.replace(coarse.tiny_contact_config(), dtype=args.dtype)
    else:
        hw = coarse.GOAL_INPUT_HW
        goal_cfg = coarse.GoalConfig(dtype=args.dtype)
        contact_cfg = coarse.ContactConfig(dtype=args.dtype)
    syn = synthetic_coarse.SyntheticConfig(height=hw[0], width=hw[1])
    t = time.perf_counter()
    ds, _ = synthetic_coarse.make_samples(NUM_SCENES, 0, syn, text_encoder=synthetic_coarse.random_text_encoder())
    render_s = time.perf_counter() - t

    result = {
        "device": str(jax.devices()[0].device_kind), "num_devices": len(jax.devices()),
        "platform": jax.devices()[0].platform, "jax": jax.__version__, "python": platform.python_version(),
        "dtype": args.dtype, "small": args.small, "image_hw": list(hw), "crop": contact_cfg.crop_size,
        "scene_render_s": render_s,
        "params": {
            "goal": coarse.param_count(jax.eval_shape(lambda k: coarse.init_goal(goal_cfg, k), jax.random.PRNGKey(0))),
            "contact": coarse.param_count(jax.eval_shape(lambda k: coarse.init_contact(contact_cfg, k),
                                                         jax.random.PRNGKey(0))),
        },
    }
    result["params_mb_float32"] = {k: 4 * v / 1e6 for k, v in result["params"].items()}
    parts = set(args.parts.split(","))
    unknown = parts - {"train_goal", "train_contact", "infer"}
    if unknown:
        raise SystemExit(f"unknown --parts {sorted(unknown)}")
    for kind in ("goal", "contact"):
        if f"train_{kind}" in parts:
            result[f"train_{kind}"] = bench_train(CoarseTask(kind, goal_cfg, contact_cfg), ds, batch, args.repeats)
    if "infer" in parts:
        result["infer_b1"] = bench_infer(goal_cfg, contact_cfg, ds, 1, args.repeats)
        result["infer_batch"] = bench_infer(goal_cfg, contact_cfg, ds, args.infer_batch, args.repeats)
    text = json.dumps(result, indent=1)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")


if __name__ == "__main__":
    main()
