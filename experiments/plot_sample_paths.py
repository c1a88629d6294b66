"""The figure of the thirty-ninth session's sample_paths.py records: successful samples per view for three
J_normal settings, and the start of the paths on two views (experiments/README.md).

    python experiments/plot_sample_paths.py experiments/runs/sample_paths_2026-12-23 --out fig.png
"""

import argparse
import glob
import gzip
import json

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
ap.add_argument("records", help="folder of sample_paths.py outputs (*.json.gz): full_*, trajectory_T*, "
                "trajectory_soften2cm_*")
ap.add_argument("--out", default="sample_paths.png")
D = ap.parse_args().records


def load(pat):
    out = {}
    for f in sorted(glob.glob(f"{D}/{pat}")):
        for v in json.load(gzip.open(f))["views"]:
            out[(v["task"], v["view"])] = v["samples"]
    return out


full, traj, soft = load("full_*"), load("trajectory_T*"), load("trajectory_soften2cm_*")
keys = sorted(k for k in full if k in traj)
fig, ax = plt.subplots(1, 3, figsize=(16, 4.2))
x = np.arange(len(keys))
ax[0].bar(x - 0.27, [sum(r["success"] for r in full[k]) for k in keys], 0.27, label="shipped (sign per waypoint)")
ax[0].bar(x, [sum(r["success"] for r in traj[k]) for k in keys], 0.27, label="one sign per trajectory")
ax[0].bar(x + 0.27, [sum(r["success"] for r in soft[k]) if k in soft else 0 for k in keys], 0.27,
          label="one sign + softened at 2 cm (not run: T07 v2, T08 v1-2)")
ax[0].set_xticks(x, [f"{t} v{v}" for t, v in keys], rotation=45)
ax[0].set_ylabel("successful samples of 40")
ax[0].legend(fontsize=8)
ax[0].set_title("every sample executed (CPU MuJoCo), paper views")
for a, k in zip(ax[1:], [("T07", 1), ("T08", 0)], strict=True):
    h = np.linspace(0, 1, len(full[k][0]["along_cm"]))
    a.plot(h, full[k][0]["true_along_cm"], "k-", lw=2, label="true path")
    for S, c, name in ((full[k], "C0", "shipped"), (traj[k], "C1", "one sign"), (soft[k], "C2", "+ softened")):
        A = np.array([r["along_cm"] for r in S])
        a.plot(h, np.median(A, 0), c, lw=2, label=f"{name}: median of 40")
        a.fill_between(h, np.percentile(A, 10, 0), np.percentile(A, 90, 0), color=c, alpha=0.2)
    a.axhline(0, color="grey", lw=0.5)
    a.set_xlabel("fraction of the horizon")
    a.set_ylabel("progress along the true chord (cm)")
    a.set_title(f"{k[0]} view {k[1]}: the start of the path")
    a.legend(fontsize=8)
fig.tight_layout()
fig.savefig(ap.parse_args().out, dpi=90)
