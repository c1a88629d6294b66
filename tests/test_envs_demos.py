"""Human-demonstration generator on the benchmark scenes (envs/demos.py)."""

import numpy as np
import pytest

from vidbot_jax.extraction import labels, noise, pipeline, sfm

demos = pytest.importorskip("envs.demos")

CFG = demos.DemoConfig(num_frames=8, height=96, width=160, posters=2)


@pytest.mark.parametrize("task_id", ["T05", "T12"])
def test_demo_clip_ground_truth(task_id):
    clip = demos.make_demo(task_id, 0, CFG)
    T = CFG.num_frames
    assert clip.rgb.shape == (T, 96, 160, 3) and clip.instruction
    assert clip.meta["scene_seed"] >= demos.DEMO_SEED_OFFSET  # disjoint from evaluation scene seeds
    assert clip.hand_mask[0].sum() > 10 and clip.object_mask[0].any()
    dof = np.asarray(clip.meta["dof"])
    assert abs(dof[-1] - dof[0]) > 0.1  # the part / object actually moves
    # hand pixels lift (GT depth, pose, K) to within a few cm of the GT palm centre
    for i in (0, T - 1):
        pts = labels.hand_points(clip.depth[i], clip.hand_mask[i], clip.K,
                                 labels.LabelConfig(hand_erode=0, min_hand_pixels=1))
        R, t = clip.cam_from_world[i, :3, :3], clip.cam_from_world[i, :3, 3]
        assert np.linalg.norm(np.median((pts - t) @ R, 0) - clip.hand_world[i]) < 0.07
    # the clean frame has no hand
    assert np.abs(clip.rgb0_clean[clip.hand_mask[0]].astype(int) - clip.rgb[0][clip.hand_mask[0]]).mean() > 5
    # and the clip goes through the extraction (fast SfM backend)
    st = noise.make_standins(clip, 1)
    # the model's inputs are the hand-less frame's: the part's mask has no hand-shaped hole, and the depth under
    # the hand is the scene's (frame 0's scale error, a few % of noise), not the hand's
    hand_on_part = clip.hand_mask[0] & clip.object_mask0_clean
    assert st.record["observation_frame"] == "hand-less render" and hand_on_part.sum() > 5
    assert st.object_mask0_inpainted[hand_on_part].mean() > 0.9 and not clip.object_mask[0][hand_on_part].any()
    under = clip.hand_mask[0] & (clip.depth0_clean > 0) & (st.depth0_inpainted > 0)
    rel = st.depth0_inpainted[under] / (clip.depth0_clean[under] * st.record["depth"]["frame_scales"][0])
    assert np.median(np.abs(rel - 1)) < 0.05
    assert np.median(clip.depth0_clean[under] - clip.depth[0][under]) > 0.01  # the hand is in front of the part
    gt_static = pipeline.static_mask(clip.hand_mask, clip.object_mask, 5)
    res_sfm = sfm.fast_sfm(clip.K, clip.cam_from_world, clip.depth, gt_static, 2)
    res = pipeline.extract(res_sfm, st.depth, st.hand_mask, st.object_mask)
    assert res.labels is not None and res.labels.trajectory.shape == (80, 3)


def test_dataset_source_cycles_tasks_and_trims_to_contact():
    opts = {"num_frames": 7, "height": 64, "width": 96, "approach_frames": 3, "tasks": ["T06", "T10"]}
    a = demos.dataset_source(0, 5, opts)
    b = demos.dataset_source(1, 5, opts)
    assert a.meta["task"] == "T06" and b.meta["task"] == "T10"
    assert a.num_frames == 4 and a.meta["trimmed_to_contact"] == 3


def test_close_to_stop_ends_closing_demos_shut_and_leaves_other_tasks_alone():
    from envs.instance import build_task

    def motion(task_id, seed, close_to_stop):
        inst = build_task(task_id, demos.DEMO_SEED_OFFSET + seed)
        cfg = demos.DemoConfig(num_frames=12, close_to_stop=close_to_stop)
        return demos._motion(inst, np.random.default_rng([int(task_id[1:]), seed, 4]), cfg)

    short = 0
    for seed in range(8):
        default, shut = motion("T01", seed, False), motion("T01", seed, True)
        assert shut["target_dof"] == 0.0 and abs(shut["dof"][-1]) < 1e-9  # the hinge door ends at its stop
        assert shut["dof"][0] == default["dof"][0]  # the same opening angle and timing: only the end changes
        short += abs(default["target_dof"]) >= 0.1  # the default's end misses T01's |q| < 0.1 now and then
    assert short >= 1
    a, b = motion("T04", 3, False), motion("T04", 3, True)  # opening: the goal is not a joint limit
    assert a["target_dof"] == b["target_dof"] and np.array_equal(a["hand"], b["hand"])
