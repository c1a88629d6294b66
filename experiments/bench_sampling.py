"""Benchmark of guided trajectory sampling (the fine stage of ``predict``). Prints JSON.

    python experiments/bench_sampling.py [--batch 195] [--dtype float32|bfloat16] [--small]

Configuration as the paper/original (issue 6): N = 40 samples, K = 100 DDPM steps, H = 80 waypoints, CFG with
w = -0.7 (two U-Net passes per step), reconstruction guidance by jax.grad through the denoiser at every step,
32^3 TSDF features, a 128^3 guidance TSDF, all three costs (goal, collision with 2048 gripper points, normal),
then the final per-term costs of every sample. Random weights (timing only). Reports compile time separately,
the latency for one observation and the throughput for a batch of observations (vmapped, processed in chunks),
and checks that a second call with new inputs of the same shapes does not recompile.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import trace_summary  # noqa: E402

from vidbot_jax import compile_options, diffusion, fine, geometry, guidance, raycast, tsdf  # noqa: E402
from vidbot_jax.nn import group_norm, unet1d  # noqa: E402


def build_observation(rng, K, h, w, res_net, res_guide, n_hand):
    shapes = [raycast.Plane((0, 0, 1.0), rng.uniform(1.6, 1.9)),
              raycast.Box(tuple(rng.uniform([-0.2, -0.1, 1.0], [0.2, 0.1, 1.3])), (0.2, 0.2, 0.15))]
    depth = jnp.asarray(raycast.render_depth(shapes, np.asarray(K), h, w)[0])
    net = tsdf.tsdf_from_depth(depth, K, res_net, unknown_free=True)
    guide = tsdf.tsdf_from_depth(depth, K, res_guide, unknown_free=False)
    contact = jnp.asarray(rng.uniform([-0.1, -0.1, 0.8], [0.1, 0.1, 0.9]), jnp.float32)
    goal = contact + jnp.array([0.2, 0.0, -0.3])
    goals = goal + 0.03 * jnp.asarray(rng.normal(size=(100, 3)), jnp.float32)
    hand = contact + 0.05 * jnp.asarray(rng.normal(size=(n_hand, 3)), jnp.float32)
    scene = guidance.make_scene(goals, contact[None] + jnp.zeros((100, 3)), jnp.array([0.0, 0.0, -1.0]), hand, guide)
    return net, scene, contact, goal


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--batch", type=int, default=195)
    ap.add_argument("--chunk", type=int, default=65,
                    help="observations per vmapped chunk (195 = 3 x 65; on an H100 15 / 39 / 65 took 6.0 / 5.2 / "
                         "4.9 s for 195 observations, BENCHMARKS.md)")
    ap.add_argument("--dtype", default="float32")
    ap.add_argument("--conv-impl", default="xla", choices=unet1d.CONV_IMPLS,
                    help="FineConfig.conv_impl: how the U-Net's convolutions are computed")
    ap.add_argument("--norm-impl", default="flax", choices=group_norm.NORM_IMPLS,
                    help="FineConfig.norm_impl: how the U-Net's GroupNorms are differentiated")
    ap.add_argument("--no-film-table", action="store_true",
                    help="compute the U-Net's FiLM vectors inside every denoising step (fine.make_denoise_fn "
                         "without num_steps) instead of looking them up in a table computed once")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--guide-wrt", default="noisy")
    ap.add_argument("--collision", default="exact", help="exact | field (precomputed J_collide table)")
    ap.add_argument("--unroll", type=int, default=1, help="denoising steps per compiled loop iteration")
    ap.add_argument("--smooth-sigma", type=float, default=0.0,
                    help="SamplerConfig.smooth_sigma (the shipped release's sampler setting; 0: off)")
    ap.add_argument("--profile-dir", default="",
                    help="also trace one single-observation call (after warm-up) into this folder and report its "
                         "per-op device time (experiments/trace_summary.py)")
    ap.add_argument("--skip-throughput", action="store_true", help="latency only (no 195-observation pass)")
    ap.add_argument("--small", action="store_true")
    args = ap.parse_args()
    t_start = time.perf_counter()

    def progress(msg: str) -> None:
        # stderr, so a run killed by its time limit still shows how far it got
        print(f"[bench_sampling {time.perf_counter() - t_start:7.1f} s] {msg}", file=sys.stderr, flush=True)

    if args.small:
        cfg = fine.FineConfig(horizon=16, tsdf_resolution=8, feature_dim=8, tsdf_unet_features=(8, 16), unet_base=8,
                              unet_mults=(1, 2, 4), object_crop=16, vit_dim=16, vit_depth=1, vit_heads=2, cond_dim=32,
                              time_dim=8, dtype=args.dtype, conv_impl=args.conv_impl,
                              norm_impl=args.norm_impl)
        n, steps, res_guide, n_hand, h, w = 4, 10, 32, 64, 64, 112
        args.batch, args.chunk = min(args.batch, 4), min(args.chunk, 2)
    else:
        cfg = fine.FineConfig(dtype=args.dtype, conv_impl=args.conv_impl, norm_impl=args.norm_impl)
        n, steps, res_guide, n_hand, h, w = 40, 100, 128, 2048, 256, 448
    K = geometry.intrinsics_from_fovy(60.0, h, w)
    rng = np.random.default_rng(0)
    progress(f"building {args.chunk} observations")
    obs = [build_observation(rng, K, h, w, cfg.tsdf_resolution, res_guide, n_hand) for _ in range(args.chunk)]
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)  # noqa: E731
    net_vol, scene, contact, goal = stack([o[0] for o in obs]), stack([o[1] for o in obs]), \
        jnp.stack([o[2] for o in obs]), jnp.stack([o[3] for o in obs])

    model = fine.FineModel(cfg)
    b = args.chunk
    crop = jnp.asarray(rng.uniform(size=(b, cfg.object_crop, cfg.object_crop, 3)), jnp.float32)
    text = jnp.asarray(rng.normal(size=(b, cfg.text_dim)), jnp.float32)
    params = jax.jit(model.init)(jax.random.key(0), jnp.zeros((1, cfg.horizon, 3)), jnp.zeros((1,), jnp.int32),
                                 net_vol.values[:1], net_vol.origin[:1], net_vol.voxel_size[:1], crop[:1], text[:1],
                                 goal[:1], contact[:1], contact[:1], jnp.ones((1,)))
    schedule = diffusion.cosine_schedule(steps)
    scfg = diffusion.SamplerConfig(num_samples=n, horizon=cfg.horizon, guide_wrt=args.guide_wrt,
                                   cost_options=guidance.CostOptions(collision=args.collision),
                                   scan_unroll=args.unroll, smooth_sigma=args.smooth_sigma)
    weights = guidance.ARTICULATE.weights

    def one(params, ctx, sc, c, g, key):
        nz = fine.trajectory_normalizer(cfg, c, g)
        if args.collision == "field":
            sc = sc.replace(collision_field=guidance.collision_field(sc.hand_points, sc.volume, nz.radius, 32))
        den = fine.make_denoise_fn(model, params, ctx, nz, num_steps=None if args.no_film_table else steps)
        return diffusion.sample(den, schedule, nz, sc, weights, key, scfg)

    # The compiler options of affordance.predict's jit (compile_options.SAMPLER; $VIDBOT_XLA_OPTIONS=none: none)
    @partial(jax.jit, compiler_options=compile_options.SAMPLER)
    def infer(params, net_values, net_origin, net_vs, crop, text, goal, contact, scene, keys):
        ctx = model.apply(params, net_values, net_origin, net_vs, crop, text, goal, contact,
                          method=fine.FineModel.encode)
        out = jax.vmap(one, in_axes=(None, 0, 0, 0, 0, 0))(params, ctx, scene, contact, goal, keys)
        return jax.vmap(diffusion.rank)(out)

    def call(i, bsz):
        sl = lambda a: a[:bsz]  # noqa: E731
        keys = jax.random.split(jax.random.key(100 + i), bsz)
        return infer(params, sl(net_vol.values), sl(net_vol.origin), sl(net_vol.voxel_size), sl(crop), sl(text),
                     sl(goal), sl(contact) + 0.001 * i, jax.tree.map(sl, scene), keys)

    res = {}
    progress("inputs ready")
    for bsz, label in ((1, "single"),) + (() if args.skip_throughput else ((b, "chunk"),)):
        t0 = time.perf_counter()
        jax.block_until_ready(call(0, bsz))
        compile_s = time.perf_counter() - t0
        progress(f"{label}: first call (compile + run) {compile_s:.1f} s")
        size = infer._cache_size()
        ts = []
        for i in range(args.repeats):
            t = time.perf_counter()
            out = call(i + 1, bsz)
            jax.block_until_ready(out)
            ts.append(time.perf_counter() - t)
        res[label] = {"observations": bsz, "median_ms": float(np.median(ts) * 1e3), "min_ms": float(np.min(ts) * 1e3),
                      "first_call_s": compile_s, "recompiled_on_new_inputs": infer._cache_size() != size,
                      "final_cost_mean": float(out.total_cost.mean()),
                      "finite": bool(jnp.isfinite(out.trajectories).all())}
        progress(f"{label}: median {np.median(ts) * 1e3:.1f} ms over {args.repeats} calls")
    if args.profile_dir:
        with jax.profiler.trace(args.profile_dir, create_perfetto_trace=True):
            jax.block_until_ready(call(10_000, 1))
        res["profile_single"] = trace_summary.summarize(args.profile_dir, top=30)
    if not args.skip_throughput:
        chunks = -(-args.batch // b)
        walls = []
        for rep in range(2):
            t = time.perf_counter()
            outs = [call(1000 * rep + c, b) for c in range(chunks)]  # dispatched asynchronously, one sync at the end
            jax.block_until_ready(outs)
            walls.append(time.perf_counter() - t)
        res["throughput"] = {"observations": chunks * b, "chunks": chunks, "wall_s": float(min(walls)),
                             "ms_per_observation": float(min(walls) / (chunks * b) * 1e3)}
    dev = jax.devices()[0]
    print(json.dumps({"device": f"{dev.platform}:{getattr(dev, 'device_kind', '')}", "jax": jax.__version__,
                      "date": time.strftime("%Y-%m-%d"), "dtype": args.dtype,
                      "conv_impl": args.conv_impl, "norm_impl": args.norm_impl, "film_table": not args.no_film_table,
                      "guide_wrt": args.guide_wrt,
                      "collision": args.collision, "unroll": args.unroll, "chunk": b,
                      "xla_flags": os.environ.get("XLA_FLAGS", ""), "compiler_options": compile_options.SAMPLER,
                      "num_samples": n, "steps": steps, "horizon": cfg.horizon, "guidance_tsdf": res_guide,
                      "gripper_points": n_hand, "params": fine.param_count(params),
                      "sampler": dataclasses.asdict(scfg) | {"cost_options": None}, **res}, indent=2))


if __name__ == "__main__":
    main()
