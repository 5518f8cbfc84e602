"""The scenarios' grains: a mesh file or library shape in place of sand, and mixtures of two
species given as a fraction, placed on the lattice without overlap."""

import jax
import numpy as np
import pytest

from jaxdem.shapes import sand, sphere
from scenarios import packing, triaxial
from scenarios.common import config, grain_species


def built(module, **over):
    fields = {"density": "dense"} if module is triaxial else {}
    cfg = config(module.PRESETS, "quick", "exact", None, seed=3, **fields, overrides=over)
    with jax.enable_x64(True):
        return module.build(cfg, "exact")


@pytest.mark.parametrize("module", [packing, triaxial], ids=["packing", "triaxial"])
def test_a_mixture_has_its_fraction_sizes_and_no_overlap_at_the_start(module):
    sim, shapes = built(module, n=40, fraction_b=0.3, shape_b="sphere", scale_b=1.5)
    m, x = sim.model, np.asarray(sim.state.x)
    sp, d = np.asarray(m.species), np.asarray(m.d_eq)
    assert shapes[0].same_mesh(sand(400)) and shapes[1].same_mesh(sphere(400))
    assert (sp == 1).sum() == 12 and (sp == 0).sum() == 28
    assert np.allclose(d[sp == 0], 0.01) and np.allclose(d[sp == 1], 0.015)
    with jax.enable_x64(True):
        c = sim.contacts()  # exact geometry of the start: no grain touches another or a wall
    assert len(c.get("pp", {"fn": []})["fn"]) == 0 and len(c.get("pb", {"fn": []})["fn"]) == 0
    r = np.array([shapes[s].r_bound for s in sp]) * d
    lo = np.asarray(sim.state.walls.x)[[0, 2, 4], [0, 1, 2]]
    assert (x - r[:, None] >= lo - 1e-12).all()


def test_sand_keeps_its_lattice_and_a_named_grain_gets_a_wider_one():
    cfg = config(packing.PRESETS, "quick", "exact", None, seed=3, overrides={"n": 30})
    with jax.enable_x64(True):
        sim, shapes = packing.build(cfg, "exact")
    named, _ = built(packing, n=30, shape="sand", n_vertices=400)
    assert len(shapes) == 1 and "shape" not in cfg  # a run that names no grain keeps its
    # configuration (and resumes) and its lattice; a named grain gets the jitter-proof one
    x, q, y = (np.asarray(a) for a in (sim.state.x, sim.state.q, named.state.x))
    assert np.array_equal(q, np.asarray(named.state.q)) and not np.array_equal(x, y)
    assert np.mean(y[:, 2]) / np.mean(x[:, 2]) == pytest.approx(1 / 0.9, rel=0.03)


@pytest.mark.parametrize("over, words", [
    ({"fraction_b": 0.3}, "another shape (--shape-b) or a positive size ratio"),
    ({"shape_b": "sphere"}, "give its share with --fraction-b"),
    ({"fraction_b": 1.2, "scale_b": 2.0}, "must lie in [0, 1)"),
    ({"shape": "pebble.stl"}, "does not exist"),
])
def test_bad_grain_settings_are_named(over, words):
    with pytest.raises(ValueError, match=None) as err:
        grain_species(over)
    assert words in str(err.value)
