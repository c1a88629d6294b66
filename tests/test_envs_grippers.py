"""envs.grippers: three embodiments, grasp frame, surface points."""

import jax.numpy as jnp
import numpy as np
import pytest

from envs.grippers import GRIPPERS, get_gripper, grasp_rotation, gripper_points


def test_three_grippers_same_collision_structure():
    assert set(GRIPPERS) == {"franka", "stretch", "spot"}
    for g in GRIPPERS.values():
        assert [c.type for c in g.collision] == ["capsule"] * 3
        assert g.break_force > 0 and g.mass > 0
        # the jaws surround the grasp point (x = +-) and the palm is behind it (z < 0)
        xa, xb = g.collision[1].pos[0], g.collision[2].pos[0]
        assert xa < 0 < xb
        assert g.collision[0].pos[2] < -0.05
    with pytest.raises(ValueError, match="franka"):
        get_gripper("ur5")


def test_franka_dimensions():
    g = get_gripper("franka")
    palm = g.collision[0]
    assert palm.size == pytest.approx((0.04, 0.06))  # Menagerie mjx_hand capsule
    assert palm.pos[2] == pytest.approx(0.03 - 0.1034)
    assert g.break_force == 70.0 and g.mass == pytest.approx(0.73)
    assert g.jaw_reach == pytest.approx(0.009)  # the jaw capsules (r 9 mm) end at the grasp point's depth


def test_jaw_reach_of_every_gripper_is_its_jaw_tip_beyond_the_grasp_point():
    for g in GRIPPERS.values():
        tips = [np.asarray(c.pos)[2] + c.size[1] + c.size[0] for c in g.collision[1:]]  # jaws lie along z
        assert g.jaw_reach == pytest.approx(max(tips)) and 0.005 < g.jaw_reach < 0.02


@pytest.mark.parametrize("name", sorted(GRIPPERS))
def test_gripper_points(name):
    p = gripper_points(name, 2048, seed=0)
    assert p.shape == (2048, 3) and p.dtype == np.float32
    np.testing.assert_array_equal(p, gripper_points(name, 2048, seed=0))
    assert not np.array_equal(p, gripper_points(name, 2048, seed=1))
    # points lie behind / around the grasp point, within the gripper's extent
    assert p[:, 2].max() < 0.03 and p[:, 2].min() > -0.35
    assert np.abs(p[:, :2]).max() < 0.15
    with pytest.raises(ValueError):
        gripper_points(name, 0)


def test_grasp_rotation_frames():
    for a in ([0, 1, 0], [0.3, 0.9, -0.2], [0, 0, -1], [0.01, 0, -1]):
        for xp in (np, jnp):
            R = np.asarray(grasp_rotation(xp.asarray(a, dtype=xp.float32), xp=xp), np.float64)
            np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-5)
            assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-5)
            np.testing.assert_allclose(R[:, 2], np.asarray(a) / np.linalg.norm(a), atol=1e-5)
    # horizontal approach: the closing axis is horizontal
    R = grasp_rotation(np.array([0.0, 1.0, 0.0]))
    assert abs(R[2, 0]) < 1e-9
