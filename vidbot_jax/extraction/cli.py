"""``vidbot extract``: one clip folder -> labels (trajectory, contact, goal), quality, a PNG overlay.

The clip folder layout is documented in :mod:`vidbot_jax.extraction.io`. SfM comes from (in this order)
``sfm_path`` (an EPIC-Fields JSON or a COLMAP model folder), the folder's ``sfm/`` entry, or a pycolmap run on the
frames. The SfM file names frames by the clip's ``rgb/`` file names, or by ``meta.json["sfm_frame_names"]`` (one
per frame, in order) when the two differ (EPIC-Fields: ``frame_0000012345.jpg``). Distorted cameras are undone
for the frames, depth and masks. If the folder holds ``gt/`` arrays (synthetic clips), the labels are also scored
against ground truth.
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any

import numpy as np

from vidbot_jax.extraction import io, pipeline, quality, sfm


def _overlay(path: str, rgb0: np.ndarray, K: np.ndarray, tracks: dict[str, np.ndarray], contact: np.ndarray | None
             ) -> None:
    import cv2

    img = cv2.cvtColor(np.asarray(rgb0, np.uint8), cv2.COLOR_RGB2BGR).copy()
    colours = {"extracted": (0, 0, 255), "eq1_only": (0, 165, 255), "ground_truth": (0, 200, 0)}

    def px(p):
        z = np.maximum(p[:, 2], 1e-6)
        return np.stack([K[0, 0] * p[:, 0] / z + K[0, 2], K[1, 1] * p[:, 1] / z + K[1, 2]], -1)

    if contact is not None and len(contact):
        for u, v in px(contact):
            cv2.circle(img, (int(round(u)), int(round(v))), 1, (255, 255, 0), -1)
    for name, tr in tracks.items():
        pts = np.round(px(tr)).astype(np.int32)
        cv2.polylines(img, [pts.reshape(-1, 1, 2)], False, colours.get(name, (255, 0, 255)), 1, cv2.LINE_AA)
        cv2.circle(img, tuple(int(x) for x in pts[-1]), 3, colours.get(name, (255, 0, 255)), -1)
    cv2.imwrite(path, img)


def extract_main(clip_dir: str, out_dir: str, sfm_backend: str = "auto", sfm_path: str | None = None,
                 seed: int = 0, refine: bool = True, sfm_threads: int = -1) -> dict[str, Any]:
    """Entry point of ``vidbot extract``.

    Args:
      clip_dir: a clip folder.
      out_dir: where ``labels.json``, ``labels.npz`` and ``overlay.png`` go (created).
      sfm_backend: "auto" (a given/bundled SfM file, else pycolmap), "pycolmap", "epic-fields" or "colmap".
      sfm_path: an EPIC-Fields JSON or a COLMAP model folder (overrides the folder's ``sfm/``).
      seed: seed of the contact/goal subsampling.
      refine: run eq. 2 (False: eq. 1 only).
      sfm_threads: pycolmap threads (-1 = all).

    Returns the summary written to ``labels.json``; a clip that cannot be extracted returns (and writes)
    ``{"skipped": True, "reason": ..., "detail": ...}`` instead of raising. Labels that fail the quality filter
    are still written, with ``"passed": False`` and the filter's reasons under ``quality``.
    """
    os.makedirs(out_dir, exist_ok=True)
    clip = io.read_clip_folder(clip_dir)
    names = clip["meta"].get("sfm_frame_names", clip["frame_names"])
    if len(names) != len(clip["frame_names"]):
        raise ValueError(f"meta.json sfm_frame_names has {len(names)} entries for {len(clip['frame_names'])} frames")
    path = sfm_path or clip["sfm_path"]
    rgb, depth, hand, obj = clip["rgb"], clip["depth"], clip["hand_mask"], clip["object_mask"]
    rgb0 = clip["rgb0_inpainted"]
    depth0_inp, mask0_inp = clip["depth0_inpainted"], clip["object_mask0_inpainted"]
    summary: dict[str, Any] = {"clip_dir": os.path.abspath(clip_dir),
                               "instruction": clip["meta"].get("instruction", "")}
    try:
        quality.check_inputs(depth, hand, obj)
        if sfm_backend == "pycolmap" or (sfm_backend == "auto" and path is None):
            static = pipeline.static_mask(hand, obj, pipeline.ExtractionConfig().static_dilate)
            res_sfm = sfm.run_pycolmap(rgb, static, sfm.ColmapConfig(num_threads=sfm_threads))
        else:
            if path is None:
                raise ValueError(f"sfm_backend={sfm_backend!r} needs sfm_path or a sfm/ entry in the clip folder")
            kind = sfm_backend if sfm_backend != "auto" else ("epic-fields" if path.endswith(".json") else "colmap")
            loader = io.load_epic_fields if kind == "epic-fields" else io.load_colmap_model
            res_sfm, und = loader(path, list(names))
            if not und.identity:
                rgb = np.stack([und.image(x) for x in rgb])
                depth = np.stack([und.nearest(x) for x in depth])
                hand = np.stack([und.nearest(x) for x in hand])
                obj = np.stack([und.nearest(x) for x in obj])
                rgb0 = und.image(rgb0) if rgb0 is not None else None
                depth0_inp = und.nearest(depth0_inp) if depth0_inp is not None else None
                mask0_inp = und.nearest(mask0_inp) if mask0_inp is not None else None
        if not res_sfm.registered[0]:
            raise quality.ClipSkipped("first_frame_unregistered", f"{int(res_sfm.registered.sum())} registered")
    except quality.ClipSkipped as e:
        summary.update({"skipped": True, "reason": e.reason, "detail": e.detail})
        with open(os.path.join(out_dir, "labels.json"), "w") as f:
            json.dump(summary, f, indent=1)
        return summary
    except sfm.SfmFailure as e:
        summary.update({"skipped": True, "reason": e.reason, "detail": e.detail})
        with open(os.path.join(out_dir, "labels.json"), "w") as f:
            json.dump(summary, f, indent=1)
        return summary
    cfg = pipeline.ExtractionConfig(refine_enabled=refine)
    res = pipeline.extract(res_sfm, depth, hand, obj, cfg, seed=seed)
    if rgb0 is None:
        from vidbot_jax.extraction.noise import inpaint_hand

        rgb0 = inpaint_hand(rgb[0], hand[0])
    if depth0_inp is None or mask0_inp is None:
        from vidbot_jax.extraction.noise import StandinConfig, fill_hand_region

        sc = StandinConfig()
        filled_d, filled_m = fill_hand_region(depth[0], obj[0], hand[0], sc.inpaint_dilate, sc.inpaint_radius)
        depth0_inp = filled_d if depth0_inp is None else depth0_inp
        mask0_inp = filled_m if mask0_inp is None else mask0_inp
    lab = res.labels
    summary.update({
        "skipped": lab is None, "passed": bool(res.quality["passed"]), "sfm_backend": res_sfm.backend,
        "quality": res.quality, "extraction": res.info,
        "K": res.K.tolist(), "frame": "camera frame of the first frame, OpenCV axes, metres",
        "config": dataclasses.asdict(cfg),
    })
    tracks = {}
    if lab is not None:
        summary.update({"trajectory": lab.trajectory.tolist(), "contact": lab.contact.tolist(),
                        "goal": lab.goal.tolist(), "goal_frame": lab.goal_frame})
        tracks["extracted"] = lab.trajectory
        np.savez(os.path.join(out_dir, "labels.npz"), trajectory=lab.trajectory, contact=lab.contact, goal=lab.goal,
                 K=res.K, depth0=(depth[0] / res.ds[0]).astype(np.float32), ds=res.ds,
                 depth0_inpainted=(depth0_inp / res.ds[0]).astype(np.float32), object_mask0_inpainted=mask0_inp,
                 cam_from_world=res.cam_from_world)
    else:
        summary.update({"reason": "no_labels", "detail": "; ".join(res.info["label_errors"])})
    if res.labels_eq1 is not None and refine:
        tracks["eq1_only"] = res.labels_eq1.trajectory
    gt = clip["gt"]
    if {"depth", "cam_from_world", "K", "hand_mask"} <= set(gt) and lab is not None:
        from vidbot_jax.extraction import labels as labels_lib

        gtl = labels_lib.extract_labels(gt["depth"].astype(np.float32), gt["hand_mask"], gt["K"], gt["cam_from_world"])
        d = np.linalg.norm(lab.trajectory - gtl.trajectory, axis=-1)
        summary["ground_truth_errors_cm"] = {"trajectory_mean": float(d.mean() * 100), "end_point": float(d[-1] * 100)}
        if res.labels_eq1 is not None:
            d1 = np.linalg.norm(res.labels_eq1.trajectory - gtl.trajectory, axis=-1)
            summary["ground_truth_errors_cm"]["trajectory_mean_eq1_only"] = float(d1.mean() * 100)
        tracks["ground_truth"] = gtl.trajectory
    _overlay(os.path.join(out_dir, "overlay.png"), rgb0, res.K, tracks, lab.contact if lab is not None else None)
    with open(os.path.join(out_dir, "labels.json"), "w") as f:
        json.dump(summary, f, indent=1)
    return summary
