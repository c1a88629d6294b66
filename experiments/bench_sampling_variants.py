"""Issue 6: the one-observation latency of guided sampling under named variants, one after the other. JSON lines.

    python experiments/bench_sampling_variants.py --out results/variants.jsonl [--variants base,sums,...]
        [--limit 90] [--repeats 5] [--profile]

Each variant is one process of ``bench_sampling.py --skip-throughput --chunk 1`` with the shipped sampler's
settings (bfloat16, collision field, smooth sigma 2, ``--conv-impl matmul``) plus the variant's benchmark flags
and ``XLA_FLAGS``, so that XLA compiler options, which are read once per process, can be compared on one held
GPU. Every variant's row is appended to ``--out`` as soon as it finishes (a cut run keeps what it measured) and
printed to stdout. ``--profile`` also traces one call and records its kernel count and busy share.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
BASE_ARGS = ["--repeats", "5", "--dtype", "bfloat16", "--collision", "field", "--smooth-sigma", "2",
             "--skip-throughput", "--chunk", "1", "--conv-impl", "matmul"]

# name -> (bench_sampling.py arguments, XLA flags). The XLA options are GPU compiler switches that can change
# the number of kernels per denoising step or how they are scheduled, which sets the latency (BENCHMARKS.md,
# fourth and seventh measurements). "base" is the package's sampler as shipped, with its own compiler options
# (vidbot_jax.compile_options.SAMPLER); "serial" is the same without them ($VIDBOT_XLA_OPTIONS=none).
VARIANTS: dict[str, tuple[list[str], str]] = {
    "base": (["--norm-impl", "fused"], ""),
    "serial": (["--norm-impl", "fused"], ""),
    "sums": (["--norm-impl", "fused_sums"], ""),
    # every matrix product on cuBLAS (no Triton GEMM fusions, so no split-K reduction kernels after them)
    "no_triton_gemm": (["--norm-impl", "fused"], "--xla_gpu_enable_triton_gemm=false"),
    # every matrix product a Triton fusion (its producers, e.g. the im2col concatenation, fused into it)
    "no_cublas_fallback": (["--norm-impl", "fused"], "--xla_gpu_cublas_fallback=false"),
    "triton_gemm_any": (["--norm-impl", "fused"], "--xla_gpu_triton_gemm_any=true"),
    # the K-step loop itself in the CUDA graph, unrolled into it
    "graph_unroll": (["--norm-impl", "fused"],
                     "--xla_gpu_enable_command_buffer=+WHILE,+CONDITIONAL --xla_gpu_command_buffer_unroll_loops=true"),
    # reductions and their elementwise consumers as Triton block-level fusions
    "block_level": (["--norm-impl", "fused"], "--xla_gpu_experimental_enable_fusion_block_level_rewriter=true"),
    # the package's compiler options as process-wide flags (how the seventh measurement found them)
    "concurrent_graph": (["--norm-impl", "fused"],
                         "--xla_gpu_command_buffer_scheduling_mode=CONCURRENT "
                         "--xla_gpu_graph_enable_concurrent_region=true"),
    "cublaslt": (["--norm-impl", "fused"], "--xla_gpu_enable_cublaslt=true"),
    "unroll2": (["--norm-impl", "fused", "--unroll", "2"], ""),
    "serial_unroll2": (["--norm-impl", "fused", "--unroll", "2"], ""),
}


def run_variant(name: str, limit: float, repeats: int, profile: bool, python: str) -> dict:
    if name not in VARIANTS:
        raise SystemExit(f"--variants: unknown variant {name!r}; known: {', '.join(VARIANTS)}")
    args, flags = VARIANTS[name]
    cmd = [python, os.path.join(HERE, "bench_sampling.py"), *BASE_ARGS, *args]
    cmd[cmd.index("--repeats") + 1] = str(repeats)
    if profile:
        cmd += ["--profile-dir", f"/tmp/bench_variant_trace_{name}"]
    env = dict(os.environ)
    xla = " ".join(f for f in (os.environ.get("XLA_FLAGS", ""), flags) if f)
    if xla:
        env["XLA_FLAGS"] = xla
    if name.startswith("serial"):
        env["VIDBOT_XLA_OPTIONS"] = "none"
    row: dict = {"variant": name, "args": args, "xla_flags": flags}
    t0 = time.perf_counter()
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=limit)
        row["rc"] = proc.returncode
        out, err = proc.stdout, proc.stderr
    except subprocess.TimeoutExpired as e:
        row["rc"] = "timeout"
        out = e.stdout.decode() if isinstance(e.stdout, bytes) else (e.stdout or "")
        err = e.stderr.decode() if isinstance(e.stderr, bytes) else (e.stderr or "")
    row["wall_s"] = round(time.perf_counter() - t0, 1)
    try:
        res = json.loads(out[out.index("{"):])
        single = res["single"]
        row.update(device=res["device"], jax=res["jax"], median_ms=single["median_ms"],
                   min_ms=single.get("min_ms"), first_call_s=single.get("first_call_s"),
                   recompiled=single.get("recompiled_on_new_inputs"), final_cost_mean=single.get("final_cost_mean"),
                   finite=single.get("finite"))
        prof = res.get("profile_single")
        if prof:
            row["profile"] = {dev: {k: v for k, v in d.items() if k != "top_ops"} | {"top_ops": d["top_ops"][:5]}
                              for dev, d in prof.items()}
    except (ValueError, KeyError) as e:
        row["error"] = repr(e)[:200]
        row["stderr_tail"] = err[-1500:]
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", required=True, help="JSON-lines file the rows are appended to")
    ap.add_argument("--variants", default="base,serial,sums,no_triton_gemm,triton_gemm_any,graph_unroll,"
                                          "block_level")
    ap.add_argument("--limit", type=float, default=90.0, help="seconds per variant before it is cut")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--profile", action="store_true")
    ap.add_argument("--python", default=sys.executable)
    args = ap.parse_args()
    names = [v for v in args.variants.split(",") if v]
    for n in names:
        if n not in VARIANTS:
            raise SystemExit(f"--variants: unknown variant {n!r}; known: {', '.join(VARIANTS)}")
    os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
    for i, name in enumerate(names):
        print(f"[variants] {i + 1}/{len(names)} {name}", file=sys.stderr, flush=True)
        row = run_variant(name, args.limit, args.repeats, args.profile, args.python)
        with open(args.out, "a") as f:
            f.write(json.dumps(row) + "\n")
        print(json.dumps(row), flush=True)


if __name__ == "__main__":
    main()
