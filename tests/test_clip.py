"""Pure-JAX mesh-plane clipping (the exact backend's walls) against manifold3d, and dV/dd = -A."""

import jax
import jax.numpy as jnp
import numpy as np

from jaxdem.contact.clip import clip_mesh, clip_rows
from jaxdem.contact.exact import patches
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


def test_clipping_only_the_patches_in_the_wall_changes_nothing():
    """With the (row, surface patch) pairs whose patch has a corner in the wall compacted into a
    buffer that holds them all, the fields of every live row equal the clip
    of every triangle; dead rows are empty; the count is those pairs'; a buffer of half the
    need is wrong."""
    shape = sand(400)
    tri, corners = patches(shape)
    assert sorted(tri[tri.any(2)].reshape(-1, 3).tolist()) == sorted(shape.faces.tolist())
    rng = np.random.default_rng(4)
    n = rng.normal(size=(40, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    d = shape.r_bound - rng.uniform(0.0, 0.1, 40)  # shallow to 10 % of d_eq deep
    live = np.arange(40) % 5 != 0
    with jax.enable_x64(True):
        verts = jnp.asarray(shape.vertices)
        full = jax.vmap(lambda a, b: clip_mesh(verts, shape.faces, a, b))(jnp.asarray(n), jnp.asarray(d))
        height = n @ shape.vertices.T - d[:, None]
        need = int((live[:, None] & (height[:, corners].max(-1) >= 0)).sum())
        assert need < 0.1 * live.sum() * len(tri)  # a few patches of each mesh
        rows = lambda cap: clip_rows(verts, (tri, corners), jnp.asarray(n),  # noqa: E731
                                     jnp.asarray(d), jnp.asarray(live), cap)
        part, short = rows(need), rows(need // 2)
    assert int(part["hit"]) == need and bool(np.asarray(full["flag"])[live].any())
    for k in ("flag", "volume", "area", "point"):
        got, ref = np.asarray(part[k]), np.asarray(full[k])
        np.testing.assert_allclose(got[live], ref[live], rtol=1e-12, atol=1e-15)
        assert not got[~live].any()
    assert float(np.max(np.abs(np.asarray(short["volume"]) - np.asarray(full["volume"]))[live])) > 1e-9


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
        # the engine's form (patches compacted into a buffer) has the same derivative
        rows = lambda d: clip_rows(jnp.asarray(shape.vertices), patches(shape), n[None],  # noqa: E731
                                   jnp.atleast_1d(d), jnp.ones(1, bool), 64)["volume"][0]
        assert abs(float(jax.grad(rows)(d0)) + area) < 1e-9 * area


def test_a_restored_state_deeper_in_the_wall_grows_the_patches_buffer():
    """A checkpoint of a grain pressed into the floor, restored into a fresh Simulation of the
    grain still in the air (its patches buffer sized for that): the restore's evaluation grows
    the buffer and its rows equal the saving Simulation's."""
    import tempfile

    from jaxdem.engine import Scene, Simulation

    shape = sand(400)
    lowest = float(np.min(np.asarray(shape.vertices)[:, 2]))
    with jax.enable_x64(True):
        def sim():
            sc = Scene(gravity=(0, 0, 0), damping=0.0, mu=0.0)
            sc.add_particles(shape, 0.01, [[0.0, 0.0, (0.2 - lowest) * 0.01]],
                             velocities=[[0.0, 0.0, -10.0]])
            sc.add_wall((0, 0, 0), (0, 0, 1))
            return Simulation(sc, dt=1e-6, backend="exact")
        deep, fresh = sim(), sim()
        deep.run(380, chunk=190, log=lambda *_: None)
        with tempfile.TemporaryDirectory() as tmp:
            deep.save(tmp)
            start = fresh.capacity["patches"]
            fresh.restore(tmp)
    assert int(deep.state.stats["need_patches"]) > start
    assert fresh.capacity["patches"] >= int(deep.state.stats["need_patches"])
    a, b = deep.rows["pb"].geo, fresh.rows["pb"].geo
    assert bool(np.asarray(a.live).any())
    np.testing.assert_allclose(np.asarray(b.volume), np.asarray(a.volume), rtol=1e-12)


def test_a_wall_contact_with_more_patches_than_its_buffer_grows_it_and_reruns():
    """A grain thrown into the floor at 10 m/s: its surface patches in the wall outgrow the
    buffer sized at the start (the grain not yet in the wall), the runner grows the buffer and
    reruns, and the run ends where a run with room for every patch ends."""
    from jaxdem.engine import Scene, Simulation

    shape = sand(400)
    lowest = float(np.min(np.asarray(shape.vertices)[:, 2]))
    with jax.enable_x64(True):
        def sim(capacity):
            sc = Scene(gravity=(0, 0, 0), damping=0.0, mu=0.0)
            sc.add_particles(shape, 0.01, [[0.0, 0.0, (0.2 - lowest) * 0.01]],
                             velocities=[[0.0, 0.0, -10.0]])
            sc.add_wall((0, 0, 0), (0, 0, 1))
            return Simulation(sc, dt=1e-6, backend="exact", capacity=capacity)
        small, ref = sim(None), sim({"patches": 4 * len(patches(shape)[0])})
        start = small.capacity["patches"]  # sized for the grain not yet in the wall
        logs: list[str] = []
        out = small.run(600, chunk=300, log=logs.append)
        ref.run(600, chunk=300, log=lambda *_: None)
    assert out["contacts_pb"].max() == 1 and int(np.max(out["need_patches"])) > start
    assert any("buffer overflow (patches)" in m for m in logs)
    np.testing.assert_allclose(np.asarray(small.state.x), np.asarray(ref.state.x), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(small.state.v), np.asarray(ref.state.v), rtol=1e-9,
                               atol=1e-12)
