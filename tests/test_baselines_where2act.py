"""Where2Act baseline: interaction labels from simulated pokes, the straight-line execution (drawer yes, hinged door
no), training on a tiny simulated set and its release, the batched plan and its errors."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax import coarse
from vidbot_jax.baselines import where2act, where2act_train

SMALL = where2act_train.small_config()


@pytest.fixture(scope="module")
def scenes():
    """Rendered view 0 of a drawer (T06, pull), a hinged cabinet door (T04, open), a drawer to push (T07), with
    their oracle (ground truth) affordance."""
    from envs.cameras import observe
    from envs.instance import build_task
    from envs.policies import oracle_affordance

    out = {}
    for tid in ("T06", "T04", "T07"):
        inst = build_task(tid, 0, "franka")
        obs = observe(inst, 0)
        out[tid] = (inst, obs, oracle_affordance(inst, obs.cam_from_world))
    return out


def _pokes(inst, obs, gt, dirs, length):
    c, n = gt.contact[0], -gt.approach[0]
    k = len(dirs)
    aff = where2act_train.poke_affordance(np.repeat(c[None], k, 0), np.repeat(n[None], k, 0),
                                          np.asarray(dirs, np.float32), np.full(k, length, np.float32))
    res = where2act_train.run_pokes(inst, aff, obs.cam_from_world, backend="cpu")
    return aff, res, where2act_train.label_pokes(res, inst)


def _true_motion(gt):
    d = gt.trajectory[0, -1] - gt.trajectory[0, 0]
    return d / np.linalg.norm(d), float(np.linalg.norm(d))


def test_pokes_are_labelled_by_the_dof_change(scenes):
    inst, obs, gt = scenes["T06"]  # pull the drawer: along its axis opens it, sideways or into it does not
    axis, length = _true_motion(gt)
    n = -gt.approach[0]
    side = np.cross(axis, n)
    side /= np.linalg.norm(side)
    _, res, (success, progress) = _pokes(inst, obs, gt, [axis, side, -axis], length)
    assert success[:, 0].tolist() == [True, False, False]  # opening primitive
    assert not success[:, 1].any()  # a closed drawer cannot close further
    assert progress[0] > 0.35 and abs(progress[1]) < 0.05 and res.attached.all()
    assert res.slip[1]  # the sideways pull drags the grasp off the line
    inst, obs, gt = scenes["T07"]  # push the drawer: the closing primitive, pushing into the front
    _, _, (success, _) = _pokes(inst, obs, gt, [-n, n], 0.4)
    assert success[0].tolist() == [False, True]  # pushing closes it
    assert not success[1].any()  # pulling an almost fully open drawer cannot open it by half the travel
    assert where2act_train.opening_sign(inst) == 1.0 and where2act_train.opening_sign(scenes["T06"][0]) == 1.0


def test_direction_mixture_is_unit_and_covers_pulls_pushes_and_slides():
    rng = np.random.default_rng(0)
    n = np.tile(np.array([[0.0, 0.0, -1.0]], np.float32), (64, 1))
    d = where2act_train.sample_directions(rng, n, 8, where2act_train.ExploreConfig())
    assert d.shape == (64, 8, 3)
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1.0, atol=1e-5)
    cos = (d @ n[0]).ravel()
    assert (cos > 0.9).mean() > 0.1 and (cos < -0.9).mean() > 0.1 and (np.abs(cos) < 0.35).mean() > 0.25


def test_the_straight_line_solves_the_drawer_and_fails_the_hinged_door(scenes):
    """The paper's discussion: a direction-vector policy opens a straight drawer, not a hinged door (slip)."""
    from envs.executor import Affordance, execute_cpu

    for tid, solved in (("T06", True), ("T04", False)):
        inst, obs, gt = scenes[tid]
        d, length = _true_motion(gt)  # the best straight line: towards the true end point
        tau = where2act.straight_line(jnp.asarray(gt.contact[0]), jnp.asarray(d), jnp.float32(length), 80)
        r = execute_cpu(inst, Affordance(gt.contact, gt.approach, np.asarray(tau)[None]), obs.cam_from_world)
        assert bool(r.success[0]) == solved, tid
        if not solved:
            assert bool(r.slip[0])


def _synthetic_obs(b=2, h=24, w=40):
    K = jnp.array([[40.0, 0.0, 19.5], [0.0, 40.0, 11.5], [0.0, 0.0, 1.0]])
    mask = jnp.zeros((b, h, w), bool).at[:, 6:18, 10:30].set(True)
    return coarse.Observation(rgb=jnp.full((b, h, w, 3), 128, jnp.uint8), depth=jnp.ones((b, h, w)),
                              K=jnp.broadcast_to(K, (b, 3, 3)), mask=mask,
                              bbox=jnp.broadcast_to(jnp.array([9.5, 5.5, 29.5, 17.5]), (b, 4)),
                              text=jnp.zeros((b, 1)))


def test_plan_shapes_contacts_and_errors():
    params = where2act.init_params(SMALL, jax.random.key(0))
    obs = _synthetic_obs()
    opening = jnp.array([True, False])
    own = where2act.propose_contact(params, obs, opening, jax.random.key(1), SMALL)
    uv = np.asarray(own["uv"]).astype(int)
    assert np.asarray(obs.mask)[0, uv[0, 1], uv[0, 0]] and np.asarray(obs.mask)[1, uv[1, 1], uv[1, 0]]
    np.testing.assert_allclose(np.asarray(own["contact"])[:, 2], 1.0, atol=1e-6)  # on the plane z = 1
    np.testing.assert_allclose(np.asarray(own["normal"]), [[0, 0, -1]] * 2, atol=1e-4)  # facing the camera
    contact = jnp.array([[0.0, 0.0, 1.0], [0.05, 0.02, 1.0]])
    out = where2act.plan(params, obs, contact, opening, jnp.array([0.3, 0.2]), jax.random.key(2), SMALL)
    assert out["trajectory"].shape == (2, SMALL.horizon, 3) and out["direction"].shape == (2, 3)
    tau = np.asarray(out["trajectory"])
    np.testing.assert_allclose(tau[:, 0], np.asarray(contact), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(out["direction"]), axis=-1), 1.0, atol=1e-4)
    np.testing.assert_allclose(np.linalg.norm(tau[:, -1] - tau[:, 0], axis=-1), [0.3, 0.2], atol=1e-5)
    assert np.all((np.asarray(out["score"]) > 0) & (np.asarray(out["score"]) < 1))
    again = where2act.plan(params, obs, contact, opening, jnp.array([0.3, 0.2]), jax.random.key(2), SMALL)
    np.testing.assert_allclose(np.asarray(again["direction"]), np.asarray(out["direction"]))  # keyed, repeatable
    assert where2act.primitive_index("pull the drawer") == 0 and not where2act.is_opening("close the microwave")
    with pytest.raises(ValueError, match="pick up the kettle"):
        where2act.primitive_index("pick up the kettle")
    with pytest.raises(ValueError, match="32x32"):
        where2act.Where2ActNet(SMALL).apply(params, jnp.zeros((1, 16, 16, 6)))
    with pytest.raises(ValueError, match="articulated"):
        where2act_train.simulate_samples(1, SMALL, tasks=("T11",), progress=False)


def test_loss_learns_a_labelled_direction():
    """A few steps of plain gradient descent on one fixed batch lower the loss (the heads are trainable)."""
    rng = np.random.default_rng(0)
    b, m, d, s = 2, 4, 4, SMALL.crop_size
    dirs = rng.normal(size=(b, m, d, 3))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    batch = {"x": jnp.asarray(rng.normal(size=(b, s, s, 6)), jnp.float32),
             "uv": jnp.asarray(rng.uniform(0, s - 1, (b, m, 2)), jnp.float32),
             "direction": jnp.asarray(dirs, jnp.float32), "success": jnp.asarray(rng.random((b, m, d, 2)) < 0.3),
             "valid": jnp.ones((b, m, d), bool)}
    params = where2act.init_params(SMALL, jax.random.key(0))
    grad = jax.jit(jax.value_and_grad(lambda p: where2act.loss_fn(p, batch, SMALL)[0]))
    first, _ = grad(params)
    for _ in range(20):
        loss, g = grad(params)
        params = jax.tree.map(lambda p, gi: p - 0.05 * gi, params, g)
    assert np.isfinite(float(first)) and float(loss) < float(first)


def test_simulated_views_hold_pokes_on_the_part():
    """The generator's rows (plain MuJoCo backend: no MJX compile): shapes, poked crop pixels on the part."""
    ex = where2act_train.small_explore()
    ds = where2act_train.simulate_samples(1, SMALL, ex, tasks=("T06", "T04"), progress=False, backend="cpu")
    m, d, s = ex.pixels_per_view, ex.directions_per_pixel, SMALL.crop_size
    a = ds.arrays
    assert len(ds) == 2 and a["x"].shape == (2, s, s, 6) and a["uv"].shape == (2, m, 2)
    assert a["direction"].shape == (2, m, d, 3) and a["success"].shape == (2, m, d, 2) and a["valid"].all()
    px = np.round(a["uv"]).astype(int)
    assert ((px >= 0) & (px < s)).all()
    on_part = np.abs(a["x"][np.arange(2)[:, None], px[..., 1], px[..., 0], 3:]).sum(-1) > 0
    assert on_part.mean() > 0.7  # the point-map channels are set on the part (bilinear edges may blur a few)
    assert ds.stats["pokes"] == 2 * m * d and set(ds.stats["per_task"]) == {"T06", "T04"}


def test_where2act_trains_on_simulated_pokes_and_round_trips(tmp_path):
    out = where2act_train.train_where2act_main(out_dir=tmp_path / "run", steps=4, batch_size=2, warmup_steps=1,
                                               log_every=2, small=True, num_scenes=1, tasks=("T06", "T04"),
                                               progress=False, backend="cpu")
    assert np.isfinite(out["final"]["loss"]) and out["steps_done"] == 4
    assert out["data"]["pokes"] == 32
    assert set(out["travel"]) == {"opening", "closing"} and all(0.0 < v < 2.0 for v in out["travel"].values())
    rel = tmp_path / "run" / "release"
    cfg, params, travel = where2act_train.load_release(rel)
    assert cfg == SMALL and travel == out["travel"]
    assert jax.tree.map(np.shape, params) == jax.tree.map(np.shape, where2act.init_params(SMALL, jax.random.key(0)))
    meta = json.loads((rel / "where2act.json").read_text())
    meta["config"]["feature_dim"] = 8  # the weights no longer fit the config
    (rel / "where2act.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="do not match"):
        where2act_train.load_release(rel)
    with pytest.raises(FileNotFoundError, match="where2act.json"):
        where2act_train.load_release(tmp_path)


@pytest.mark.slow  # compiles the MJX executor for 16 rollouts (~30-60 s on a 2-core CPU)
def test_mjx_pokes_match_plain_mujoco(scenes):
    """The generator's vmapped MJX batches label pokes as plain MuJoCo does (padding included)."""
    inst, obs, gt = scenes["T06"]
    axis, length = _true_motion(gt)
    n = -gt.approach[0]
    rng = np.random.default_rng(1)
    dirs = np.concatenate([[axis, -axis], where2act_train.sample_directions(rng, n[None], 8,
                                                                             where2act_train.ExploreConfig())[0]])
    k = len(dirs)
    aff = where2act_train.poke_affordance(np.repeat(gt.contact, k, 0), np.repeat(n[None], k, 0), dirs,
                                          np.full(k, length, np.float32))
    r_mjx = where2act_train.run_pokes(inst, aff, obs.cam_from_world, "mjx", chunk=16)
    r_cpu = where2act_train.run_pokes(inst, aff, obs.cam_from_world, "cpu")
    s_mjx, _ = where2act_train.label_pokes(r_mjx, inst)
    s_cpu, _ = where2act_train.label_pokes(r_cpu, inst)
    assert r_mjx.dof_final.shape == (k,) and s_mjx[0, 0]
    assert (s_mjx == s_cpu).mean() >= 0.9
    np.testing.assert_allclose(r_mjx.dof_final[:2], r_cpu.dof_final[:2], atol=0.02)
