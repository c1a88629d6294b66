"""GAPartNet baseline: simulator part labels, the heuristic motions along the estimated axis, training, release."""

import jax.numpy as jnp
import numpy as np
import pytest

from vidbot_jax.baselines import gapartnet


@pytest.fixture(scope="module")
def scenes():
    from envs.cameras import observe
    from envs.instance import build_task
    from envs.part_labels import part_label
    from envs.policies import oracle_affordance

    out = {}
    for tid in ("T06", "T04", "T01"):
        inst = build_task(tid, 0, "franka")
        obs = observe(inst, 0)
        out[tid] = (inst, obs, oracle_affordance(inst, obs.cam_from_world), part_label(inst, obs.cam_from_world))
    return out


def test_part_labels_match_the_simulated_motion(scenes):
    inst, obs, gt, lab = scenes["T04"]
    assert lab.joint_type == 0  # hinge
    tau = gt.trajectory[0]  # the true arc of the handle: constant distance to the axis line
    r = tau - lab.pivot
    radial = r - np.outer(r @ lab.axis, lab.axis)
    d = np.linalg.norm(radial, axis=-1)
    assert d.std() < 1e-3 and abs(float(np.linalg.norm(tau[-1] - tau[0]))) > 0.1
    _, _, gt6, lab6 = scenes["T06"]
    assert lab6.joint_type == 1
    motion = gt6.trajectory[0, -1] - gt6.trajectory[0, 0]
    assert abs(float(motion @ lab6.axis) / np.linalg.norm(motion)) > 0.999  # the drawer moves along its axis
    from envs.instance import build_task
    from envs.part_labels import joint_world

    with pytest.raises(ValueError, match="not an articulated task"):
        joint_world(build_task("T11", 0))


def _execute(inst, obs, gt, lab, joint_type, opening):
    from envs.executor import Affordance, execute_cpu

    c = jnp.asarray(gt.contact[0])
    tau = gapartnet.heuristic_trajectory(c, -jnp.asarray(gt.approach[0]), jnp.int32(joint_type),
                                         jnp.asarray(lab.axis), jnp.asarray(lab.pivot), jnp.bool_(opening),
                                         jnp.float32(lab.travel), jnp.float32(lab.travel), 80)
    aff = Affordance(gt.contact, gt.approach, np.asarray(tau)[None].astype(np.float32))
    return execute_cpu(inst, aff, obs.cam_from_world)


def test_heuristics_with_a_correct_estimate_solve_slides_and_hinges_and_fail_with_a_wrong_joint_type(scenes):
    inst, obs, gt, lab = scenes["T06"]  # pull the drawer
    assert bool(_execute(inst, obs, gt, lab, 1, True).success[0])
    inst, obs, gt, lab = scenes["T04"]  # open the cabinet: an arc about the estimated hinge
    assert bool(_execute(inst, obs, gt, lab, 0, True).success[0])
    r = _execute(inst, obs, gt, lab, 1, True)  # the hinge mistaken for a slide: a straight pull fails
    assert not bool(r.success[0])
    inst, obs, gt, lab = scenes["T01"]  # close the cabinet: the verb flips the rotation
    assert bool(_execute(inst, obs, gt, lab, 0, False).success[0])


def test_verbs_and_unsupported_instructions():
    assert gapartnet.is_opening("pull the drawer") and not gapartnet.is_opening("close the microwave")
    with pytest.raises(ValueError, match="articulated"):
        gapartnet.is_opening("pick up the kettle")


def test_gapartnet_trains_on_simulated_labels_and_round_trips(tmp_path):
    from vidbot_jax.baselines import gapartnet_train

    out = gapartnet_train.train_gapartnet_main(out_dir=tmp_path / "run", steps=4, batch_size=2, warmup_steps=1,
                                               log_every=2, small=True, num_scenes=1, views_per_scene=1,
                                               tasks=("T04", "T06"), progress=False)
    assert np.isfinite(out["final"]["loss"]) and out["steps_done"] == 4
    assert out["travel"]["hinge"] > 0.5 and 0.1 < out["travel"]["slide"] < 1.0
    cfg, _, travel = gapartnet_train.load_release(tmp_path / "run" / "release")
    assert cfg == gapartnet_train.small_config() and travel == out["travel"]
