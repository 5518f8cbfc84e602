"""Pure-JAX mesh-plane clipping (the exact backend's walls) against manifold3d, and dV/dd = -A."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.contact.clip import clip_mesh
from jaxdem.geometry import exact_plane_contacts
from jaxdem.shapes import bolt, sand


def test_clipping_matches_manifold3d_trim_by_plane():
    for shape in (sand(400), bolt(1000)):
        rng = np.random.default_rng(3)
        n = rng.normal(size=(60, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        d = rng.uniform(-0.2 * shape.r_inner, shape.r_bound, 60)
        ref = exact_plane_contacts(shape, n, d, workers=1)
        with jax.enable_x64(True):
            got = jax.vmap(lambda a, b: clip_mesh(jnp.asarray(shape.vertices), shape.faces, a, b))(
                jnp.asarray(n), jnp.asarray(d))
        assert np.array_equal(np.asarray(got["flag"]), ref.flag)
        for k in ("volume", "area", "point"):
            np.testing.assert_allclose(np.asarray(got[k]), getattr(ref, k), atol=1e-12)


def test_clipped_volume_derivative_is_minus_the_contact_area():
    """Moving the plane outwards by dd removes A dd of overlap: dV/dd = -A (autodiff and FD)."""
    shape = sand(400)
    with jax.enable_x64(True):
        n = jnp.asarray(np.array([0.3, -0.5, 0.81]) / np.linalg.norm([0.3, -0.5, 0.81]))
        v = lambda d: clip_mesh(jnp.asarray(shape.vertices), shape.faces, n, d)["volume"]  # noqa: E731
        d0 = 0.35
        area = float(clip_mesh(jnp.asarray(shape.vertices), shape.faces, n, d0)["area"])
        h = 1e-6
        fd = (float(v(d0 + h)) - float(v(d0 - h))) / (2 * h)
        assert abs(fd + area) < 1e-6 * area
        assert abs(float(jax.grad(v)(d0)) + area) < 1e-9 * area
