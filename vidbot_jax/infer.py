"""`vidbot infer`: one RGB-D frame of a real camera + an instruction -> ranked 3D affordances (JSON + overlay).

Inputs (validated by :func:`load_inputs` before any model is loaded or compiled; a bad input raises
:class:`InputError`, whose message names the input and says what was expected):

- ``rgb``: an 8-bit colour image (PNG/JPEG; grey or RGBA are converted).
- ``depth``: registered to the RGB image (same size), z-depth; a 16-bit PNG in millimetres (``depth_scale``
  metres per unit, default 0.001) or a float ``.npy`` in metres. 0 marks missing depth; NaN/inf are rejected.
- ``intrinsics``: a JSON file ``{"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]}`` or ``{"fx", "fy", "cx", "cy"}`` (of
  the RGB image's resolution; optional ``"width"``/``"height"`` keys are checked against it).
- the object: ``bbox`` (u0, v0, u1, v1 in pixels of the RGB image) and/or ``mask`` (a PNG, non-zero = object).

An image of another size than the model's input is resized with K scaled (``coarse.resize_observation``; the 3D
outputs are unaffected: the camera frame stays the same). Outputs (:func:`infer_main`): ``affordance.json`` in
the camera frame (OpenCV axes: x right, y down, z forward; metres): contact, approach (= -normal, the direction
the gripper moves in to reach the contact), goal, all N sampled trajectories ranked by the guidance cost with
their per-term costs, the coarse candidates, the instruction and the checkpoint's info; ``overlay.png``: the
top-5 trajectories over the RGB image coloured by cost (darker = lower cost, as in the paper's Fig. 5).
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import time
from pathlib import Path
from typing import Any

import numpy as np

DEFAULT_TOP_K = 5


class InputError(ValueError):
    """A bad input file or option; the message names it and says what was expected."""


@dataclasses.dataclass
class InferInputs:
    """Validated inputs at the camera's own resolution."""

    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 = missing
    K: np.ndarray  # (3, 3) float32 of the (H, W) image
    instruction: str
    bbox: np.ndarray | None  # (4,) float32 (u0, v0, u1, v1), clipped to the image
    mask: np.ndarray | None  # (H, W) bool
    gripper: str
    sources: dict  # input name -> file path / value (for the report)


# ----------------------------------------------------------------------------------------------------------
# Readers (each raises InputError naming its input)
# ----------------------------------------------------------------------------------------------------------


def _existing_file(path, name: str) -> Path:
    if path is None or str(path) == "":
        raise InputError(f"{name}: no file given")
    p = Path(path)
    if not p.exists():
        raise InputError(f"{name}: file not found: {p}")
    if not p.is_file():
        raise InputError(f"{name}: {p} is not a file")
    return p


def _imread(p: Path, name: str, expected: str) -> np.ndarray:
    import cv2

    img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(f"{name}: cannot read {p} as an image (expected {expected})")
    return img


def read_rgb(path, name: str = "--rgb") -> np.ndarray:
    """An image file -> (H, W, 3) uint8 RGB (grey is replicated, alpha dropped, 16-bit scaled to 8-bit)."""
    import cv2

    p = _existing_file(path, name)
    img = _imread(p, name, "an 8-bit RGB PNG or JPEG")
    if img.dtype == np.uint16:
        img = (img >> 8).astype(np.uint8)
    if img.dtype != np.uint8:
        raise InputError(f"{name}: {p} has pixel type {img.dtype}; expected an 8-bit colour image")
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    elif img.ndim == 3 and img.shape[2] == 4:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2RGB)
    elif img.ndim == 3 and img.shape[2] == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    else:
        raise InputError(f"{name}: {p} has shape {img.shape}; expected an H x W x 3 colour image")
    if min(img.shape[:2]) < 8:
        raise InputError(f"{name}: {p} is only {img.shape[1]}x{img.shape[0]} pixels")
    return np.ascontiguousarray(img)


def read_depth(path, name: str = "--depth", depth_scale: float = 0.001) -> np.ndarray:
    """A depth file -> (H, W) float32 metres: ``.npy`` in metres, else a 16-bit image in units of
    ``depth_scale`` metres (millimetres by default). 0 = missing; NaN, inf and negative values are rejected."""
    p = _existing_file(path, name)
    if not (depth_scale > 0 and math.isfinite(depth_scale)):
        raise InputError(f"--depth-scale must be a positive number of metres per depth unit; got {depth_scale}")
    if p.suffix.lower() == ".npy":
        try:
            d = np.load(p, allow_pickle=False)
        except Exception as e:  # noqa: BLE001 - any parse failure is a bad input file
            raise InputError(f"{name}: cannot read {p} as a .npy array ({e}); expected an (H, W) float array of "
                             "depth in metres") from None
        if d.ndim == 3 and d.shape[2] == 1:
            d = d[..., 0]
        if d.ndim != 2 or not (np.issubdtype(d.dtype, np.floating) or np.issubdtype(d.dtype, np.integer)):
            raise InputError(f"{name}: {p} holds a {d.dtype} array of shape {d.shape}; expected an (H, W) float "
                             "array of depth in metres")
        d = d.astype(np.float32)
    else:
        img = _imread(p, name, "a 16-bit single-channel PNG of depth in millimetres, or a .npy in metres")
        if img.ndim == 3 and img.shape[2] == 1:
            img = img[..., 0]
        if img.ndim != 2:
            raise InputError(f"{name}: {p} has {img.shape[2]} channels; expected a single-channel 16-bit depth "
                             "image (millimetres)")
        if img.dtype == np.uint8:
            raise InputError(f"{name}: {p} is 8-bit; expected a 16-bit depth PNG in millimetres (8 bits cannot "
                             "hold metric depth), or a .npy in metres")
        d = img.astype(np.float32) * np.float32(depth_scale)
    nan = int(np.isnan(d).sum())
    if nan:
        raise InputError(f"{name}: {p} has {nan} NaN pixels; mark missing depth with 0 instead of NaN")
    if not np.all(np.isfinite(d)):
        raise InputError(f"{name}: {p} has {int((~np.isfinite(d)).sum())} infinite pixels; mark missing depth "
                         "with 0")
    if (d < 0).any():
        raise InputError(f"{name}: {p} has {int((d < 0).sum())} negative depths; expected z-depth >= 0 (0 = "
                         "missing)")
    if not (d > 0).any():
        raise InputError(f"{name}: {p} has no valid (positive) depth pixel")
    if np.nanmax(d) > 50.0:
        raise InputError(f"{name}: {p} has depths up to {float(d.max()):.1f} m; expected metres in a .npy or "
                         "millimetres in a 16-bit PNG (wrong units?)")
    return d


def parse_intrinsics(data: Any, name: str = "--intrinsics") -> np.ndarray:
    """``{"K": 3x3}`` or ``{"fx", "fy", "cx", "cy"}`` -> (3, 3) float32 K (validated)."""
    from vidbot_jax import geometry

    if not isinstance(data, dict):
        raise InputError(f'{name}: expected a JSON object {{"K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]}} or '
                         f'{{"fx": .., "fy": .., "cx": .., "cy": ..}}; got {type(data).__name__}')
    try:
        if "K" in data:
            K = np.asarray(data["K"], np.float64)
            if K.shape == (9,):
                K = K.reshape(3, 3)
        elif all(k in data for k in ("fx", "fy", "cx", "cy")):
            fx, fy, cx, cy = (float(data[k]) for k in ("fx", "fy", "cx", "cy"))
            K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
        else:
            raise InputError(f'{name}: expected a key "K" (3x3) or the keys "fx", "fy", "cx", "cy"; got keys '
                             f"{sorted(data)}")
    except (TypeError, ValueError) as e:
        if isinstance(e, InputError):
            raise
        raise InputError(f"{name}: intrinsics must be numbers ({e})") from None
    try:
        geometry.check_intrinsics(K, name="K")
    except ValueError as e:
        raise InputError(f"{name}: {e}") from None
    if abs(K[2, 2] - 1.0) > 1e-6 or abs(K[2, 0]) > 1e-9 or abs(K[2, 1]) > 1e-9:
        raise InputError(f"{name}: the last row of K must be [0, 0, 1]; got {K[2].tolist()}")
    return K.astype(np.float32)


def read_intrinsics(path, name: str = "--intrinsics", image_hw: tuple[int, int] | None = None) -> np.ndarray:
    p = _existing_file(path, name)
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise InputError(f"{name}: cannot read {p} as JSON ({e})") from None
    K = parse_intrinsics(data, f"{name} {p}")
    if image_hw is not None and isinstance(data, dict) and "width" in data and "height" in data:
        try:
            wh = (int(data["width"]), int(data["height"]))
        except (TypeError, ValueError):
            raise InputError(f"{name} {p}: width/height must be integers") from None
        if wh != (image_hw[1], image_hw[0]):
            raise InputError(f"{name} {p}: the intrinsics are for a {wh[0]}x{wh[1]} image but --rgb is "
                             f"{image_hw[1]}x{image_hw[0]}; give the K of the RGB image's resolution")
    return K


def read_mask(path, image_hw: tuple[int, int], name: str = "--mask") -> np.ndarray:
    """A mask image (non-zero = object) of the RGB image's size -> (H, W) bool."""
    p = _existing_file(path, name)
    img = _imread(p, name, "a single-channel PNG, non-zero = object")
    m = img.reshape(img.shape[0], img.shape[1], -1)
    if img.ndim == 3 and img.shape[2] == 4:
        m = m[..., :3]
    m = (m > 0).any(axis=-1)
    if m.shape != tuple(image_hw):
        raise InputError(f"{name}: {p} is {m.shape[1]}x{m.shape[0]} but --rgb is {image_hw[1]}x{image_hw[0]}; "
                         "the mask must have the RGB image's size")
    if not m.any():
        raise InputError(f"{name}: {p} is empty (no non-zero pixel); the mask must cover the object")
    return m


def check_gripper(gripper: str, name: str = "--gripper") -> str:
    from envs.grippers import GRIPPERS

    if gripper not in GRIPPERS:
        raise InputError(f"{name}: unknown gripper {gripper!r}; valid grippers: {', '.join(GRIPPERS)}")
    return gripper


def check_checkpoint(checkpoint, name: str = "--checkpoint") -> Path:
    """The release folder (default ``assets/checkpoints``); InputError if it holds no release."""
    from vidbot_jax import pretrained

    d = Path(checkpoint) if checkpoint else pretrained.default_release_dir()
    if not pretrained.has_release(d):
        raise InputError(f"{name}: no trained checkpoint at {d} ({pretrained.RELEASE_FILE} missing). Download or "
                         "train a release (experiments/README.md) into assets/checkpoints, or pass --checkpoint DIR")
    return d


def _box_mask(box: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """(H, W) bool: pixel centres inside the box (numpy twin of ``coarse.box_mask``)."""
    v, u = np.mgrid[: hw[0], : hw[1]]
    return (u >= box[0]) & (u <= box[2]) & (v >= box[1]) & (v <= box[3])


def load_inputs(rgb, depth, intrinsics, instruction: str, bbox=None, mask=None, gripper: str = "franka",
                depth_scale: float = 0.001) -> InferInputs:
    """Reads and validates every input (cheap: no model, no compile). Raises :class:`InputError`."""
    from vidbot_jax import coarse

    try:
        coarse.check_instruction(instruction, "--instruction")
    except ValueError as e:
        raise InputError(str(e)) from None
    check_gripper(gripper)
    img = read_rgb(rgb)
    hw = img.shape[:2]
    d = read_depth(depth, depth_scale=depth_scale)
    if d.shape != hw:
        raise InputError(f"--depth: {depth} is {d.shape[1]}x{d.shape[0]} but --rgb {rgb} is {hw[1]}x{hw[0]}; the "
                         "depth must be registered to the RGB image (same size)")
    K = read_intrinsics(intrinsics, image_hw=hw)
    if bbox is None and mask is None:
        raise InputError("no object given: pass --bbox x0 y0 x1 y1 (pixels of the RGB image) or --mask PNG")
    box = None
    if bbox is not None:
        try:
            box = coarse.check_bbox(bbox, hw[0], hw[1], name="--bbox")
        except ValueError as e:
            raise InputError(str(e)) from None
    m = read_mask(mask, hw) if mask is not None else None
    region = m if m is not None else _box_mask(box, hw)
    if box is not None and m is not None:
        region = region & _box_mask(box, hw)
        if not region.any():
            raise InputError("--bbox and --mask do not overlap: give the same object's box and mask")
    if not (d[region] > 0).any():
        what = "--mask" if m is not None else "--bbox"
        raise InputError(f"--depth: no valid (positive) depth on the object ({what}); cannot anchor the contact")
    sources = {"rgb": str(rgb), "depth": str(depth), "intrinsics": str(intrinsics),
               "mask": None if mask is None else str(mask), "bbox": None if box is None else box.tolist()}
    return InferInputs(rgb=img, depth=d, K=K, instruction=instruction, bbox=box, mask=m, gripper=gripper,
                       sources=sources)


# ----------------------------------------------------------------------------------------------------------
# Model
# ----------------------------------------------------------------------------------------------------------


def load_checkpoint(checkpoint=None):
    """-> (AffordanceConfig, params, manifest, folder); InputError for a missing or broken release."""
    from vidbot_jax import pretrained

    d = check_checkpoint(checkpoint)
    try:
        cfg, params, manifest = pretrained.load_release(d)
    except (ValueError, FileNotFoundError, OSError) as e:
        raise InputError(f"--checkpoint {d}: {e}") from None
    return cfg, params, manifest, d


def reduced_config(cfg, num_samples: int | None = None, collision: str | None = None,
                   hand_points: int | None = None):
    """``cfg`` with the sampler's N, the J_collide mode and the hand-model size replaced where given (the
    documented ways to make inference cheaper; None keeps the release's value)."""
    sampler = cfg.sampler
    if num_samples is not None:
        if num_samples < 1:
            raise InputError(f"--num-samples must be >= 1; got {num_samples}")
        sampler = dataclasses.replace(sampler, num_samples=int(num_samples))
    if collision is not None:
        if collision not in ("exact", "field"):
            raise InputError(f"--collision must be 'exact' or 'field'; got {collision!r}")
        sampler = dataclasses.replace(sampler, cost_options=dataclasses.replace(sampler.cost_options,
                                                                                 collision=collision))
    cfg = dataclasses.replace(cfg, sampler=sampler)
    if hand_points is not None:
        if hand_points < 1:
            raise InputError(f"hand_points must be >= 1; got {hand_points}")
        cfg = dataclasses.replace(cfg, hand_points=int(hand_points))
    return cfg


def inference_config(cfg, instruction: str, num_samples: int | None = None, collision: str | None = None,
                     hand_points: int | None = None):
    """The release's config with optional reductions (:func:`reduced_config`) and the instruction's verb preset
    (TSDF resolution, object points, weights) -> (AffordanceConfig, GuidanceWeights)."""
    from vidbot_jax import affordance

    cfg = reduced_config(cfg, num_samples, collision, hand_points)
    return affordance.config_for_instruction(instruction, cfg)


def model_observation(inputs: InferInputs, goal_cfg, text_encoder=None):
    """Validated inputs -> a batch-of-1 ``coarse.Observation`` at the goal predictor's input size (resized with
    K scaled when the camera's size differs)."""
    from vidbot_jax import coarse

    rgb, depth, K, mask, box = inputs.rgb, inputs.depth, inputs.K, inputs.mask, inputs.bbox
    h0, w0 = depth.shape
    if (h0, w0) != (goal_cfg.height, goal_cfg.width):
        rgb, depth, K, mask = coarse.resize_observation(rgb, depth, K, goal_cfg.height, goal_cfg.width, mask)
        if box is not None:
            sx, sy = goal_cfg.width / w0, goal_cfg.height / h0
            box = (np.asarray(box, np.float64) + 0.5) * np.array([sx, sy, sx, sy]) - 0.5
        if mask is not None and not mask.any():
            raise InputError(f"--mask: the object is too small to survive resizing to the model's "
                             f"{goal_cfg.width}x{goal_cfg.height} input")
    try:
        return coarse.make_observation(rgb, depth, K, inputs.instruction, bbox=box, mask=mask, goal_cfg=goal_cfg,
                                       text_encoder=text_encoder)
    except FileNotFoundError as e:  # the text encoder's weights, for an instruction outside the shipped table
        raise InputError(f"--instruction {inputs.instruction!r}: cannot embed it: {e}") from None
    except ValueError as e:
        raise InputError(f"observation (after resizing to {goal_cfg.width}x{goal_cfg.height}): {e}") from None


def predict_inputs(params, cfg, weights, obs, gripper: str, seed: int):
    """-> ``Affordance`` (batch axis 1) for a model observation, ``gripper``'s hand model for J_collide."""
    import jax

    from envs.grippers import gripper_points
    from vidbot_jax import affordance

    hands = gripper_points(gripper, cfg.hand_points)
    aff = affordance.predict(params, obs, hands, jax.random.key(seed), weights, cfg)
    return jax.block_until_ready(aff)


# ----------------------------------------------------------------------------------------------------------
# Outputs
# ----------------------------------------------------------------------------------------------------------


def _r(x, nd: int = 5):
    return np.round(np.asarray(x, np.float64), nd).tolist()


def config_summary(cfg, manifest_cfg=None) -> dict:
    """The settings that shape a prediction (and what was reduced from the release's defaults)."""
    s = {"num_samples": cfg.sampler.num_samples, "num_steps": cfg.num_steps, "horizon": cfg.fine.horizon,
         "guidance_resolution": cfg.guidance_resolution, "hand_points": cfg.hand_points,
         "collision": cfg.sampler.cost_options.collision, "cfg_weight": cfg.sampler.cfg_weight,
         "smooth_sigma": cfg.sampler.smooth_sigma, "ablation": cfg.ablation,
         "model_input_hw": [cfg.goal.height, cfg.goal.width]}
    if manifest_cfg is not None:
        ref = config_summary(manifest_cfg)
        s["reduced_from_defaults"] = {k: {"default": ref[k], "used": s[k]} for k in ref if ref[k] != s[k]}
    return s


def affordance_report(aff, instruction: str, *, cfg, weights, checkpoint_dir, manifest, top_k: int = DEFAULT_TOP_K,
                      reference_cfg=None, extra: dict | None = None) -> dict:
    """Batch-of-1 ``Affordance`` -> the JSON-ready report (camera frame, OpenCV axes, metres)."""
    aff = _first(aff)
    n = int(aff.trajectories.shape[0])
    normal = np.asarray(aff.normal, np.float64)
    trajectories = []
    for i in range(n):
        trajectories.append({
            "rank": i + 1, "sample": int(aff.order[i]), "total_cost": float(aff.total_cost[i]),
            "costs": {k: float(v[i]) for k, v in sorted(aff.costs.items())},
            "waypoints": _r(aff.trajectories[i]),
        })
    report = {
        "instruction": instruction,
        "frame": "camera (OpenCV axes: x right, y down, z forward), metres",
        "contact": _r(aff.contact),
        "approach": _r(-normal),
        "normal": _r(normal),
        "goal": _r(aff.goal),
        "top_k": min(top_k, n),
        "num_samples": n,
        "ranking": "ascending total guidance cost J (eq. 8); rank 1 is the best",
        "guidance_weights": {k: float(getattr(weights, k)) for k in ("goal", "collide", "normal", "contact")
                             if hasattr(weights, k)},
        "trajectories": trajectories,
        "coarse": {"contact_candidates": _r(aff.contact_points), "goal_candidates": _r(aff.goal_points)},
        "config": config_summary(cfg, reference_cfg),
        "checkpoint": {"path": str(Path(checkpoint_dir).resolve()), "info": manifest.get("info", {}),
                       "param_counts": manifest.get("param_counts", {}), "dtype": manifest.get("dtype"),
                       "format_version": manifest.get("format_version")},
    }
    if extra:
        report.update(extra)
    return report


def _first(aff):
    import jax

    return jax.tree.map(lambda a: np.asarray(a)[0] if np.ndim(a) > 0 else np.asarray(a), aff)


def overlay_image(rgb: np.ndarray, K: np.ndarray, aff, top_k: int = DEFAULT_TOP_K, bbox=None) -> np.ndarray:
    """The top-k trajectories over the RGB image, coloured by cost (darker = lower), contact cross and approach
    arrow (from 8 cm outside the surface to the contact), object box in grey."""
    import cv2

    from vidbot_jax import geometry, viz

    a = _first(aff)
    img = viz.draw_trajectories(rgb, np.asarray(a.trajectories), K, np.asarray(a.total_cost), top_k=top_k,
                                contact=np.asarray(a.contact))
    img = np.ascontiguousarray(img)
    c = np.asarray(a.contact, np.float32)
    pts = np.stack([c + 0.08 * np.asarray(a.normal, np.float32), c])
    uv, ok = geometry.project(pts, np.asarray(K, np.float32))
    uv, ok = np.asarray(uv), np.asarray(ok)
    if ok.all():
        p0, p1 = (tuple(int(round(float(x))) for x in q) for q in uv)
        cv2.arrowedLine(img, p0, p1, (255, 80, 80), 2, cv2.LINE_AA, tipLength=0.25)
    if bbox is not None:
        b = np.round(np.asarray(bbox)).astype(int)
        cv2.rectangle(img, (b[0], b[1]), (b[2], b[3]), (200, 200, 200), 1, cv2.LINE_AA)
    scale = max(0.3, img.shape[0] / 700)
    label = f"top {min(top_k, a.trajectories.shape[0])} of {a.trajectories.shape[0]}: darker = lower cost"
    (tw, th), base = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
    cv2.rectangle(img, (0, 0), (tw + 8, th + base + 6), (0, 0, 0), -1)
    cv2.putText(img, label, (4, th + 3), cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return img


_NUM_LIST = re.compile(r"\[\s*(-?[\d.]+(?:[eE][-+]?\d+)?(?:,\s*-?[\d.]+(?:[eE][-+]?\d+)?)*)\s*\]")


def dumps(obj) -> str:
    """JSON with 1-space indentation and innermost number lists on one line."""
    text = json.dumps(obj, indent=1, allow_nan=False)
    return _NUM_LIST.sub(lambda m: "[" + ", ".join(s.strip() for s in m.group(1).split(",")) + "]", text)


def infer_main(rgb, depth, intrinsics, instruction: str, *, bbox=None, mask=None, gripper: str = "franka",
               out_dir="results/infer", checkpoint=None, seed: int = 0, num_samples: int | None = None,
               top_k: int = DEFAULT_TOP_K, depth_scale: float = 0.001, collision: str | None = None,
               progress=None) -> dict:
    """Validates the inputs, predicts with the release at ``checkpoint`` (default ``assets/checkpoints``) and
    writes ``affordance.json`` and ``overlay.png`` into ``out_dir``; returns the report.

    ``num_samples``/``collision``: the sampler's N and J_collide mode (release defaults when None).
    ``progress``: optional callable(str) told about each stage. Bad inputs raise :class:`InputError` before
    any model is loaded.
    """
    say = progress or (lambda s: None)
    t0 = time.time()
    if top_k < 1:
        raise InputError(f"--top-k must be >= 1; got {top_k}")
    if num_samples is not None and num_samples < 1:
        raise InputError(f"--num-samples must be >= 1; got {num_samples}")
    if collision not in (None, "exact", "field"):
        raise InputError(f"--collision must be 'exact' or 'field'; got {collision!r}")
    inputs = load_inputs(rgb, depth, intrinsics, instruction, bbox=bbox, mask=mask, gripper=gripper,
                         depth_scale=depth_scale)
    ckpt = check_checkpoint(checkpoint)
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"--out-dir: cannot create {out} ({e})") from None
    say(f"loading the checkpoint {ckpt}")
    t1 = time.time()
    rel_cfg, params, manifest, ckpt = load_checkpoint(ckpt)
    cfg, weights = inference_config(rel_cfg, instruction, num_samples=num_samples, collision=collision)
    ref_cfg, _ = inference_config(rel_cfg, instruction)
    obs = model_observation(inputs, cfg.goal)
    t2 = time.time()
    say(f"predicting (N={cfg.sampler.num_samples} samples x {cfg.num_steps} denoising steps; the first call "
        "compiles)")
    aff = predict_inputs(params, cfg, weights, obs, gripper, seed)
    t3 = time.time()
    h, w = inputs.depth.shape
    extra = {
        "inputs": {**inputs.sources, "image_wh": [w, h], "K": _r(inputs.K, 4), "gripper": gripper,
                   "resized_to_model_input": (h, w) != (cfg.goal.height, cfg.goal.width), "seed": seed,
                   "depth_scale_m": depth_scale if not str(depth).lower().endswith(".npy") else 1.0},
        "files": {"json": str(out / "affordance.json"), "overlay": str(out / "overlay.png")},
    }
    report = affordance_report(aff, instruction, cfg=cfg, weights=weights, checkpoint_dir=ckpt, manifest=manifest,
                               top_k=top_k, reference_cfg=ref_cfg, extra=extra)
    from vidbot_jax import viz

    viz.save_png(out / "overlay.png", overlay_image(inputs.rgb, inputs.K, aff, top_k, inputs.bbox))
    report["timing_s"] = {"read_and_validate": t1 - t0, "load_checkpoint_and_observation": t2 - t1,
                          "predict_incl_compile": t3 - t2, "total": time.time() - t0}
    (out / "affordance.json").write_text(dumps(report))
    return report
