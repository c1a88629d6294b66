"""Robot learning applications (§4.5, Figure 6): visual goal-reaching and exploration with buffer-guided
sampling, for our model and the VRB baseline, on the 6 ablation tasks, over several seeds.

    python experiments/robot_learning.py --seeds 0,1,2,3,4 --episodes 12 --out-dir results/robot_learning

Writes, per (mode, policy), ``<out>/<mode>_<policy>/state.npz`` (the resumable loop state: re-running the same
command continues an interrupted run), and ``<out>/robot_learning.json`` (per-seed curves, means, spreads,
zero-shot levels) and ``<out>/robot_learning.png`` ((a) goal-reaching success rate, (b) exploration's
cumulative coincidental successes per environment; mean and one standard deviation over seeds; dashed: the
zero-shot level, the success rate of the draws the buffer did not guide).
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


def summarise(curves: dict, episodes: int) -> dict:
    rate, coin = curves["success_rate"], curves["coincidental"]
    n = rate.shape[1]
    late = slice(n // 2, n)  # the second half of the episodes: after the buffer has had time to fill
    return {
        "episodes_run": int(n), "episodes": episodes,
        "success_rate_per_seed": rate.tolist(), "coincidental_per_seed": coin.tolist(),
        "success_rate_mean": rate.mean(0).tolist(), "success_rate_std": rate.std(0).tolist(),
        "coincidental_mean": coin.mean(0).tolist(), "coincidental_std": coin.std(0).tolist(),
        "zero_shot_per_seed": curves["zero_shot"].tolist(), "zero_shot_mean": float(np.nanmean(curves["zero_shot"])),
        "late_success_rate_per_seed": rate[:, late].mean(1).tolist(),
        "late_success_rate_mean": float(rate[:, late].mean()),
    }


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
            zero = r["zero_shot_mean"]
            ax.plot(x, zero * (x if key == "coincidental" else np.ones_like(x)), "--", color=color, alpha=0.7,
                    label=f"{policy} zero-shot")
        ax.set_title(title, fontsize=10)
        ax.set_xlabel("episode")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> dict:
    from envs.protocol import ABLATION_TASKS
    from envs.robot_learning import LEARNING_POLICIES, MODES, LearningConfig, curves, run_learning

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--policies", default=",".join(LEARNING_POLICIES))
    ap.add_argument("--modes", default=",".join(MODES))
    ap.add_argument("--tasks", default=",".join(ABLATION_TASKS))
    ap.add_argument("--seeds", default="0,1,2,3,4")
    ap.add_argument("--episodes", type=int, default=LearningConfig.episodes)
    ap.add_argument("--replace-prob", type=float, default=LearningConfig.replace_prob)
    ap.add_argument("--num-samples", type=int, default=LearningConfig.num_samples)
    ap.add_argument("--backend", default=LearningConfig.backend, choices=("mjx", "cpu"))
    ap.add_argument("--max-episodes", type=int, default=None, help="stop after this many episodes per run "
                                                                   "(re-run to resume)")
    ap.add_argument("--out-dir", default="results/robot_learning")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",") if s.strip()]
    out = Path(args.out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    timing: dict = {}
    for mode in args.modes.split(","):
        for policy in args.policies.split(","):
            cfg = LearningConfig(mode=mode, episodes=args.episodes, replace_prob=args.replace_prob,
                                 num_samples=args.num_samples, backend=args.backend)
            t0 = time.time()
            state, _ = run_learning(policy, tasks=args.tasks, seeds=seeds, cfg=cfg, out_dir=out / f"{mode}_{policy}",
                                    max_episodes=args.max_episodes)
            timing[f"{mode}_{policy}"] = round(time.time() - t0, 1)
            results.setdefault(mode, {})[policy] = {**summarise(curves(state, len(seeds), mode), cfg.episodes),
                                                    "config": dataclasses.asdict(cfg)}
    report = {"tasks": args.tasks.split(","), "seeds": seeds, "results": results, "timing_s": timing}
    (out / "robot_learning.json").write_text(json.dumps(report, indent=1))
    plot(results, out / "robot_learning.png")
    brief = {m: {p: {"late_success": round(r["late_success_rate_mean"], 3), "zero_shot": round(r["zero_shot_mean"], 3),
                     "final_coincidental": round(r["coincidental_mean"][-1], 3) if r["coincidental_mean"] else None}
                 for p, r in d.items()} for m, d in results.items()}
    print(json.dumps({"summary": brief, "timing_s": timing, "out_dir": str(out)}, indent=1))
    return report


if __name__ == "__main__":
    main()
