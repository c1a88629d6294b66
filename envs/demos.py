"""Human-demonstration clips of the 13 benchmark task families (issue 4, item 1).

A human-hand proxy (ellipsoid palm, capsule fingers and thumb, a wrist stub; skin tone varied) holds the task's
part or object at its grasp point and performs the interaction kinematically (the part's joint or the object's
pose follows the hand), with human-like variability: start delay, time warp and end hold of a minimum-jerk
speed profile, a varied final DoF, a small lateral sway for lifted objects, 3 mm positional jitter and a few
degrees of wrist wobble. A handheld camera starts at a seeded random view of the scene
(``envs.cameras.random_view``) and drifts 5-30 cm, rotates a few degrees and shakes
(``vidbot_jax.extraction.synthetic.handheld_path``). Optional textured posters on the wall and a rug give SIFT
something to hold on to (the benchmark's materials are nearly flat).

Scene seeds are ``DEMO_SEED_OFFSET + seed``: disjoint from the evaluation scene seeds (small integers).

This module only *reads* ``envs`` (``build_task``, ``random_view``, the render MJCF, the task registry); the hand,
posters and camera are appended to a copy of the render model's XML. Output: a
:class:`vidbot_jax.extraction.synthetic.Clip` (RGB, GT depth, hand / object masks, GT camera poses, GT hand
trajectory, the hand-less first frame, the instruction, every sampled setting in ``meta``), which
``vidbot_jax.extraction.io.write_clip_folder`` turns into a clip folder and ``vidbot build-dataset --source
demos`` consumes (``dataset_source``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from envs.tasks import TASK_IDS, get_task

DEMO_SEED_OFFSET = 1_000_000
SEG_HAND = 6  # a label the benchmark does not use
SEG_PART = 3  # envs.scene.SEG_PART: the moving part (door / drawer + handle) or the free object
PALM_OFFSET = 0.03  # palm centre this far out of the surface along the outward normal at the grasp point


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Demonstration settings (ranges are sampled per clip from the seed).

    Attributes:
      num_frames / height / width: clip length and image size.
      approach_frames: frames before contact (the hand reaching the grasp point); 0 = the clip starts in
        contact, which is what the labels assume (``meta["contact_frame"]`` says where contact starts).
      dof_scale: the final DoF is ``q0 + (goal - q0) * U(dof_scale)`` (clipped to the joint range).
      close_to_stop: a task whose goal is a joint limit (every closing task: the closed door or drawer) ends at
        that limit, as a person pushes a part shut against its stop; False (the shipped model's data) draws it
        from ``dof_scale`` as every other task, so about a quarter of those demonstrations end short of the closed
        threshold (for example a hinge door at 0.85 of its swing).
      lift_sway: lateral drift of lifted objects over the motion, metres.
      jitter: hand position jitter (std of a smooth signal), metres.
      wobble_deg: wrist orientation wobble, degrees.
      posters: textured posters on the wall behind the target (plus a rug when > 0).
      drift / look_jitter / roll_deg / shake_pos / shake_rot_deg: the handheld camera.
    """

    num_frames: int = 40
    height: int = 256
    width: int = 448
    approach_frames: int = 0
    dof_scale: tuple[float, float] = (0.85, 1.1)
    close_to_stop: bool = False
    lift_sway: float = 0.06
    jitter: float = 0.003
    wobble_deg: float = 4.0
    posters: int = 3
    drift: tuple[float, float] = (0.05, 0.30)
    look_jitter: float = 0.04
    roll_deg: float = 3.0
    shake_pos: float = 0.0015
    shake_rot_deg: float = 0.25


def _hand_rotation(normal: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """R_world_hand: palm normal (+z) into the surface (-normal), fingers (+x) roughly up, random roll."""
    from scipy.spatial.transform import Rotation

    z = -np.asarray(normal, float)
    z /= np.linalg.norm(z)
    up = np.array([0.0, 0.0, 1.0]) if abs(z[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = up - (up @ z) * z
    x /= np.linalg.norm(x)
    R = np.stack([x, np.cross(z, x), z], axis=1)
    return R @ Rotation.from_rotvec([0.0, 0.0, rng.uniform(-0.4, 0.4)]).as_matrix()


def _posters_xml(rng: np.random.Generator, scene, n: int) -> tuple[str, str, dict[str, bytes]]:
    """(asset xml, world geoms xml, png assets) of ``n`` noise-textured posters on the wall and a rug."""
    from vidbot_jax.extraction.synthetic import _png, noise_texture

    assets, geoms, files = [], [], {}
    c = np.asarray(scene.view_center, float)
    for k in range(n + 1):
        name = f"demo_tex{k}"
        files[f"{name}.png"] = _png(noise_texture(rng, 256))
        assets.append(f'<texture name="{name}" type="2d" file="{name}.png"/>'
                      f'<material name="{name}" texture="{name}" texuniform="true" texrepeat="2 2" specular="0"/>')
        if k < n:  # wall poster (planes face their local +z: rotate +z to -y)
            w, h = rng.uniform(0.15, 0.4), rng.uniform(0.15, 0.35)
            x = c[0] + rng.uniform(-0.8, 0.8)
            z = max(0.3, c[2] + rng.uniform(-0.4, 0.7))
            geoms.append(f'<geom name="demo_poster{k}" type="plane" size="{w:.3f} {h:.3f} 0.01" '
                         f'pos="{x:.4f} {scene.wall_y - 0.003:.4f} {z:.4f}" quat="0.70710678 0.70710678 0 0" '
                         f'material="{name}" contype="0" conaffinity="0" group="0"/>')
        else:  # rug on the floor in front of the target
            geoms.append(f'<geom name="demo_rug" type="plane" size="{rng.uniform(0.5, 0.9):.3f} 0.4 0.01" '
                         f'pos="{c[0]:.4f} {scene.wall_y - 1.0:.4f} 0.002" material="{name}" contype="0" '
                         f'conaffinity="0" group="0"/>')
    return "".join(assets), "".join(geoms), files


def _demo_model(inst, rng: np.random.Generator, cfg: DemoConfig):
    """The task's render model plus a mocap hand (and posters): (MjModel, hand geom ids, skin rgb, extra geoms)."""
    import mujoco

    from vidbot_jax.extraction.synthetic import SKIN_TONES, hand_geoms_xml

    xml = inst.render_xml
    skin = np.clip(np.array(SKIN_TONES[int(rng.integers(len(SKIN_TONES)))]) * rng.uniform(0.9, 1.1), 0, 1)
    rgba = " ".join(f"{v:.3f}" for v in skin) + " 1"
    curl = rng.uniform(0.008, 0.02)
    geoms = hand_geoms_xml(rgba, "demo_hand", extra='contype="0" conaffinity="0" group="0"', curl=curl)
    hand = f'<body name="demo_hand" mocap="true" pos="0 0 -5">{geoms}</body>'
    assets, posters, files = ("", "", {})
    if cfg.posters > 0:
        assets, posters, files = _posters_xml(rng, inst.scene, cfg.posters)
    if "</worldbody>" not in xml or "</asset>" not in xml:
        raise RuntimeError("unexpected render MJCF layout (no </worldbody> or </asset>)")
    # MuJoCo numbers geoms body by body (world body first): posters and hand go into bodies appended after all
    # others, so the benchmark's geom ids (and its seg_labels) are unchanged
    xml = xml.replace("</asset>", assets + "</asset>", 1)
    i = xml.rindex("</worldbody>")
    if posters:
        posters = f'<body name="demo_posters">{posters}</body>'
    xml = xml[:i] + posters + hand + xml[i:]
    m = mujoco.MjModel.from_xml_string(xml, files)
    hb = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "demo_hand")
    hand_geoms = np.array([g for g in range(m.ngeom) if m.geom_bodyid[g] == hb])
    n_base = len(inst.seg_labels)
    base = mujoco.MjModel.from_xml_string(inst.render_xml)
    for g in range(n_base):  # the appended bodies must not have shifted the benchmark's geoms
        if base.geom_type[g] != m.geom_type[g] or base.geom_bodyid[g] != m.geom_bodyid[g]:
            raise RuntimeError("appending the demo bodies changed the render model's geom order")
    labels = np.concatenate([inst.seg_labels, np.full(m.ngeom - n_base, 1, np.int32)])  # posters: scenery
    labels[hand_geoms] = SEG_HAND
    return m, labels, {"skin_rgb": skin.tolist(), "finger_curl": curl, "posters": cfg.posters}


def _motion(inst, rng: np.random.Generator, cfg: DemoConfig) -> dict[str, Any]:
    """Per-frame task DoF, object offset (free objects), hand position and rotation (world)."""
    from vidbot_jax.extraction.synthetic import min_jerk, smooth_noise

    spec = inst.spec
    T = cfg.num_frames
    A = min(cfg.approach_frames, T - 3)
    n = T - A
    q0 = float(inst.q0)
    goal = float(spec.goal)
    target = q0 + (goal - q0) * rng.uniform(*cfg.dof_scale)  # drawn in either case: the rng stream stays the same
    if inst.scene.part is not None:
        lo, hi = inst.scene.part.range
        target = float(np.clip(target, lo, hi))
        if cfg.close_to_stop and goal in (lo, hi):
            target = goal
    t = np.linspace(0.0, 1.0, n)
    t0, t1 = rng.uniform(0.0, 0.12), 1.0 - rng.uniform(0.0, 0.15)
    gamma = rng.uniform(0.75, 1.35)
    prog = min_jerk(np.clip((t - t0) / (t1 - t0), 0, 1) ** gamma)
    dof = q0 + (target - q0) * prog
    lateral = np.zeros((n, 3))
    if inst.attach == "weld":  # free object: a little sideways sway while lifting
        d = rng.normal(size=2)
        d = d / np.linalg.norm(d) * rng.uniform(0.0, cfg.lift_sway)
        lateral[:, :2] = (prog**1.5)[:, None] * d[None]
    hand = np.zeros((n, 3))
    normals = np.zeros((n, 3))
    for i in range(n):
        h, nrm = inst.handle_world(dof[i])
        hand[i] = h + lateral[i] + PALM_OFFSET * nrm
        normals[i] = nrm
    jit = smooth_noise(rng, n, 3, knots=9) * cfg.jitter
    hand = hand + jit - jit[:1]
    R0 = _hand_rotation(normals[0], rng)
    from scipy.spatial.transform import Rotation

    wob = smooth_noise(rng, n, 3, knots=5) * np.deg2rad(cfg.wobble_deg)
    wob -= wob[:1]
    # the wrist turns with the part's surface (doors swing) plus the wobble
    Rs = []
    for i in range(n):
        z_new = -normals[i]
        z_old = R0[:, 2]
        axis = np.cross(z_old, z_new)
        s, c = np.linalg.norm(axis), float(z_old @ z_new)
        turn = Rotation.from_rotvec(axis / s * math.atan2(s, c)).as_matrix() if s > 1e-9 else np.eye(3)
        Rs.append(turn @ R0 @ Rotation.from_rotvec(wob[i]).as_matrix())
    Rs = np.stack(Rs)
    if A > 0:  # reach: from 20 cm out along the normal to the grasp, minimum jerk
        start = hand[0] + normals[0] * rng.uniform(0.15, 0.25) + rng.normal(0, 0.03, 3)
        s = min_jerk(np.linspace(0, 1, A + 1)[:-1])
        hand = np.concatenate([start[None] + s[:, None] * (hand[0] - start)[None], hand])
        Rs = np.concatenate([np.repeat(Rs[:1], A, 0), Rs])
        dof = np.concatenate([np.full(A, q0), dof])
        lateral = np.concatenate([np.zeros((A, 3)), lateral])
    return {"dof": dof, "lateral": lateral, "hand": hand, "R_hand": Rs, "target_dof": target, "q0": q0,
            "contact_frame": A, "speed": {"t0": t0, "t1": t1, "gamma": gamma}}


def make_demo(task_id: str, seed: int, cfg: DemoConfig = DemoConfig()):
    """Renders one demonstration of ``task_id`` (scene seed ``DEMO_SEED_OFFSET + seed``); returns a Clip."""
    from envs.cameras import random_view
    from envs.instance import build_task
    from vidbot_jax import geometry
    from vidbot_jax.extraction import synthetic

    spec = get_task(task_id)
    scene_seed = DEMO_SEED_OFFSET + int(seed)
    inst = build_task(spec.task_id, scene_seed)
    rng = np.random.default_rng([int(spec.task_id[1:]), int(seed), 4])
    model, labels, model_info = _demo_model(inst, rng, cfg)
    mo = _motion(inst, rng, cfg)
    T, H, W = cfg.num_frames, cfg.height, cfg.width
    scfg = synthetic.SyntheticConfig(num_frames=T, height=H, width=W, drift=cfg.drift, look_jitter=cfg.look_jitter,
                                     roll_deg=cfg.roll_deg, shake_pos=cfg.shake_pos, shake_rot_deg=cfg.shake_rot_deg)
    for _attempt in range(20):
        view = random_view(inst.scene, rng, W, H)
        K = np.asarray(geometry.intrinsics_from_fovy(view.fovy, H, W), np.float64)
        world_from_cam, cam_info = synthetic.handheld_path(rng, scfg, np.asarray(view.eye), np.asarray(view.lookat))
        ok = all(synthetic._in_view(K, np.linalg.inv(world_from_cam[i]), mo["hand"][i:i + 1], H, W, margin=12).all()
                 for i in range(T))
        if ok:
            break
    rend = synthetic.ClipRenderer(model, H, W, camera="obs", hidden_groups=(3,))
    import mujoco

    hb = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "demo_hand")
    hand_mocap = model.body_mocapid[hb]
    rgb = np.zeros((T, H, W, 3), np.uint8)
    depth = np.zeros((T, H, W), np.float32)
    hand_mask = np.zeros((T, H, W), bool)
    obj_mask = np.zeros((T, H, W), bool)
    cfw = np.zeros((T, 4, 4))
    obj_world = np.zeros((T, 3))

    def pose_scene(i: int, with_hand: bool) -> None:
        q = np.asarray(inst.qpos_init, np.float64).copy()
        if inst.attach == "connect":
            q[inst.part_qadr] = mo["dof"][i]
        else:
            q[inst.part_qadr + 2] = float(inst.arrays.dof_offset) + mo["dof"][i]
            q[inst.part_qadr:inst.part_qadr + 3] += mo["lateral"][i]
        rend.data.qpos[:] = q[:model.nq]
        rend.data.mocap_pos[hand_mocap] = mo["hand"][i] if with_hand else np.array([0.0, 0.0, -5.0])
        rend.data.mocap_quat[hand_mocap] = synthetic.mat_to_quat_wxyz(mo["R_hand"][i])

    try:
        for i in range(T):
            pose_scene(i, True)
            rend.set_camera(world_from_cam[i], view.fovy)
            rgb[i], depth[i], geom = rend.render_all()
            lab = np.where(geom >= 0, labels[np.clip(geom, 0, None)], 0)
            hand_mask[i] = lab == SEG_HAND
            obj_mask[i] = lab == SEG_PART
            cfw[i] = rend.cam_from_world()
            obj_world[i] = inst.part_pose(mo["dof"][i])[1] + mo["lateral"][i]
        c = int(mo["contact_frame"])  # the observation frame: contact starts here
        pose_scene(c, False)
        rend.set_camera(world_from_cam[c], view.fovy)
        rgb0_clean, depth0_clean, geom0 = rend.render_all()
        mask0_clean = np.where(geom0 >= 0, labels[np.clip(geom0, 0, None)], 0) == SEG_PART
    finally:
        rend.close()
    meta = {
        "generator": "envs.demos", "task": spec.task_id, "task_name": spec.name, "seed": int(seed),
        "scene_seed": scene_seed, "config": dataclasses.asdict(cfg), "hand": model_info,
        "camera": {"fovy_deg": float(view.fovy), **cam_info},
        "motion": {"q0": mo["q0"], "target_dof": mo["target_dof"], "speed": mo["speed"]},
        "contact_frame": int(mo["contact_frame"]), "dof": mo["dof"].tolist(),
    }
    return synthetic.Clip(rgb=rgb, depth=depth, hand_mask=hand_mask, object_mask=obj_mask, K=K, cam_from_world=cfw,
                          hand_world=mo["hand"], object_world=obj_world, rgb0_clean=rgb0_clean,
                          depth0_clean=depth0_clean, object_mask0_clean=mask0_clean,
                          instruction=spec.instruction, meta=meta)


def dataset_source(index: int, seed: int, options: dict[str, Any]):
    """``vidbot build-dataset --source demos``: clip ``index`` demonstrates task ``tasks[index % len(tasks)]``
    (``options["tasks"]``: ids, default all 13) with the clip seed; other options are :class:`DemoConfig`
    fields. Clips that start before contact are trimmed to the contact frame (the labels start there)."""
    tasks = list(options.get("tasks", TASK_IDS))
    fields = {f.name for f in dataclasses.fields(DemoConfig)}
    cfg = DemoConfig(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in options.items() if k in fields})
    clip = make_demo(tasks[index % len(tasks)], seed % DEMO_SEED_OFFSET, cfg)
    c = clip.meta["contact_frame"]
    if c > 0:
        for name in ("rgb", "depth", "hand_mask", "object_mask", "cam_from_world", "hand_world", "object_world"):
            setattr(clip, name, getattr(clip, name)[c:])
        clip.meta["trimmed_to_contact"] = c
    clip.meta["index"] = int(index)
    return clip


# the dataset builder refuses options this source would ignore (vidbot_jax.data.build.BuildConfig)
dataset_source.option_names = frozenset(f.name for f in dataclasses.fields(DemoConfig)) | {"tasks"}
