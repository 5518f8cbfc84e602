"""Analytic sphere contacts: against exact mesh Booleans, dV/dd = -A, symmetry, finite gradients."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.contact.sphere import cap, lens, sphere_pair, sphere_plane
from jaxdem.geometry import exact_pair_contact, exact_plane_contact
from jaxdem.shapes import sphere


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


def test_lens_matches_the_exact_boolean_of_fine_meshes():
    s = sphere(5000)  # unit d_eq: radius 0.5
    for scale_b, d in ((1.0, 0.9), (0.6, 0.7), (1.5, 1.1)):
        g = exact_pair_contact(s, s, np.array([d, 0.0, 0.0]), np.array([1.0, 0, 0, 0]), scale_b=scale_b)
        vol, area, x = lens(jnp.asarray(0.5), jnp.asarray(0.5 * scale_b), jnp.asarray(d))
        assert float(vol) == pytest.approx(g.volume, rel=1e-2)
        assert float(area) == pytest.approx(g.area, rel=1e-2)
        # the disc centre (x, 0, 0) is on the exact line of action: the x axis, along the normal
        assert 0 < float(x) < d and np.allclose(g.point[1:], 0.0, atol=2e-3)
        np.testing.assert_allclose(g.normal, [1.0, 0.0, 0.0], atol=1e-3)


def test_cap_matches_the_exact_plane_clip():
    s = sphere(5000)
    for dist in (0.1, 0.3, 0.45):
        g = exact_plane_contact(s, np.array([0.0, 0.0, 1.0]), dist)
        vol, area = cap(jnp.asarray(0.5), jnp.asarray(dist))
        assert float(vol) == pytest.approx(g.volume, rel=1e-2)
        assert float(area) == pytest.approx(g.area, rel=1e-2)
    assert float(cap(jnp.asarray(0.5), jnp.asarray(0.0))[0]) == pytest.approx(2 / 3 * np.pi * 0.125)
    # a sphere that has passed through the plane: all of it, and never a negative area
    vol, area = cap(jnp.asarray(0.5), jnp.asarray(-0.6))
    assert float(vol) == pytest.approx(4 / 3 * np.pi * 0.125) and float(area) == 0.0


@pytest.mark.parametrize("r1,r2", [(0.5, 0.5), (0.3, 0.7)])
def test_volume_derivative_is_minus_the_contact_area(r1, r2):
    for d in np.linspace(abs(r1 - r2) + 0.05, r1 + r2 - 0.01, 7):
        dv = jax.grad(lambda dd: lens(r1, r2, dd)[0])(jnp.asarray(d))
        assert float(dv) == pytest.approx(-float(lens(r1, r2, jnp.asarray(d))[1]), rel=1e-10)
    for h in (0.05, 0.2, 0.4):
        dv = jax.grad(lambda dist: cap(r1, dist)[0])(jnp.asarray(r1 - h))
        assert float(dv) == pytest.approx(-float(cap(r1, jnp.asarray(r1 - h))[1]), rel=1e-10)


def test_swap_symmetry_and_separation():
    a = lens(jnp.asarray(0.3), jnp.asarray(0.7), jnp.asarray(0.85))
    b = lens(jnp.asarray(0.7), jnp.asarray(0.3), jnp.asarray(0.85))
    assert float(a[0]) == pytest.approx(float(b[0]), rel=1e-14)
    assert float(a[2] + b[2]) == pytest.approx(0.85)  # the same disc seen from either centre
    for d in (1.0, 1.3):  # touching and apart: zero, with finite zero gradients
        v, g = jax.value_and_grad(lambda dd: lens(0.5, 0.5, dd)[0])(jnp.asarray(d))
        assert float(v) == 0.0 and float(g) == 0.0
    x1, x2 = jnp.array([[0.0, 0.0, 0.0]]), jnp.array([[0.0, 0.9, 0.0]])
    c = sphere_pair(x1, x2, 0.5, 0.5)
    np.testing.assert_allclose(c["normal"], [[0.0, 1.0, 0.0]])
    np.testing.assert_allclose(c["point"], [[0.0, 0.45, 0.0]])
    w = sphere_plane(jnp.array([[0.0, 0.0, 0.4]]), 0.5, jnp.zeros(3), jnp.array([0.0, 0.0, 1.0]))
    np.testing.assert_allclose(w["point"], [[0.0, 0.0, 0.0]])
    np.testing.assert_allclose(w["normal"], [[0.0, 0.0, -1.0]])
    assert float(w["volume"][0]) == pytest.approx(float(cap(0.5, jnp.asarray(0.4))[0]))
