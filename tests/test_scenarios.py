"""The quick packing and column collapse of the paper's experiments, end to end, with physically
sensible results; their outputs read back with VTK's own XML reader; resume and extension.
(The triaxial test and the vertex sweep have their own files, so that test workers run them
side by side.)"""

import json
import shutil
import xml.etree.ElementTree as ET

import numpy as np
import pytest

from jaxdem.cli import main

# the module fixture runs the quick packing and the collapse from it: beyond the suite-wide 600 s
# beside a second test worker
pytestmark = [pytest.mark.timeout(1800), pytest.mark.slow]


# the packing is made in the column's box (the collapse preset's n, box and packing time), so
# that the collapse starts from it (`--set packing=DIR`) instead of packing its column again
COLUMN = ["--set", "n=150", "--set", "side=0.04", "--set", "width=0.06", "--set", "duration=0.65"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory, quick_run):
    root = tmp_path_factory.mktemp("scenarios")
    return {"packing": quick_run("packing", root / "packing", *COLUMN),
            "column_collapse": quick_run("column_collapse", root / "column_collapse", *COLUMN,
                                         "--set", f"packing={root / 'packing'}")}


def test_packing_settles_to_a_sensible_porosity(runs):
    d, m = runs["packing"]
    # interior: no wall effect; the whole box (4 by 6 d_eq, 6-7 grains deep) is looser
    assert 0.35 <= m["porosity_interior"] <= 0.50 and m["porosity_interior"] < m["porosity"] < 0.55
    assert m["speed_mean_final"] < 0.02 and m["unbalanced_final"] < 0.2
    assert m["contacts_per_particle"] > 3
    solid = m["n"] * np.pi / 6 * 0.01 ** 3
    area = m["side"] * m.get("width", m["side"])
    assert m["surface"] == pytest.approx(solid / ((1 - m["porosity"]) * area), rel=0.15)
    assert m["height"] > m["surface"]
    for f in ("packing.png", "force_distribution.png", "fabric.png", "series.npz"):
        assert (d / f).stat().st_size > 0


def _pvd_times(d) -> list[float]:
    sets = ET.parse(d / "vtk" / "series.pvd").getroot().find("Collection").findall("DataSet")
    return [float(s.get("timestep")) for s in sets if s.get("part") == "0"]


def test_packing_vtk_opens_with_the_vtk_reader(runs):
    from vtkmodules.vtkIOXML import vtkXMLUnstructuredGridReader

    from jaxdem.shapes import sand

    d, m = runs["packing"]
    pvd = ET.parse(d / "vtk" / "series.pvd").getroot()
    sets = pvd.find("Collection").findall("DataSet")
    assert len(sets) >= 4 and {s.get("part") for s in sets} == {"0", "1"}
    last = [s.get("file") for s in sets if s.get("part") == "0"][-1]
    r = vtkXMLUnstructuredGridReader()
    r.SetFileName(str(d / "vtk" / last))
    r.Update()
    grid = r.GetOutput()
    faces = len(sand(400).faces)
    assert grid.GetNumberOfCells() == m["n"] * faces
    assert grid.GetCellData().GetArray("speed").GetNumberOfTuples() == m["n"] * faces
    zmin = grid.GetBounds()[4]
    assert -1e-3 < zmin < 0.005  # the grains rest on the floor
    w = vtkXMLUnstructuredGridReader()
    w.SetFileName(str(d / "vtk" / last.replace("particles", "walls")))
    w.Update()
    assert w.GetOutput().GetNumberOfCells() == 5  # an open box


def test_column_collapse_gives_a_repose_angle(runs):
    _, m = runs["column_collapse"]
    assert 15.0 <= m["repose_angle_deg"] <= 35.0
    assert m["run_out"] > 0.5 * m["side"] and m["height"] < 0.8 * m["height_initial"]
    # the column before the gate opens, over its 0.04 x 0.06 m box (a range check; the box's
    # shape is tested in test_analysis)
    assert 0.35 <= m["porosity_initial"] <= 0.55


def test_a_finished_run_resumes_without_rerunning(runs, capsys):
    d, m = runs["packing"]
    assert main(["run", "packing", "--preset", "quick", "--out", str(d), *COLUMN]) == 0
    again = json.loads((d / "metrics.json").read_text())
    assert again["porosity"] == pytest.approx(m["porosity"], rel=1e-9)
    assert again["steps"] == m["steps"]


def test_a_finished_run_extends_its_last_stage(runs, capsys):
    d, m = runs["packing"]  # last: the run is longer afterwards
    kept = _pvd_times(d)
    shutil.rmtree(d / "vtk")  # as in a clone, where frames are not kept: the index lists its own
    assert main(["run", "packing", "--preset", "quick", *COLUMN, "--set", "duration=0.67",
                 "--out", str(d)]) == 0
    longer = json.loads((d / "metrics.json").read_text())
    assert longer["steps"] == m["steps"] + 1000 and longer["duration"] == 0.67
    times = _pvd_times(d)  # the extension's frames, one per time
    assert times[-1] == pytest.approx(0.67) and np.all(np.diff(times) > 0) and times[0] > kept[-1]
    t = np.load(d / "series.npz")["t"]
    assert t[-1] == pytest.approx(0.67) and np.all(np.diff(t) > 0)
    assert main(["run", "packing", "--preset", "quick", *COLUMN, "--set", "side=0.07",
                 "--out", str(d)]) == 2
    assert "may grow" in capsys.readouterr().err


@pytest.mark.parametrize("n, aspect", [(2150, 2.0), (150, 1.0)])
def test_the_triaxial_lattice_fills_its_box(n, aspect):
    """k sites per row in a base k spacings wide (floor division gave 11 s // s = 10 at the
    paper's size, and 22 layers in a box of 18: grains above the top wall, launched at once)."""
    from scenarios.common import lattice
    from scenarios.triaxial import D_EQ
    from jaxdem.shapes import sand

    spacing = 2.05 * sand(400).r_bound * D_EQ
    k = int(np.ceil((n / aspect) ** (1 / 3)))
    x = lattice(n, (0, 0, 0), (k * spacing, k * spacing, 0), spacing, np.random.default_rng(0))
    layers = np.ceil(n / k ** 2)
    assert len(np.unique(np.floor(x[:, 2] / spacing))) == layers
    assert x[:, 2].max() < layers * spacing and x[:, :2].max() < k * spacing


def test_the_collapse_runs_with_its_own_contact_law_settings():
    """`--set mu= / wall_mu= / kt=` reach the model; wall_mu defaults to mu, kt to KT."""
    from scenarios import column_collapse, packing
    from scenarios.common import KT, config

    def model(**over):
        cfg = config(column_collapse.PRESETS, "quick", "exact", None, seed=0,
                     overrides={"n": 8, **over})
        return packing.build(cfg, "exact")[0].model

    m = model(mu=0.6, wall_mu=0.0, kt=3e7)
    assert (float(m.mu), float(m.walls.mu), float(m.kt)) == (0.6, 0.0, 3e7)
    m = model(mu=0.5)
    assert (float(m.mu), float(m.walls.mu), float(m.kt)) == (0.5, 0.5, KT)
    sides = [0.0, 0.0, 0.0, 0.0, 0.3]  # x-, x+, y-, y+ frictionless, the floor not
    assert np.asarray(model(wall_mu=sides).walls.mu).tolist() == sides
    with pytest.raises(ValueError, match="unknown setting"):
        model(friction=0.5)


def test_a_restored_specimen_is_evaluated_by_the_nets_asked_for():
    """A specimen's configuration names the nets that made it; a run or audit that restores it
    under other nets (a name, a directory or a bundle) gets those, and the configuration's
    only when none are given."""
    from jaxdem.nets import load_nets
    from scenarios.common import scenario_nets

    cfg = {"nets": "sand-fast"}
    recipe = lambda b: b.meta["recipe"]["script"]  # noqa: E731
    assert recipe(scenario_nets(cfg, "neural", "sand-patch")).endswith("sand-patch")
    assert recipe(scenario_nets(cfg, "neural", None)).endswith("sand-fast")
    bundle = load_nets("sand")
    assert scenario_nets(cfg, "neural", bundle) is bundle and scenario_nets(cfg, "exact", "sand") is None
