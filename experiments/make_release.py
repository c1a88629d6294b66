"""Packs three finished training runs (goal, contact, fine) into a release folder (float16 safetensors).

    python experiments/make_release.py --goal runs/goal --contact runs/contact --fine runs/fine \
        --out assets/checkpoints [--dataset data/demos]
    # or take the models not given as runs from an existing release:  --base-release /path/to/release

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
from vidbot_jax.train.loop import PARAMS_SELECT, run_params_dir


def run_info(run: Path, select: str = "best") -> dict:
    config = json.loads((run / "config.json").read_text())
    lines = [json.loads(ln) for ln in (run / "log.jsonl").read_text().splitlines() if ln]
    info = {"run": str(run), "train": config["train"], "data": config["data"], "num_samples": config["num_samples"],
            "devices": config["devices"], "final": lines[-1] if lines else None,
            "params": run_params_dir(run, select).name}
    best = run / "params_best.json"
    if config.get("validation") is not None:
        info["validation"] = {**config["validation"],
                              "best": json.loads(best.read_text()) if best.is_file() else None}
    return info


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--goal", default=None)
    ap.add_argument("--contact", default=None)
    ap.add_argument("--fine", default=None)
    ap.add_argument("--contact-from-release", default=None,
                    help="take the contact predictor from an existing release folder instead of a run")
    ap.add_argument("--base-release", default=None,
                    help="an existing release folder: every model not given as a run is taken from it")
    ap.add_argument("--out", default=str(pretrained.default_release_dir()))
    ap.add_argument("--dataset", default=None, help="the dataset folder (its report.json goes into the info)")
    ap.add_argument("--note", default="")
    ap.add_argument("--smooth-sigma", type=float, default=None,
                    help="the release's sampler smoothing (SamplerConfig.smooth_sigma, waypoints; default: the "
                         "base release's, else none)")
    ap.add_argument("--select", default="best", choices=PARAMS_SELECT,
                    help="which parameters of each run: best (the lowest validation loss, where the run held "
                         "samples out; else the last) | last")
    args = ap.parse_args(argv)
    if args.contact is not None and args.contact_from_release is not None:
        ap.error("give at most one of --contact and --contact-from-release")
    releases: dict = {}

    def take(name: str):
        """(config, params, info) of model ``name``: its run folder, else the release it is taken from."""
        run = getattr(args, name)
        if run is not None:
            if name == "fine":
                cfg, params = load_trained_fine(run, args.select)
            else:
                cfg, params = load_trained(run, name, args.select)
            return cfg, params, run_info(Path(run), args.select)
        source = (args.contact_from_release if name == "contact" else None) or args.base_release
        if source is None:
            ap.error(f"no run for the {name} model: give --{name}, or --base-release to take it from a release")
        if source not in releases:
            releases[source] = pretrained.load_release(source)
        rel_cfg, rel_params, manifest = releases[source]
        info = {"from_release": source, "run": manifest["info"].get("runs", {}).get(name),
                "dataset": manifest["info"].get("dataset")}
        return getattr(rel_cfg, name), getattr(rel_params, name), info

    goal_cfg, goal, goal_info = take("goal")
    contact_cfg, contact, contact_info = take("contact")
    fine_cfg, fine_params, fine_info = take("fine")
    config = AffordanceConfig(goal=goal_cfg, contact=contact_cfg, fine=fine_cfg)
    info = {"runs": {"goal": goal_info, "contact": contact_info, "fine": fine_info},
            "note": args.note}
    if args.dataset:
        rep = Path(args.dataset) / "report.json"
        if rep.is_file():
            r = json.loads(rep.read_text())
            info["dataset"] = {k: v for k, v in r.items() if k != "skipped_clips"}
        ds_json = Path(args.dataset) / "dataset.json"
        if ds_json.is_file():
            info["dataset_config"] = json.loads(ds_json.read_text()).get("build_config")
    # the base release's inference settings travel with it: a new fine model packed on top of the shipped
    # release keeps the sampler and affordance settings the shipped one was measured (and shipped) with
    sampler, affordance = {}, {}
    if args.base_release is not None:  # its manifest is loaded already unless every model came from a run
        base = (releases[args.base_release][2] if args.base_release in releases
                else json.loads((Path(args.base_release) / pretrained.RELEASE_FILE).read_text()))
        sampler.update(base.get("sampler", {}))
        affordance.update(base.get("affordance", {}))
    if args.smooth_sigma is not None:
        sampler["smooth_sigma"] = args.smooth_sigma
    manifest = pretrained.save_release(args.out, AffordanceParams(goal=goal, contact=contact, fine=fine_params),
                                       config, info, sampler=sampler, affordance=affordance)
    sizes = {f.name: f.stat().st_size for f in Path(args.out).glob("*.safetensors")}
    out = {"out": args.out, "files": sizes, "total_bytes": sum(sizes.values()),
           "param_counts": manifest["param_counts"]}
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
