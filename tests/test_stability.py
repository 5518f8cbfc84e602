"""The safe side of each stability boundary measured by benchmarks/stability.py (docs/STABILITY.md):
runs that must stay bounded (energy kept, no NaN, overlap small) at the edges users reach."""

import sys
from pathlib import Path

import jax
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from stability import collide  # noqa: E402


@pytest.mark.slow
@pytest.mark.parametrize("kn", [1e13, 1e16])
def test_a_tenth_of_the_critical_step_is_safe_across_stiffnesses(kn):
    r = collide("sphere", 1.0, kn=kn, dt_factor=0.1)
    assert r["bounded"] and r["energy_drift"] < 1e-2 and r["separated"]


@pytest.mark.slow
def test_sand_grains_at_a_tenth_of_the_critical_step():
    r = collide("grain", 1.0, dt_factor=0.1)
    assert r["bounded"] and r["separated"]  # the nets are not conservative: drift ~3 %


@pytest.mark.slow
def test_deep_grain_impact_keeps_its_energy_with_the_exact_fallback():
    """A soft 3 m/s impact drives the inner spheres together (beyond the nets' range): with the
    exact fallback the energy is kept; the nets alone lose it."""
    r = collide("grain", 3.0, kn=1e12, dt=2e-6, fallback="exact")
    assert r["out_of_range"] > 0 and "failure" not in r and r["energy_drift"] < 2e-2
    bare = collide("grain", 3.0, kn=1e12, dt=2e-6, fallback=None)
    assert bare.get("energy_drift", 1.0) > 2 * r["energy_drift"]


@pytest.mark.slow
def test_float32_state_is_bounded_in_a_collision():
    r = collide("sphere", 1.0, dt=1e-6, dtype=jax.numpy.float32)
    assert r["bounded"] and r["energy_drift"] < 1e-2


@pytest.mark.slow
def test_grazing_grains_stay_bounded():
    r = collide("grain", 0.3, dt=2e-6, offset=0.6)
    assert r["depth_over_d"] > 0.01 and r["bounded"]  # they touched, and the energy held to 5 %


@pytest.mark.slow
def test_float32_collision_follows_float64_in_one_process():
    """The 8-grain collision (several contacts at once, the sand-fast nets) run in float32 and
    in float64 one after the other in one process: the same energy drift to 1e-4 and final
    positions within 5e-6 m of each other (4e-7 m when measured; grains of 1 cm)."""
    import numpy as np

    from jaxdem.bench import energy

    a = energy("regressor", side=2, steps=2000)
    b = energy("regressor", side=2, steps=2000, dtype="float32")
    assert a["dtype"] == "float64" and b["dtype"] == "float32" and a["max_contacts"] >= 2
    assert abs(a["energy_drift"] - b["energy_drift"]) < 1e-4
    assert np.max(np.abs(np.array(a["final_x"]) - np.array(b["final_x"]))) < 5e-6
