"""The shared contact expressions (wamqp.model.symbolic) against independent statements.

The numpy model API evaluates these expressions (the formulas exist once), so the
references here are physics restated without them: the wrench of point forces by
``np.cross``, the friction-cone law of a sliding contact, and concurrent evaluation.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from wamqp.model import grasp, spatial_maps
from wamqp.model.contacts import capsule_disc_geometry


def _frames(rng: np.random.Generator, k: int, d: int) -> np.ndarray:
    """Random right-handed orthonormal frames (k, d, d), rows normal first."""
    out = np.empty((k, d, d))
    for i in range(k):
        Q, _ = np.linalg.qr(rng.normal(size=(d, d)))
        out[i] = Q.T * (np.sign(np.linalg.det(Q)) if d == 3 else 1.0)
    return out


@pytest.mark.parametrize("d", [2, 3])
def test_grasp_matrix_is_the_wrench_of_the_contact_forces(d: int) -> None:
    rng = np.random.default_rng(1)
    k = 4
    frame = _frames(rng, k, d)
    lever = rng.normal(size=(k, d))
    f = rng.normal(size=(k, d))  # per contact, in its frame
    world = np.einsum("kab,ka->kb", frame, f)  # Σ_a f_a axis_a
    if d == 2:
        G = grasp.grasp_matrix(frame[:, 0], frame[:, 1], lever)
        moment = np.cross(np.pad(lever, ((0, 0), (0, 1))), np.pad(world, ((0, 0), (0, 1))))
        expected = np.concatenate([world.sum(0), [moment[:, 2].sum()]])
    else:
        G = spatial_maps.grasp_matrix(frame, lever)
        expected = np.concatenate([world.sum(0), np.cross(lever, world).sum(0)])
    np.testing.assert_allclose(G @ f.reshape(-1), expected, atol=1e-12)


@pytest.mark.parametrize("d", [2, 3])
def test_contact_jacobian_projects_the_point_velocities(d: int) -> None:
    rng = np.random.default_rng(2)
    k, n = 3, 5
    frame = _frames(rng, k, d)
    Jp = rng.normal(size=(k, d, n))
    dq = rng.normal(size=n)
    J = (grasp.contact_jacobian(Jp, frame[:, 0], frame[:, 1]) if d == 2
         else spatial_maps.contact_jacobian(Jp, frame))
    v = Jp @ dq  # (k, d) world point velocities
    # the frame is orthonormal: its components rebuild the world velocity
    np.testing.assert_allclose(np.einsum("kab,ka->kb", frame, (J @ dq).reshape(k, d)), v,
                               atol=1e-12)


def test_sliding_stiffness_keeps_the_force_on_the_cone() -> None:
    """A sliding contact's rates obey ``ḟ_t = μ̃ ḟ_n`` whatever the deformation rate; a
    sticking one is ``diag(k_n, k_t)``."""
    kn, kt, mu = 1e4, 5e3, 0.4
    sliding = np.array([True, False])
    Kc = grasp.contact_stiffness(kn, kt, np.array([-mu, mu]), sliding)
    rate = Kc @ np.array([1e-3, 2e-3, 1e-3, 2e-3])
    assert rate[1] == pytest.approx(-mu * rate[0])
    np.testing.assert_allclose(rate[2:], [kn * 1e-3, kt * 2e-3])
    K3 = spatial_maps.contact_stiffness(kn, kt, np.array([True]), np.array([[0.6, 0.8]]), mu)
    r3 = K3 @ np.array([1e-3, 5e-3, -5e-3])
    np.testing.assert_allclose(r3[1:], mu * r3[0] * np.array([0.6, 0.8]))


def test_concurrent_evaluations_do_not_share_buffers() -> None:
    rng = np.random.default_rng(3)
    inputs = [(rng.normal(size=(6, 2)), rng.normal(size=(6, 2)), rng.normal(size=2))
              for _ in range(8)]
    expected = [capsule_disc_geometry(a, b, np.full(6, 0.05), c, 0.2).normal
                for a, b, c in inputs]
    failures: list[int] = []

    def work(i: int) -> None:
        a, b, c = inputs[i]
        for _ in range(200):
            if not np.array_equal(capsule_disc_geometry(a, b, np.full(6, 0.05), c, 0.2).normal,
                                  expected[i]):
                failures.append(i)
                return

    threads = [threading.Thread(target=work, args=(i,)) for i in range(len(inputs))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not failures
