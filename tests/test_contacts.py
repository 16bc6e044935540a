"""Capsule–disc geometry against brute force, and activation hysteresis."""

from __future__ import annotations

import numpy as np

from wamqp.model.contacts import capsule_disc_geometry, update_active


def test_geometry_matches_brute_force_sampling() -> None:
    rng = np.random.default_rng(1)
    a = rng.uniform(-0.3, 0.3, (20, 2))
    b = a + rng.uniform(-0.2, 0.2, (20, 2))
    r = rng.uniform(0.01, 0.03, 20)
    center = np.array([0.02, -0.01])
    R = 0.12
    geo = capsule_disc_geometry(a, b, r, center, R)
    s = np.linspace(0, 1, 20001)
    for i in range(20):
        pts = a[i] + s[:, None] * (b[i] - a[i])
        d = np.linalg.norm(pts - center, axis=1)
        assert abs((R + r[i] - d.min()) - geo.penetration_m[i]) < 1e-7
        closest = pts[np.argmin(d)]
        np.testing.assert_allclose(geo.link_point_m[i], closest + r[i] * geo.normal[i], atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(geo.normal, axis=1), 1.0)
    np.testing.assert_allclose(np.einsum("ij,ij->i", geo.normal, geo.tangent), 0.0, atol=1e-12)
    # normals point from the link toward the centre: the object witness is on the far side
    np.testing.assert_allclose(geo.lever_m, -R * geo.normal)


def test_degenerate_centre_on_segment_stays_finite() -> None:
    geo = capsule_disc_geometry(np.array([[-1.0, 0.0]]), np.array([[1.0, 0.0]]),
                                np.array([0.02]), np.array([0.0, 0.0]), 0.1)
    assert np.all(np.isfinite(geo.normal)) and geo.penetration_m[0] > 0.1


def test_hysteresis_keeps_grazing_contacts_on() -> None:
    pen = np.array([1e-4, -1e-4, -1e-2])
    first = update_active(None, pen, 5e-4)
    np.testing.assert_array_equal(first, [True, False, False])
    held = update_active(np.array([True, True, True]), pen, 5e-4)
    np.testing.assert_array_equal(held, [True, True, False])
