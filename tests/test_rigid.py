"""Free rigid-body rotation: conservation, reversibility, order, and the intermediate-axis flip."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.engine.rigid import free_rotation, kinetic_energy, to_world
from jaxdem.quaternions import quat_to_matrix

INERTIA = (1.0, 2.0, 3.0)


def spin(pi0, h, steps):
    """Trajectory of (q, Pi) of one free asymmetric rotor, float64."""
    inertia = jnp.asarray(INERTIA)

    def body(carry, _):
        q, pi = free_rotation(*carry, inertia, h)
        return (q, pi), (q, pi)

    init = (jnp.array([1.0, 0.0, 0.0, 0.0]), jnp.asarray(pi0, float))
    _, (q, pi) = jax.lax.scan(body, init, None, length=steps)
    return np.asarray(q), np.asarray(pi)


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


def energy(pi):
    return 0.5 * np.sum(pi ** 2 / np.asarray(INERTIA), axis=-1)


def test_intermediate_axis_flips_while_invariants_hold():
    q, pi = spin([0.01, 2.0, 0.01], 1e-3, 40_000)  # 40 s: several flips
    flips = np.sum(np.diff(np.sign(pi[:, 1])) != 0)
    assert flips >= 2
    e = energy(pi)
    assert np.max(np.abs(e / e[0] - 1)) < 1e-6  # bounded energy error, no drift
    lw = np.einsum("nij,nj->ni", np.asarray(quat_to_matrix(jnp.asarray(q))), pi)
    np.testing.assert_allclose(lw, np.broadcast_to(lw[0], lw.shape), atol=1e-10)  # world L fixed
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("axis", [0, 2])
def test_extreme_axes_are_stable(axis):
    pi0 = np.full(3, 0.01)
    pi0[axis] = 2.0
    _, pi = spin(pi0, 1e-3, 40_000)
    assert np.all(pi[:, axis] > 1.9)


@pytest.mark.slow
def test_time_reversible_and_second_order():
    inertia = jnp.asarray(INERTIA)
    q0, pi0 = jnp.array([0.9, 0.1, -0.3, 0.2]), jnp.array([0.3, 1.5, -0.7])
    q0 = q0 / jnp.linalg.norm(q0)
    q, pi = q0, pi0
    for _ in range(200):
        q, pi = free_rotation(q, pi, inertia, 0.01)
    for _ in range(200):
        q, pi = free_rotation(q, pi, inertia, -0.01)
    np.testing.assert_allclose(q, q0, atol=1e-12)
    np.testing.assert_allclose(pi, pi0, atol=1e-12)

    def end(h):
        _, p = spin([0.3, 1.5, -0.7], h, int(round(2.0 / h)))
        return p[-1]
    ref = end(1e-4)
    e1, e2 = np.linalg.norm(end(2e-2) - ref), np.linalg.norm(end(1e-2) - ref)
    assert 3.0 < e1 / e2 < 5.0  # halving h quarters the error


def test_energy_and_world_frame_helpers():
    q = jnp.array([[np.cos(0.4), 0.0, 0.0, np.sin(0.4)]])  # 0.8 rad about z
    np.testing.assert_allclose(to_world(q, jnp.array([[1.0, 0.0, 0.0]])),
                               [[np.cos(0.8), np.sin(0.8), 0.0]], atol=1e-12)
    e = kinetic_energy(jnp.array([2.0]), jnp.array([[1.0, 0.0, 0.0]]), jnp.array([[1.0, 2.0, 3.0]]),
                       jnp.asarray(INERTIA))
    assert float(e) == pytest.approx(1.0 + 0.5 * (1 + 2 + 3))
