"""Incremental exact geometry: tolerance 0 is the exact backend; a re-evaluated pair equals a
fresh exact evaluation; between evaluations the volume follows its expansion; a separated pair
is evaluated before its meshes can touch; the expansion keeps a collision's energy."""

from dataclasses import replace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.contact.kernels import ExactPair, IncrementalExact, PairBatch
from jaxdem.engine import Scene, Simulation
from jaxdem.geometry import exact_pair_contact
from jaxdem.rotations import axis_angle_to_quat
from jaxdem.shapes import sand

SHAPE = sand(400)
KINDS = ((SHAPE, SHAPE, 1.0),)


def _batch(xb, qb) -> PairBatch:
    """One pair, A at the origin unrotated (d_eq 1), B at xb with orientation qb."""
    one = lambda a: jnp.asarray(a, jnp.float64)[None]  # noqa: E731
    return PairBatch(mask=jnp.ones(1, bool), kind=jnp.zeros(1, jnp.int32), x_a=jnp.zeros((1, 3)),
                     q_a=jnp.array([[1.0, 0, 0, 0]]), x_b=one(xb), q_b=one(qb),
                     d_a=jnp.ones(1), d_b=jnp.ones(1), deep=jnp.zeros(1, bool))


def _exact(xb, qb) -> dict:
    g, _ = ExactPair(KINDS, workers=1).rows(None, _batch(xb, qb), {"candidates": 1})
    return {"live": bool(g.live[0]), "volume": float(g.volume[0]), "area": float(g.area[0])}


def _walk(poses, tol):
    """The incremental kernel along a sequence of poses: per pose (live, volume, area, refreshed)."""
    kern = IncrementalExact(KINDS, tol, workers=1)
    mem, out = kern.init_memory(1, jnp.float64), []
    for xb, qb in poses:
        g, stats, mem = kern.rows(None, _batch(xb, qb), {"refresh": 1, "contacts": 1}, mem)
        out.append({"live": bool(g.live[0]), "volume": float(g.volume[0]),
                    "area": float(g.area[0]), "refreshed": int(stats["refreshed"])})
    return out


def test_a_re_evaluated_pair_equals_a_fresh_exact_evaluation():
    q0 = np.array([1.0, 0, 0, 0])
    q1 = np.asarray(axis_angle_to_quat(np.array([0.3, 0.5, 0.8]), 0.02))
    with jax.enable_x64(True):
        walk = _walk([((0.92, 0.03, 0.0), q0), ((0.80, 0.05, 0.01), q1)], tol=0.1)
        fresh = _exact((0.80, 0.05, 0.01), q1)
    assert [w["refreshed"] for w in walk] == [1, 1]  # a new candidate, then moved far
    assert walk[1]["live"] and fresh["live"]
    assert walk[1]["volume"] == fresh["volume"]  # the Boolean's, unchanged
    assert walk[1]["area"] == pytest.approx(fresh["area"], rel=1e-6)  # |S| of the same Boolean


def test_between_evaluations_the_volume_follows_its_expansion():
    """Second order with the Boolean's Hessian: a step of 1e-3 d off the evaluated pose errs
    by under 1e-4 of the volume's change (measured 2e-6); the derivative S = dV/du holds to
    that order; and the area |S(du)| follows the step to 1 % of its change from the first
    evaluation on (measured 1e-3; held at the Boolean's area it would miss all of it)."""
    q0 = np.array([1.0, 0, 0, 0])
    x0 = np.array([0.90, 0.02, 0.01])
    du = np.array([-1e-3, 4e-4, 2e-4])
    with jax.enable_x64(True):
        walk = _walk([(x0, q0), (x0 + du, q0)], tol=10.0)  # never due again
        e0, e1 = _exact(x0, q0), _exact(x0 + du, q0)
    v0, v1 = e0["volume"], e1["volume"]
    g = exact_pair_contact(SHAPE, SHAPE, x0, q0)
    assert walk[1]["refreshed"] == 0
    assert float(g.S @ du) == pytest.approx(v1 - v0, rel=0.05)  # dV/du = S
    assert abs(walk[1]["volume"] - v1) < 1e-4 * abs(v1 - v0)
    assert abs(walk[1]["area"] - e1["area"]) < 0.01 * abs(e1["area"] - e0["area"])


def test_a_closing_gap_is_evaluated_before_the_meshes_touch():
    """A separated pair approaching in small steps: every pose at which the exact geometry
    has a contact has it in the incremental kernel too (the gap bounds the motion), while most
    poses before are not evaluated."""
    q = np.asarray(axis_angle_to_quat(np.array([1.0, 2.0, 0.5]), 0.7))
    xs = [(1.24 - 0.004 * k, 0.01, 0.0) for k in range(60)]  # touching near 1.07
    with jax.enable_x64(True):
        walk = _walk([(x, q) for x in xs], tol=0.2)
        truth = [_exact(x, q)["live"] for x in xs]
    first = truth.index(True)
    assert 5 < first < 55
    assert [w["live"] for w in walk] == truth
    assert sum(w["refreshed"] for w in walk[:first]) < first / 2


def _pile(tol: float, kernel=None) -> Simulation:
    """Eight grains dropped onto each other (no walls): contacts form, slide and part."""
    rng = np.random.default_rng(3)
    x = np.array([[i, j, k] for i in range(2) for j in range(2) for k in range(2)], float) * 0.0093
    sc = Scene(gravity=(0, 0, 0), damping=0.0)
    sc.add_particles(SHAPE, 0.01, x, velocities=rng.normal(0, 0.02, (8, 3)))
    with jax.enable_x64(True):
        sim = Simulation(sc, dt=1e-5, backend="exact", workers=1, tolerance=tol)
    if kernel is not None:  # the same scene through another pair kernel
        cap = sim.capacity["candidates"]
        sim.model = replace(sim.model, table=replace(sim.model.table, pair=(kernel,)))
        sim.state = sim.state.replace(
            memory=(kernel.init_memory(sim.state.hist_ij.shape[1], jnp.float64),),
            stats={**sim.state.stats, **{f"need_{b}": jnp.zeros((), jnp.int32)
                                         for b in ("refresh", "contacts")}})
        sim.capacity = {"refresh": cap, "contacts": cap}
    return sim


def _by_slot(g, slots: int) -> dict:
    """A Geometry's contact fields by neighbour slot (zero where a slot holds no contact)."""
    live = np.asarray(g.live)
    src = np.asarray(g.src)[live]
    out = {"live": np.zeros(slots, bool)}
    out["live"][src] = True
    for f in ("volume", "area", "normal", "point"):
        a = np.asarray(getattr(g, f))
        out[f] = np.zeros((slots,) + a.shape[1:])
        out[f][src] = a[live]
    return out


def test_tolerance_zero_is_the_exact_backend():
    """Every candidate evaluated every step, with the exact backend's fields: equal to the
    float32 of the host boundary (manifold3d's parallel Booleans are not bitwise reproducible:
    the same state evaluated twice differs by up to a few 1e-6 on tiny overlaps), and a run
    stays with it."""
    from jaxdem.engine.step import evaluate

    with jax.enable_x64(True):
        exact = _pile(0.0)
        inc = _pile(0.0, IncrementalExact(KINDS, 0.0, workers=1))
        assert isinstance(exact.model.table.pair[0], ExactPair)
        ev = jax.jit(evaluate, static_argnums=3)
        s1, r1 = ev(exact.model, exact.state, exact.nbrs, exact.caps)
        s2, r2 = ev(inc.model, inc.state, inc.nbrs, inc.caps)
        slots = exact.state.hist_ij.shape[1]
        g1, g2 = _by_slot(r1["pp"].geo, slots), _by_slot(r2["pp"].geo, slots)
        np.testing.assert_array_equal(g1["live"], g2["live"])
        assert int(g1["live"].sum()) >= 4
        for f in ("volume", "area", "normal", "point"):
            a, b = g1[f], g2[f]
            np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5 * np.abs(a).max())
        f1, f2 = np.asarray(s1.force), np.asarray(s2.force)
        np.testing.assert_allclose(f2, f1, atol=1e-5 * np.abs(f1).max())
        out_e = exact.run(400, chunk=200, log=lambda *_: None)
        out_i = inc.run(400, chunk=200, log=lambda *_: None)
    assert np.all(out_i["refreshed"] == out_i["candidates"])  # every candidate, every step
    np.testing.assert_array_equal(out_e["contacts_pp"], out_i["contacts_pp"])
    dx = np.abs(np.asarray(exact.state.x) - np.asarray(inc.state.x)).max()
    assert dx < 1e-9


@pytest.mark.slow
def test_the_expansion_keeps_a_collision_s_energy():
    """Undamped, frictionless: total energy within 5e-4 with a tolerance of 0.2, evaluating a
    fraction of the candidates: the expansion's force is the gradient of its V, and with the
    exact Hessian a refresh changes V by a third-order remainder (measured 9e-5 on this scene;
    a rank-one curvature drifted 1.5e-3 to 3.4e-3 at 0.2, and tolerance 0, a Boolean per
    candidate every step, drifts 2.4e-4: docs/BENCHMARKS.md)."""
    from jaxdem.scenes import scene

    with jax.enable_x64(True):
        sim = scene("collision", contact="exact", side=2, tolerance=0.2, workers=1)
        out = sim.run(3000, chunk=1000, log=lambda *_: None)
    e = np.asarray(out["kinetic"]) + np.asarray(out["elastic"])
    assert np.asarray(out["contacts_pp"]).sum() > 1000  # the grains met
    assert np.sum(out["refreshed"]) < 0.3 * np.sum(out["candidates"])
    assert abs(e[-1] - e[0]) / e[0] < 5e-4


@pytest.mark.slow
def test_bench_tolerance_prints_one_row_per_tolerance(capsys):
    """`jaxdem bench tolerance --json`: a positive tolerance evaluates a fraction of the
    candidates and errs by little against a fresh exact evaluation (tolerance 0 is the exact
    backend: `test_tolerance_zero_is_the_exact_backend`)."""
    import json

    from jaxdem.cli import main

    assert main(["bench", "tolerance", "--n", "60", "--side", "0.04", "--steps", "10",
                 "--tols", "0.1", "--energy-steps", "100", "--json"]) == 0
    rows = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert [r["tol"] for r in rows] == [0.1]
    (r,) = rows
    assert {"tol", "cundall", "refresh_fraction", "force_error", "force_error_p95",
            "normal_error_deg", "energy_drift"} <= set(r)
    assert r["cundall"] == pytest.approx(10 * 60 / r["seconds"]) and r["contacts"] > 50
    assert r["refresh_fraction"] < 0.5 and r["force_error"] < 0.02 and r["energy_drift"] < 1e-2


def test_the_exact_host_call_gets_the_candidates_and_no_meshes():
    """The exact kernel compacts the candidate pairs for its host call (its `candidates`
    buffer, sized by the runner), and the worker tasks name shapes, they do not carry them."""
    from jaxdem.geometry.exact import _pair_chunks
    from jaxdem.shapes import Shape

    chunks, _ = _pair_chunks(SHAPE, SHAPE, np.zeros((300, 3)), np.tile([1.0, 0, 0, 0], (300, 1)),
                             1.0, 2, 0.0)
    assert len(chunks) > 1 and not any(isinstance(a, Shape) for c in chunks for a in c)
    with jax.enable_x64(True):
        xb = np.zeros((40, 3)) + [3.0, 0, 0]  # 40 slots, 3 of them candidates in contact
        xb[[5, 17, 31]] = [[0.9, 0, 0], [0.85, 0.05, 0], [0.95, 0, 0.02]]
        b = _batch(xb[0], [1.0, 0, 0, 0])
        b = replace(b, mask=jnp.asarray(np.linalg.norm(xb, axis=1) < 1.2), x_b=jnp.asarray(xb),
                    **{f: jnp.broadcast_to(getattr(b, f), (40,) + getattr(b, f).shape[1:])
                       for f in ("kind", "x_a", "q_a", "q_b", "d_a", "d_b", "deep")})
        rows = {c: ExactPair(KINDS, workers=1).rows(None, b, {"candidates": c}) for c in (3, 40)}
    (small, st), (full, _) = rows[3], rows[40]
    assert int(st["need_candidates"]) == 3 and np.flatnonzero(np.asarray(small.live)).tolist() == [5, 17, 31]
    np.testing.assert_array_equal(np.asarray(small.volume), np.asarray(full.volume))


@pytest.mark.slow
def test_bench_tolerance_on_the_collapse_with_the_hybrid(capsys):
    """`jaxdem bench tolerance --state collapse --backend hybrid`: the packing flowing out of its
    opened box (made once with the nets and cached), the classifier letting through a part of
    the candidates, the exact kernel resolving them with small force errors."""
    import json

    from jaxdem.cli import main

    assert main(["bench", "tolerance", "--state", "collapse", "--backend", "hybrid", "--n", "60",
                 "--side", "0.04", "--steps", "10", "--tols", "0.05", "--energy-steps", "0",
                 "--json"]) == 0
    (r,) = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert r["state"] == "collapse" and r["backend"] == "hybrid" and r["max_speed"] > 0.05
    assert r["flagged_fraction"] < 0.9 and r["refresh_fraction"] <= r["flagged_fraction"]
    assert r["contacts"] > 30 and r["force_error"] < 0.05
