"""The extension points through the public API: a geometry kernel, a contact-law part and a
wall controller registered by a user; the contact rows a step returns; the compile cache's key
and the compile effort."""

from __future__ import annotations

from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.contact import sphere as sphere_geometry
from jaxdem.contact.kernels import KERNELS, PairBatch, kernel
from jaxdem.contact.rows import geometry
from jaxdem.engine import Scene, Simulation, law, walls
from jaxdem.shapes import sand, sphere

D = 0.01


@kernel("toy_spheres")
@dataclass(frozen=True)
class ToySpheres:
    """Mesh particles seen as spheres of their d_eq: a geometry kernel written outside the engine."""

    buffers: tuple[str, ...] = ()
    differentiable: bool = True
    label: str = ""

    @classmethod
    def for_pair(cls, species_a, species_b, label: str) -> "ToySpheres":
        return cls(label=label)

    def rows(self, params, b: PairBatch, caps):
        g = sphere_geometry.sphere_pair(b.x_a, b.x_b, 0.5 * b.d_a, 0.5 * b.d_b)
        return geometry(np.arange(b.mask.shape[0]), g["flag"] & b.mask, g["volume"], g["area"],
                        g["normal"], g["point"]), {}


def _collision(add, backend: str, law_parts=law.DEFAULT):
    sc = Scene(gravity=(0, 0, 0), kn=1e14, damping=0.0, law=law_parts)
    add(sc, [[0.0, 0, 0], [1.02 * D, 0, 0]], [[0.2, 0, 0], [-0.2, 0, 0]])
    sim = Simulation(sc, dt=1e-6, backend=backend)
    out = sim.run(6000, chunk=2000, log=lambda *_: None)
    return sim, out


@pytest.mark.slow
def test_a_registered_kernel_runs_a_scene_like_the_built_in_one():
    """Two mesh spheres through the toy kernel collide as analytic spheres do: the same
    trajectory, momentum kept, the bounce elastic."""
    assert KERNELS["toy_spheres"] is ToySpheres
    mesh = sphere(400)
    with jax.enable_x64(True):
        toy, out = _collision(lambda sc, x, v: sc.add_particles(mesh, D, x, velocities=v), "toy_spheres")
        ref, _ = _collision(lambda sc, x, v: sc.add_spheres(D, x, velocities=v), "auto")
    assert toy.model.table.pair == (ToySpheres(),)
    assert out["contacts_pp"].max() == 1 and out["contacts_pp"][-1] == 0  # they met and parted
    v = np.asarray(toy.state.v)
    np.testing.assert_allclose(v.sum(0), 0.0, atol=1e-14)
    np.testing.assert_allclose(v[:, 0], [-0.2, 0.2], rtol=1e-3)  # elastic: velocities swapped
    np.testing.assert_allclose(np.asarray(toy.state.x), np.asarray(ref.state.x), rtol=0, atol=1e-12)


def test_an_unknown_backend_names_the_choices():
    sc = Scene()
    sc.add_particles(sphere(400), D, [[0, 0, 0], [2 * D, 0, 0]])
    with pytest.raises(ValueError, match="unknown backend 'nope'.*toy_spheres"):
        Simulation(sc, dt=1e-6, backend="nope")


@law.part("frictionless")
def _frictionless(c: law.Contact, f: law.Force) -> law.Force:
    """A law part registered by a user: no tangential force."""
    return f._replace(ft=0.0 * f.ft)


def _sliding_sphere(law_parts, mu: float):
    sc = Scene(gravity=(0, 0, -9.81), kn=1e14, kt=3e9, mu=mu, damping=0.0, law=law_parts)
    sc.add_spheres(D, [[0, 0, 0.4995 * D]], velocities=[[0.05, 0, 0]])
    sc.add_wall((0, 0, 0), (0, 0, 1))
    sim = Simulation(sc, dt=2e-6)
    sim.run(2000, chunk=1000, log=lambda *_: None)
    return sim


def test_law_parts_compose_and_report_their_energy():
    """A sphere sliding on a floor: friction slows it; a registered part that removes the
    tangential force leaves it sliding as mu = 0 does; the normal part's energy is kn V^2 / 2 and
    the spring's |F_t|^2 / (2 kt A), per contact row."""
    with jax.enable_x64(True):
        rough = _sliding_sphere(law.DEFAULT, 0.5)
        smooth = _sliding_sphere(law.DEFAULT, 0.0)
        toy = _sliding_sphere(law.DEFAULT + ("frictionless",), 0.5)
    assert float(rough.state.v[0, 0]) < 0.95 * 0.05  # friction brakes it (it starts to roll)
    assert float(smooth.state.v[0, 0]) == pytest.approx(0.05, rel=1e-9)
    np.testing.assert_allclose(np.asarray(toy.state.v), np.asarray(smooth.state.v), atol=1e-12)
    c = rough.contacts()["pb"]
    assert len(c["fn"]) == 1 and set(c["energy"]) == {"normal", "tangential", "coulomb"}
    r = rough.rows["pb"]
    live = np.asarray(r.live)
    vol, area = np.asarray(r.geo.volume)[live], np.asarray(r.geo.area)[live]
    np.testing.assert_allclose(c["energy"]["normal"], 0.5 * 1e14 * vol ** 2, rtol=1e-12)
    np.testing.assert_allclose(c["energy"]["tangential"],
                               np.sum(c["ft"] ** 2, 1) / (2 * 3e9 * area), rtol=1e-12)
    assert c["energy"]["tangential"][0] > 0 and c["energy"]["coulomb"][0] == 0
    np.testing.assert_allclose(c["fn"], 1e14 * vol * area, rtol=1e-12)
    with pytest.raises(ValueError, match="unknown contact-law part.*'sticky'"):
        _sliding_sphere(("normal", "sticky"), 0.3)


@pytest.mark.slow
def test_the_step_returns_the_rows_a_fresh_evaluation_would_give():
    """contacts() reads the rows of the last step: they are the geometry of the final state (a
    fresh evaluation of it gives the same bodies, normals, points and normal forces)."""
    from jaxdem.engine.step import evaluate

    rng = np.random.default_rng(2)
    grid = np.stack(np.meshgrid(*[np.arange(3)] * 3, indexing="ij"), -1).reshape(-1, 3) * 1.01 * D
    with jax.enable_x64(True):
        sc = Scene(gravity=(0, 0, 0), kn=1e14, kt=1e9, mu=0.5, damping=0.0)
        sc.add_spheres(D, grid, velocities=rng.normal(0, 0.2, (27, 3)))
        sim = Simulation(sc, dt=2e-6)
        sim.run(700, chunk=700, log=lambda *_: None)
        got = sim.contacts()["pp"]
        _, rows = jax.jit(evaluate, static_argnums=3)(sim.model, sim.state, sim.nbrs, sim.caps)
    r = rows["pp"]
    live = np.asarray(r.live)
    assert 3 <= live.sum() == len(got["fn"])
    for key, fresh in (("i", r.i), ("j", r.j), ("normal", r.geo.normal), ("point", r.geo.point),
                       ("fn", r.fn)):
        np.testing.assert_array_equal(got[key], np.asarray(fresh)[live])


def test_a_per_wall_friction_after_a_scalar_one_compiles_anew():
    """set_material(wall_mu=[...]) after a run with one wall friction changes the Model's
    structure: the runner compiles for it instead of reusing the scalar's program, and the
    per-wall value acts (the floor becomes frictional, the side wall stays smooth)."""
    with jax.enable_x64(True):
        sc = Scene(gravity=(0, 0, -9.81), kn=1e14, kt=3e9, mu=0.5, damping=0.0, wall_mu=0.0)
        sc.add_spheres(D, [[0.0, 0, 0.4995 * D]], velocities=[[0.05, 0, 0]])
        sc.add_wall((0, 0, 0), (0, 0, 1))
        sc.add_wall((0.2, 0, 0), (-1, 0, 0))
        sim = Simulation(sc, dt=2e-6)
        sim.run(500, chunk=500, log=lambda *_: None)
        v0 = float(sim.state.v[0, 0])
        assert v0 == pytest.approx(0.05, rel=1e-6)  # frictionless floor: still sliding
        before = sim.compile_seconds
        sim.set_material(wall_mu=[0.5, 0.0])
        sim.run(2000, chunk=500, log=lambda *_: None)
    assert float(sim.state.v[0, 0]) < 0.9 * v0
    assert sim.compile_seconds > before  # a new program, not the scalar friction's


@walls.controller("oscillate")
def _oscillate(w: walls.Walls, ws: walls.WallState, t) -> jax.Array:
    """A wall controller registered by a user: v = A cos(omega t) along the normal."""
    return (w.params[:, 0] * jnp.cos(w.params[:, 1] * t))[:, None] * w.normal


def test_a_registered_wall_controller_moves_its_wall():
    """A floor driven by the toy controller follows x = A / omega sin(omega t) (to the step's
    first-order error), while a prescribed wall beside it stays put; an unknown controller is
    refused by name."""
    amp, omega, dt = 0.01, 2 * np.pi * 50, 1e-5
    sc = Scene(gravity=(0, 0, 0))
    sc.add_spheres(D, [[0, 0, 0.1]])
    sc.add_wall((0, 0, 0), (0, 0, 1), controller="oscillate", params=(amp, omega))
    sc.add_wall((0, 0, 0.5), (0, 0, -1))
    with jax.enable_x64(True):
        sim = Simulation(sc, dt=dt)
        sim.run(500, chunk=500, log=lambda *_: None)  # a quarter period
    x = np.asarray(sim.state.walls.x)
    assert x[0, 2] == pytest.approx(amp / omega, abs=amp * dt)
    assert x[1].tolist() == [0.0, 0.0, 0.5]
    bad = Scene()
    bad.add_spheres(D, [[0, 0, 0.1]])
    bad.add_wall((0, 0, 0), (0, 0, 1), controller="wobble")
    with pytest.raises(ValueError, match="unknown wall controller.*wobble.*oscillate"):
        Simulation(bad, dt=dt)


def test_a_second_simulation_of_a_scene_compiles_nothing_and_runs_alike():
    """Simulations of equal scenes share the process's compiled programs (their neighbour
    functions are one object); the one that borrowed its program runs exactly as one that
    compiled its own with fresh neighbour functions."""
    from jaxdem.engine import programs

    def run():
        with jax.enable_x64(True):
            sc = Scene(gravity=(0, 0, -9.81), kn=1e14, kt=3e9, mu=0.5, damping=0.0)
            sc.add_spheres(D, [[0.0, 0, 0.6 * D], [0.3 * D, 0.1 * D, 1.7 * D]])
            sc.add_wall((0, 0, 0), (0, 0, 1))
            sim = Simulation(sc, dt=2e-6)
            sim.run(600, chunk=300, log=lambda *_: None)
            return sim

    a, b = run(), run()
    assert a.compile_seconds > 0 and b.compile_seconds == 0
    assert b._nbr_fn is a._nbr_fn
    programs._CHUNKS.clear()
    programs.neighbour_fns.cache_clear()
    own = run()  # its own neighbour functions and program
    assert own.compile_seconds > 0 and own._nbr_fn is not a._nbr_fn
    for s in (a, b):
        np.testing.assert_array_equal(np.asarray(s.state.x), np.asarray(own.state.x))
        np.testing.assert_array_equal(np.asarray(s.state.v), np.asarray(own.state.v))


def test_a_short_run_compiled_fast_agrees_with_the_optimised_program():
    """A run of few grain-steps (few by its kernels' family) is compiled for compile speed
    (`engine.effort`); the program compiled ahead of time for execution gives the same
    trajectory to round-off."""
    from jaxdem.engine import effort

    def sim():
        sc = Scene(gravity=(0, 0, -9.81), kn=1e14, kt=3e9, mu=0.5, damping=0.1)
        sc.add_spheres(D, [[0.0, 0, 0.6 * D], [0.3 * D, 0.1 * D, 1.7 * D], [0, 0.9 * D, 0.8 * D]],
                       velocities=[[0.05, 0, 0], [0, 0, 0], [0, -0.1, 0]])
        sc.add_wall((0, 0, 0), (0, 0, 1))
        return Simulation(sc, dt=2e-6)

    steps = 1500
    assert effort.options(steps * 3) == effort.FAST and effort.options(None) is None
    with jax.enable_x64(True):
        spheres = sim().model  # the threshold is the kernels' family's: spheres' is the nets' x 50
        assert effort.options(2e5, spheres) == effort.FAST and effort.options(2e5) is None
        assert effort.options(1e7, spheres) is None
        grain = Scene().add_particles(sand(400), D, [[0.0, 0.0, 0.6 * D]]).add_wall((0, 0, 0), (0, 0, 1))
        exact = Simulation(grain, dt=1e-6, backend="exact", workers=1).model
        assert effort.options(None, exact) == effort.FAST  # steps as fast either way: always fast
        fast = sim()
        fast.run(steps, chunk=steps, log=lambda *_: None)  # compiled fast
        opt = sim()
        assert opt.compile(steps) > 0  # ahead of time: a second, optimised program
        opt.run(steps, chunk=steps, log=lambda *_: None)  # runs it
        from jaxdem.engine import programs

        sim().run(7, chunk=7, log=lambda *_: None, work=1e9)  # a few steps of a long run
        assert [fast for (key, fast) in programs._CHUNKS if key[0] == 7] == [False]
    assert int(fast.state.step) == int(opt.state.step) == steps
    np.testing.assert_allclose(np.asarray(fast.state.x), np.asarray(opt.state.x), rtol=0, atol=1e-15)
    np.testing.assert_allclose(np.asarray(fast.state.v), np.asarray(opt.state.v), rtol=1e-9, atol=1e-15)
