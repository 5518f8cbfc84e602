"""`jaxdem nets build` on a mesh file in millimetres, off-centre and rotated, then a packing of that
grain with the nets it made, as notebook 05 does (this module executes it): the shape is brought
to the canonical frame, the build resumes without redoing a step, the report's figures are the
evaluation of its nets, and a run without nets names the command that makes them."""

import json
import subprocess
import sys

from pathlib import Path

import nbformat
import numpy as np
import pytest
from nbclient import NotebookClient

from jaxdem.data import load_dataset
from jaxdem.nets import evaluate, load_nets
from jaxdem.nets.build import FULL, QUICK, plan
from jaxdem.shapes import Shape

UNIT_VOLUME = np.pi / 6


def jaxdem(*args: str, cwd=None) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "jaxdem.cli", *args], text=True,
                          capture_output=True, cwd=cwd)


NOTEBOOK = Path(__file__).resolve().parents[1] / "notebooks" / "05_your_own_grain.ipynb"


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """Notebook 05 executed headless: it writes a pebble as an STL in millimetres, tilted and far
    from the origin, builds its nets (`jaxdem nets build ... --quick --samples 20000`) and settles
    twelve of them. Returns (the mesh file, the build folder, the build's output)."""
    root = tmp_path_factory.mktemp("notebook05")
    nb = nbformat.read(NOTEBOOK, as_version=4)
    NotebookClient(nb, timeout=900, kernel_name="python3",
                   resources={"metadata": {"path": str(root)}}).execute()
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors
    printed = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code"
                      for o in c.get("outputs", []) if o.get("output_type") == "stream")
    return root / "pebble_mm.stl", root / "pebble_nets", printed


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_build_makes_nets_of_the_canonical_grain_and_reports_their_test(built):
    grain, out, stdout = built
    nets = load_nets(out)  # the build folder itself is what --nets takes
    shape = Shape.from_file(grain, n_vertices=400)
    assert nets.shape.same_mesh(shape)
    v = nets.shape.vertices
    assert abs(nets.shape.volume - UNIT_VOLUME) < 1e-9 * UNIT_VOLUME  # mm and pose gone
    assert np.abs(v.mean(0)).max() < 0.05 and 1.5 < np.ptp(v[:, 0]) / np.ptp(v[:, 2]) < 2.0
    report = json.loads((out / "report.json").read_text())
    assert set(report["metrics"]) == {"pp", "pb"} and report["recipe"] == "quick"
    for kind in ("pp", "pb"):
        again = evaluate(nets.nets[kind], load_dataset(out / "data" / f"{kind}_t1001"))
        assert again["accuracy"] == pytest.approx(report["metrics"][kind]["accuracy"])
        assert again["mae_mean"] == pytest.approx(report["metrics"][kind]["mae_mean"], rel=1e-6)
        assert (out / "plots" / f"{kind}.png").stat().st_size > 10_000
    # even at 20,000 poses the nets learn: far better than always guessing the commoner verdict
    assert report["metrics"]["pp"]["accuracy"] > 90.0
    text = (out / "report.md").read_text()
    assert "96.29" in text and "--shape pebble_mm.stl" in text  # beside the paper's Fig. 14
    assert "[1/9]" in stdout and "[9/9] evaluation" in stdout and "report:" in stdout


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_build_resumes_without_redoing_a_step(built):
    grain, out, _ = built
    before = json.loads((out / "steps.json").read_text())
    res = jaxdem("nets", "build", str(grain), "--quick", "--samples", "20000", "--out", str(out),
                 "--quiet", cwd=grain.parent)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.count("done before") == len(before) == 9
    assert json.loads((out / "steps.json").read_text()) == before


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_a_packing_of_the_grain_runs_with_its_nets_and_without_them_names_the_build(built, tmp_path):
    grain, out, _ = built
    common = ["run", "packing", "--shape", str(grain), "--n", "8", "--set", "duration=0.01",
              "--set", "vtk_every=0", "--set", "side=0.03"]
    res = jaxdem(*common, "--out", str(tmp_path / "none"))
    assert res.returncode == 2 and "jaxdem nets build pebble_mm.stl" in res.stderr
    res = jaxdem(*common, "--nets", str(out), "--out", str(tmp_path / "run"))
    assert res.returncode == 0, res.stderr[-2000:]
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["shape"] == str(grain) and m["nets"] == str(out) and m["n"] == 8
    assert 0.3 < m["porosity"] < 1.0


def test_the_plan_runs_the_recipe_in_order_and_pair_nets_are_pp_only(tmp_path):
    steps = plan(["--shape", "g.stl"], QUICK, tmp_path)
    assert [s.name for s in steps] == ["data_pp_s1", "data_pb_s1", "data_pp_t1001", "data_pb_t1001",
                                      "guide", "data_pp_guided", "train_pp", "train_pb", "evaluate"]
    argv = {s.name: s.argv for s in steps}
    assert argv["data_pp_s1"][argv["data_pp_s1"].index("--samples") + 1] == "200000"
    assert str(tmp_path / "guide") in argv["data_pp_guided"]  # the guide picks the guided poses
    assert str(tmp_path / "data" / "pp_guided_s2") in argv["train_pp"]  # and they are trained on
    assert argv["evaluate"][argv["evaluate"].index("--data") + 1].endswith("pp_t1001")
    pair = plan(["--shape", "sand", "--scale-b", "1.5"], FULL, tmp_path, pair=True)
    assert [s.name for s in pair] == ["data_pp_s1", "data_pp_t1001", "train_pp", "evaluate"]
    assert all("--scale-b" in s.argv for s in pair if s.argv[0] == "dataset")


def test_a_scaled_recipe_keeps_its_proportions():
    r = QUICK.scaled(15000)
    assert r.samples["pp"] == 15000 and r.train == QUICK.train
    assert r.samples["pb"] == round(15000 * QUICK.samples["pb"] / QUICK.samples["pp"])
    small = QUICK.scaled(1500).samples
    assert small["pb"] == 1000 and small["pb_test"] == 200  # training sets fill two batches
