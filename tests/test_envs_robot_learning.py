"""The robot-learning loop (envs/robot_learning.py): image-only validity signals, the buffer, resume, seeds."""

import dataclasses

import jax
import numpy as np
import pytest

from envs import robot_learning as rl
from envs.executor import Affordance, execute_cpu
from envs.policies import oracle_affordance

CFG = rl.LearningConfig(backend="cpu", episodes=4, replace_prob=1.0)


@pytest.fixture(scope="module")
def drawer():
    return rl.make_environment("T06", 0, CFG)


def test_visual_signals_accept_the_oracle_and_reject_standing_still(drawer):
    gt = oracle_affordance(drawer.instance, drawer.cam_from_world)
    r = execute_cpu(drawer.instance, gt, drawer.cam_from_world, record=True)
    assert bool(r.success[0])
    q_end = r.qpos[0, -1]
    assert rl.judge(drawer, q_end, CFG)  # the goal image is matched
    assert rl.judge(drawer, q_end, rl.LearningConfig(mode="explore"))  # and the scene changed
    still = drawer.instance.initial_state()
    assert not rl.judge(drawer, still, CFG)
    assert not rl.judge(drawer, still, rl.LearningConfig(mode="explore"))
    assert rl.mask_iou(drawer.initial_mask, drawer.goal_mask) < 0.5


def _coin_policy(env, j, state, key, guided, cfg):
    """Privileged test policy: unguided, the oracle's straight line or standing still at random (a coin flip);
    guided, the buffer's first entry (the line it remembered)."""
    gt = oracle_affordance(env.instance, env.cam_from_world, kind="line")
    c = gt.contact[0]
    if guided:
        end = state.ends[j, 0]
        s = np.linspace(0.0, 1.0, gt.trajectory.shape[1])[:, None]
        return Affordance(gt.contact, gt.approach, (c + s * (end - c))[None].astype(np.float32))
    if float(jax.random.uniform(key)) < 0.5:
        return gt
    return Affordance(gt.contact, gt.approach, np.repeat(c[None, None], gt.trajectory.shape[1], 1))


def test_the_buffer_guides_later_episodes_and_a_run_resumes_exactly(tmp_path):
    state, _ = rl.run_learning(_coin_policy, tasks="T06", seeds=(3,), cfg=CFG, progress=False)
    assert state.episode == CFG.episodes and np.all(state.success >= 0)
    first = int(np.argmax(state.valid[:, 0])) if state.valid[:, 0].any() else None
    assert first is not None, "the coin policy found no valid interaction in 4 episodes"
    assert np.all(state.guided[first + 1:, 0] == 1)  # replace_prob = 1: every later draw uses the buffer
    assert np.all(state.success[first + 1:, 0] == 1)  # ... and the remembered line solves the drawer again
    assert state.total[0] == state.valid[:, 0].sum()
    # stop after 2 episodes, resume: the same result as the uninterrupted run
    half, _ = rl.run_learning(_coin_policy, tasks="T06", seeds=(3,), cfg=CFG, out_dir=tmp_path, max_episodes=2,
                              progress=False)
    assert half.episode == 2 and np.all(half.success[2:] == -1)
    full, _ = rl.run_learning(_coin_policy, tasks="T06", seeds=(3,), cfg=CFG, out_dir=tmp_path, progress=False)
    for f in ("success", "valid", "guided", "total", "ends", "contacts", "approaches"):
        np.testing.assert_array_equal(getattr(full, f), getattr(state, f))
    with pytest.raises(ValueError, match="different run"):
        rl.run_learning(_coin_policy, tasks="T06", seeds=(4,), cfg=CFG, out_dir=tmp_path, progress=False)


def test_runs_over_disjoint_seeds_join_into_the_run_over_all_of_them(tmp_path):
    both, _ = rl.run_learning(_coin_policy, tasks="T06,T11", seeds=(3, 4), cfg=CFG, progress=False)
    for s in (3, 4):
        rl.run_learning(_coin_policy, tasks="T06,T11", seeds=(s,), cfg=CFG, out_dir=tmp_path / f"s{s}",
                        progress=False)
    merged, meta = rl.merge_saved_runs([tmp_path / "s3", tmp_path / "s4"], tmp_path / "all")
    assert meta["seeds"] == [3, 4] and merged.episode == CFG.episodes
    for f in ("success", "valid", "guided", "total", "ends", "contacts", "approaches", "paths"):
        np.testing.assert_array_equal(getattr(merged, f), getattr(both, f))
    # the joined state is that run's saved state: resuming it with both seeds runs nothing more
    resumed, _ = rl.run_learning(_coin_policy, tasks="T06,T11", seeds=(3, 4), cfg=CFG, out_dir=tmp_path / "all",
                                 progress=False)
    np.testing.assert_array_equal(resumed.success, both.success)
    with pytest.raises(ValueError, match="overlap"):
        rl.merge_saved_runs([tmp_path / "s3", tmp_path / "all"], tmp_path / "bad")
    rl.run_learning(_coin_policy, tasks="T06,T11", seeds=(5,), cfg=CFG, out_dir=tmp_path / "s5", max_episodes=2,
                    progress=False)
    with pytest.raises(ValueError, match="episodes"):
        rl.merge_saved_runs([tmp_path / "s3", tmp_path / "s5"], tmp_path / "bad")
    rl.run_learning(_coin_policy, tasks="T06,T11", seeds=(6,), cfg=dataclasses.replace(CFG, replace_prob=0.0),
                    out_dir=tmp_path / "s6", progress=False)
    with pytest.raises(ValueError, match="config differ"):
        rl.merge_saved_runs([tmp_path / "s3", tmp_path / "s6"], tmp_path / "bad")
    with pytest.raises(FileNotFoundError, match="no saved learning state"):
        rl.merge_saved_runs([tmp_path / "s3", tmp_path / "missing"], tmp_path / "bad")


def test_buffer_remembers_the_contact_and_trajectory_guidance_replays_one_entry(drawer):
    """A valid interaction's contact, approach and end are remembered; a trajectory-guided VRB draw starts at that
    contact (within its jitter) with that approach and heads along that line, and takes one entry's end for every
    J_goal candidate; the default goal mode mixes end points of several entries; an unknown mode is refused."""
    gt = oracle_affordance(drawer.instance, drawer.cam_from_world, kind="line")
    traj_cfg = rl.LearningConfig(backend="cpu", buffer_guidance="trajectory")
    state = rl.LearnerState.empty(1, traj_cfg)
    state = rl._record(state, 0, gt)
    np.testing.assert_allclose(state.contacts[0, 0], gt.contact[0], atol=1e-6)
    np.testing.assert_allclose(state.approaches[0, 0], gt.approach[0], atol=1e-6)
    end = gt.contact[0] + gt.trajectory[0, -1] - gt.trajectory[0, 0]
    aff = rl.propose("vrb", drawer, 0, state, jax.random.PRNGKey(5), True, traj_cfg)
    assert np.linalg.norm(aff.contact[0] - gt.contact[0]) <= 5 * traj_cfg.contact_jitter_m + 1e-6
    np.testing.assert_allclose(aff.approach[0], gt.approach[0], atol=1e-6)
    np.testing.assert_allclose(aff.trajectory[0, 0], aff.contact[0], atol=1e-5)
    step = aff.trajectory[0, -1] - aff.trajectory[0, 0]
    assert float(np.dot(step, end - gt.contact[0])) / float(np.linalg.norm(end - gt.contact[0])) ** 2 > 0.6
    # two entries: trajectory mode takes one entry's end for every candidate, goal mode mixes them
    other = Affordance(gt.contact, gt.approach, 2.0 * gt.trajectory - gt.trajectory[:, :1])  # twice as far
    state = rl._record(state, 0, other)
    far = (other.trajectory[0, -1] - other.trajectory[0, 0]) + other.contact[0]
    assert np.linalg.norm(far - end) > 0.1
    one, i = rl._buffer_guidance(state, 0, jax.random.PRNGKey(1), 32, traj_cfg)
    assert i in (0, 1)
    np.testing.assert_allclose(one, np.broadcast_to([end, far][i], one.shape), atol=5 * traj_cfg.goal_jitter_m)
    # the whole path is remembered as displacements from the contact, resampled to the buffer's horizon
    np.testing.assert_allclose(state.paths[0, 1, -1], far - other.contact[0], atol=1e-5)
    np.testing.assert_allclose(state.paths[0, :2, 0], 0.0, atol=1e-6)
    short = rl.LearnerState.empty(1, traj_cfg, horizon=5)
    short = rl._record(short, 0, gt)
    np.testing.assert_allclose(short.paths[0, 0, [0, -1]], [np.zeros(3), end - gt.contact[0]], atol=1e-5)
    mixed, i = rl._buffer_guidance(state, 0, jax.random.PRNGKey(1), 32, CFG)  # the default: goal mode
    near_far = np.linalg.norm(mixed - far, axis=-1) < np.linalg.norm(mixed - end, axis=-1)
    assert i == -1 and 0 < near_far.sum() < 32
    with pytest.raises(ValueError, match="buffer_guidance"):
        rl.LearningConfig(buffer_guidance="contact")


def test_curves_average_over_tasks_per_seed():
    st = rl.LearnerState.empty(4, rl.LearningConfig(episodes=3))
    st.success[:] = np.array([[0, 0, 1, 0], [1, 0, 1, 1], [1, 1, 1, 1]], np.int8)  # 2 seeds x 2 tasks
    st.guided[:] = np.array([[0, 0, 0, 0], [1, 0, 0, 1], [1, 1, 1, 1]], np.int8)
    st = st.replace(episode=3)
    c = rl.curves(st, 2, "goal")
    np.testing.assert_allclose(c["success_rate"], [[0.0, 0.5, 1.0], [0.5, 1.0, 1.0]])
    np.testing.assert_allclose(c["coincidental"], [[0.0, 0.5, 1.5], [0.5, 1.5, 2.5]])
    np.testing.assert_allclose(c["zero_shot"], [0.0, 2 / 3])


def test_bad_settings_are_rejected():
    with pytest.raises(ValueError, match="mode"):
        rl.LearningConfig(mode="reach")
    with pytest.raises(ValueError, match="replace_prob"):
        rl.LearningConfig(replace_prob=1.5)
    with pytest.raises(ValueError, match="unknown learning policy"):
        rl.run_learning("octo", tasks="T06", seeds=(0,), cfg=CFG)
    with pytest.raises(ValueError, match="seeds"):
        rl.run_learning("vrb", tasks="T06", seeds=(), cfg=CFG)
