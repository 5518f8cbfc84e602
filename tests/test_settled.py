"""The packing settled under exact geometry in resumable legs, and the exact options of
`jaxdem run` (tolerance, workers)."""

import json

import jax
import numpy as np
import pytest

SMALL = dict(n=60, side=0.04)


@pytest.mark.slow
def test_settling_resumes_where_an_uninterrupted_run_ends(tmp_path):
    """Two one-leg calls end where one call of the two legs' length ends (the second restored
    from the first's checkpoint, its memories evaluated afresh: equal to round-off of the
    tolerance's expansion); a checkpoint keeps one slot of the kernels' memories, and the
    restore's evaluation gives them back (its first step needs few Booleans)."""
    import orbax.checkpoint as ocp

    from jaxdem.scenes.settled import restored, settle

    quiet = lambda *_: None  # noqa: E731
    one = settle(tmp_path / "one", leg=60, hours=0, log=quiet, **SMALL)
    settle(tmp_path / "two", leg=30, hours=0, log=quiet, **SMALL)
    two = settle(tmp_path / "two", leg=30, hours=0, log=quiet, **SMALL)
    assert [r["step"] for r in two["legs"]] == [30, 60] and one["legs"][-1]["step"] == 60
    assert all(r["refreshed_per_step"] < r["candidates_per_step"] for r in two["legs"][1:])
    raw = ocp.StandardCheckpointer().restore(tmp_path / "two" / "checkpoint" / "state")
    assert all(np.shape(a)[0] == 1 for a in jax.tree.leaves(raw["memory"]))
    with jax.enable_x64(True):
        x = {k: np.asarray(restored(tmp_path / k, "exact", tolerance=0.05, threads=1,
                                    **SMALL).state.x) for k in ("one", "two")}
    np.testing.assert_allclose(x["two"], x["one"], rtol=0, atol=1e-7)
    with jax.enable_x64(True):  # the restore's evaluation is the memory: no Boolean for all
        first = restored(tmp_path / "two", "exact", tolerance=0.05, threads=1, **SMALL).run(
            1, chunk=1, log=quiet)
    assert 0 < first["candidates"][0] and first["refreshed"][0] < 0.5 * first["candidates"][0]


def test_a_settled_folder_of_another_state_is_refused(tmp_path):
    """A folder holding another state's legs is refused by name, not resumed."""
    from jaxdem.scenes.settled import settle, settled_key

    key = {**settled_key(dt=1e-5, d_eq=0.01, **SMALL), "tol": 0.5}
    (tmp_path / "progress.json").write_text(json.dumps({"key": key, "legs": [], "done": False}))
    with pytest.raises(ValueError, match="another folder"):
        settle(tmp_path, **SMALL)


def test_run_takes_the_exact_tolerance_where_a_scenario_has_it(capsys):
    """`--tol` and `--workers` reach the Simulation of the scenarios that build one from their
    configuration, and are refused by name for the others."""
    from jaxdem.cli import main
    from scenarios import packing
    from scenarios.common import config, simulation_options

    cfg = config(packing.PRESETS, "quick", "exact", None, overrides={"tol": 0.05, "workers": 1})
    assert simulation_options(cfg) == {"tolerance": 0.05, "workers": 1}
    assert simulation_options(config(packing.PRESETS, "quick", "exact", None)) == \
        {"tolerance": 0.0, "workers": 2}
    assert main(["run", "drop", "--tol", "0.1", "--out", "unused"]) == 2
    assert "--tol is for packing, column_collapse, triaxial, not drop" in capsys.readouterr().err
