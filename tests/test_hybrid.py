"""The hybrid backend: the nets' classifier detects, incremental exact geometry resolves. Its
contacts are the exact backend's wherever the classifier lets a pair through, it drops only
pairs the classifier rejects, and a contact lasts until its Boolean ends it."""

import jax
import numpy as np
import pytest

from jaxdem.contact import neural
from jaxdem.contact.kernels import HybridPair
from jaxdem.engine import Scene, Simulation
from jaxdem.engine.step import evaluate
from jaxdem.nets import load_nets
from jaxdem.rotations import random_quaternions
from jaxdem.shapes import sand

SHAPE = sand(400)


def _pile(backend: str, tol: float = 0.0) -> Simulation:
    """Eight randomly oriented grains on a jittered lattice of 0.95 d_eq, thrown apart slowly,
    no walls: some candidates touch, some do not; contacts end as the grains part."""
    rng = np.random.default_rng(3)
    x = np.array([[i, j, k] for i in range(2) for j in range(2) for k in range(2)], float) * 0.0095
    x += rng.normal(0, 0.0005, x.shape)
    sc = Scene(gravity=(0, 0, 0), damping=0.0)
    sc.add_particles(SHAPE, 0.01, x, np.asarray(random_quaternions(rng, 8)),
                     velocities=rng.normal(0, 0.05, (8, 3)))
    with jax.enable_x64(True):
        return Simulation(sc, dt=1e-5, backend=backend, workers=1, tolerance=tol)


def test_hybrid_contacts_are_exact_and_only_rejected_pairs_are_dropped():
    with jax.enable_x64(True):
        hyb, ref = _pile("hybrid"), _pile("exact")
        (kern,) = hyb.model.table.pair
        assert isinstance(kern, HybridPair)
        ev = jax.jit(evaluate, static_argnums=3)
        s1, r1 = ev(ref.model, ref.state, ref.nbrs, ref.caps)
        s2, r2 = ev(hyb.model, hyb.state, hyb.nbrs, hyb.caps)
        g1, g2 = r1["pp"].geo, r2["pp"].geo
        # the classifier's verdict on every slot, as the kernel saw it
        idx = np.asarray(hyb.nbrs.idx)
        valid = (idx[0] < 8) & (idx[1] < 8)
        i, j = np.where(valid, idx[0], 0), np.where(valid, idx[1], 0)
        x, q, d = hyb.state.x, hyb.state.q, hyb.model.d_eq
        cand = valid & (np.linalg.norm(np.asarray(x)[j] - np.asarray(x)[i], axis=1) <
                        np.asarray(hyb.model.r_bound)[i] + np.asarray(hyb.model.r_bound)[j])
        p = np.asarray(neural.contact_probability(kern.graphdef, hyb.model.pp_params[0], x[i], q[i],
                                                  x[j], q[j], d[i], cand, idx.shape[1]))
    live1, live2 = np.asarray(g1.live), np.asarray(g2.live)
    src1, src2 = np.asarray(g1.src), np.asarray(g2.src)
    exact_at = dict(zip(src1[live1], np.flatnonzero(live1)))
    hyb_at = dict(zip(src2[live2], np.flatnonzero(live2)))
    assert len(exact_at) >= 4 and set(hyb_at) <= set(exact_at)
    for slot, row in hyb_at.items():  # a detected contact has the exact geometry
        ref_row = exact_at[slot]
        for f in ("volume", "area", "normal", "point"):
            a, b = np.asarray(getattr(g1, f))[ref_row], np.asarray(getattr(g2, f))[row]
            np.testing.assert_allclose(b, a, rtol=1e-5, atol=1e-5 * np.abs(a).max())
    for slot in set(exact_at) - set(hyb_at):  # a dropped contact: the classifier rejected it
        assert p[slot] < kern.threshold  # (no slot has an exact evaluation yet to keep it)
    flagged = int(s2.stats["flagged"])
    assert flagged == int(np.sum(cand & (p >= kern.threshold)))
    assert flagged < int(cand.sum())  # separated candidates spared the Boolean


@pytest.mark.slow
def test_a_hybrid_run_follows_the_exact_run():
    """Tolerance 0.05 in both: the same contacts every step (a contact is tracked until its
    Boolean ends it) and the same trajectory to 1e-6 d_eq, with Booleans for a part of the
    candidates (the two evaluate a pair on different steps, so their expansions, and the
    curvatures taken from them, differ within the tolerance's error)."""
    with jax.enable_x64(True):
        hyb, ref = _pile("hybrid", 0.05), _pile("exact", 0.05)
        out_h = hyb.run(300, chunk=150, log=lambda *_: None)
        out_e = ref.run(300, chunk=150, log=lambda *_: None)
    assert out_e["contacts_pp"][0] >= 6 and out_e["contacts_pp"][-1] < out_e["contacts_pp"][0]
    np.testing.assert_array_equal(out_h["contacts_pp"], out_e["contacts_pp"])
    assert np.sum(out_h["flagged"]) < 0.7 * np.sum(out_h["candidates"])
    dx = np.abs(np.asarray(hyb.state.x) - np.asarray(ref.state.x)).max()
    assert dx < 1e-8


def test_the_hybrid_refuses_a_potential_net_by_name():
    sc = Scene(gravity=(0, 0, 0))
    sc.add_particles(SHAPE, 0.01, [[0, 0, 0], [0.0095, 0, 0]])
    with jax.enable_x64(True), pytest.raises(ValueError, match="classifier.*potential"):
        Simulation(sc, dt=1e-5, backend="hybrid", nets=load_nets("sand-potential"))
