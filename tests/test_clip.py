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


def test_clipping_only_the_triangles_in_the_wall_changes_nothing():
    """With the hit triangles compacted into a buffer that holds them all, the fields equal
    the clip of every triangle; the hit count is each row's triangles with a corner inside."""
    shape = sand(400)
    rng = np.random.default_rng(4)
    n = rng.normal(size=(40, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = shape.r_bound - rng.uniform(0.0, 0.1, 40)  # shallow to 10 % of d_eq deep
    with jax.enable_x64(True):
        verts = jnp.asarray(shape.vertices)
        clip = lambda cap: jax.vmap(lambda a, b: clip_mesh(verts, shape.faces, a, b, cap))(  # noqa: E731
            jnp.asarray(n), jnp.asarray(d))
        full = clip(None)
        s = np.asarray(shape.vertices) @ n.T - d  # (V, rows)
        hit = (s[shape.faces].max(1) >= 0).sum(0)
        np.testing.assert_array_equal(np.asarray(full["hit"]), hit)
        assert 0 < hit.max() < shape.faces.shape[0] // 4 and full["flag"].any()
        part = clip(int(hit.max()))
        for k in ("flag", "volume", "area", "point"):
            np.testing.assert_allclose(np.asarray(part[k]), np.asarray(full[k]), rtol=1e-12,
                                       atol=1e-15)
        short = clip(int(hit.max()) - 1)  # a row the buffer cannot hold is wrong
        assert float(np.max(np.abs(np.asarray(short["volume"]) - np.asarray(full["volume"])))) > 1e-9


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


def test_a_wall_contact_with_more_triangles_than_its_buffer_grows_it_and_reruns():
    """A grain thrown into the floor at 1 m/s: its triangles in the wall outgrow the faces
    buffer sized at the start (none in the wall then), the runner grows the buffer and reruns,
    and the run ends where a run with room for every triangle ends."""
    from jaxdem.engine import Scene, Simulation

    shape = sand(400)
    lowest = float(np.min(np.asarray(shape.vertices)[:, 2]))
    with jax.enable_x64(True):
        def sim(capacity):
            sc = Scene(gravity=(0, 0, 0), damping=0.0, mu=0.0)
            sc.add_particles(shape, 0.01, [[0.0, 0.0, (0.001 - lowest) * 0.01]],
                             velocities=[[0.0, 0.0, -1.0]])
            sc.add_wall((0, 0, 0), (0, 0, 1))
            return Simulation(sc, dt=1e-6, backend="exact", capacity=capacity)
        small, ref = sim(None), sim({"faces": shape.faces.shape[0]})
        assert small.capacity["faces"] == 16
        logs: list[str] = []
        out = small.run(300, chunk=300, log=logs.append)
        ref.run(300, chunk=300, log=lambda *_: None)
    assert out["contacts_pb"].max() == 1 and int(np.max(out["need_faces"])) > 16
    assert any("buffer overflow (faces)" in m for m in logs)
    np.testing.assert_allclose(np.asarray(small.state.x), np.asarray(ref.state.x), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(small.state.v), np.asarray(ref.state.v), rtol=1e-9,
                               atol=1e-12)
