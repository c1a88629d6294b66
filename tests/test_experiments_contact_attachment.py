"""experiments/contact_attachment.py: the read-out variants' contacts and the executed affordance."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "experiments"))

import contact_attachment as ca  # noqa: E402


def test_true_depth_slides_the_median_contact_along_its_ray_to_the_true_depth():
    c_med, c_front, c_true = np.array([0.2, -0.1, 1.53]), np.array([0.2, -0.1, 1.50]), np.array([0.25, 0.0, 1.50])
    cs = ca.variant_contacts(c_med, c_front, c_true)
    assert set(cs) == set(ca.VARIANTS)
    np.testing.assert_allclose(cs["median"], c_med)
    np.testing.assert_allclose(cs["front"], c_front)
    assert cs["true_depth"][2] == pytest.approx(1.50)  # the true point's depth
    np.testing.assert_allclose(np.cross(cs["true_depth"], c_med), 0.0, atol=1e-12)  # on the same camera ray
    with pytest.raises(ValueError, match="in front of the camera"):
        ca.variant_contacts(np.array([0.0, 0.0, 0.0]), c_front, c_true)


def test_attachment_affordance_starts_the_true_displacement_at_the_contact():
    traj = np.stack([np.linspace(0.0, 0.3, 5), np.zeros(5), np.full(5, 1.4)], axis=-1)  # (H, 3), 30 cm along x
    c, n = np.array([0.1, 0.2, 1.5]), np.array([0.0, 0.0, -1.0])  # the normal faces the camera
    aff = ca.attachment_affordance(c, n, traj)
    assert aff.contact.shape == (1, 3) and aff.approach.shape == (1, 3) and aff.trajectory.shape == (1, 5, 3)
    np.testing.assert_allclose(aff.trajectory[0, 0], c, atol=1e-6)
    np.testing.assert_allclose(aff.trajectory[0, -1] - aff.trajectory[0, 0], [0.3, 0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(aff.approach[0], [0.0, 0.0, 1.0])  # into the surface
