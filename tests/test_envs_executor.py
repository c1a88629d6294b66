"""envs.executor: grasp/attach, slip, collision, validation; MJX vs plain MuJoCo parity.

CPU notes: one template compiles in ~60 s on a 2-core CPU, so the MJX rollouts of a module share one batch
(module-scoped fixture) and stay at batch <= 32 (``jit(vmap(scan(mjx.step)))`` hung at >= 256 on such CPUs).
"""

import numpy as np
import pytest

from envs.executor import (
    Affordance,
    ExecConfig,
    execute_cpu,
    execute_mjx,
    make_template_batch,
    plan_targets,
    validate_affordance,
)
from envs.instance import build_task
from envs.policies import oracle_affordance, oracle_world, world_to_camera
from envs.tasks import HINGE_TASKS, TASK_IDS, TASKS


def _cat(affs):
    return Affordance(*[np.concatenate([getattr(a, f) for a in affs]) for f in ("contact", "approach", "trajectory")])


def _oracle_batch(tids, seed=0, kind="arc"):
    insts = [build_task(t, seed) for t in tids]
    idx, affs, cams = [], [], []
    for i, inst in enumerate(insts):
        for v in inst.views:
            affs.append(oracle_affordance(inst, v.cam_from_world, kind=kind))
            cams.append(v.cam_from_world)
            idx.append(i)
    return insts, np.asarray(idx), _cat(affs), np.stack(cams)


def _cpu(insts, idx, aff, cams):
    out = [execute_cpu(insts[i], aff[j:j + 1], cams[j]) for j, i in enumerate(idx)]
    return {k: np.concatenate([getattr(o, k) for o in out]) for k in ("success", "collision", "slip", "attached",
                                                                       "dof_final", "max_force")}


@pytest.fixture(scope="module")
def articulated_mjx():
    tids = [t for t, s in TASKS.items() if s.template == "articulated"]
    insts, idx, aff, cams = _oracle_batch(tids, seed=0)
    batch = make_template_batch(insts)
    r = execute_mjx(batch, idx, aff, cams).to_numpy()
    return tids, insts, idx, aff, cams, r


def test_mjx_matches_cpu_articulated(articulated_mjx):
    """MJX and C MuJoCo agree on the oracle rollouts of T01-T09 (3 views each) and both succeed."""
    tids, insts, idx, aff, cams, r = articulated_mjx
    c = _cpu(insts, idx, aff, cams)
    assert r.success.all() and c["success"].all()
    np.testing.assert_array_equal(r.success, c["success"])
    np.testing.assert_array_equal(r.collision, c["collision"])
    np.testing.assert_array_equal(r.slip, c["slip"])
    np.testing.assert_allclose(r.dof_final, c["dof_final"], atol=0.02)
    assert r.attached.all() and (np.abs(r.attach_sdf) < 0.006).all()


@pytest.mark.slow
def test_mjx_matches_cpu_free():
    tids = [t for t, s in TASKS.items() if s.template == "free"]
    insts, idx, aff, cams = _oracle_batch(tids, seed=0)
    r = execute_mjx(make_template_batch(insts), idx, aff, cams).to_numpy()
    c = _cpu(insts, idx, aff, cams)
    assert r.success.all() and c["success"].all()
    np.testing.assert_allclose(r.dof_final, c["dof_final"], atol=0.02)


@pytest.mark.parametrize("seed", [1])
def test_oracle_still_line_cpu(seed):
    """Oracle >= 95% on every task, staying still 0%, straight lines on hinge tasks slip and fail."""
    for tid in TASK_IDS:
        insts, idx, aff, cams = _oracle_batch([tid], seed)
        assert _cpu(insts, idx, aff, cams)["success"].mean() >= 0.95, tid
        _, _, aff_s, _ = _oracle_batch([tid], seed, kind="still")
        assert _cpu(insts, idx, aff_s, cams)["success"].mean() == 0.0, tid
        if tid in HINGE_TASKS:
            _, _, aff_l, _ = _oracle_batch([tid], seed, kind="line")
            line = _cpu(insts, idx, aff_l, cams)
            assert line["success"].mean() <= 0.5, tid
            assert line["slip"].mean() >= 0.5, tid


def test_collision_through_neighbour_is_not_success():
    """Pull the drawer open (the DoF passes), then drive the gripper into the neighbouring cabinet."""
    for seed in (0, 1):
        inst = build_task("T06", seed)
        cam = inst.views[0]
        c, a, tau = oracle_world(inst)
        pull = tau[np.linspace(0, len(tau) - 1, 32).astype(int)]
        side = pull[-1] + np.outer(np.linspace(0, 1, 25)[1:], [-0.6, 0.0, 0.0])
        into = side[-1] + np.outer(np.linspace(0, 1, 25)[1:], [0.0, 0.6, 0.0])
        r = execute_cpu(inst, world_to_camera(c, a, np.concatenate([pull, side, into]), cam.cam_from_world),
                        cam.cam_from_world)
        assert r.dof_final[0] >= 0.35  # the predicate alone would pass
        assert r.collision[0] and not r.success[0]


def test_mjx_reports_collision(articulated_mjx):
    """The same detour under MJX (reusing the compiled articulated program)."""
    tids, insts, *_ = articulated_mjx
    inst = insts[tids.index("T06")]
    cam = inst.views[0]
    c, a, tau = oracle_world(inst)
    pull = tau[np.linspace(0, len(tau) - 1, 32).astype(int)]
    side = pull[-1] + np.outer(np.linspace(0, 1, 25)[1:], [-0.6, 0.0, 0.0])
    into = side[-1] + np.outer(np.linspace(0, 1, 25)[1:], [0.0, 0.6, 0.0])
    bad = world_to_camera(c, a, np.concatenate([pull, side, into]), cam.cam_from_world)
    good = world_to_camera(c, a, tau, cam.cam_from_world)
    batch = make_template_batch(insts)
    i = tids.index("T06")
    aff = _cat([bad, good] + [good] * 25)  # the fixture's batch size (27): no recompilation
    r = execute_mjx(batch, np.full(27, i), aff, np.repeat(cam.cam_from_world[None], 27, 0)).to_numpy()
    assert r.collision[0] and not r.success[0] and r.dof_final[0] >= 0.35
    assert r.success[1] and not r.collision[1]


def test_grasp_fails_away_from_the_surface():
    inst = build_task("T04", 0)
    cam = inst.views[0]
    c, a, tau = oracle_world(inst)
    off = 0.03 * -a  # 3 cm in front of the handle
    r = execute_cpu(inst, world_to_camera(c + off, a, tau + off, cam.cam_from_world), cam.cam_from_world)
    assert not r.attached[0] and not r.success[0] and r.attach_sdf[0] > 0.02


def _panel_contact(task="T05", along=0.15, depth=0.03):
    """The true affordance of ``task`` (seed 0, view 0) moved ``along`` m beside the handle along the door and
    ``depth`` m deeper along the approach: a contact on the flat panel behind the handle's standoff."""
    inst = build_task(task, 0)
    cam = inst.views[0].cam_from_world
    g = oracle_affordance(inst, cam)
    c, a, t = (np.asarray(x, np.float32) for x in (g.contact, g.approach, g.trajectory))
    n = a[0] / np.linalg.norm(a[0])
    u = np.cross(n, [0.0, 1.0, 0.0])
    w = np.cross(n, u / np.linalg.norm(u))
    cc = c + (along * w + depth * n)[None]
    return inst, cam, Affordance(cc, a, t - t[:, :1] + cc[:, None])


def test_jaw_tips_attach_a_contact_on_a_flat_panel_that_the_grasp_point_cannot_reach():
    """The Franka jaws' tips reach 9 mm beyond the grasp point, so on a flat panel the grasp point stops 6-15 mm
    short: outside attach_tol from the grasp point, inside it from the tips (the default)."""
    inst, cam, aff = _panel_contact()
    r = execute_cpu(inst, aff, cam, ExecConfig(attach_from="grasp_point"))
    assert not r.attached[0] and 0.006 < r.attach_sdf[0] < 0.006 + inst.gripper.jaw_reach
    r = execute_cpu(inst, aff, cam)
    assert r.attached[0] and r.success[0]
    with pytest.raises(ValueError, match="attach_from must be one of"):
        ExecConfig(attach_from="palm")


def test_without_break_away_a_chord_drags_the_door_open():
    """A straight line to the handle's end point (the chord of its arc) on T04: with the break-away (the default)
    the grasp slips at the gripper's 70 N and the door stays short; without it (the paper's environments' attach)
    nothing slips and the door is dragged past the threshold, at about twice that force."""
    insts, idx, aff, cams = _oracle_batch(["T04"], 1, kind="line")
    on = execute_cpu(insts[0], aff[:1], cams[0])
    off = execute_cpu(insts[0], aff[:1], cams[0], ExecConfig(break_away=False))
    assert on.slip[0] and not on.success[0] and abs(on.dof_final[0]) < 1.0
    assert not off.slip[0] and off.success[0] and abs(off.dof_final[0]) >= 1.0
    assert off.max_force[0] > 100.0 > 70.0 >= on.max_force[0] - 5.0


@pytest.mark.slow
def test_mjx_without_break_away_like_cpu():
    """The chord of T04 under MJX with and without the break-away: the same outcomes as plain MuJoCo."""
    insts, idx, aff, cams = _oracle_batch(["T04"], 1, kind="line")
    batch = make_template_batch(insts)
    for on in (True, False):
        cfg = ExecConfig(break_away=on)
        r = execute_mjx(batch, idx, aff, cams, cfg).to_numpy()
        c = [execute_cpu(insts[0], aff[j:j + 1], cams[j], cfg) for j in range(len(idx))]
        np.testing.assert_array_equal(r.slip, [x.slip[0] for x in c])
        np.testing.assert_array_equal(r.success, [x.success[0] for x in c])
        assert r.slip.all() == on and r.success.all() != on


@pytest.mark.slow
def test_mjx_attaches_from_the_jaw_tips_like_cpu():
    inst, cam, aff = _panel_contact()
    batch = make_template_batch([inst])
    for mode in ("grasp_point", "jaw_tips"):
        cfg = ExecConfig(attach_from=mode)
        r = execute_mjx(batch, np.zeros(1, int), aff, cam[None], cfg).to_numpy()
        c = execute_cpu(inst, aff, cam, cfg)
        assert bool(r.attached[0]) == bool(c.attached[0]) == (mode == "jaw_tips")
        assert bool(r.success[0]) == bool(c.success[0])


def test_plan_targets_schedule():
    cfg = ExecConfig()
    c = np.array([0.0, 0.0, 1.0])
    a = np.array([0.0, 1.0, 0.0])
    tau = c + np.outer(np.linspace(0, 1, 80), [0, -0.4, 0])
    tg, p0 = plan_targets(c, a, tau, cfg, xp=np)
    assert tg.shape == (cfg.n_steps(80), 3)
    np.testing.assert_allclose(p0, c - 0.2 * a)
    np.testing.assert_allclose(tg[cfg.attach_step - 1], c)
    np.testing.assert_allclose(tg[-1], tau[-1])


def test_validation_errors():
    inst = build_task("T05", 0)
    v = inst.views[0]
    good = oracle_affordance(inst, v.cam_from_world)
    size = (v.height, v.width)
    validate_affordance(good, v.K, size)
    tau = np.array(good.trajectory)
    tau[0, 10, 1] = np.nan
    with pytest.raises(ValueError, match="trajectory.*NaN"):
        validate_affordance(Affordance(good.contact, good.approach, tau), v.K, size)
    with pytest.raises(ValueError, match="trajectory must have shape"):
        validate_affordance(Affordance(good.contact, good.approach, good.trajectory[..., :2]), v.K, size)
    with pytest.raises(ValueError, match="trajectory must have shape"):
        validate_affordance(Affordance(good.contact, good.approach, good.trajectory[:, :1]), v.K, size)
    with pytest.raises(ValueError, match="approach"):
        validate_affordance(Affordance(good.contact, 0 * good.approach, good.trajectory), v.K, size)
    with pytest.raises(ValueError, match="contact"):
        validate_affordance(Affordance(good.contact[:, :2], good.approach, good.trajectory), v.K, size)
    far = np.array(good.contact)
    far[0, 0] += 5.0  # far right of the image
    with pytest.raises(ValueError, match="contact point .* outside the image frustum"):
        validate_affordance(Affordance(far, good.approach, good.trajectory), v.K, size)
    behind = np.array(good.contact)
    behind[0, 2] = -0.5
    with pytest.raises(ValueError, match="frustum"):
        validate_affordance(Affordance(behind, good.approach, good.trajectory), v.K, size)
    with pytest.raises(ValueError, match="unknown task"):
        build_task("T42", 0)


def test_domain_randomisation_reuses_program(articulated_mjx):
    """Per-task model fields can be randomised; a stiff drawer (huge damping) makes the oracle fail."""
    tids, insts, idx, aff, cams, r = articulated_mjx
    batch = make_template_batch(insts)
    i = tids.index("T06")
    damp = np.asarray(batch.model.dof_damping).copy()
    assert damp.ndim == 2  # already batched across tasks: no new compilation
    m = insts[i].mj_model
    dof = int(m.jnt_dofadr[list(m.jnt_qposadr).index(insts[i].part_qadr)])
    damp[i, dof] = 1e5
    stiff = batch.randomize(dof_damping=damp)
    r2 = execute_mjx(stiff, idx, aff, cams).to_numpy()
    rows = idx == i
    assert not r2.success[rows].any() and r2.slip[rows].all()
    np.testing.assert_array_equal(r2.success[~rows], r.success[~rows])
    with pytest.raises(ValueError, match="leading axis"):
        batch.randomize(dof_damping=damp[:2])


@pytest.mark.slow
def test_exported_warm_start(tmp_path):
    """With a persistent cache the executor is exported once and re-used by a fresh process (same results)."""
    import subprocess
    import sys

    pytest.importorskip("flatbuffers")
    script = (
        "import sys, json, time, jax\n"
        "jax.config.update('jax_compilation_cache_dir', sys.argv[1])\n"
        "jax.config.update('jax_persistent_cache_min_compile_time_secs', 0.0)\n"
        "from envs.evaluate import evaluate\n"
        "t = time.time()\n"
        "m = evaluate('oracle', tasks='T04,T06', trials=1, backend='mjx', out_dir=None, video=False, render=False)\n"
        "print(json.dumps({'wall': time.time() - t, 'dof': [r['dof_final'] for r in m['trials']]}))\n"
    )
    runs = []
    for _ in range(2):
        p = subprocess.run([sys.executable, "-c", script, str(tmp_path)], capture_output=True, text=True,
                           timeout=900, cwd=str(tmp_path.parent), env={**__import__("os").environ,
                                                                     "PYTHONPATH": __import__("os").getcwd()})
        assert p.returncode == 0, p.stderr[-2000:]
        import json

        runs.append(json.loads(p.stdout.strip().splitlines()[-1]))
    assert list((tmp_path / "vidbot_exec").glob("*.jaxexport")), "exported program written"
    np.testing.assert_allclose(runs[0]["dof"], runs[1]["dof"], atol=1e-6)
    assert runs[1]["wall"] < 0.5 * runs[0]["wall"]


def test_execute_convenience_cpu():
    from envs.executor import execute

    inst = build_task("T03", 0)
    v = inst.views[2]
    aff = oracle_affordance(inst, v.cam_from_world)
    r = execute("T03", aff, v.cam_from_world, backend="cpu", K=v.K, image_size=(v.height, v.width))
    assert r.success.shape == (1,) and r.success[0]
    with pytest.raises(ValueError, match="backend"):
        execute(inst, aff, v.cam_from_world, backend="physx")
    with pytest.raises(ValueError, match="unknown gripper"):
        execute("T03", aff, v.cam_from_world, gripper="claw", backend="cpu")
