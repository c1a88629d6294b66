"""Robot learning applications (§4.5, Figure 6): visual goal-reaching and exploration with buffer-guided
sampling, for our model and the VRB baseline, on the 6 ablation tasks, over several seeds.

    python experiments/robot_learning.py --seeds 0,1,2,3,4 --episodes 12 --out-dir results/robot_learning

Writes, per (mode, policy), ``<out>/<mode>_<policy>/state.npz`` (the resumable loop state: re-running the same
command continues an interrupted run), and ``<out>/robot_learning.json`` (per-seed curves, means, spreads,
zero-shot curves) and ``<out>/robot_learning.png`` ((a) goal-reaching success rate, (b) exploration's
cumulative coincidental successes per environment; mean and one standard deviation over seeds; dashed: zero-shot).

Runs over disjoint seeds (say seeds 0-1 one day, 2-4 the next, with the same flags) join into one report:

    python experiments/robot_learning.py <the same flags> --merge-from OUT_A OUT_B --out-dir OUT_ALL

Zero-shot is a paired control: the same loop with the buffer never used (``replace_prob = 0``, in
``<out>/control_<policy>/``), so every environment and episode draws with the same key as in the guided runs and
the difference between the curves is what the buffer did. (The success of the unguided draws inside a guided
run is not a fair level: the draws left unguided late are those of environments with an empty buffer, the hard
ones; it is reported as ``unguided_draw_success`` only.) ``--no-control`` skips the control runs.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def summarise(curves: dict, episodes: int, control: dict | None = None) -> dict:
    """Per-seed curves, their mean/std over seeds, and the late (second-half) success; with ``control`` (the
    zero-shot run's curves), the zero-shot curves and the late gain over them, paired by seed."""
    rate, coin = curves["success_rate"], curves["coincidental"]
    n = rate.shape[1]
    late = slice(n // 2, n)  # the second half of the episodes: after the buffer has had time to fill
    out = {
        "episodes_run": int(n), "episodes": episodes,
        "success_rate_per_seed": rate.tolist(), "coincidental_per_seed": coin.tolist(),
        "success_rate_mean": rate.mean(0).tolist(), "success_rate_std": rate.std(0).tolist(),
        "coincidental_mean": coin.mean(0).tolist(), "coincidental_std": coin.std(0).tolist(),
        "unguided_draw_success_per_seed": curves["zero_shot"].tolist(),
        "late_success_rate_per_seed": rate[:, late].mean(1).tolist(),
        "late_success_rate_mean": float(rate[:, late].mean()),
    }
    if control is not None:
        zr, zc = control["success_rate"][:, :n], control["coincidental"][:, :n]
        gain = rate[:, late].mean(1) - zr[:, late].mean(1)
        out.update({
            "zero_shot_success_rate_mean": zr.mean(0).tolist(), "zero_shot_coincidental_mean": zc.mean(0).tolist(),
            "zero_shot_late_success_rate_mean": float(zr[:, late].mean()),
            "late_gain_over_zero_shot_per_seed": gain.tolist(), "late_gain_over_zero_shot_mean": float(gain.mean()),
            "final_coincidental_gain_over_zero_shot_mean": float((coin[:, -1] - zc[:, -1]).mean()),
        })
    return out


def plot(results: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    panels = (("goal", "success_rate", "(a) visual goal-reaching: success rate"),
              ("explore", "coincidental", "(b) exploration: coincidental successes per env."))
    for ax, (mode, key, title) in zip(axes, panels, strict=True):
        for i, (policy, r) in enumerate(sorted(results.get(mode, {}).items())):
            m, s = np.asarray(r[f"{key}_mean"]), np.asarray(r[f"{key}_std"])
            x = np.arange(1, len(m) + 1)
            color = f"C{i}"
            ax.plot(x, m, color=color, label=policy)
            ax.fill_between(x, m - s, m + s, color=color, alpha=0.2)
            zero = r.get(f"zero_shot_{key}_mean")
            if zero is not None:
                ax.plot(x, np.asarray(zero), "--", color=color, alpha=0.7, label=f"{policy} zero-shot")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:  # a mode not run leaves its panel empty
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def merge_out_dirs(sources: list[Path], out: Path) -> list[int]:
    """Joins the runs (``control_*``, ``goal_*``, ``explore_*``) found in every source out-dir into ``out``;
    -> the joined seeds (all runs must have the same)."""
    from envs.robot_learning import merge_saved_runs

    names = sorted(set.intersection(*({p.parent.name for p in src.glob("*/state.npz")} for src in sources)))
    if not names:
        raise SystemExit(f"--merge-from: no run directory (<name>/state.npz) is in all of {[str(s) for s in sources]}")
    seeds = None
    for name in names:
        _, meta = merge_saved_runs([src / name for src in sources], out / name)
        if seeds is not None and meta["seeds"] != seeds:
            raise SystemExit(f"--merge-from: {name} joins seeds {meta['seeds']}, the other runs {seeds}")
        seeds = meta["seeds"]
        print(f"joined {name}: seeds {seeds}")
    return seeds


def main(argv=None) -> dict:
    from envs.protocol import ABLATION_TASKS
    from envs.robot_learning import BUFFER_GUIDANCE, LEARNING_POLICIES, MODES, LearningConfig, curves, run_learning

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policies", default=",".join(LEARNING_POLICIES))
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--tasks", default=",".join(ABLATION_TASKS))
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--episodes", type=int, default=LearningConfig.episodes)
    ap.add_argument("--replace-prob", type=float, default=LearningConfig.replace_prob)
    ap.add_argument("--num-samples", type=int, default=LearningConfig.num_samples)
    ap.add_argument("--buffer-guidance", default=LearningConfig.buffer_guidance, choices=BUFFER_GUIDANCE,
                    help="goal: buffer end points guide J_goal; trajectory: a buffer entry's contact, approach and "
                         "end guide a draw; path: and J_path pulls the whole path toward the entry's")
    ap.add_argument("--path-weight", type=float, default=LearningConfig.path_weight,
                    help="J_path's weight in the path mode")
    ap.add_argument("--contact-jitter-m", type=float, default=LearningConfig.contact_jitter_m,
                    help="std (m) of the noise on a replayed contact (trajectory and path modes)")
    ap.add_argument("--backend", default=LearningConfig.backend, choices=("mjx", "cpu"))
    ap.add_argument("--max-episodes", type=int, default=None, help="stop after this many episodes per run "
                                                                   "(re-run to resume)")
    ap.add_argument("--no-control", action="store_true", help="skip the zero-shot control runs (replace_prob 0)")
    ap.add_argument("--out-dir", default="results/robot_learning")
    ap.add_argument("--merge-from", nargs="+", default=None, metavar="DIR",
                    help="first join these out-dirs' runs over disjoint seeds (each run directory present in "
                         "all of them) into --out-dir; --seeds becomes their seeds, the other flags must match "
                         "theirs; then summarise (and finish any episodes left) as usual")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if args.merge_from:
        seeds = merge_out_dirs([Path(d) for d in args.merge_from], out)
    results: dict = {}
    timing: dict = {}

    def run(policy: str, mode: str, replace_prob: float, name: str):
        cfg = LearningConfig(mode=mode, episodes=args.episodes, replace_prob=replace_prob,
                             num_samples=args.num_samples, backend=args.backend, buffer_guidance=args.buffer_guidance,
                             path_weight=args.path_weight, contact_jitter_m=args.contact_jitter_m)
        t0 = time.time()
        state, _ = run_learning(policy, tasks=args.tasks, seeds=seeds, cfg=cfg, out_dir=out / name,
                                max_episodes=args.max_episodes)
        timing[name] = round(time.time() - t0, 1)
        return cfg, state

    policies = args.policies.split(",")
    controls = {}
    if not args.no_control:  # the draws of a never-guided run do not depend on the mode: one control per policy
        for policy in policies:
            _, state = run(policy, "goal", 0.0, f"control_{policy}")
            controls[policy] = curves(state, len(seeds), "goal")
    for mode in args.modes.split(","):
        for policy in policies:
            cfg, state = run(policy, mode, args.replace_prob, f"{mode}_{policy}")
            results.setdefault(mode, {})[policy] = {
                **summarise(curves(state, len(seeds), mode), cfg.episodes, controls.get(policy)),
                "config": dataclasses.asdict(cfg)}
    report = {"tasks": args.tasks.split(","), "seeds": seeds, "results": results, "timing_s": timing}
    (out / "robot_learning.json").write_text(json.dumps(report, indent=1))
    plot(results, out / "robot_learning.png")
    def brief_of(r: dict) -> dict:
        b = {"late_success": round(r["late_success_rate_mean"], 3),
             "final_coincidental": round(r["coincidental_mean"][-1], 3) if r["coincidental_mean"] else None}
        if "zero_shot_late_success_rate_mean" in r:
            b.update(zero_shot_late_success=round(r["zero_shot_late_success_rate_mean"], 3),
                     zero_shot_final_coincidental=round(r["zero_shot_coincidental_mean"][-1], 3),
                     late_gain=round(r["late_gain_over_zero_shot_mean"], 3))
        return b

    brief = {m: {p: brief_of(r) for p, r in d.items()} for m, d in results.items()}
    print(json.dumps({"summary": brief, "timing_s": timing, "out_dir": str(out)}, indent=1))
    return report


if __name__ == "__main__":
    main()
