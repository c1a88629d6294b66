"""GFlow baseline: simulator flow labels, following the contact point's flow, training, release, plan."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax.baselines import gflow, gflow_train

CFG = gflow.GFlowConfig()


@pytest.fixture(scope="module")
def scenes():
    from envs.instance import build_task
    from envs.policies import oracle_affordance

    out = {}
    for tid in ("T06", "T04", "T11"):
        inst = build_task(tid, 0, "franka")
        s = gflow_train.view_sample(inst, 0, np.zeros(384, np.float32), jax.random.key(0), CFG)
        out[tid] = (inst, s, oracle_affordance(inst, s["observation"].cam_from_world))
    return out


def _split(s):
    moving = s["on_object"] & s["valid"]
    static = ~s["on_object"] & s["valid"]
    assert moving.sum() > 50 and static.sum() > 50
    return moving, static


def test_drawer_flow_is_a_straight_line_of_the_travel_along_its_axis(scenes):
    from envs.part_labels import part_label

    inst, s, gt = scenes["T06"]
    moving, static = _split(s)
    lab = part_label(inst, s["observation"].cam_from_world)
    flow = s["flow"][moving]  # (M, T, 3)
    end = flow[:, -1]
    np.testing.assert_allclose(np.linalg.norm(end, axis=-1), lab.travel, atol=1e-4)
    assert np.all(np.abs(end @ lab.axis) / np.linalg.norm(end, axis=-1) > 0.9999)  # along the drawer axis
    u = np.linspace(0.0, 1.0, CFG.keyframes)
    np.testing.assert_allclose(flow, u[None, :, None] * end[:, None], atol=1e-5)  # a straight line, uniform
    near = np.argmin(np.linalg.norm(s["points"] - gt.contact[0], axis=-1) + 1e3 * ~moving)  # the handle
    np.testing.assert_allclose(s["flow"][near, -1], gt.trajectory[0, -1] - gt.trajectory[0, 0], atol=1e-4)
    assert np.all(s["flow"][static] == 0.0)


def test_hinge_flow_is_an_arc_about_the_axis_of_the_travel_angle(scenes):
    from envs.part_labels import part_label

    inst, s, _ = scenes["T04"]
    moving, static = _split(s)
    lab = part_label(inst, s["observation"].cam_from_world)
    traj = s["points"][moving][:, None] + s["flow"][moving]  # (M, T, 3)
    r = traj - lab.pivot
    radial = r - (r @ lab.axis)[..., None] * lab.axis
    dist = np.linalg.norm(radial, axis=-1)
    assert np.max(dist.max(1) - dist.min(1)) < 1e-4  # constant distance from the axis
    assert np.max(np.abs(np.diff(r @ lab.axis, axis=1))) < 1e-4  # no motion along the axis
    far = dist[:, 0] > 0.05
    cos = np.sum(radial[far, 0] * radial[far, -1], -1) / (dist[far, 0] * dist[far, -1])
    np.testing.assert_allclose(np.arccos(np.clip(cos, -1, 1)), lab.travel, atol=1e-3)  # the 1.35 rad opening
    assert np.all(s["flow"][static] == 0.0)
    # a pick: the object rises by the goal height along the world's up axis
    inst, s, _ = scenes["T11"]
    moving, static = _split(s)
    up = s["observation"].cam_from_world[:3, :3] @ np.array([0.0, 0.0, inst.spec.goal])
    np.testing.assert_allclose(s["flow"][moving, -1], np.broadcast_to(up, (moving.sum(), 3)), atol=1e-5)
    assert np.all(s["flow"][static] == 0.0)


def _follow(inst, s, gt, scale=1.0, rigid=True):
    from envs.executor import Affordance, execute_cpu

    traj = gflow.flow_trajectory(jnp.asarray(s["points"]), jnp.asarray(s["flow"]) * scale,
                                 jnp.asarray(s["on_object"]), jnp.asarray(gt.contact[0]),
                                 gflow.GFlowConfig(rigid_interp=rigid))
    traj = np.asarray(traj)
    res = execute_cpu(inst, Affordance(gt.contact, gt.approach, traj[None]), s["observation"].cam_from_world)
    return traj, res


def test_following_the_true_flow_of_the_contact_solves_curves_lines_and_picks_and_a_scale_error_fails(scenes):
    for tid in ("T04", "T06", "T11"):
        inst, s, gt = scenes[tid]
        traj, res = _follow(inst, s, gt)
        assert traj.shape == (80, 3)
        np.testing.assert_allclose(traj[0], gt.contact[0], atol=1e-6)
        assert np.max(np.abs(traj - gt.trajectory[0])) < 0.01, tid  # the oracle's path (the hinge's arc too)
        assert bool(res.success[0]) and not bool(res.slip[0]), tid
    inst, s, gt = scenes["T04"]  # the first-order (rigid) interpolation matters on a hinge: handle vs door
    mean_traj, _ = _follow(inst, s, gt, rigid=False)
    rigid_traj, _ = _follow(inst, s, gt)
    assert np.max(np.abs(rigid_traj - gt.trajectory[0])) < np.max(np.abs(mean_traj - gt.trajectory[0]))
    inst, s, gt = scenes["T06"]  # GFlow's weak spot: the trajectory's scale
    _, res = _follow(inst, s, gt, scale=0.3)
    assert not bool(res.success[0]) and float(res.dof_final[0]) < inst.spec.success_lo


def test_gflow_trains_on_simulated_flow_and_round_trips(tmp_path):
    out = gflow_train.train_gflow_main(out_dir=tmp_path / "run", steps=4, batch_size=2, warmup_steps=1,
                                       log_every=2, small=True, num_scenes=1, views_per_scene=1,
                                       tasks=("T04", "T11"), progress=False)
    assert np.isfinite(out["final"]["loss"]) and out["steps_done"] == 4
    assert out["data"]["num_samples"] == 2 and out["data"]["median_end_flow_m"]["T11"] == pytest.approx(0.2, 1e-4)
    cfg, params = gflow_train.load_release(tmp_path / "run" / "release")
    assert cfg == gflow_train.small_config()
    want = jax.tree.map(jnp.shape, gflow.init_params(cfg, jax.random.key(0)))
    assert jax.tree.map(jnp.shape, params) == want
    (tmp_path / "run" / "release" / "gflow.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="gflow.safetensors is missing.*vidbot train gflow"):
        gflow_train.load_release(tmp_path / "run" / "release")


@pytest.fixture(scope="module")
def batch(scenes):
    from envs.learned import model_observation
    from vidbot_jax import coarse

    _, s, gt = scenes["T06"]
    obs = model_observation(s["observation"], coarse.GoalConfig())  # the evaluation's input (instruction embedded)
    obs = jax.tree.map(lambda a: np.repeat(np.asarray(a), 2, axis=0), obs)
    return obs, np.repeat(gt.contact, 2, axis=0)


def test_plan_starts_at_the_contact_and_rejects_bad_inputs(batch):
    cfg = gflow_train.small_config()
    params = gflow.init_params(cfg, jax.random.key(1))
    obs, contact = batch
    out = gflow.plan(params, obs, contact, jax.random.key(2), cfg)
    assert out["trajectory"].shape == (2, cfg.horizon, 3) and out["flow"].shape == (2, cfg.num_points,
                                                                                   cfg.keyframes, 3)
    np.testing.assert_allclose(np.asarray(out["trajectory"][:, 0]), contact, atol=1e-6)
    assert np.all(np.isfinite(np.asarray(out["trajectory"])))
    np.testing.assert_allclose(np.linalg.norm(np.asarray(out["normal"]), axis=-1), 1.0, atol=1e-4)
    own = gflow.plan(params, obs, None, jax.random.key(2), cfg, use_own_contact=True)  # no standardisation
    np.testing.assert_allclose(np.asarray(own["trajectory"][:, 0]), np.asarray(own["contact"]), atol=1e-6)
    on = np.asarray(own["on_object"])
    d = np.linalg.norm(np.asarray(own["points"]) - np.asarray(own["contact"])[:, None], axis=-1)
    assert np.all(np.min(np.where(on, d, np.inf), axis=1) < 1e-6)  # its contact is one of the object points

    bad = obs.replace(depth=np.where(np.arange(obs.depth.shape[-1]) == 5, np.nan, obs.depth))
    with pytest.raises(ValueError, match="depth contains NaN"):
        gflow.plan(params, bad, contact, jax.random.key(2), cfg)
    with pytest.raises(ValueError, match="no object points: rows \\[1\\]"):
        gflow.plan(params, obs.replace(mask=np.asarray(obs.mask) & (np.arange(2) == 0)[:, None, None]), contact,
                   jax.random.key(2), cfg)
    with pytest.raises(ValueError, match="contact must have shape"):
        gflow.plan(params, obs, contact[:1], jax.random.key(2), cfg)
    with pytest.raises(ValueError, match="contact contains NaN"):
        gflow.plan(params, obs, contact * np.nan, jax.random.key(2), cfg)
