"""``vidbot build-dataset``: demonstrations -> stand-ins -> SfM -> eq. 1 + eq. 2 -> labels -> sharded dataset.

Parallel worker processes (``spawn``; each runs its own CPU JAX with one thread) process whole chunks of clip
indices and write one shard per chunk atomically (:mod:`vidbot_jax.data.format`); the parent shows a progress
bar and merges the per-clip skip records into ``report.json``. A killed build restarts where it stopped:
committed shards are kept, unfinished chunks are redone from scratch, so no clip is duplicated and no shard is
half-written.

Clip sources are named ``"module:function"`` with the signature ``(index, seed, options) -> Clip``
(:class:`vidbot_jax.extraction.synthetic.Clip`): ``synthetic`` (= ``vidbot_jax.extraction.synthetic:
dataset_source``, our MuJoCo scene), ``analytic`` (ray-cast, for tests) or e.g. ``envs.demos:dataset_source``
(the 13 benchmark task families). The name is imported in the workers, so ``vidbot_jax`` never imports ``envs``.

SfM backends, chosen per clip and recorded per sample:

- ``pycolmap``: the real thing (:func:`vidbot_jax.extraction.sfm.run_pycolmap`) on every
  ``1 / pycolmap_fraction``-th clip (evenly spaced, at least ``ceil(N * fraction)`` clips; default 5%);
- ``gt_noise``: the fast backend (:func:`vidbot_jax.extraction.sfm.fast_sfm`): GT poses under an unknown random
  similarity with rotation, translation, focal and landmark errors calibrated on pycolmap's measured errors on
  our clips (``experiments/extraction_accuracy.py`` reports the calibration block).

Skipped clips (each with a reason in the shard JSON and the report; the build goes on): ``too_few_frames``,
``depth_all_invalid``, ``no_hand``, ``empty_object_mask`` (:func:`vidbot_jax.extraction.quality.check_inputs`),
``empty_object_mask0`` (no object in the hand-less first frame, the models' input),
``sfm_*`` (no model / too few registered frames), ``first_frame_unregistered``, ``filtered:<reasons>`` (the
quality filter), ``generator_error`` / ``extraction_error`` (an exception; the message is kept).
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import math
import os
import sys
import time
import traceback
from typing import Any

import numpy as np

from vidbot_jax.data import format as fmt

SOURCES = {
    "synthetic": "vidbot_jax.extraction.synthetic:dataset_source",
    "analytic": "vidbot_jax.extraction.synthetic:analytic_source",
    "demos": "envs.demos:dataset_source",
}
FAULTS = ("no_hand", "nan_depth", "empty_mask", "empty_mask0", "two_frames")


@dataclasses.dataclass(frozen=True)
class BuildConfig:
    """Everything that determines a dataset's content (stored in dataset.json; a resumed build must match).

    Attributes:
      num_clips: clips attempted (indices 0..N-1).
      seed: root seed; clip i's clip / stand-in / SfM seeds are ``SeedSequence([seed, i])`` draws.
      source: a key of ``SOURCES`` or ``"module:function"``.
      source_options: passed to the source (e.g. num_frames, height, width, tasks). A source function that
        names the options it reads (its ``option_names`` attribute, as the three built-in sources do) refuses any
        other: an option it would ignore would build another dataset than the one asked for.
      shard_size: clips per chunk / shard.
      pycolmap_fraction: fraction of clips through real pycolmap (evenly spaced).
      depth_scale_sigma: the metric-depth stand-in's per-frame log-normal scale error.
      inpaint: "cv2" or "clean".
      colmap_features: SIFT features per image for the pycolmap clips.
      colmap_first_octave: SIFT first octave for the pycolmap clips (-1: accurate; 0: ~2-4x faster).
      refine_iterations: eq. 2 Adam iterations.
      label_trajectory: ``LabelConfig.trajectory_source``: "hand" (the hand centre's path, the original) or
        "part" (the held part point's path under the part's tracked motion).
      min_hand_fraction: ``QualityConfig.min_hand_fraction``: the filter rejects a clip whose hand centre was
        found in fewer of its frames (``few_hand_frames``). 0.5 by default; 1.0 keeps only clips with the hand in
        every frame, whose labels deviate less from the grasp point's path (experiments/README.md, 27th session).
      inject_faults: {clip index: fault} to exercise the skip path (tests): one of ``FAULTS``.
    """

    num_clips: int
    seed: int = 0
    source: str = "synthetic"
    source_options: dict = dataclasses.field(default_factory=dict)
    shard_size: int = 32
    pycolmap_fraction: float = 0.05
    depth_scale_sigma: float = 0.10
    inpaint: str = "cv2"
    colmap_features: int = 1024
    colmap_first_octave: int = -1
    refine_iterations: int = 100
    label_trajectory: str = "hand"
    min_hand_fraction: float = 0.5
    inject_faults: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        from vidbot_jax.extraction.labels import TRAJECTORY_SOURCES

        if self.inpaint not in ("cv2", "clean"):
            raise ValueError(f"inpaint must be 'cv2' or 'clean'; got {self.inpaint!r}")
        if self.label_trajectory not in TRAJECTORY_SOURCES:
            raise ValueError(f"label_trajectory must be one of {TRAJECTORY_SOURCES}; got {self.label_trajectory!r}")
        if not 0.0 <= self.min_hand_fraction <= 1.0:
            raise ValueError(f"min_hand_fraction must be in [0, 1] (a fraction of the clip's frames); "
                             f"got {self.min_hand_fraction!r}")
        from vidbot_jax.extraction.quality import MIN_FRAMES

        frames = self.source_options.get("num_frames")
        if frames is not None and int(frames) < MIN_FRAMES:
            raise ValueError(f"num_frames (--frames) must be at least {MIN_FRAMES}, the fewest a clip is extracted "
                             f"from; got {frames!r}")
        for side in ("height", "width"):
            if self.source_options.get(side) is not None and int(self.source_options[side]) < 1:
                raise ValueError(f"{side} must be a positive number of pixels; got {self.source_options[side]!r}")
        names = source_option_names(self.source)
        unread = sorted(set(self.source_options) - names) if names is not None else []
        if unread:
            raise ValueError(f"source_options {unread} are not read by the {self.source!r} source, which would "
                             f"ignore them; it reads {sorted(names)}")

    def to_json(self) -> dict:
        d = dataclasses.asdict(self)
        d["inject_faults"] = {str(k): v for k, v in self.inject_faults.items()}
        return d


def clip_seeds(root_seed: int, index: int) -> tuple[int, int, int]:
    """(clip, stand-in, SfM) seeds of clip ``index``."""
    s = np.random.SeedSequence([int(root_seed), int(index)]).generate_state(3)
    return int(s[0] & 0x7FFFFFFF), int(s[1] & 0x7FFFFFFF), int(s[2] & 0x7FFFFFFF)


def uses_pycolmap(index: int, fraction: float) -> bool:
    """Evenly spaced selection: among the first n clips exactly ceil(n * fraction) use pycolmap (clip 0 does)."""
    if fraction <= 0:
        return False
    return math.ceil(round((index + 1) * fraction, 9)) > math.ceil(round(index * fraction, 9))


def _resolve(source: str):
    spec = SOURCES.get(source, source)
    if ":" not in spec:
        raise ValueError(f"source must be one of {sorted(SOURCES)} or 'module:function'; got {source!r}")
    mod, fn = spec.split(":", 1)
    try:
        return getattr(importlib.import_module(mod), fn)
    except (ImportError, AttributeError) as e:
        raise ValueError(f"source {source!r}: no function {fn!r} in an importable module {mod!r} ({e})") from e


def source_option_names(source: str) -> frozenset[str] | None:
    """The ``source_options`` keys that ``source`` reads (its function's ``option_names``); None where the
    function does not say (a ``"module:function"`` source of the user's without the attribute)."""
    names = getattr(_resolve(source), "option_names", None)
    return None if names is None else frozenset(names)


def _inject(clip, st, fault: str):
    if fault == "no_hand":
        st.hand_mask[:] = False
    elif fault == "nan_depth":
        st.depth[:] = np.nan
    elif fault == "empty_mask":
        st.object_mask[:] = False
    elif fault == "empty_mask0":
        st.object_mask0_inpainted[:] = False
    elif fault == "two_frames":
        for name in ("rgb", "depth", "hand_mask", "object_mask", "cam_from_world", "hand_world", "object_world"):
            setattr(clip, name, getattr(clip, name)[:2])
        for name in ("depth", "hand_mask", "object_mask"):
            setattr(st, name, getattr(st, name)[:2])
    else:
        raise ValueError(f"unknown fault {fault!r}; one of {FAULTS}")


def _object_box(mask: np.ndarray) -> np.ndarray:
    """Tight box (u0, v0, u1, v1) in pixel edges (+-0.5 around the extreme pixels, as vidbot_jax.coarse)."""
    v, u = np.nonzero(mask)
    if v.size == 0:
        raise ValueError("object_mask0: no object pixels, so no object box")
    return np.array([u.min() - 0.5, v.min() - 0.5, u.max() + 0.5, v.max() + 0.5], np.float32)


def _extraction_config(cfg: BuildConfig):
    from vidbot_jax.extraction import pipeline
    from vidbot_jax.extraction.labels import LabelConfig
    from vidbot_jax.extraction.quality import QualityConfig
    from vidbot_jax.extraction.refine import RefineConfig

    return pipeline.ExtractionConfig(refine=RefineConfig(iterations=cfg.refine_iterations),
                                     labels=LabelConfig(trajectory_source=cfg.label_trajectory),
                                     quality=QualityConfig(min_hand_fraction=cfg.min_hand_fraction))


def _num_frames(cfg: BuildConfig) -> int | None:
    n = cfg.source_options.get("num_frames")
    return None if n is None else int(n)


def prepare_clip(index: int, cfg: BuildConfig) -> dict[str, Any]:
    """Everything before the optimizer (worker side): generate, stand-ins, input checks, SfM, hand observations,
    packed :class:`~vidbot_jax.extraction.pipeline.OptimInputs` (frames padded to ``num_frames``).

    Returns {"status": "prepared", ...} or a skip record {"status": "skip", "reason", "detail", ...}.
    """
    from vidbot_jax.extraction import labels, noise, pipeline, quality, sfm

    seed_clip, seed_st, seed_sfm = clip_seeds(cfg.seed, index)
    seeds = {"clip": seed_clip, "standins": seed_st, "sfm": seed_sfm}
    skip = {"clip_id": int(index), "status": "skip", "seeds": seeds}
    t0 = time.perf_counter()
    try:
        clip = _resolve(cfg.source)(index, seed_clip, dict(cfg.source_options))
    except Exception as e:
        return skip | {"reason": "generator_error", "detail": f"{type(e).__name__}: {e}"}
    backend = "pycolmap" if uses_pycolmap(index, cfg.pycolmap_fraction) else "gt_noise"
    try:
        st = noise.make_standins(clip, seed_st, noise.StandinConfig(
            depth=noise.DepthNoiseConfig(scale_sigma=cfg.depth_scale_sigma), inpaint=cfg.inpaint))
        fault = cfg.inject_faults.get(index, cfg.inject_faults.get(str(index)))
        if fault:
            _inject(clip, st, fault)
        quality.check_inputs(st.depth, st.hand_mask, st.object_mask)
        if not st.object_mask0_inpainted.any():
            # the model's input frame: an object eroded away there (tiny, at the border) leaves no box to train on
            raise quality.ClipSkipped("empty_object_mask0", "no object pixels in the hand-less first frame")
        ecfg = _extraction_config(cfg)
        static = pipeline.static_mask(st.hand_mask, st.object_mask, ecfg.static_dilate)
        if backend == "pycolmap":
            res_sfm = sfm.run_pycolmap(clip.rgb, static, sfm.ColmapConfig(
                num_threads=1, seed=seed_sfm, max_num_features=cfg.colmap_features,
                first_octave=cfg.colmap_first_octave))
        else:
            gt_static = pipeline.static_mask(clip.hand_mask, clip.object_mask, ecfg.static_dilate)
            res_sfm = sfm.fast_sfm(clip.K, clip.cam_from_world, clip.depth, gt_static, seed_sfm)
        if not res_sfm.registered[0]:
            n_reg = int(res_sfm.registered.sum())
            return skip | {"reason": "first_frame_unregistered", "detail": f"{n_reg} registered",
                           "sfm_backend": backend}
        depth = np.where(np.isfinite(st.depth), st.depth, 0.0).astype(np.float32)
        try:
            hands = labels.observe_hands(depth, st.hand_mask, res_sfm.K, res_sfm.registered, 0, seed_st, ecfg.labels,
                                         object_mask=st.object_mask)
        except ValueError as e:
            return skip | {"reason": "no_hand", "detail": str(e)}
        T = depth.shape[0]
        pad = _num_frames(cfg)
        if pad is not None and T > pad:
            return skip | {"reason": "too_many_frames", "detail": f"{T} frames > num_frames={pad}"}
        inp = pipeline.prepare_inputs(res_sfm, depth, st.hand_mask, st.object_mask, ecfg, pad_to=pad,
                                      extra_dynamic=clip.dynamic_mask)
    except quality.ClipSkipped as e:
        return skip | {"reason": e.reason, "detail": e.detail}
    except sfm.SfmFailure as e:
        return skip | {"reason": e.reason, "detail": e.detail, "sfm_backend": backend}
    except Exception as e:
        return skip | {"reason": "extraction_error", "detail": f"{type(e).__name__}: {e}",
                       "traceback": traceback.format_exc(limit=3)}
    # compact for the trip to the parent: float16 depth, bit-packed masks
    packed = {"depth": inp.depth.astype(np.float16), "static": np.packbits(inp.static, axis=-1),
              "static_w": int(inp.static.shape[-1])}
    rest = {k: getattr(inp, k) for k in ("K", "cam_from_world", "obs_uv", "obs_xyz", "obs_valid", "frame_valid",
                                         "depth_cap")}
    return {
        "clip_id": int(index), "status": "prepared", "seeds": seeds, "sfm_backend": backend, "T": int(T),
        "inputs": packed | rest, "hands": hands, "registered": res_sfm.registered, "K": res_sfm.K,
        # the model's inputs are the hand-less frame's (noise.py): no hand depth, no hand-shaped mask hole
        "rgb0": st.rgb0_inpainted, "depth0": np.where(np.isfinite(st.depth0_inpainted), st.depth0_inpainted, 0.0),
        "object_mask0": st.object_mask0_inpainted,
        "instruction": clip.instruction, "task": clip.meta.get("task", ""), "num_frames": int(clip.num_frames),
        "time_prepare_s": time.perf_counter() - t0,
    }


def unpack_inputs(prep: dict[str, Any]):
    """The :class:`OptimInputs` of a prepared clip (depth back to float32: the optimizer's dtype)."""
    from vidbot_jax.extraction.pipeline import OptimInputs

    x = prep["inputs"]
    static = np.unpackbits(x["static"], axis=-1, count=x["static_w"]).astype(bool)
    return OptimInputs(depth=x["depth"].astype(np.float32), static=static, K=x["K"],
                       cam_from_world=x["cam_from_world"], obs_uv=x["obs_uv"], obs_xyz=x["obs_xyz"],
                       obs_valid=x["obs_valid"], frame_valid=x["frame_valid"], depth_cap=x["depth_cap"])


def finalize_clip(prep: dict[str, Any], out, cfg: BuildConfig) -> dict[str, Any]:
    """Labels, quality filter and the dataset sample from a prepared clip and its optimizer outputs
    (one clip's slice of :class:`~vidbot_jax.extraction.pipeline.OptimOutputs`).

    An exception in one clip is that clip's ``extraction_error`` skip (message and traceback kept), never the end
    of a build of thousands of clips.
    """
    try:
        return _finalize_clip(prep, out, cfg)
    except Exception as e:
        return {"clip_id": prep["clip_id"], "status": "skip", "seeds": prep["seeds"],
                "sfm_backend": prep["sfm_backend"], "reason": "extraction_error",
                "detail": f"{type(e).__name__}: {e}", "traceback": traceback.format_exc(limit=3)}


def _finalize_clip(prep: dict[str, Any], out, cfg: BuildConfig) -> dict[str, Any]:
    from vidbot_jax.extraction import pipeline, sfm

    index = prep["clip_id"]
    skip = {"clip_id": index, "status": "skip", "seeds": prep["seeds"], "sfm_backend": prep["sfm_backend"]}
    ecfg = _extraction_config(cfg)
    T = prep["T"]
    stub = sfm.SfmResult(K=prep["K"], cam_from_world=np.zeros((T, 4, 4)), registered=prep["registered"],
                         points=np.zeros((0, 3)), obs_frame=np.zeros(0, np.int32), obs_point=np.zeros(0, np.int32),
                         obs_uv=np.zeros((0, 2), np.float32), backend=prep["sfm_backend"])
    res = pipeline.finish(out, stub, None, None, T, ecfg, seed=prep["seeds"]["standins"], hands=prep["hands"])
    if not res.quality["passed"] or res.labels is None:
        return skip | {"reason": "filtered:" + ",".join(res.quality["reasons"]),
                       "detail": f"quality {res.quality['quality']:.2f} cm"}
    sample = {
        "rgb": prep["rgb0"],
        "depth": (prep["depth0"] / res.ds[0]).astype(np.float16),
        "K": res.K.astype(np.float32),
        "object_box": _object_box(prep["object_mask0"]),
        "object_mask": prep["object_mask0"],
        "trajectory": res.labels.trajectory.astype(np.float32),
        "contact": res.labels.contact.astype(np.float32),
        "goal": res.labels.goal.astype(np.float32),
        "quality": np.float32(res.quality["quality"]),
    }
    meta = {
        "clip_id": int(index), "instruction": prep["instruction"], "task": prep["task"], "source": cfg.source,
        "seeds": prep["seeds"], "sfm_backend": prep["sfm_backend"], "quality": res.quality,
        "extraction": {k: res.info[k] for k in ("s_g", "ref_frame", "eq2_rmse_initial_cm", "eq2_rmse_final_cm",
                                                 "num_registered", "label_source")} | {"ds0": float(res.ds[0])},
        "num_frames": prep["num_frames"],
        "standins": {"inpaint": cfg.inpaint, "depth_scale_sigma": cfg.depth_scale_sigma},
        "time_prepare_s": prep["time_prepare_s"],
    }
    return {"clip_id": int(index), "status": "ok", "sample": sample, "meta": meta}


def process_clip(index: int, cfg: BuildConfig) -> dict[str, Any]:
    """One clip end to end in this process (the optimizer jitted on this process's default device)."""
    from vidbot_jax.extraction import pipeline

    prep = prepare_clip(index, cfg)
    if prep["status"] != "prepared":
        return prep
    ecfg = _extraction_config(cfg)
    out = pipeline.optimize(unpack_inputs(prep), ecfg.scale, ecfg.refine)
    return finalize_clip(prep, out, cfg)


def _worker_init(root: str, keep_device: bool = False) -> None:
    # the parent may hold an accelerator; workers stay on one CPU thread each (keep_device: in-process use)
    if not keep_device:
        os.environ["JAX_PLATFORMS"] = "cpu"
        os.environ["XLA_FLAGS"] = "--xla_cpu_multi_thread_eigen=false"
        os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MUJOCO_GL", "egl")
    if root not in sys.path:
        sys.path.insert(0, root)


def process_chunk(job: tuple[str, int, dict]) -> dict[str, Any]:
    """Processes chunk ``j`` (clips j*S .. j*S+S-1) in this process and commits its shard; returns a summary."""
    out_dir, j, cfg_json = job
    cfg = _config_from_json(cfg_json)
    ids = list(range(j * cfg.shard_size, min((j + 1) * cfg.shard_size, cfg.num_clips)))
    return _write_chunk(out_dir, j, cfg, {i: process_clip(i, cfg) for i in ids})


def _image_size(samples, cfg: BuildConfig) -> tuple[int, int]:
    if samples:
        return tuple(samples[0]["rgb"].shape[:2])
    o = cfg.source_options
    return int(o.get("height", 256)), int(o.get("width", 448 if cfg.source == "synthetic" else 64))


def _config_from_json(d: dict) -> BuildConfig:
    d = dict(d)
    d["inject_faults"] = {int(k): v for k, v in d.get("inject_faults", {}).items()}
    return BuildConfig(**d)


def _prepare_job(job: tuple[int, dict]) -> dict[str, Any]:
    index, cfg_json = job
    return prepare_clip(index, _config_from_json(cfg_json))


def _finalize_job(job: tuple[dict, Any, dict]) -> dict[str, Any]:
    prep, out, cfg_json = job
    return finalize_clip(prep, out, _config_from_json(cfg_json))


def _write_chunk(out_dir: str, j: int, cfg: BuildConfig, results: dict[int, dict]) -> dict[str, Any]:
    ids = list(range(j * cfg.shard_size, min((j + 1) * cfg.shard_size, cfg.num_clips)))
    samples, metas, skipped = [], [], []
    for i in ids:
        r = results[i]
        if r["status"] == "ok":
            samples.append(r["sample"])
            metas.append(r["meta"])
        else:
            skipped.append({k: v for k, v in r.items() if k not in ("status", "traceback")})
    h, w = _image_size(samples, cfg)
    fmt.write_shard(out_dir, j, samples, metas, skipped, ids, fmt.field_specs(h, w))
    return {"shard": j, "clips": len(ids), "kept": len(samples)}


def _build_batched(out_dir: str, cfg: BuildConfig, todo: list[int], pool_size: int, batch_size: int, bar,
                   root: str, deadline: float | None = None) -> None:
    """Workers prepare clips; this process runs the optimizer on batches of ``batch_size`` clips (its default
    JAX device: the accelerator when there is one) and writes each shard as soon as its chunk is complete."""
    import jax

    from vidbot_jax.extraction import pipeline

    ecfg = _extraction_config(cfg)
    cfg_json = cfg.to_json()
    chunk_ids = {j: list(range(j * cfg.shard_size, min((j + 1) * cfg.shard_size, cfg.num_clips))) for j in todo}
    owner = {i: j for j, ids in chunk_ids.items() for i in ids}
    results: dict[int, dict[int, dict]] = {j: {} for j in todo}
    pending: list[dict] = []

    def record(r):
        j = owner[r["clip_id"]]
        results[j][r["clip_id"]] = r
        if bar:
            bar.update(1)
        if len(results[j]) == len(chunk_ids[j]):
            _write_chunk(out_dir, j, cfg, results.pop(j))

    def flush(force: bool, finalize):
        while len(pending) >= batch_size or (force and pending):
            batch = pending[:batch_size]
            del pending[:batch_size]
            items = [unpack_inputs(p) for p in batch]
            items += [items[0]] * (batch_size - len(items))  # one compiled shape for every batch
            out = pipeline.optimize_batch(pipeline.stack_inputs(items), ecfg.scale, ecfg.refine)
            out = jax.tree_util.tree_map(np.asarray, out)
            for k, prep in enumerate(batch):
                finalize(prep, jax.tree_util.tree_map(lambda x, k=k: x[k], out))

    def finalize_here(prep, out_k):
        record(finalize_clip(prep, out_k, cfg))

    jobs = [(i, cfg_json) for j in todo for i in chunk_ids[j]]
    if pool_size <= 1:
        _worker_init(root, keep_device=True)
        for job in jobs:
            r = _prepare_job(job)
            if r["status"] == "prepared":
                pending.append(r)
                flush(False, finalize_here)
            else:
                record(r)
        flush(True, finalize_here)
        return
    import multiprocessing as mp
    import queue

    # Labels run in the workers too when they are costly (part tracking: about a second per clip), so this
    # process only optimizes. Jobs are submitted a few per worker at a time, so that a finalize job never waits
    # behind the whole list of prepare jobs.
    offload = cfg.label_trajectory != "hand"
    done: queue.Queue = queue.Queue()
    in_flight = 0
    next_job = iter(jobs)

    with mp.get_context("spawn").Pool(pool_size, initializer=_worker_init, initargs=(root,)) as pool:
        def submit(fn, arg):
            nonlocal in_flight
            in_flight += 1
            pool.apply_async(fn, (arg,), callback=done.put,
                             error_callback=lambda e: done.put({"status": "worker_error", "error": e}))

        def finalize_in_pool(prep, out_k):
            submit(_finalize_job, ({k: v for k, v in prep.items() if k != "inputs"}, out_k, cfg_json))

        finalize = finalize_in_pool if offload else finalize_here
        exhausted = False
        while True:
            while not exhausted and in_flight < 2 * pool_size:
                job = next(next_job, None)
                if job is None:
                    exhausted = True
                else:
                    submit(_prepare_job, job)
            if exhausted and not pending and in_flight == 0:
                break
            if in_flight == 0:  # every job is in; optimize the last, partial batch
                flush(True, finalize)
                continue
            r = done.get()
            in_flight -= 1
            if r["status"] == "worker_error":
                raise r["error"]
            if r["status"] == "prepared":
                pending.append(r)
                flush(False, finalize)
            else:
                record(r)
            if deadline is not None and time.perf_counter() > deadline:
                flush(True, finalize_here)
                return  # leaving the block terminates the workers; unfinished chunks are not written


def build_dataset(out_dir: str, cfg: BuildConfig, workers: int = 0, progress: bool = True,
                  max_chunks: int | None = None, optimizer: str = "worker", batch_size: int = 64,
                  time_budget_s: float | None = None) -> dict[str, Any]:
    """Builds (or resumes) a dataset; returns the report (also written to ``report.json``).

    Args:
      out_dir: dataset folder (created).
      cfg: what to build (must equal the stored config when resuming).
      workers: worker processes (0 = all CPUs; 1 = in-process, no pool).
      progress: show a tqdm progress bar.
      max_chunks: stop after this many new chunks (simulates an interrupted build; for tests).
      optimizer: "worker" (each worker runs the jitted optimizer per clip on its CPU) or "batched" (workers
        prepare clips, this process runs :func:`~vidbot_jax.extraction.pipeline.optimize_batch` on batches of
        ``batch_size`` clips on its default device, i.e. the GPU when there is one: use this on the GPU machine;
        needs ``num_frames`` in the source options so that every clip pads to one shape).
      batch_size: clips per optimizer call in "batched" mode.
      time_budget_s: stop taking results after this many seconds: the committed shards stay, the workers are
        terminated, unfinished chunks are redone by the next run (the report says ``complete: false``).
    """
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    os.makedirs(os.path.join(out_dir, "shards"), exist_ok=True)
    info_path = os.path.join(out_dir, "dataset.json")
    cfg_json = cfg.to_json()
    if os.path.exists(info_path):
        with open(info_path) as f:
            old = json.load(f)
        try:  # through BuildConfig, so that a dataset written before a field existed compares with its default
            same = _config_from_json(old["build_config"]).to_json() == cfg_json
        except (KeyError, TypeError, ValueError):
            same = False
        if not same:
            raise ValueError(f"{out_dir} holds a dataset built with another configuration; use a new folder")
    stale = fmt.remove_stale_temporaries(out_dir)
    h = int(cfg.source_options.get("height", 256))
    w = int(cfg.source_options.get("width", 448 if cfg.source == "synthetic" else 64))
    if not os.path.exists(info_path):
        fmt.atomic_write_json(info_path, {
            "schema_version": fmt.SCHEMA_VERSION, "created": time.strftime("%Y-%m-%dT%H:%M:%S"),
            "build_config": cfg_json, "fields": {k: [v[0], list(v[1])] for k, v in fmt.field_specs(h, w).items()},
            "image_size": [h, w], "frames": "observation frame 0, camera frame, OpenCV axes, metres",
            "sfm_backends": {"pycolmap": "vidbot_jax.extraction.sfm.run_pycolmap",
                             "gt_noise": "vidbot_jax.extraction.sfm.fast_sfm (FastSfmConfig defaults)"},
        })
    n_chunks = math.ceil(cfg.num_clips / cfg.shard_size)
    done = fmt.completed_shards(out_dir)
    todo = [j for j in range(n_chunks) if j not in done]
    if max_chunks is not None:
        todo = todo[:max_chunks]
    t0 = time.perf_counter()
    deadline = None if time_budget_s is None else t0 + float(time_budget_s)
    results = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.num_clips, initial=sum(len(done[j]["clip_ids"]) for j in done), unit="clip",
                   desc="build-dataset", dynamic_ncols=True)
    jobs = [(out_dir, j, cfg_json) for j in todo]
    n_workers = workers if workers > 0 else (os.cpu_count() or 1)
    if optimizer not in ("worker", "batched"):
        raise ValueError(f"optimizer must be 'worker' or 'batched'; got {optimizer!r}")
    if optimizer == "batched" and _num_frames(cfg) is None:
        raise ValueError("optimizer='batched' needs source_options['num_frames'] (the padded frame count)")
    try:
        if optimizer == "batched":
            if todo:
                _build_batched(out_dir, cfg, todo, n_workers, batch_size, bar, root, deadline)
        elif n_workers == 1 or len(jobs) <= 1:
            _worker_init(root, keep_device=True)
            it = map(process_chunk, jobs)
            for r in it:
                results.append(r)
                if bar:
                    bar.update(r["clips"])
        else:
            import multiprocessing as mp

            ctx = mp.get_context("spawn")
            with ctx.Pool(min(n_workers, len(jobs)), initializer=_worker_init, initargs=(root,),
                          maxtasksperchild=None) as pool:
                for r in pool.imap_unordered(process_chunk, jobs):
                    results.append(r)
                    if bar:
                        bar.update(r["clips"])
                    if deadline is not None and time.perf_counter() > deadline:
                        break
    finally:
        if bar:
            bar.close()
    return write_report(out_dir, cfg, time.perf_counter() - t0, stale, complete=len(todo) == n_chunks - len(done))


def write_report(out_dir: str, cfg: BuildConfig, elapsed: float | None, stale: list[str] | None = None,
                 complete: bool = True) -> dict[str, Any]:
    """Summarises every committed shard into ``report.json``."""
    shards = fmt.completed_shards(out_dir)
    n_chunks = math.ceil(cfg.num_clips / cfg.shard_size)
    reasons: dict[str, int] = {}
    backends: dict[str, int] = {}
    skipped, kept, clips = [], 0, 0
    for j in sorted(shards):
        m = shards[j]
        clips += len(m["clip_ids"])
        kept += m["num_samples"]
        for s in m["samples"]:
            backends[s["sfm_backend"]] = backends.get(s["sfm_backend"], 0) + 1
        for s in m["skipped"]:
            reasons[s["reason"]] = reasons.get(s["reason"], 0) + 1
            skipped.append({"clip_id": s["clip_id"], "reason": s["reason"], "detail": s.get("detail", "")})
    attempted_pycolmap = sum(uses_pycolmap(i, cfg.pycolmap_fraction) for i in range(cfg.num_clips))
    report = {
        "num_clips": cfg.num_clips, "processed_clips": clips, "kept": kept, "skipped": len(skipped),
        "complete": len(shards) == n_chunks, "shards": len(shards), "skip_reasons": reasons,
        "sfm_backends": backends, "pycolmap_fraction_attempted": attempted_pycolmap / max(cfg.num_clips, 1),
        "pycolmap_fraction_of_samples": backends.get("pycolmap", 0) / max(kept, 1),
        "elapsed_s_this_run": elapsed, "stale_temporaries_removed": len(stale or []), "skipped_clips": skipped,
    }
    fmt.atomic_write_json(os.path.join(out_dir, "report.json"), report)
    return report


def write_report_for(out_dir: str) -> dict[str, Any]:
    """Rewrites ``report.json`` of an existing dataset folder from its committed shards (after a build that was
    killed before it could write its own report); the elapsed time is unknown there (``None``)."""
    info_path = os.path.join(out_dir, "dataset.json")
    if not os.path.exists(info_path):
        raise FileNotFoundError(f"{out_dir} has no dataset.json: not a dataset folder")
    with open(info_path) as f:
        cfg = _config_from_json(json.load(f)["build_config"])
    report = write_report(out_dir, cfg, None)
    return {k: v for k, v in report.items() if k != "skipped_clips"}


def build_dataset_main(out_dir: str, num_clips: int, workers: int = 0, shard_size: int = 32, seed: int = 0,
                       source: str = "synthetic", frames: int = 40, height: int = 256, width: int = 448,
                       pycolmap_fraction: float = 0.05, depth_scale_sigma: float = 0.10, inpaint: str = "cv2",
                       source_options: dict | None = None, progress: bool = True, optimizer: str = "auto",
                       batch_size: int = 64, refine_iterations: int = 100, colmap_features: int = 1024,
                       colmap_first_octave: int = -1, time_budget_s: float | None = None,
                       label_trajectory: str = "hand", min_hand_fraction: float = 0.5) -> dict[str, Any]:
    """Entry point of ``vidbot build-dataset`` (see the module docstring). Returns the report dict.

    ``frames`` / ``height`` / ``width`` go into the source options (clip length and image size).
    ``optimizer="auto"`` picks "batched" when JAX sees an accelerator, else "worker".
    """
    if optimizer == "auto":
        import jax

        optimizer = "batched" if jax.default_backend() != "cpu" else "worker"
    opts = {"num_frames": int(frames), "height": int(height), "width": int(width)}
    opts.update(source_options or {})
    cfg = BuildConfig(num_clips=int(num_clips), seed=int(seed), source=source, source_options=opts,
                      shard_size=int(shard_size), pycolmap_fraction=float(pycolmap_fraction),
                      depth_scale_sigma=float(depth_scale_sigma), inpaint=inpaint,
                      refine_iterations=int(refine_iterations), colmap_features=int(colmap_features),
                      colmap_first_octave=int(colmap_first_octave), label_trajectory=label_trajectory,
                      min_hand_fraction=float(min_hand_fraction))
    return build_dataset(out_dir, cfg, workers=workers, progress=progress, optimizer=optimizer,
                         batch_size=batch_size, time_budget_s=time_budget_s)
