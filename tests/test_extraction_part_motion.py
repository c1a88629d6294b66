"""The part's tracked rigid motion and the held point's path (vidbot_jax/extraction/part_motion.py), and the
``trajectory_source = "part"`` labels built on it (vidbot_jax/extraction/labels.py)."""

import numpy as np
import pytest

from vidbot_jax.extraction import labels, part_motion

T = 9
HINGE = np.array([-0.2, 0.0, 1.0])  # a vertical hinge axis (camera y) through this point, camera frame, metres


def _door_points(rng, n=1500):
    """A 40 x 60 x 3 cm door slab (front face at z = 0.97, facing the camera) as a point cloud with its front
    face and its two vertical sides, so the registration is not one of a plane only."""
    front = np.stack([rng.uniform(-0.2, 0.2, n), rng.uniform(-0.3, 0.3, n), np.full(n, 0.97)], -1)
    side = np.stack([np.where(rng.random(n // 3) < 0.5, -0.2, 0.2), rng.uniform(-0.3, 0.3, n // 3),
                     rng.uniform(0.97, 1.0, n // 3)], -1)
    return np.concatenate([front, side])


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _hinge_clip(max_deg=60.0, drift=0.03, seed=0):
    """Hinged door turning by up to ``max_deg``; the held point (0.15, 0, 0.97) on its front face; the hand centre
    4 cm out of the face plus a sideways drift growing to ``drift`` (a visible centroid moving over the hand).
    Identity camera poses. -> (HandObservations, true held-point path (T, 3))."""
    rng = np.random.default_rng(seed)
    door = _door_points(rng)
    held = np.array([0.15, 0.0, 0.97])
    angles = np.radians(np.linspace(0.0, max_deg, T))
    path, centres, part = [], [], []
    for i, a in enumerate(angles):
        R = _rot_y(a)
        move = lambda p, R=R: (p - HINGE) @ R.T + HINGE  # noqa: E731
        path.append(move(held))
        centres.append(move(held + np.array([0.0, 0.0, -0.04])) - np.array([drift * i / (T - 1), 0.0, 0.0]))
        seen = rng.random(len(door)) < 0.8  # each frame sees a different 80 % of the part
        part.append(move(door[seen]))
    centres = np.array(centres)
    goal = centres[-1] + rng.normal(0, 0.01, (100, 3))
    h = labels.HandObservations(centres=centres, valid=np.ones(T, bool), contact=centres[0] + np.zeros((100, 3)),
                                goal=goal, obs_frame=0, goal_frame=T - 1, part=part)
    return h, np.array(path)


def test_track_part_recovers_a_hinged_doors_motion_from_partial_views():
    h, _ = _hinge_clip()
    rs, ts, valid = part_motion.track_part(h.part)
    assert valid.all()
    for i, a in enumerate(np.linspace(0.0, 60.0, T)):
        assert part_motion.rotation_angle_deg(rs[i]) == pytest.approx(a, abs=1.0)
    # the hinge axis stays put: R h + t = h
    np.testing.assert_allclose(np.einsum("tij,j->ti", rs, HINGE) + ts, np.tile(HINGE, (T, 1)), atol=0.01)


def test_part_labels_follow_the_held_point_where_the_hand_centre_drifts():
    h, path = _hinge_clip(drift=0.03)
    cam = np.tile(np.eye(4), (T, 1, 1))
    hand = labels.labels_from_hands(h, cam)
    part = labels.labels_from_hands(h, cam, cfg=labels.LabelConfig(trajectory_source="part"))
    assert hand.source == "hand" and part.source == "part_rigid"
    true_disp = path[-1] - path[0]
    # the hand centre's displacement is off by its 4 cm offset turned by 60 degrees plus the 3 cm drift
    assert np.linalg.norm((hand.trajectory[-1] - hand.trajectory[0]) - true_disp) > 0.04
    np.testing.assert_allclose(part.trajectory[-1] - part.trajectory[0], true_disp, atol=0.01)
    # it starts on the part's surface under the hand (the nearest part point), not 4 cm in front of it
    assert part.trajectory[0, 2] == pytest.approx(0.97, abs=0.005)
    assert np.linalg.norm(part.trajectory[0, [0, 1]] - [0.15, 0.0]) < 0.03
    # the goal points keep their offset to the held point at the goal frame
    np.testing.assert_allclose(part.goal.mean(0) - part.trajectory[-1], hand.goal.mean(0) - h.centres[-1],
                               atol=0.01)


def test_a_part_that_does_not_turn_takes_the_hands_translation():
    """A sliding panel: ICP cannot see a flat panel slide in its own plane, so the hand carries the translation."""
    rng = np.random.default_rng(1)
    panel = np.stack([rng.uniform(-0.2, 0.2, 1500), rng.uniform(-0.3, 0.3, 1500), np.full(1500, 0.97)], -1)
    slide = np.linspace(0.0, 0.25, T)[:, None] * np.array([1.0, 0.0, 0.0])
    centres = np.array([0.1, 0.0, 0.93]) + slide
    h = labels.HandObservations(centres=centres, valid=np.ones(T, bool), contact=np.zeros((100, 3)),
                                goal=np.zeros((100, 3)) + centres[-1], obs_frame=0, goal_frame=T - 1,
                                part=[panel[rng.random(1500) < 0.8] + s for s in slide])
    lab = labels.labels_from_hands(h, np.tile(np.eye(4), (T, 1, 1)),
                                   cfg=labels.LabelConfig(trajectory_source="part"))
    assert lab.source == "part_translation"
    np.testing.assert_allclose(lab.trajectory[-1] - lab.trajectory[0], [0.25, 0.0, 0.0], atol=0.005)
    assert lab.trajectory[0, 2] == pytest.approx(0.97, abs=0.005)


def test_part_labels_refuse_missing_or_empty_object_masks():
    depth = np.full((3, 24, 32), 1.0, np.float32)
    hand = np.zeros((3, 24, 32), bool)
    hand[:, 8:16, 10:20] = True
    K = np.array([[30.0, 0, 15.5], [0, 30.0, 11.5], [0, 0, 1]])
    cam = np.tile(np.eye(4), (3, 1, 1))
    cfg = labels.LabelConfig(trajectory_source="part", hand_erode=0, min_hand_pixels=5)
    with pytest.raises(ValueError, match="object_mask"):
        labels.extract_labels(depth, hand, K, cam, cfg=cfg)
    with pytest.raises(ValueError, match="object_mask"):
        labels.extract_labels(depth, hand, K, cam, cfg=cfg, object_mask=np.zeros((2, 24, 32), bool))
    with pytest.raises(ValueError, match="part points"):  # an object mask with nothing outside the hand
        labels.extract_labels(depth, hand, K, cam, cfg=cfg, object_mask=hand.copy())
    with pytest.raises(ValueError, match="trajectory_source"):
        labels.LabelConfig(trajectory_source="wrist")
