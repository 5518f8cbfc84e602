"""The DEM engine on analytic spheres and free bodies: conservation laws, equilibrium, safety."""

from pathlib import Path

import jax
import numpy as np
import pytest

from jaxdem.quaternions import quat_to_matrix
from jaxdem.engine import Scene, Simulation, SimulationError, critical_dt, programs
from jaxdem.nets import pretrained
from jaxdem.shapes import sand

D = 0.01  # m
M = 2650 * np.pi / 6 * D ** 3


def energy(out):
    return out["kinetic"] + out["elastic"] + out["potential"]


def test_undamped_sphere_impact_conserves_energy_and_momentum():
    sc = Scene(gravity=(0, 0, 0), kt=0.0, damping=0.0)
    sc.add_spheres(D, [[0, 0, 0], [1.05 * D, 0.03 * D, 0]], velocities=[[0.5, 0, 0], [-0.5, 0, 0]])
    sim = Simulation(sc, dt=1e-6)
    out = sim.run(20_000, chunk=5000)
    assert out["contacts_pp"].max() == 1 and out["contacts_pp"][-1] == 0  # impact, then apart
    e = energy(out)
    assert np.max(np.abs(e / e[0] - 1)) < 1e-4
    v = np.asarray(sim.state.v)
    np.testing.assert_allclose(v.sum(0), 0.0, atol=1e-15)  # Newton's third law, to round-off
    np.testing.assert_allclose(np.linalg.norm(v, axis=1), 0.5, rtol=1e-4)  # elastic rebound
    assert v[0, 0] < 0 < v[1, 0]


def test_undamped_wall_impact_conserves_energy():
    sc = Scene(gravity=(0, 0, 0), kt=0.0, damping=0.0)
    sc.add_spheres(D, [[0, 0, 0.6 * D]], velocities=[[0.1, 0, -1.0]])
    sc.add_wall((0, 0, 0), (0, 0, 1))
    sim = Simulation(sc, dt=1e-6)
    assert sim.model.pp_backend is None and sim.model.pb_backend == "sphere"  # only what is needed
    out = sim.run(10_000, chunk=5000)
    assert out["contacts_pb"].max() == 1 and out["contacts_pb"][-1] == 0
    e = energy(out)
    assert np.max(np.abs(e / e[0] - 1)) < 1e-4
    np.testing.assert_allclose(np.asarray(sim.state.v)[0], [0.1, 0, 1.0], rtol=1e-4, atol=1e-6)


def test_frictional_cloud_conserves_momentum_and_angular_momentum():
    rng = np.random.default_rng(3)
    grid = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3) * 1.02 * D
    sc = Scene(gravity=(0, 0, 0), kn=1e14, kt=1e5, mu=0.3, damping=0.0)
    sc.add_spheres(D, grid, velocities=rng.normal(0, 0.3, (27, 3)), omegas=rng.normal(0, 50, (27, 3)))
    sim = Simulation(sc, dt=2e-6)

    def momenta(s):
        m, x, v = np.asarray(sim.model.mass), np.asarray(s.x), np.asarray(s.v)
        spin = np.einsum("nij,nj->ni", np.asarray(quat_to_matrix(s.q)), np.asarray(s.pi))
        return (m[:, None] * v).sum(0), (np.cross(x, m[:, None] * v) + spin).sum(0)
    p0, l0 = momenta(sim.state)
    out = sim.run(3000, chunk=1000)
    assert out["contacts_pp"].max() >= 5
    p1, l1 = momenta(sim.state)
    np.testing.assert_allclose(p1, p0, atol=1e-15)
    np.testing.assert_allclose(l1, l0, atol=1e-17)
    assert np.abs(np.asarray(sim.state.hist_f)).max() > 0  # friction acted


def test_sphere_resting_on_a_plane_carries_its_weight():
    sc = Scene(gravity=(0, 0, -9.81), damping=0.7)
    sc.add_spheres(D, [[0, 0, 0.5 * D]])
    sc.add_wall((0, 0, 0), (0, 0, 1))
    sim = Simulation(sc, dt=1e-5)
    sim.run(20_000, chunk=5000)
    s = sim.state
    assert abs(float(s.v[0, 2])) < 1e-6
    np.testing.assert_allclose(float(s.walls.force[0, 2]), -M * 9.81, rtol=1e-3)  # kn V A = m g
    # the overlap that carries it: kn V A = m g for the cap at depth delta
    delta = 0.5 * D - float(s.x[0, 2])
    r = 0.5 * D
    vol, area = np.pi * delta ** 2 * (3 * r - delta) / 3, np.pi * delta * (2 * r - delta)
    assert sc.kn * vol * area == pytest.approx(M * 9.81, rel=1e-3)


def test_torque_free_grain_flips_about_its_intermediate_axis():
    """One grain, no walls: neither pair nor wall code is traced; the free rotor is exact."""
    g = sand(400)
    sc = Scene(gravity=(0, 0, 0))
    sc.add_particles(g, D, [[0, 0, 0]], omegas=[[0.5, 200.0, 0.5]])
    sim = Simulation(sc, dt=1e-4)  # free rotor: 0.02 rad per step
    assert sim.model.pp_backend is None and sim.model.pb_backend is None
    pis = []
    for _ in range(40):  # 4 s: the sand grain's near-equal moments make the flip slow (~1 s)
        sim.run(1000, chunk=1000)
        pis.append(np.asarray(sim.state.pi[0]))
    pis = np.array(pis)
    out = sim.run(10, chunk=10)
    assert np.any(np.diff(np.sign(pis[:, 1])) != 0)  # the intermediate-axis spin reversed
    e = out["kinetic"]
    lw = np.asarray(quat_to_matrix(sim.state.q[0])) @ np.asarray(sim.state.pi[0])
    l0 = np.asarray(sim.model.inertia[0]) * np.array([0.5, 200.0, 0.5])  # initial q = identity
    np.testing.assert_allclose(lw, l0, rtol=1e-9)
    e0 = 0.5 * np.sum(np.asarray(sim.model.inertia[0]) * np.array([0.5, 200.0, 0.5]) ** 2)
    assert e[-1] == pytest.approx(e0, rel=1e-6)


def test_nan_and_runaway_stop_with_a_named_error():
    sc = Scene(gravity=(0, 0, 0), kn=1e20, damping=0.0)
    sc.add_spheres(D, [[0, 0, 0], [0.8 * D, 0, 0]])  # deep initial overlap, very stiff
    with pytest.warns(UserWarning, match="exceeds the estimated critical step"):
        sim = Simulation(sc, dt=1e-5)
    with pytest.raises(SimulationError, match=r"at step \d+ \(particle \d\).*critical"):
        sim.run(1000, chunk=100)


def test_critical_step_estimate_scales_with_stiffness():
    sc = Scene()
    sc.add_spheres(D, [[0, 0, 0]])
    a = critical_dt(Simulation(sc, dt=1e-6).model)
    sc.kn = 4e14
    b = critical_dt(Simulation(sc, dt=1e-6).model)
    assert a / b == pytest.approx(2.0)


def test_critical_step_is_set_by_the_largest_grains():
    """Under F = kn V A at a given relative overlap, k / m grows as d: a grain twice as large
    has a step 1/sqrt(2) as long, and a mixed scene gets the large grains' step."""
    def estimate(*ds):
        sc = Scene(gravity=(0, 0, 0))
        for i, d in enumerate(ds):
            sc.add_spheres(d, [[3 * i * 0.02, 0, 0]])
        return critical_dt(Simulation(sc, dt=1e-6).model)

    small, large = estimate(0.01, 0.01), estimate(0.02, 0.02)
    assert small / large == pytest.approx(np.sqrt(2), rel=1e-9)
    assert estimate(0.01, 0.02) == pytest.approx(large, rel=1e-12)


@pytest.mark.slow
def test_neighbour_overflow_is_reallocated_and_rerun():
    """Spheres falling into a heap gain neighbours: the list overflows, is reallocated and the
    chunk rerun; the result equals a run that never overflowed."""
    x = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(4), indexing="ij"), -1)
    x = x.reshape(-1, 3) * 1.6 * D + [0, 0, 0.6 * D]

    def build():
        sc = Scene(damping=0.3)
        sc.add_spheres(D, x)
        sc.add_box((-D, -D, 0), (6 * D, 6 * D, 20 * D))
        return Simulation(sc, dt=2e-5)
    logs, histories = [], []
    chunk_program = programs.chunk_program

    def spy(steps, caps, args, work):  # each chunk's springs and its list's slots
        histories.append((args[1].hist_ij.shape, args[2].idx.shape))
        return chunk_program(steps, caps, args, work)
    sim = build()
    sim.nbrs = sim.allocate_neighbours(sim.state.x, 0)  # no spare capacity: apart, there are no pairs
    assert sim.nbrs.idx.shape[1] == 0
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(programs, "chunk_program", spy)
        sim.run(3000, chunk=1000, log=logs.append)
    assert any("overflowed" in m for m in logs)
    # the springs are carried onto every new list at once: one program per list size, not two
    assert len(histories) > 3 and all(h == i for h, i in histories)
    ref = build()
    ref.nbrs = ref.allocate_neighbours(ref.state.x, 4000)
    ref.run(3000, chunk=1000, log=logs.append)
    np.testing.assert_allclose(np.asarray(sim.state.x), np.asarray(ref.state.x), atol=1e-12)


@pytest.fixture(autouse=True)
def x64():
    with jax.enable_x64(True):
        yield


@pytest.mark.slow
def test_restart_equals_the_uninterrupted_run(tmp_path):
    def build():
        sc = Scene(damping=0.2)
        sc.add_spheres(D, [[0, 0, 0.6 * D], [0.4 * D, 0.1 * D, 1.8 * D], [-0.3 * D, 0, 3.0 * D]],
                       velocities=[0.05, 0.0, 0.0])
        sc.add_wall((0, 0, 0), (0, 0, 1))
        return Simulation(sc, dt=2e-5)
    full = build()
    full.run(4000, chunk=1000)
    part = build()
    part.run(2000, chunk=1000)
    part.save(tmp_path / "ck")
    again = build()
    again.restore(tmp_path / "ck")
    assert int(again.state.step) == 2000
    again.run(2000, chunk=1000)
    for a, b in zip(jax.tree.leaves(full.state), jax.tree.leaves(again.state)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.abs(np.asarray(full.state.hist_w)).max() > 0  # friction history went through too


# 14-30 s to settle: every test on it is marked slow, so `make test-fast` never builds it
@pytest.fixture(scope="module")
def settled_grain():
    """A sand grain settled on a plane under gravity, with damping, on the `sand` nets' wall
    model (the default nets clip walls exactly)."""
    with jax.enable_x64(True):
        sc = Scene(damping=0.7, kt=1e9)
        sc.add_particles(sand(400), D, [[0, 0, 0.43 * D]])
        sc.add_wall((0, 0, 0), (0, 0, 1))
        sim = Simulation(sc, dt=1e-5, nets=pretrained("sand"))
        assert sim.model.pb_backend == "neural" and sim.model.pp_backend is None
        sim.run(30_000, chunk=10_000)
        return sim


@pytest.mark.slow
def test_neural_grain_resting_on_a_plane_carries_its_weight(settled_grain):
    s, m = settled_grain.state, float(settled_grain.model.mass[0])
    assert np.linalg.norm(np.asarray(s.v[0])) < 1e-4
    np.testing.assert_allclose(-float(s.walls.force[0, 2]), m * 9.81, rtol=1e-2)  # kn V A = m g


@pytest.mark.slow
def test_grain_on_a_gentle_incline_holds(settled_grain):
    """At 5 deg the settled grain neither slides (mu = 0.3: friction angle 16.7 deg) nor rolls
    over (its weight's line stays inside the contact). A stiff kt (1e9 N/m^3) keeps the stick
    spring's creep small; the paper's 1e5 N/m^3 gives kt A ~ 0.1 N/m for a 1 cm grain. This
    rounded grain rolls from about 10 deg (exact and neural alike); a sphere's rolling and
    sliding on inclines are in test_potential.py."""
    th = np.radians(5)
    sc = Scene(damping=0.0, kt=1e9, mu=0.3, gravity=(9.81 * np.sin(th), 0, -9.81 * np.cos(th)))
    sc.add_particles(sand(400), D, np.asarray(settled_grain.state.x), np.asarray(settled_grain.state.q))
    sc.add_wall((0, 0, 0), (0, 0, 1))
    sim = Simulation(sc, dt=1e-5, nets=pretrained("sand"))
    sim.state = settled_grain.state
    sim.run(20_000, chunk=10_000)  # 0.2 s
    assert abs(float(sim.state.x[0, 0] - settled_grain.state.x[0, 0])) < 1e-2 * D


@pytest.mark.slow
def test_friction_can_be_set_per_wall(settled_grain):
    """wall_mu given per wall acts on that wall: on the 5 deg incline the grain slides on a
    frictionless floor (x = g sin 5 deg t^2 / 2 = 0.43 d_eq in 0.1 s) and holds on a frictional
    one, whatever the friction of a wall it does not touch (a swapped index would swap the two)."""
    th = np.radians(5)
    moved = []
    for mus in ([0.0, 0.3], [0.3, 0.0]):  # floor, far wall
        sc = Scene(damping=0.0, kt=1e9, mu=0.3, wall_mu=mus,
                   gravity=(9.81 * np.sin(th), 0, -9.81 * np.cos(th)))
        sc.add_particles(sand(400), D, np.asarray(settled_grain.state.x),
                         np.asarray(settled_grain.state.q))
        sc.add_wall((0, 0, 0), (0, 0, 1))
        sc.add_wall((-0.5, 0, 0), (1, 0, 0))
        sim = Simulation(sc, dt=1e-5, nets=pretrained("sand"))  # the settled pose, at rest
        sim.run(10_000, chunk=10_000)
        moved.append(float(sim.state.x[0, 0] - settled_grain.state.x[0, 0]) / D)
    assert moved[0] == pytest.approx(0.43, rel=0.1) and abs(moved[1]) < 1e-2
    sc = Scene(wall_mu=[0.3, 0.3, 0.3])
    sc.add_particles(sand(400), D, [[0, 0, D]])
    sc.add_wall((0, 0, 0), (0, 0, 1))
    with pytest.raises(ValueError, match="one per wall"):
        Simulation(sc, dt=1e-5)


@pytest.mark.slow
def test_neural_and_exact_agree_on_a_two_grain_collision():
    """Two sand grains, frictionless and undamped: both backends conserve momentum to
    round-off; exact conserves energy to 1e-4, neural within 2 %; the rebounds agree."""
    res = {}
    for backend in ("exact", "neural"):
        sc = Scene(gravity=(0, 0, 0), damping=0.0, kt=0.0)
        sc.add_particles(sand(400), D, [[0, 0, 0], [1.1 * D, 0.1 * D, 0]],
                         velocities=[[0.2, 0, 0], [-0.2, 0, 0]])
        sim = Simulation(sc, dt=1e-5, backend=backend)
        assert sim.model.pp_backend == backend
        out = sim.run(3000, chunk=1000)
        assert out["contacts_pp"].max() == 1 and out["contacts_pp"][-1] == 0
        v = np.asarray(sim.state.v)
        np.testing.assert_allclose(v.sum(0), 0.0, atol=1e-15)
        e = out["kinetic"] + out["elastic"]
        assert abs(e[-1] / e[0] - 1) < (1e-4 if backend == "exact" else 2e-2)
        res[backend] = v[1]
    a, b = res["exact"], res["neural"]
    assert np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b) > 0.97
    assert np.linalg.norm(b) == pytest.approx(np.linalg.norm(a), rel=0.1)


@pytest.mark.slow
def test_step_vmaps_over_a_batch_of_scenes():
    """One compiled step over a batch of states (same model): equals stepping each alone."""
    from jaxdem.engine.step import step

    sims = []
    for k in range(3):
        sc = Scene(gravity=(0, 0, -9.81), damping=0.1)
        sc.add_spheres(D, [[0, 0, 0.55 * D], [0.3 * D, 0, 1.7 * D]], velocities=[0.02 * k, 0, -0.1])
        sc.add_wall((0, 0, 0), (0, 0, 1))
        sims.append(Simulation(sc, dt=2e-5))
    model = sims[0].model
    for s in sims:  # one neighbour list (same start positions) for the whole batch
        s.nbrs = sims[0].nbrs
    stack = lambda *a: jax.numpy.stack(a)  # noqa: E731
    states = jax.tree.map(stack, *[s.state for s in sims])
    nbrs = jax.tree.map(stack, *[s.nbrs for s in sims])
    batched = jax.jit(jax.vmap(lambda s, nb: step(model, s, nb)[:2], in_axes=(0, 0)))
    single = jax.jit(lambda s, nb: step(model, s, nb)[:2])
    for _ in range(300):
        states, nbrs = batched(states, nbrs)
        for s in sims:
            s.state, s.nbrs = single(s.state, s.nbrs)
    for k, s in enumerate(sims):
        np.testing.assert_allclose(np.asarray(states.x[k]), np.asarray(s.state.x), rtol=0, atol=1e-15)
    assert float(states.x[2, 0, 0]) > float(states.x[0, 0, 0])  # the scenes differ


@pytest.mark.slow
@pytest.mark.parametrize("backend,steps", [("neural", 12_000), ("exact", 12_000)])
def test_cli_drop_writes_metrics(backend, steps, tmp_path):
    """`jaxdem run drop`: two grains fall 3-8 mm onto the plane and land (0.12 s)."""
    import json

    from jaxdem.cli import main

    assert main(["run", "drop", "--backend", backend, "--n", "2", "--steps", str(steps),
                 "--out", str(tmp_path)]) == 0
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["backend"] == backend and m["n"] == 2 and m["steps"] == steps
    assert m["contacts_pb"] >= 2 and m["seconds"] > 0 and m["cundall"] > 0
    assert 0.35 * D < min(m["z"]) and max(m["z"]) < 0.7 * D  # on the plane, not through it


@pytest.mark.slow
def test_contacts_beyond_the_nets_training_range_are_counted_and_given_exact_geometry():
    """A soft, fast collision drives the grains' inner spheres into each other. Every such
    evaluation is counted and reported; the exact fallback resolves them (energy kept and the
    state equal to an exact run's), while the nets alone (fallback=None) extrapolate badly.
    The fallback's buffer starts empty: a gentle collision runs a program with no host call
    (which JAX's persistent cache keeps), the first deep step overflows it and its chunk is run
    again, as a run with the buffer sized from the start runs it."""
    def collide(backend, fallback, logs, capacity=None):
        sc = Scene(gravity=(0, 0, 0), kn=1e11, damping=0.0, kt=0.0)
        sc.add_particles(sand(400), D, [[0, 0, 0], [1.0 * D, 0, 0]],
                         velocities=[[2.0, 0, 0], [-2.0, 0, 0]])
        sim = Simulation(sc, dt=1e-6, backend=backend, fallback=fallback, capacity=capacity)
        out = sim.run(2000, chunk=1000, log=logs.append)
        e = out["kinetic"] + out["elastic"]
        return out["out_of_range"], np.max(np.abs(e / e[0] - 1)), np.asarray(sim.state.v[1])

    def host_calls() -> bool:  # the last chunk program run calls the host
        return "callback" in next(reversed(programs._CHUNKS.values())).as_text()

    logs = []
    deep, drift, v = collide("neural", "exact", logs)
    assert deep.sum() > 0 and deep[:50].sum() == 0  # none before the grains got close
    assert any("beyond the nets' training range" in m and "exact geometry" in m for m in logs)
    assert any("buffer overflow (fallback)" in m for m in logs) and host_calls()
    _, _, v_sized = collide("neural", "exact", [], capacity={"fallback": 16})
    np.testing.assert_allclose(v, v_sized, rtol=1e-8)  # round-off of other buffer sizes
    _, drift_exact, v_exact = collide("exact", "exact", [])
    assert drift < 5e-3 and drift_exact < 1e-4
    np.testing.assert_allclose(v, v_exact, atol=0.01 * np.linalg.norm(v_exact))
    _, drift_nets, _ = collide("neural", None, logs)
    assert drift_nets > 10 * drift and "extrapolate" in logs[-1]
    gentle = Simulation(Scene(gravity=(0, 0, 0)).add_particles(
        sand(400), D, [[0, 0, 0], [1.0 * D, 0, 0]], velocities=[[0.05, 0, 0], [-0.05, 0, 0]]), dt=1e-5)
    assert gentle.run(2000, chunk=1000, log=logs.append)["out_of_range"].sum() == 0
    assert gentle.capacity["fallback"] == 0 and not host_calls()


def test_servo_wall_holds_its_target_stress_and_a_removed_wall_lets_go():
    """A sphere squeezed between a floor and a servo lid reaches the lid's target force; once
    the side gate is removed a sphere pressed against it is free to leave."""
    target, area = 500.0, D ** 2  # Pa, m^2: 0.05 N on the lid
    sc = Scene(gravity=(0, 0, 0), damping=0.7)
    sc.add_spheres(D, [[0, 0, 0.5 * D]])
    sc.add_wall((0, 0, 0), (0, 0, 1))
    sc.add_wall((0, 0, 1.02 * D), (0, 0, -1), servo_stress=target, servo_area=area, servo_gain=2e-4)
    sim = Simulation(sc, dt=1e-5)
    sim.run(60_000, chunk=20_000)
    lid = -float(np.dot(np.asarray(sim.state.walls.force[1]), [0, 0, -1]))
    assert lid == pytest.approx(target * area, rel=1e-2)
    np.testing.assert_allclose(float(sim.state.walls.force[0, 2]), -target * area, rtol=1e-2)

    sc = Scene(gravity=(9.81, 0, 0), damping=0.0, kt=0.0)
    sc.add_spheres(D, [[-0.5 * D, 0, 0]])
    sc.add_wall((0, 0, 0), (-1, 0, 0))  # a gate at x = 0 holding the sphere against gravity
    sim = Simulation(sc, dt=1e-5)
    sim.run(5000, chunk=5000)
    assert abs(float(sim.state.x[0, 0]) + 0.5 * D) < 0.05 * D  # held
    sim.remove_wall(0)
    out = sim.run(5000, chunk=5000)
    assert out["contacts_pb"][-1] == 0 and float(sim.state.v[0, 0]) > 0.3  # falling freely


@pytest.mark.slow
def test_mixed_sizes_and_shapes_exact_backend():
    """A small sand grain hits a large bolt (two species, one pair kind a < b): the exact
    backend resolves it once per pair, equal and opposite, and conserves energy undamped."""
    from jaxdem.shapes import bolt

    sc = Scene(gravity=(0, 0, 0), damping=0.0, kt=0.0)
    sc.add_particles(bolt(1000), 2 * D, [[2.9 * D, 0.05 * D, 0]], velocities=[[-0.1, 0, 0]])
    sc.add_particles(sand(400), D, [[0, 0, 0]], velocities=[[0.3, 0, 0]])
    sim = Simulation(sc, dt=1e-5, backend="exact")
    assert np.asarray(sim.model.species).tolist() == [0, 1]
    out = sim.run(4000, chunk=1000)
    assert out["contacts_pp"].max() == 1 and out["contacts_pp"][-1] == 0
    m, v = np.asarray(sim.model.mass), np.asarray(sim.state.v)
    np.testing.assert_allclose((m[:, None] * v).sum(0), m @ np.array([[-0.1, 0, 0], [0.3, 0, 0]]),
                               atol=1e-15)
    e = out["kinetic"] + out["elastic"]
    assert abs(e[-1] / e[0] - 1) < 1e-4
    assert v[1, 0] < 0.3 - 0.05  # the small grain bounced off


def test_mixed_sphere_sizes_conserve_energy():
    sc = Scene(gravity=(0, 0, 0), kt=0.0, damping=0.0)
    sc.add_spheres(2 * D, [[0, 0, 0]])
    sc.add_spheres(D, [[1.55 * D, 0.2 * D, 0]], velocities=[[-0.5, 0, 0]])
    sim = Simulation(sc, dt=1e-6)
    out = sim.run(20_000, chunk=5000)
    assert out["contacts_pp"].max() == 1 and out["contacts_pp"][-1] == 0
    e = energy(out)
    assert np.max(np.abs(e / e[0] - 1)) < 1e-4
    m, v = np.asarray(sim.model.mass), np.asarray(sim.state.v)
    np.testing.assert_allclose((m[:, None] * v).sum(0), [-0.5 * m[1], 0, 0], atol=1e-15)


def test_neural_backend_names_a_missing_pair_kind():
    sc = Scene()
    sc.add_particles(sand(400), D, [[0, 0, 0]])
    sc.add_particles(sand(400), 2 * D, [[3 * D, 0, 0]])
    with pytest.raises(ValueError, match="`jaxdem nets build sand --scale-b 2 --out DIR`"):
        Simulation(sc, dt=1e-5)


@pytest.mark.slow
def test_triaxial_stress_path_isotropic_then_constant_axial_velocity():
    """A servo box of 64 spheres: isotropic 100 kPa on every face (the fixed floor carries it by
    equilibrium), then the top wall moves down at constant speed while the lateral servos keep
    100 kPa and the axial stress rises. At the paper's printed k_t (friction barely mobilised)
    the lateral servos hold 100 kPa to 3 % throughout."""
    rng = np.random.default_rng(0)
    g = np.stack(np.meshgrid(*[np.arange(4)] * 3, indexing="ij"), -1).reshape(-1, 3) * D + 0.5 * D
    sc = Scene.paper(gravity=(0, 0, 0), mu=0.3, damping=0.7)
    sc.add_box((0, 0, 0), (4.3 * D,) * 3, top=True, servo_stress=1e5, servo_gain=2e-6)
    sc.add_spheres(D, g + rng.uniform(-0.02, 0.02, g.shape) * D)
    sim = Simulation(sc, dt=1e-5)
    sim.run(10_000, chunk=2000)
    np.testing.assert_allclose(sim.wall_stress(), 1e5, rtol=0.02)
    sim.set_wall(5, velocity=(0, 0, -0.02))
    axial = []
    for _ in range(5):
        sim.run(2000, chunk=2000)
        s = sim.wall_stress()
        np.testing.assert_allclose(s[:4], 1e5, rtol=0.03)
        axial.append(s[5])
    assert np.all(np.diff(axial) > 0) and axial[-1] > 1.5e5
    assert float(sim.state.walls.v[5, 2]) == -0.02 and float(sim.state.walls.v[1, 0]) != 0


@pytest.mark.slow
def test_cli_bench_cundall_prints_json_and_caches_the_packing(capsys):
    """`jaxdem bench cundall`: the packed state is read once (the shipped packing, shared with
    the other users of this packing in the suite), the timed steps exclude compilation, and the
    figures are consistent: cundall = steps x n / seconds."""
    import json

    from jaxdem.cli import main
    from jaxdem.scenes.packed import packed_grains

    stamps = []
    for backend in ("neural", "exact"):
        assert main(["bench", "cundall", "--backend", backend, "--n", "60", "--side", "0.04",
                     "--steps", "3", "--json"]) == 0
        m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        assert {"backend", "n", "vertices", "steps", "seconds", "cundall", "contacts_per_particle",
                "compile_seconds"} <= set(m)
        assert m["backend"] == backend and m["n"] == 60 and m["steps"] == 3
        assert m["cundall"] == pytest.approx(3 * 60 / m["seconds"])
        assert m["wall_contacts"] >= 20 and m["contacts_per_particle"] > 0.5  # settled on the floor
        path = Path(packed_grains(n=60, side=0.04, log=lambda *_: None)["path"])
        stamps.append((path, path.stat().st_mtime_ns))
    assert stamps[0] == stamps[1]  # not made again for the second backend


@pytest.mark.slow
def test_packed_large_grains_are_the_reference_packing_scaled():
    """Grains of d_eq 0.1 m (the vertex sweep's) get the 1 cm packing of a box scaled alike,
    scaled by 10: settled on the floor of their box, not launched (a 10 cm settling from
    overlapping starts once flew off at 20 m/s), and the one cache entry serves both sizes.
    The packing is the suite's shared 60 grains in a 4 cm box (shipped)."""
    from jaxdem.scenes.packed import packed_grains, packed_simulation, similar_kn

    small = packed_grains(n=60, d_eq=0.01, side=0.04, log=lambda *_: None)
    entries = set(Path(small["path"]).parent.glob("packed_*.npz"))
    large = packed_grains(n=60, d_eq=0.1, side=0.4, log=lambda *_: None)
    np.testing.assert_array_equal(large["x"], 10 * small["x"])
    np.testing.assert_array_equal(large["q"], small["q"])
    assert large["path"] == small["path"] and set(Path(small["path"]).parent.glob("packed_*.npz")) == entries
    x = large["x"]
    assert large["side"] == 0.4 and np.all((x[:, :2] > 0) & (x[:, :2] < 0.4))
    assert 0 < x[:, 2].min() < 0.1 and x[:, 2].max() < 0.5  # 16 a layer: four layers, on the floor
    # under the similar kn (1e12 at 10 cm) the scaled packing stays at rest at the paper's dt
    # 1e-4 s; at 1e14 its overlaps would launch the grains
    sim = packed_simulation("neural", 60, 400, 1, dt=1e-4, d_eq=0.1, side=0.4)
    assert float(sim.model.kn) == pytest.approx(similar_kn(0.1)) == pytest.approx(1e12)
    out = sim.run(300, chunk=300, log=lambda *_: None)
    assert out["max_speed"].max() < 0.2 and out["contacts_pp"][-1] > 30


def test_a_large_packing_tiles_copies_of_a_simulated_one():
    """Beyond the grains a packing is simulated with, copies of a smaller simulated packing
    fill the box side by side: 240 grains in an 8 cm box are 2 x 2 copies of the suite's 60
    grains in 4 cm, each shifted by one box, inside the walls, the copies meeting without
    deep overlaps (no two centres closer than half a grain); the box side that keeps the
    2400-grain packing's height grows as sqrt(n)."""
    from jaxdem.scenes.packed import default_side, packed_grains, tiled

    base = packed_grains(n=60, side=0.04, log=lambda *_: None)
    big = tiled(240, 0.01, 0.08, limit=60, log=lambda *_: None)
    x = big["x"]
    assert x.shape == (240, 3) and big["side"] == 0.08 and big["path"] == base["path"]
    for k, shift in enumerate([(0, 0), (0, 0.04), (0.04, 0), (0.04, 0.04)]):
        np.testing.assert_allclose(x[60 * k: 60 * (k + 1)], base["x"] + [*shift, 0], atol=1e-15)
    np.testing.assert_array_equal(big["q"][60:120], base["q"])
    assert np.all((x[:, :2] > 0) & (x[:, :2] < 0.08))
    gaps = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.eye(240)
    assert gaps.min() > 0.005
    fewer = tiled(237, 0.01, 0.08, limit=60, log=lambda *_: None)["x"]  # the 3 highest dropped
    assert len(fewer) == 237 and fewer[:, 2].max() <= np.sort(x[:, 2])[236]
    assert default_side(2400) == 0.1 and default_side(9600) == pytest.approx(0.2)


def test_shipped_packings_are_the_cache_entries_of_their_inputs():
    """Each shipped packing is the cache file `packed_grains` would write for the inputs it
    records (its name is their hash), of that many grains inside that box, resting on its
    floor; `packed_grains` reads it before the cache."""
    import hashlib
    import json

    from jaxdem.scenes.packed import SHIPPED, packed_grains
    files = sorted(SHIPPED.glob("packed_*.npz"))
    assert len(files) >= 3
    for f in files:
        z = np.load(f)
        key = json.loads(str(z["key"]))
        assert f.name == f"packed_{hashlib.sha1(str(z['key']).encode()).hexdigest()[:12]}.npz"
        x, side = z["x"], float(z["side"])
        assert x.shape == (key["n"], 3) and z["q"].shape == (key["n"], 4) and side == key["side"]
        assert np.all((x[:, :2] > 0) & (x[:, :2] < side)) and 0 < x[:, 2].min() < key["d_eq"]
        got = packed_grains(n=key["n"], side=side, d_eq=key["d_eq"], log=lambda *_: None,
                            grain=key.get("grain", "sand"))
        assert Path(got["path"]) == f and np.array_equal(got["x"], x)


def test_elongated_grains_start_inside_the_box_without_overlapping():
    """Grains other than sand start stacked in columns with random orientations: inside the
    box, above its floor, and no two of them overlapping, by manifold3d's Boolean intersection
    of the posed meshes (the placement asks the project's exact contact instead; without that
    check this placement overlaps by 7 % of a grain's volume)."""
    import manifold3d as m3

    from jaxdem.scenes.packed import _placed_grains
    from jaxdem.shapes import bolt

    grain, d, side, n = bolt(1000), 0.01, 0.04, 27
    x, q = _placed_grains(n, grain, d, side, np.random.default_rng(3))
    posed = [x[i] + d * grain.vertices @ np.asarray(quat_to_matrix(q[i])).T for i in range(n)]
    meshes = [m3.Manifold(m3.Mesh(vert_properties=np.asarray(v, np.float32),
                                  tri_verts=grain.faces.astype(np.uint32))) for v in posed]
    assert all(v[:, :2].min() > 0 and v[:, :2].max() < side and v[:, 2].min() > 0 for v in posed)
    assert np.allclose(np.linalg.norm(q, axis=1), 1.0) and len({tuple(r) for r in q}) == n
    worst = max((meshes[i] ^ meshes[j]).volume() for i in range(n) for j in range(i))
    assert worst == 0.0
    assert x[:, 2].max() > 2 * d  # stacked: nine columns of three in a 4 cm box


@pytest.mark.slow
def test_settling_in_legs_resumes_where_an_uninterrupted_run_ends(tmp_path):
    """A packing's settling checkpointed after each run of 1000 steps: stopped after one and
    called again, it resumes from the checkpoint and ends where two runs in one call end."""
    from jaxdem.scenes.packed import _settle_grains

    k = np.arange(8)
    x = np.c_[(k % 2 + 0.5) * 0.0105, (k // 2 % 2 + 0.5) * 0.0105, (k // 4 + 0.5) * 0.0105]
    q = np.tile([1.0, 0.0, 0.0, 0.0], (8, 1))
    logs = []
    whole = _settle_grains(x, q, 0.01, 0.025, logs.append, chunks=2)
    _settle_grains(x, q, 0.01, 0.025, logs.append, chunks=1, folder=tmp_path)
    again = _settle_grains(x, q, 0.01, 0.025, logs.append, chunks=2, folder=tmp_path)
    assert any("resumed at t = 0.010 s" in m for m in logs)
    assert sum("grains: t = 0.020 s" in m for m in logs) == 2  # the resumed call ran its leg
    for a, b in zip(again, whole):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-9)


@pytest.mark.slow
def test_a_packing_not_shipped_is_made_settled_and_cached(tmp_path, monkeypatch):
    """Spheres rain into the box, grains replace them and settle under the sand nets; the
    result is written to the cache once and read back from it."""
    from jaxdem.scenes.packed import packed_grains

    monkeypatch.setenv("JAXDEM_CACHE", str(tmp_path))
    logs = []
    made = packed_grains(n=8, side=0.025, log=logs.append)
    assert Path(made["path"]).parent == tmp_path and any("settled" in m for m in logs)
    x = made["x"]
    assert np.all((x[:, :2] > 0) & (x[:, :2] < 0.025)) and 0 < x[:, 2].min() < 0.01
    assert x[:, 2].max() < 0.03  # two layers of four: settled, not launched
    gaps = np.linalg.norm(x[:, None] - x[None], axis=-1) + np.eye(8)
    assert gaps.min() > 0.005  # no grain inside another
    stamp = Path(made["path"]).stat().st_mtime_ns
    again = packed_grains(n=8, side=0.025, log=logs.append)
    assert np.array_equal(again["x"], x) and Path(again["path"]).stat().st_mtime_ns == stamp


@pytest.mark.slow
def test_tangential_springs_follow_their_pairs_across_neighbour_rebuilds():
    """Springs are stored per neighbour slot and carried by pair: a frictional cloud gives the
    same trajectory with a small skin (frequent rebuilds, slots reshuffled) as with a large one."""
    from jaxdem.engine.step import carry_history

    rng = np.random.default_rng(5)
    grid = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3) * 1.01 * D
    v0, w0 = rng.normal(0, 0.2, (27, 3)), rng.normal(0, 40, (27, 3))
    runs = []
    for skin in (0.01 * D, 0.5 * D):
        sc = Scene(gravity=(0, 0, 0), kn=1e14, kt=1e9, mu=0.5, damping=0.0)
        sc.add_spheres(D, grid, velocities=v0, omegas=w0)
        sim = Simulation(sc, dt=2e-6, skin=skin)
        rebuilt = []
        for _ in range(4):
            ref = np.asarray(sim.nbrs.reference_position)
            out = sim.run(500, chunk=500)
            rebuilt.append(not np.array_equal(ref, np.asarray(sim.nbrs.reference_position)))
        assert out["contacts_pp"].max() >= 5 and np.abs(np.asarray(sim.state.hist_f)).max() > 0
        runs.append((sim, rebuilt))
    (small, rb_small), (large, rb_large) = runs
    assert any(rb_small) and not any(rb_large)
    np.testing.assert_allclose(np.asarray(small.state.x), np.asarray(large.state.x), atol=1e-13)
    np.testing.assert_allclose(np.asarray(small.state.v), np.asarray(large.state.v), atol=1e-10)
    # direct: a permuted slot list with a new pair keeps every spring with its pair
    s = large.state
    live = np.flatnonzero(np.abs(np.asarray(s.hist_f)).sum(1) > 0)
    idx = np.asarray(s.hist_ij)[:, live]
    perm = rng.permutation(len(live))
    new = np.concatenate([idx[:, perm], [[26], [27]]], axis=1)  # (26, pad): padding slot
    moved = carry_history(s, jax.numpy.asarray(new), 27)
    np.testing.assert_array_equal(np.asarray(moved.hist_f)[:-1], np.asarray(s.hist_f)[live][perm])
    assert not np.asarray(moved.hist_f)[-1].any()


def test_a_particle_behind_a_wall_is_refused_by_name():
    sc = Scene(gravity=(0, 0, -9.81))
    sc.add_box((0, 0, 0), (0.1, 0.1, 0.1), top=True)
    sc.add_spheres(0.01, [[0.05, 0.05, 0.05], [0.05, 0.05, 0.13]])
    with pytest.raises(ValueError, match=r"particle 1 starts behind wall 5 .* 0\.03 m beyond"):
        Simulation(sc, dt=1e-5)
    inside = Scene(gravity=(0, 0, -9.81))
    inside.add_box((0, 0, 0), (0.1, 0.1, 0.1), top=True)
    inside.add_spheres(0.01, [[0.05, 0.05, 0.05], [0.05, 0.05, 0.09]])
    Simulation(inside, dt=1e-5)  # the same scene inside its box builds


@pytest.mark.parametrize("how,message", [
    ("run", "speed above 100.0 m/s at step 1 .particle 1"),
    ("rollout", "speed above 100.0 m/s after a rollout of 2000 steps")])
def test_a_blow_up_that_leaves_the_domain_is_reported_not_followed(how, message):
    """Grains launched out of the neighbour-list domain by a blow-up raise at once, in a run and
    while a rollout is sized; the domain is not grown after them (growing it for a 100 m/s grain
    asked for 23 GB at paper size)."""
    sc = Scene(gravity=(0, 0, 0))
    sc.add_spheres(0.01, [[0.0, 0.0, 0.0], [0.03, 0.0, 0.0]], velocities=[[0, 0, 0], [500.0, 0, 0]])
    with jax.enable_x64(True):
        sim = Simulation(sc, dt=1e-5)
        before = np.copy(sim.domain[1] - sim.domain[0])
        with pytest.raises(SimulationError, match=message):
            if how == "run":
                sim.run(2000, chunk=2000, log=lambda *_: None)  # 500 m/s: 10 m out in the chunk
            else:
                sim.rollout(2000, log=lambda *_: None)
        assert np.array_equal(sim.domain[1] - sim.domain[0], before)


def test_scene_defaults_are_the_scenarios_and_the_paper_one_call_away():
    """`Scene()` has the material the scenarios run with (k_t 3e9 N/m^3, mu 0.3, the paper's kn
    and damping); `Scene.paper()` the paper's printed k_t = 1e5, other fields as given."""
    from scenarios.common import MATERIAL

    sc = Scene()
    assert (sc.kt, sc.mu, sc.kn, sc.damping) == (MATERIAL["kt"], MATERIAL["mu"], 1e14, 0.7)
    assert MATERIAL["kt"] == 3e9
    paper = Scene.paper(damping=0.2)
    assert (paper.kt, paper.mu, paper.kn, paper.damping) == (1e5, 0.3, 1e14, 0.2)
