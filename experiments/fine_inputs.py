"""Does the fine model generalise to new clips, and does it need the hand's traces in its inputs?

For demonstration clips of a ``vidbot build-dataset --source demos`` configuration (the builder's own per-clip
pipeline: stand-ins, SfM, eq. 1-2, the trajectory label), evaluates the fine model's x0 error (eq. 10, in cm)
against each clip's label with the observation frame built three ways:

- ``train_like``: the cv2-inpainted colour and frame 0's own depth, with the hand in it (what datasets of schema
  1 held: the shipped release's fine model was trained on these);
- ``clean_depth``: the cv2-inpainted colour and the hand-less frame's depth (schema 2, ``--inpaint cv2``);
- ``test_like``: the hand-less render and its depth (``--inpaint clean``; what the benchmark's scenes look like).

The label, the contact and goal conditions and the object's box are the same in all three. The error of a clip
is taken at noise levels k spread evenly over 0..K-1, with fixed noise and no condition dropped (the
evaluation mode of :meth:`~vidbot_jax.train.fine_step.FineTask.loss`), so every variant and every checkpoint
sees the same draws; it is reported as the mean over levels and per band of k (at high k the input carries
little of the label, and a model can only be close to a clip's own label by having memorised it). Clips of
the build seed a release trained on measure its training error; other seeds, its error on clips it never saw.

    python experiments/fine_inputs.py --seed 5 --clips 24 [--checkpoint DIR] [--fine-run RUN ...] [--out f.json]

Prints JSON: per checkpoint and variant, the median over clips of the x0 error (cm; mean over levels and per
band of k) and the mean over clips and levels; ``--out`` also writes the per-clip, per-level errors.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

CM_PER_M = 100.0
VARIANTS = ("train_like", "clean_depth", "test_like")
LEVELS = 20  # noise levels per clip (k = 0, 5, ..., 95 for K = 100)
BANDS = ((0, 10), (10, 50), (50, 100))  # reported bands of k: low noise (x_k nearly gives x0) to nearly pure noise


def clip_inputs(index: int, cfg) -> dict | None:
    """The label and the three observation variants of clip ``index`` of build config ``cfg`` (None: skipped).

    -> {"trajectory" (H, 3), "K", "object_box", "instruction", "task", "variants": {name: (rgb, depth)}}; depths
    in the label's metric scale (divided by the clip's eq. 2 scale of frame 0, as the builder stores them).
    """
    from vidbot_jax.data import build
    from vidbot_jax.extraction import noise

    done = build.process_clip(index, cfg)
    if done["status"] != "ok":
        return None
    sample, meta = done["sample"], done["meta"]
    ds0 = meta["extraction"]["ds0"]
    # the same clip and stand-ins again (both are seeded), for the inputs the builder does not keep
    seed_clip, seed_st, _ = build.clip_seeds(cfg.seed, index)
    clip = build._resolve(cfg.source)(index, seed_clip, dict(cfg.source_options))
    st = noise.make_standins(clip, seed_st, noise.StandinConfig(
        depth=noise.DepthNoiseConfig(scale_sigma=cfg.depth_scale_sigma), inpaint="cv2"))
    finite = lambda d: np.where(np.isfinite(d), d, 0.0).astype(np.float32) / ds0  # noqa: E731
    if not np.allclose(finite(st.depth0_inpainted), sample["depth"].astype(np.float32), atol=2e-3, rtol=2e-3):
        raise RuntimeError(f"clip {index}: regenerated stand-ins differ from the builder's (not deterministic?)")
    return {"trajectory": sample["trajectory"], "K": sample["K"], "object_box": sample["object_box"],
            "instruction": meta["instruction"], "task": meta["task"],
            "variants": {"train_like": (st.rgb0_inpainted, finite(st.depth[0])),
                         "clean_depth": (st.rgb0_inpainted, finite(st.depth0_inpainted)),
                         "test_like": (np.asarray(clip.rgb0_clean, np.uint8), finite(st.depth0_inpainted))}}


def load_models(checkpoint: str | None, fine_runs: list[str]) -> dict[str, tuple]:
    """{name: (FineConfig, params)}: the release folder (default: the shipped one) and each training run."""
    from vidbot_jax import pretrained
    from vidbot_jax.train.fine_cli import load_trained_fine

    cfg, params, _ = pretrained.load_release(checkpoint)
    models = {f"release:{checkpoint or 'shipped'}": (cfg.fine, params.fine)}
    for run in fine_runs:
        models[f"run:{run}"] = load_trained_fine(run)
    return models


def x0_error_fn(model_cfg, num_steps: int = 100):
    """jit: (params, a one-sample FineBatch) -> x0 error (m, mean over waypoints) at each of LEVELS noise levels
    k = l K // LEVELS (fixed noise: the evaluation mode of ``FineTask.loss``)."""
    import jax
    import jax.numpy as jnp

    from vidbot_jax.train.fine_step import FineBatch, FineTask

    task = FineTask(model=model_cfg, num_steps=num_steps)

    @jax.jit
    def err(params, batch: FineBatch):
        tiled = jax.tree.map(lambda a: jnp.repeat(a, LEVELS, axis=0), batch)
        sq, radius = task.squared_errors(params, tiled, None)
        return jnp.mean(jnp.sqrt(sq), axis=-1) * radius

    return err


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seed", type=int, default=5, help="build seed (the release's own clips: its build seed)")
    ap.add_argument("--clips", type=int, default=24, help="clips 0..N-1 of that build")
    ap.add_argument("--frames", type=int, default=24)
    ap.add_argument("--height", type=int, default=256)
    ap.add_argument("--width", type=int, default=448)
    ap.add_argument("--checkpoint", default=None, help="release folder (default: the shipped one)")
    ap.add_argument("--fine-run", action="append", default=[], help="a `vidbot train fine` run folder (repeatable)")
    ap.add_argument("--out", default="")
    args = ap.parse_args(argv)
    if args.clips < 1:
        raise ValueError(f"--clips must be >= 1; got {args.clips}")

    import jax
    from tqdm.auto import tqdm

    from vidbot_jax.data.build import BuildConfig
    from vidbot_jax.text import get_text_encoder
    from vidbot_jax.train.fine_cli import _features
    from vidbot_jax.train.fine_step import FineBatch

    # the release builds' settings (experiments/README.md): 24 frames at 256 x 448, fast SfM only
    bcfg = BuildConfig(num_clips=args.clips, seed=args.seed, source="demos",
                       source_options={"num_frames": args.frames, "height": args.height, "width": args.width},
                       pycolmap_fraction=0.0, colmap_first_octave=0)
    models = load_models(args.checkpoint, args.fine_run)
    fns = {name: x0_error_fn(mc) for name, (mc, _) in models.items()}
    encode = get_text_encoder()
    rows = []
    for i in tqdm(range(args.clips), desc="fine inputs", unit="clip"):
        c = clip_inputs(i, bcfg)
        if c is None:
            continue
        text = np.asarray(encode([c["instruction"]]), np.float32)
        traj = np.asarray(c["trajectory"], np.float32)[None]
        row = {"clip": i, "task": c["task"], "x0_error_cm": {}}
        batches: dict[tuple, FineBatch] = {}  # per variant and input size (models of one config share them)
        for name, (mc, params) in models.items():
            errs = {}
            for v, (rgb, depth) in c["variants"].items():
                key = (v, mc.tsdf_resolution, mc.object_crop)
                if key not in batches:
                    vals, origin, voxel, crop = _features(depth[None], c["K"][None], rgb[None],
                                                          c["object_box"][None], resolution=mc.tsdf_resolution,
                                                          crop=mc.object_crop)
                    batches[key] = FineBatch(traj=traj, tsdf_values=vals, tsdf_origin=origin, tsdf_voxel_size=voxel,
                                             object_crop=crop, text_emb=text, goal=traj[:, -1], contact=traj[:, 0])
                errs[v] = (CM_PER_M * np.asarray(fns[name](params, batches[key]), np.float64)).tolist()
            row["x0_error_cm"][name] = errs
        rows.append(row)
    if not rows:
        raise RuntimeError(f"no clip of seed {args.seed} passed the extraction")
    summary = {}
    levels = np.arange(LEVELS) * 100 // LEVELS
    for name in models:
        summary[name] = {}
        for v in VARIANTS:
            e = np.asarray([r["x0_error_cm"][name][v] for r in rows])  # (clips, LEVELS)
            summary[name][v] = {"median": float(np.median(e.mean(1))), "mean": float(e.mean()),
                                **{f"median_k{a}-{b - 1}": float(np.median(e[:, (levels >= a) & (levels < b)].mean(1)))
                                   for a, b in BANDS}}
    result = {"seed": args.seed, "clips": len(rows), "levels": LEVELS, "build": dataclasses.asdict(bcfg),
              "x0_error_cm": summary, "per_clip": rows, "device": str(jax.devices()[0])}
    text = json.dumps(result, indent=1, default=str)
    if args.out:
        Path(args.out).write_text(text)
    print(json.dumps({"seed": args.seed, "clips": len(rows), "x0_error_cm": summary}, indent=1))
    return result


if __name__ == "__main__":
    main()
