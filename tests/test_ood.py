"""Out-of-distribution contacts (issue 6, part 4): unsure classifier verdicts go to the exact
backend inside a neural run; the audit against manifold3d finds the nets' errors there."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.engine import Scene, Simulation
from jaxdem.geometry import exact_pair_contacts
from jaxdem.nets import pretrained
from jaxdem.shapes import sand

D = 0.01


def _unsure_pose(nets):
    """A pose along x (identity rotations) where the classifier's p lies in (0.2, 0.8)."""
    r = np.linspace(0.6, 1.3, 1401)
    p = np.asarray(nets.predict_pair(jnp.asarray(np.c_[r, np.zeros((len(r), 2))], jnp.float32),
                                     jnp.tile(jnp.array([1.0, 0, 0, 0]), (len(r), 1)))["flag"])
    k = int(np.argmin(np.abs(p - 0.5)))
    assert 0.2 < p[k] < 0.8, "no unsure pose on this line"
    return r[k], p[k]


def _pair(r, **kw):
    sc = Scene(gravity=(0, 0, 0))
    sc.add_particles(sand(400), D, np.array([[0.0, 0, 0], [r * D, 0, 0]]))
    return Simulation(sc, dt=1e-5, backend="neural", **kw)


@pytest.mark.slow
def test_unsure_verdicts_get_exact_geometry_and_are_counted():
    nets = pretrained("sand-fast")
    r, p = _unsure_pose(nets)
    shape = sand(400)
    ex = exact_pair_contacts(shape, shape, [[r, 0, 0]], [[1.0, 0, 0, 0]], workers=1)
    with jax.enable_x64(True):
        sure = _pair(r, nets=nets, confidence=0.0)
        asked = _pair(r, nets=nets, confidence=0.9)
        logs = []
        out = asked.run(10, chunk=10, log=logs.append)
        assert out["unsure"].sum() == 10 and any("below confidence 0.9" in m for m in logs)
        assert sure.run(10, chunk=10, log=lambda *_: None)["unsure"].sum() == 0
        got = asked.contacts().get("pp", {"fn": np.zeros(0)})
    kn = float(asked.model.kn)
    want = kn * ex.volume[0] * ex.area[0] * D ** 5 if ex.flag[0] else 0.0
    have = float(got["fn"].sum()) if len(got["fn"]) else 0.0
    assert have == pytest.approx(want, rel=1e-4, abs=1e-12)


def test_confidence_needs_the_exact_fallback():
    with pytest.raises(ValueError, match="fallback='exact'"):
        _pair(1.0, fallback=None, confidence=0.9)


@pytest.mark.slow
def test_the_audit_finds_the_errors_among_the_unsure():
    from jaxdem.nets.audit import audit_pairs
    from jaxdem.rotations import random_quaternions

    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(*[np.arange(7)] * 3, indexing="ij"), -1).reshape(-1, 3)
    x = g * D + rng.normal(0, 0.05 * D, g.shape)  # 343 grains at about one d_eq: many grazing pairs
    sc = Scene(gravity=(0, 0, 0))
    sc.add_particles(sand(400), D, x, random_quaternions(rng, len(x)))
    nets = pretrained("sand-fast")
    with jax.enable_x64(True):
        sim = Simulation(sc, dt=1e-5, backend="neural", nets=nets)
    a = audit_pairs(sim, nets, confidences=(0.9,))
    lv = a["levels"][0]
    assert a["candidates"] > 500 and 0 < a["contacts"] < a["candidates"]
    assert 0.002 < a["error_rate"] < 0.05  # 14 of 906 when written
    # the classifier's confidence is informative: the few pairs it is unsure of hold many errors
    assert lv["errors_caught"] > 5 * lv["sent_fraction"]
    assert lv["error_rate_after"] < a["error_rate"]
