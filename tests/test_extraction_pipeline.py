"""End to end: a clip folder with an EPIC-Fields JSON through ``extract_main``; pycolmap on a rendered clip."""

import json
import os

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vidbot_jax.extraction import io, noise, pipeline, sfm, synthetic
from vidbot_jax.extraction.cli import extract_main


def _epic_from_gt(clip, scale=2.7, n_points=3000, seed=0):
    """EPIC-Fields JSON of a clip from its GT poses (world scaled by ``scale``, unknown to the pipeline) and
    landmarks lifted from its GT depth on static pixels; PINHOLE camera in COLMAP's +0.5 convention."""
    rng = np.random.default_rng(seed)
    T, H, W = clip.depth.shape
    K = clip.K
    static = pipeline.static_mask(clip.hand_mask, clip.object_mask, 5) & (clip.depth > 0)
    pts = []
    for i in range(0, T, 3):
        v, u = np.nonzero(static[i])
        sel = rng.choice(len(v), min(n_points // 4, len(v)), replace=False)
        z = clip.depth[i][v[sel], u[sel]]
        pc = np.stack([(u[sel] - K[0, 2]) / K[0, 0] * z, (v[sel] - K[1, 2]) / K[1, 1] * z, z], -1)
        R, t = clip.cam_from_world[i, :3, :3], clip.cam_from_world[i, :3, 3]
        pts.append((pc - t) @ R)
    pts = np.concatenate(pts) * scale
    images = {}
    for i in range(T):
        q = Rotation.from_matrix(clip.cam_from_world[i, :3, :3]).as_quat()  # xyzw
        images[f"{i:06d}.png"] = [q[3], q[0], q[1], q[2], *(clip.cam_from_world[i, :3, 3] * scale)]
    return {"camera": {"id": 1, "model": "PINHOLE", "width": W, "height": H,
                       "params": [K[0, 0], K[1, 1], K[0, 2] + 0.5, K[1, 2] + 0.5]},
            "images": images, "points": [[*p, 128, 128, 128] for p in pts]}


@pytest.fixture(scope="module")
def small_clip():
    return synthetic.make_clip(7, synthetic.SyntheticConfig(num_frames=12, height=96, width=128, texture_size=128))


def test_extract_main_with_epic_fields(small_clip, tmp_path):
    st = noise.make_standins(small_clip, 3)
    folder = str(tmp_path / "clip")
    io.write_clip_folder(folder, small_clip, st)
    os.makedirs(os.path.join(folder, "sfm"))
    with open(os.path.join(folder, "sfm", "epic_fields.json"), "w") as f:
        json.dump(_epic_from_gt(small_clip), f)
    out = extract_main(folder, str(tmp_path / "out"))
    assert not out["skipped"] and out["sfm_backend"] == "epic_fields"
    assert np.asarray(out["trajectory"]).shape == (80, 3)
    # s_g recovers the unknown EPIC scale (metres per unit = 1 / 2.7) within the depth noise
    assert out["extraction"]["s_g"] == pytest.approx(1 / 2.7, rel=0.06)
    err = out["ground_truth_errors_cm"]
    assert err["trajectory_mean"] < 5.0
    for name in ("labels.json", "labels.npz", "overlay.png"):
        assert os.path.exists(tmp_path / "out" / name)
    # the model inputs written with the labels are the hand-less frame's (the folder's depth0_inpainted.png)
    lab = np.load(tmp_path / "out" / "labels.npz")
    hand = small_clip.hand_mask[0]
    assert (lab["depth0_inpainted"][hand] > lab["depth0"][hand] + 0.01).mean() > 0.8
    assert lab["object_mask0_inpainted"].shape == hand.shape
    # a clip without depth is skipped with its reason, not an exception
    for p in os.listdir(os.path.join(folder, "depth")):
        np.save(os.path.join(folder, "depth", p.replace(".png", ".npy")), np.full((96, 128), np.nan, np.float32))
        os.remove(os.path.join(folder, "depth", p))
    out = extract_main(folder, str(tmp_path / "out2"))
    assert out["skipped"] and out["reason"] == "depth_all_invalid"


def test_pycolmap_on_a_rendered_clip():
    # ~10 s on 2 cores (16 frames at 160x160), so not marked slow
    clip = synthetic.make_clip(11, synthetic.SyntheticConfig(num_frames=16, height=160, width=160))
    st = noise.make_standins(clip, 4)
    cfg = pipeline.ExtractionConfig()
    static = pipeline.static_mask(st.hand_mask, st.object_mask, cfg.static_dilate)
    res_sfm = sfm.run_pycolmap(clip.rgb, static, sfm.ColmapConfig(max_num_features=512))
    assert res_sfm.registered.sum() >= 12
    # COLMAP's +0.5 pixel centres are removed: landmarks reproject onto their observations
    f, p, uv = res_sfm.obs_frame, res_sfm.obs_point, res_sfm.obs_uv
    P = res_sfm.cam_from_world
    pc = np.einsum("nij,nj->ni", P[f, :3, :3], res_sfm.points[p]) + P[f, :3, 3]
    proj = (res_sfm.K[:2, :2] @ (pc[:, :2] / pc[:, 2:]).T).T + res_sfm.K[:2, 2]
    assert np.median(np.linalg.norm(proj - uv, axis=1)) < 0.5
    err = sfm.pose_errors(res_sfm.cam_from_world, clip.cam_from_world, res_sfm.registered)
    assert err["rot_err_deg_median"] < 0.5
    res = pipeline.extract(res_sfm, st.depth, st.hand_mask, st.object_mask, cfg)
    ev = pipeline.evaluate(res, clip, res_sfm, cfg=cfg)
    assert ev["scale_err"] < 0.08 and ev["traj_mean_eq2_m"] < 0.05
