"""The energy-conserving potential net (issue 6, part 2) and the contact point where mesh forces
act: the net's fields are its gradient, the engine's forces and moments are minus the gradient
of the elastic energy (couple included) and balance, a many-grain collision conserves energy,
and a mesh sphere sliding on a floor starts rolling as a sphere must."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bench import energy
from jaxdem.engine.rollout import cast_nets
from jaxdem.engine import Scene, Simulation
from jaxdem.engine.step import evaluate
from jaxdem.nets import pretrained
from jaxdem.quaternions import quat_mul
from jaxdem.rotations import random_quaternions
from jaxdem.shapes import sand, sphere

pytestmark = pytest.mark.slow


def _f64(net):
    from flax import nnx

    g, s = nnx.split(net)
    return nnx.merge(g, jax.tree.map(lambda a: a.astype(jnp.float64)
                                     if jnp.issubdtype(a.dtype, jnp.floating) else a, s))


def _rotate(q, th):
    """q turned by the small rotation th (left multiplication, renormalised)."""
    dq = 0.5 * np.asarray(quat_mul(jnp.concatenate([jnp.zeros(1), jnp.asarray(th)]), jnp.asarray(q)))
    return (q + dq) / np.linalg.norm(q + dq)


def test_net_fields_are_the_gradient_of_its_volume():
    with jax.enable_x64(True):
        net = _f64(pretrained("sand-potential").nets["pp"])
        rng = np.random.default_rng(3)
        d = rng.standard_normal((64, 3))
        pose = np.concatenate([0.9 * d / np.linalg.norm(d, axis=1, keepdims=True),
                               np.asarray(random_quaternions(rng, 64))], 1)
        f = jax.tree.map(np.asarray, net.fields(jnp.asarray(pose)))
        k = np.nonzero(f["volume"] > 1e-3)[0][:4]
        assert len(k) == 4
        vol = jax.jit(lambda p: net.fields(p)["volume"])
        e = 1e-6
        for i in k:
            for a in range(3):
                dp = np.zeros(7)
                dp[a] = e
                fd = (vol(jnp.asarray(pose[i:i + 1] + dp))[0] - vol(jnp.asarray(pose[i:i + 1] - dp))[0]) / (2 * e)
                assert fd == pytest.approx(f["S"][i, a], rel=1e-5, abs=1e-9)
                th = np.zeros(3)
                th[a] = e
                pp, pm = pose[i].copy(), pose[i].copy()
                pp[3:], pm[3:] = _rotate(pose[i, 3:], th), _rotate(pose[i, 3:], -th)
                fd = (vol(jnp.asarray(pp[None]))[0] - vol(jnp.asarray(pm[None]))[0]) / (2 * e)
                assert fd == pytest.approx(f["G"][i, a], rel=1e-4, abs=1e-9)
        # area, normal and the line of action follow from S and G
        assert np.allclose(f["area"][k], np.linalg.norm(f["S"][k], axis=1))
        assert np.allclose(f["normal"][k], -f["S"][k] / f["area"][k, None])


def _pair(nets: str, mu: float = 0.0):
    """Two overlapping sand grains, weightless and undamped, in float64 with float64 nets."""
    s = sand(400)
    sc = Scene(gravity=(0.0, 0.0, 0.0), damping=0.0, mu=mu, kt=3e9)
    q = np.asarray(random_quaternions(np.random.default_rng(5), 2))
    sc.add_particles(s, 0.01, [[0.0, 0.0, 0.0], [0.0093, 0.002, -0.001]], q,
                     velocities=[[0.0, 0.0, 0.0], [-0.01, 0.02, 0.0]])
    sim = Simulation(sc, dt=1e-5, backend="neural", nets=pretrained(nets), fallback=None)
    return sim, cast_nets(sim.model, jnp.float64)


def test_potential_forces_are_minus_the_energy_gradient_and_balance():
    with jax.enable_x64(True):
        sim, model = _pair("sand-potential")
        ev = jax.jit(lambda st: evaluate(model, st, sim.nbrs, sim.caps)[0])
        st = ev(sim.state)
        assert int(st.stats["contacts_pp"]) == 1
        x, q = np.asarray(st.x), np.asarray(st.q)
        F, T = np.asarray(st.force), np.asarray(st.torque)

        def energy_at(x_, q_):
            return float(ev(st.replace(x=jnp.asarray(x_), q=jnp.asarray(q_))).stats["elastic"])

        e = 1e-8
        for p in range(2):
            for a in range(3):
                dx = np.zeros_like(x)
                dx[p, a] = e
                fd = (energy_at(x + dx, q) - energy_at(x - dx, q)) / (2 * e)
                assert -fd == pytest.approx(F[p, a], rel=1e-4, abs=1e-6 * np.abs(F).max())
                th = np.zeros(3)
                th[a] = 1e-7
                qp, qm = q.copy(), q.copy()
                qp[p], qm[p] = _rotate(q[p], th), _rotate(q[p], -th)
                fd = (energy_at(x, qp) - energy_at(x, qm)) / 2e-7
                assert -fd == pytest.approx(T[p, a], rel=1e-4, abs=1e-6 * np.abs(T).max())
        # Newton's third law and zero net moment about the origin, to round-off
        assert np.abs(F.sum(0)).max() < 1e-9 * np.abs(F).max()
        assert np.abs((np.cross(x, F) + T).sum(0)).max() < 1e-9 * np.abs(T).max() + 1e-12


def test_swapping_the_grains_gives_the_same_forces():
    """The pair is resolved once (i < j): listing the grains the other way round must not matter
    beyond the learned potential's own asymmetry, which it shows as equal and opposite forces."""
    with jax.enable_x64(True):
        sim, model = _pair("sand-potential")
        st = jax.jit(lambda s: evaluate(model, s, sim.nbrs, sim.caps)[0])(sim.state)
        s2 = sand(400)
        sc = Scene(gravity=(0.0, 0.0, 0.0), damping=0.0, mu=0.0, kt=3e9)
        sc.add_particles(s2, 0.01, np.asarray(st.x)[::-1], np.asarray(st.q)[::-1])
        sim2 = Simulation(sc, dt=1e-5, backend="neural", nets=pretrained("sand-potential"), fallback=None)
        m2 = cast_nets(sim2.model, jnp.float64)
        st2 = jax.jit(lambda s: evaluate(m2, s, sim2.nbrs, sim2.caps)[0])(sim2.state)
        # the object is always the lower index, so the swapped scene evaluates B's pose in A's
        # frame the other way round: forces agree to the net's asymmetry, a few per cent
        f1, f2 = np.asarray(st.force), np.asarray(st2.force)[::-1]
        assert np.linalg.norm(f1 - f2) < 0.1 * np.linalg.norm(f1)


def test_potential_conserves_energy_where_the_regressor_does_not():
    pot = energy("potential", side=2, steps=2000, speed=0.3)
    reg = energy("regressor", side=2, steps=2000, speed=0.3)
    assert pot["max_contacts"] >= 2 and pot["contact_steps"] > 500  # collisions happened
    assert pot["energy_drift"] < 1e-3 and pot["max_deviation"] < 1e-3
    assert reg["energy_drift"] > 10 * pot["energy_drift"]


def _sphere_on_plane(backend: str, deg: float, v0: float, steps: int):
    """A 400-vertex mesh sphere (d_eq 1 cm) started touching a plane tilted by `deg` (gravity
    turned instead), undamped, mu 0.3: its velocity and spin along the slope after `steps`."""
    from jaxdem.engine.rigid import angular_velocity

    with jax.enable_x64(True):
        s, d, th = sphere(400), 0.01, np.radians(deg)
        low = -float(np.asarray(s.vertices)[:, 2].min()) * d
        sc = Scene(gravity=(9.81 * np.sin(th), 0.0, -9.81 * np.cos(th)), damping=0.0, mu=0.3, kt=3e9)
        sc.add_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
        sc.add_particles(s, d, [[0.0, 0.0, low]], [[1.0, 0.0, 0.0, 0.0]], velocities=[[v0, 0.0, 0.0]])
        sim = Simulation(sc, dt=1e-5, backend=backend)
        sim.run(steps, chunk=1000, log=lambda *_: None)
        w = np.asarray(angular_velocity(sim.state.q, sim.state.pi, sim.model.inertia))[0]
        return float(sim.state.v[0, 0]), float(w[1]) * low


@pytest.mark.parametrize("backend", ["neural", "exact"])
def test_a_mesh_sphere_sliding_on_a_floor_starts_rolling(backend):
    """Friction at the contact turns a sliding sphere until it rolls: v = 5/7 v0 and w r = v.
    With the force at the line of action's foot nearest the centroid (the backends' point)
    friction had no lever arm and the sphere slid to rest."""
    v, wr = _sphere_on_plane(backend, 0.0, 0.2, 3000)
    assert v == pytest.approx(5 / 7 * 0.2, rel=0.03)
    assert wr == pytest.approx(v, rel=0.05)


@pytest.mark.parametrize("deg,rolls", [(25, True), (60, False)])
def test_a_mesh_sphere_on_an_incline_rolls_or_slides(deg, rolls):
    """Below tan(theta) = mu (1 + k) / k = 1.05 (k = 2/5, theta 46 deg) a sphere rolls without
    slipping, a = 5/7 g sin(theta); above it slides, a = g (sin - mu cos), spinning up slower
    than it moves."""
    t, th = 0.1, np.radians(deg)  # the undamped normal bounce (period ~12 ms) averages out
    v, wr = _sphere_on_plane("neural", deg, 0.0, 10_000)
    a = 5 / 7 * 9.81 * np.sin(th) if rolls else 9.81 * (np.sin(th) - 0.3 * np.cos(th))
    assert v == pytest.approx(a * t, rel=0.03)
    if rolls:  # a 400-vertex polyhedron rolls over its facets: w r within 10 % of v
        assert wr == pytest.approx(v, rel=0.1)
    else:  # sliding: w r = mu g cos(theta) t / k = 0.52 v here
        assert wr < 0.8 * v


def test_deep_potential_contacts_fall_back_to_exact_geometry():
    """Beyond the training range (inner spheres overlapping) the exact fallback replaces the
    potential's fields, and the couple with them: the force is the exact backend's."""
    with jax.enable_x64(True):
        forces = {}
        for backend, nets in (("neural", pretrained("sand-potential")), ("exact", None)):
            sc = Scene(gravity=(0.0, 0.0, 0.0), damping=0.0, mu=0.0, kt=0.0)
            sc.add_particles(sand(400), 0.01, [[0.0, 0.0, 0.0], [0.006, 0.001, 0.0]])
            sim = Simulation(sc, dt=1e-6, backend=backend, nets=nets, fallback="exact")
            assert int(sim.state.stats["out_of_range"]) == (1 if backend == "neural" else 0)
            forces[backend] = (np.asarray(sim.state.force), np.asarray(sim.state.torque))
    # to float32: the exact callback crosses the host boundary in float32 (contact/exact.py);
    # the potential's own force differs by per cents
    for a, b in zip(forces["neural"], forces["exact"]):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-8 * np.abs(b).max())
