"""Packs three finished training runs (goal, contact, fine) into a release folder (float16 safetensors).

    python experiments/make_release.py --goal runs/goal --contact runs/contact --fine runs/fine \
        --out assets/checkpoints [--dataset data/demos]
    # or take one model from an existing release:  --contact-from-release /path/to/release

The release's ``info`` records each run's configuration, steps, final losses, wall time and devices, and the
dataset's build report, so ``assets/checkpoints/release.json`` says exactly what was trained on what.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from vidbot_jax import pretrained
from vidbot_jax.affordance import AffordanceConfig, AffordanceParams
from vidbot_jax.train.coarse_cli import load_trained
from vidbot_jax.train.fine_cli import load_trained_fine


def run_info(run: Path) -> dict:
    config = json.loads((run / "config.json").read_text())
    lines = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines() if ln]
    return {"run": str(run), "train": config["train"], "data": config["data"], "num_samples": config["num_samples"],
            "devices": config["devices"], "final": lines[-1] if lines else None}


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goal", required=True)
    ap.add_argument("--contact", default=None)
    ap.add_argument("--contact-from-release", default=None,
                    help="take the contact predictor from an existing release folder instead of a run")
    ap.add_argument("--fine", required=True)
    ap.add_argument("--out", default=str(pretrained.default_release_dir()))
    ap.add_argument("--dataset", default=None, help="the dataset folder (its report.json goes into the info)")
    ap.add_argument("--note", default="")
    args = ap.parse_args(argv)
    goal_cfg, goal = load_trained(args.goal, "goal")
    if (args.contact is None) == (args.contact_from_release is None):
        ap.error("give exactly one of --contact and --contact-from-release")
    if args.contact is not None:
        contact_cfg, contact = load_trained(args.contact, "contact")
        contact_info = run_info(Path(args.contact))
    else:
        rel_cfg, rel_params, rel_manifest = pretrained.load_release(args.contact_from_release)
        contact_cfg, contact = rel_cfg.contact, rel_params.contact
        contact_info = {"from_release": args.contact_from_release,
                        "run": rel_manifest["info"].get("runs", {}).get("contact"),
                        "dataset": rel_manifest["info"].get("dataset")}
    fine_cfg, fine_params = load_trained_fine(args.fine)
    config = AffordanceConfig(goal=goal_cfg, contact=contact_cfg, fine=fine_cfg)
    info = {"runs": {"goal": run_info(Path(args.goal)), "contact": contact_info, "fine": run_info(Path(args.fine))},
            "note": args.note}
    if args.dataset:
        rep = Path(args.dataset) / "report.json"
        if rep.is_file():
            r = json.loads(rep.read_text())
            info["dataset"] = {k: v for k, v in r.items() if k != "skipped_clips"}
        ds_json = Path(args.dataset) / "dataset.json"
        if ds_json.is_file():
            info["dataset_config"] = json.loads(ds_json.read_text()).get("build_config")
    manifest = pretrained.save_release(args.out, AffordanceParams(goal=goal, contact=contact, fine=fine_params),
                                       config, info)
    sizes = {f.name: f.stat().st_size for f in Path(args.out).glob("*.safetensors")}
    out = {"out": args.out, "files": sizes, "total_bytes": sum(sizes.values()),
           "param_counts": manifest["param_counts"]}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
