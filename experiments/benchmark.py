"""The benchmark (Table 1) of one policy under the paper protocol and/or the extended protocol.

paper    = ``envs.evaluate.collect_trials``: tasks x 3 evaluation views x 5 trials on one scene per task (seed
           ``--seed``), exactly what ``vidbot eval`` runs;
extended = ``envs.protocol.collect_extended_trials``: per task ``--instances`` object instances (scene seeds
           ``seed * 1000 + i``) x ``--views-per-task`` seeded random views x the ``--trajectories``
           best-ranked trajectories of one policy call per view (500 trials per task by default).

All trials of all protocols execute together (one MJX program per template; ``--chunk`` caps the rollouts per
call). Writes ``<out-dir>/<timestamp>/{config.json, metrics.json, table.md, success.png}`` and prints a JSON
summary. Every seed, key and camera is recorded per trial in metrics.json; ``digest`` (sha256 of the trial
records) is equal across runs of the same command on the same machine.

    python experiments/benchmark.py --policy vidbot --protocol both               # GPU, MJX
    python experiments/benchmark.py --policy oracle --protocol extended --backend cpu --tasks T04,T11 \\
        --instances 2 --views-per-task 3 --trajectories 2 --no-render               # CPU smoke run

Learned policies read the release from ``--checkpoint`` (else ``$VIDBOT_CHECKPOINT``, else assets/checkpoints).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from vidbot_jax import determinism  # noqa: E402


def attach_from_list(text: str) -> str:
    """argparse type of ``--attach-from``: comma-separated ``envs.executor.ATTACH_FROM`` values."""
    from envs.executor import ATTACH_FROM

    values = [v.strip() for v in text.split(",") if v.strip()]
    bad = [v for v in values if v not in ATTACH_FROM]
    if not values or bad:
        raise argparse.ArgumentTypeError(f"expected comma-separated values of {ATTACH_FROM}; got {text!r}")
    return ",".join(values)


BREAK_AWAY_VALUES = {"on": True, "off": False}


def break_away_list(text: str) -> str:
    """argparse type of ``--break-away``: comma-separated on / off (``ExecConfig.break_away``)."""
    values = [v.strip().lower() for v in text.split(",") if v.strip()]
    if not values or any(v not in BREAK_AWAY_VALUES for v in values) or len(set(values)) < len(values):
        raise argparse.ArgumentTypeError(f"expected on, off or on,off; got {text!r}")
    return ",".join(values)


def executor_variants(args) -> list[tuple[str, str, bool]]:
    """The executor settings ``--attach-from`` x ``--break-away`` ask for: (name, attach_from, break_away), the
    name ``attach_<value>`` plus ``_nobreak`` where the attachment never breaks (the run folder's when there are
    several)."""
    return [(f"attach_{a}" + ("" if BREAK_AWAY_VALUES[b] else "_nobreak"), a, BREAK_AWAY_VALUES[b])
            for a in args.attach_from.split(",") for b in args.break_away.split(",")]


def variant_args(args) -> list[argparse.Namespace]:
    """One copy of ``args`` per executor setting of ``executor_variants``, each with one ``--attach-from`` and
    one ``--break-away`` value and, when there are several, its own run folder ``OUT_DIR/<name>``."""
    variants = executor_variants(args)
    out = []
    for name, attach_from, break_away in variants:
        a = argparse.Namespace(**{**vars(args), "attach_from": attach_from,
                                  "break_away": "on" if break_away else "off"})
        if len(variants) > 1 and args.out_dir:
            a.out_dir = os.path.join(args.out_dir, name)
        out.append(a)
    return out


def add_common_args(ap: argparse.ArgumentParser, tasks_default: str) -> None:
    from envs.executor import ExecConfig

    ap.add_argument("--protocol", default="both", choices=("paper", "extended", "both"))
    ap.add_argument("--tasks", default=tasks_default, help="'all' or comma-separated task ids")
    ap.add_argument("--gripper", default="franka")
    ap.add_argument("--backend", default="mjx", choices=("mjx", "cpu", "mujoco"))
    ap.add_argument("--seed", type=int, default=0, help="root PRNG key and scene seed (extended: seed*1000+i)")
    ap.add_argument("--trials", type=int, default=5, help="paper protocol: trials per view")
    ap.add_argument("--views", default="0,1,2", help="paper protocol: evaluation views")
    ap.add_argument("--views-per-task", type=int, default=20, help="extended: random views per instance")
    ap.add_argument("--instances", type=int, default=5, help="extended: object instances per task")
    ap.add_argument("--trajectories", type=int, default=5, help="extended: ranked trajectories per view")
    ap.add_argument("--no-render", action="store_true",
                    help="blank images (camera parameters only): privileged policies (oracle/line/still) only")
    ap.add_argument("--chunk", type=int, default=0, help="MJX: at most this many rollouts per call (0: all)")
    ap.add_argument("--devices", type=int, default=0,
                    help="MJX: split the rollouts over this many local devices (0: all visible; 1: one device)")
    ap.add_argument("--checkpoint", default=None, help="release folder for learned policies")
    ap.add_argument("--attach-from", default=ExecConfig.attach_from, type=attach_from_list,
                    help="executor: what the grasp's attach tolerance is measured from (ExecConfig.attach_from; "
                         "jaw_tips (default): the jaws' tips, which touch a flat part first; grasp_point: every run "
                         "recorded before 2026-12-24); "
                         "benchmark.py and ablation.py take a comma-separated list: the same trials executed under "
                         "each, one run folder per value under OUT_DIR/attach_<value>")
    ap.add_argument("--break-away", default="on", type=break_away_list,
                    help="executor: on (the default): the grasp slips when its force passes the gripper's break "
                         "force; off: it never does, as in the environments the paper built on "
                         "(ExecConfig.break_away); benchmark.py and ablation.py take on,off: the same trials executed "
                         "both ways, the second in OUT_DIR/attach_<value>_nobreak")
    ap.add_argument("--conv-impl", default=None, choices=("xla", "matmul"),
                    help="learned policies: how the fine model's U-Net computes its convolutions (FineConfig."
                         "conv_impl; default the release's, xla). matmul: the same function, 1.7x faster sampling "
                         "on the CPU for long runs, slower to compile (BENCHMARKS.md)")


def apply_model_args(args) -> None:
    """--checkpoint / --conv-impl -> $VIDBOT_CHECKPOINT / $VIDBOT_CONV_IMPL, which the learned policies read
    (``envs.learned.load_model``), also in the worker threads that collect trials."""
    if args.checkpoint:
        os.environ["VIDBOT_CHECKPOINT"] = args.checkpoint
    if args.conv_impl:
        os.environ["VIDBOT_CONV_IMPL"] = args.conv_impl


def protocol_config(args) -> dict:
    from envs.protocol import INSTANCE_STRIDE

    return {"tasks": args.tasks, "gripper": args.gripper, "backend": args.backend, "seed": args.seed,
            "conv_impl": os.environ.get("VIDBOT_CONV_IMPL"), **determinism.xla_flags_config(),
            "render": not args.no_render, "chunk": args.chunk, "devices": len(sweep_devices(args)),
            "paper": {"trials": args.trials, "views": args.views},
            "extended": {"views_per_task": args.views_per_task, "instances": args.instances,
                         "trajectories": args.trajectories,
                         "instance_seeds": f"seed * {INSTANCE_STRIDE} + i, i < instances"}}


def checkpoint_config() -> dict:
    """The release a run's learned policies load: its folder as given (``$VIDBOT_CHECKPOINT``, None for the
    shipped one) and ``pretrained.release_digest`` of what it predicts with (None where there is no release), so
    that runs of one release made from different folders pool (``pool_runs.same_release``)."""
    from vidbot_jax import pretrained

    folder = os.environ.get("VIDBOT_CHECKPOINT")
    try:
        digest = pretrained.release_digest(folder)
    except FileNotFoundError:
        digest = None
    return {"checkpoint": folder, "release_digest": digest}


def collect_all(policies: list[str], protocols: list[str], args) -> tuple[dict, dict]:
    """-> ({(policy, protocol): trials}, {(policy, protocol): seconds})."""
    from envs.protocol import collect_protocol

    out, secs = {}, {}
    for pol in policies:
        for proto in protocols:
            t0 = time.time()
            out[(pol, proto)] = collect_protocol(
                pol, proto, args.tasks, args.seed, args.gripper, render=not args.no_render, trials=args.trials,
                views=args.views, views_per_task=args.views_per_task, instances=args.instances,
                trajectories=args.trajectories)
            secs[(pol, proto)] = time.time() - t0
    return out, secs


def sweep_devices(args) -> list:
    """The local devices the MJX rollouts are split over (``--devices``); ValueError if more than exist."""
    import jax

    local = jax.local_devices()
    n = args.devices or len(local)
    if n < 1 or n > len(local):
        raise ValueError(f"--devices must be 0 (all) or 1..{len(local)} (the visible devices); got {args.devices}")
    return local[:n] if args.backend == "mjx" else local[:1]


def exec_config(args):
    """The executor settings the command line asks for (one ``--attach-from`` and one ``--break-away`` value)."""
    from envs.executor import ExecConfig

    return ExecConfig(attach_from=args.attach_from, break_away=BREAK_AWAY_VALUES[args.break_away])


def execute_all(groups: dict, args) -> dict:
    """Executes every group's trials in one ``run_chunked`` call; -> {group: results}."""
    from envs.protocol import run_chunked
    from vidbot_jax.train.sharding import data_mesh

    flat, spans = [], {}
    for g, tr in groups.items():
        spans[g] = (len(flat), len(flat) + len(tr))
        flat += tr
    devices = sweep_devices(args)
    mesh = data_mesh(devices) if len(devices) > 1 else None
    res = run_chunked(flat, args.backend, exec_config(args), chunk=args.chunk or None, mesh=mesh)
    return {g: res[a:b] for g, (a, b) in spans.items()}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--policy", default="vidbot", help="any registered policy (oracle, line, still, vidbot, ...)")
    add_common_args(ap, "all")
    ap.add_argument("--out-dir", default="results/benchmark", help="'' to write nothing")
    args = ap.parse_args(argv)
    determinism.use_deterministic_gpu_ops()  # before the first array operation starts JAX's backends
    apply_model_args(args)

    from envs.protocol import parse_protocols
    from envs.tasks import parse_tasks

    protocols = parse_protocols(args.protocol)
    from envs.policies import get_policy

    supported = getattr(get_policy(args.policy), "supported_tasks", None)
    if supported is not None:  # e.g. gapartnet: articulated tasks only (the paper leaves T10-T13 empty)
        asked = [s.task_id for s in parse_tasks(args.tasks)]
        if args.tasks == "all":
            args.tasks = ",".join(supported)
        elif set(asked) - set(supported):
            raise SystemExit(f"policy {args.policy} supports only {', '.join(supported)}; got {args.tasks}")
    t0 = time.time()
    trials, t_collect = collect_all([args.policy], protocols, args)
    # the same trials executed under each executor setting
    return [report(a, argv, protocols, trials, t_collect, t0) for a in variant_args(args)][0]


def report(args, argv, protocols: list[str], trials: dict, t_collect: dict, t0: float) -> dict:
    """Executes the collected ``trials`` under ``args``'s executor settings, writes the run (``args.out_dir``)
    and prints and returns its summary."""
    from envs.protocol import (
        PAPER_TABLE1,
        PAPER_TABLE1_TASKS,
        POLICY_PAPER_ROW,
        bar_plot,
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
    n_tasks = len(parse_tasks(args.tasks))
    row = POLICY_PAPER_ROW.get(args.policy)
    paper = PAPER_TABLE1_TASKS[row] if row else None  # this policy's paper row, per task and mean
    references = {k: v for k, v in PAPER_TABLE1.items() if k != row}  # the other Table 1 rows
    config = {"experiment": "benchmark", "policy": args.policy, "protocols": protocols, **protocol_config(args),
              "exec": dataclasses.asdict(exec_config(args)), **checkpoint_config(),
              "argv": sys.argv[1:] if argv is None else list(argv), "git": git_state()}
    summaries, records, md = {}, {}, [f"# Benchmark: {args.policy}", ""]
    for proto in protocols:
        g = (args.policy, proto)
        summaries[proto] = summarize_with_intervals(trials[g], results[g])
        records[proto] = trial_records(trials[g], results[g])
        md.append(markdown_table(summaries[proto], paper=paper, references=references,
                                 title=f"{proto} protocol ({summaries[proto]['n']} trials)"))
    if paper and n_tasks != 13:
        md.append(f"Note: the paper's mean is over all 13 tasks; this run has {n_tasks}.\n")
    md.append("Intervals: 95% Wilson score, trials treated as independent (optimistic: trials of one view and "
              "instance are correlated).\n")
    digest = results_digest(records)
    out = {"config": config, "protocols": summaries, "digest": digest,
           "timing_s": {"collect": {p: t_collect[(args.policy, p)] for p in protocols}, "execute": t_exec,
                        "total": time.time() - t0}}
    if args.out_dir:
        run_dir = new_run_dir(args.out_dir)
        files = {k: os.path.join(run_dir, k) for k in ("config.json", "metrics.json", "table.md", "success.png")}
        with open(files["config.json"], "w") as f:
            json.dump(config, f, indent=2)
        with open(files["table.md"], "w") as f:
            f.write("\n".join(md))
        bar_plot({p: summaries[p] for p in protocols}, files["success.png"], title=f"{args.policy} success",
                 paper={p: paper["mean"] for p in protocols} if paper else None)
        out.update(out_dir=run_dir, files=list(files.values()))
        with open(files["metrics.json"], "w") as f:
            json.dump({**out, "trials": records}, f, indent=1)
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
