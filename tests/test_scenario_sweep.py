"""The quick vertex sweep of the paper's experiments (Cundall numbers of both backends against
the vertex count), end to end."""

import numpy as np
import pytest

pytestmark = [pytest.mark.timeout(1800), pytest.mark.slow]


@pytest.fixture(scope="module")
def runs(tmp_path_factory, quick_run):
    root = tmp_path_factory.mktemp("sweep")
    # two timings per figure (the preset's five make it a benchmark; the test checks the sweep)
    return {"vertex_sweep": quick_run("vertex_sweep", root / "vertex_sweep", "--backend", "both",
                                      "--set", "repeats=2")}


def test_vertex_sweep_reports_cundall_numbers_for_both_backends(runs):
    """The sweep runs both backends at each vertex count and writes their figures. How the
    Cundall numbers compare (exact falls with the vertex count, neural does not) is a speed
    claim, measured by `jaxdem run vertex_sweep` (docs/BENCHMARKS.md), not asserted here."""
    d, m = runs["vertex_sweep"]
    assert m["vertices"] == [200, 1000] and m["n"] == 60
    steps = {"neural": 50, "exact": 2}
    assert [(r["backend"], r["vertices"]) for r in m["rows"]] == [
        (b, v) for v in (200, 1000) for b in ("neural", "exact")]
    for r in m["rows"]:
        assert r["n"] == 60 and r["steps"] == steps[r["backend"]] and r["threads"] == 1
        assert r["repeats"] == 2 and len(r["seconds_all"]) == 2
        assert np.isfinite(r["cundall"]) and r["cundall"] > 0 and r["seconds"] > 0
        assert r["cundall"] == pytest.approx(r["steps"] * r["n"] / r["seconds"])
        assert np.isfinite(r["contacts_per_particle"]) and r["contacts_per_particle"] > 0
    ex, nn = m["cundall"]["exact"], m["cundall"]["neural"]
    v = [str(k) for k in m["vertices"]]
    assert set(ex) == set(nn) == set(v)
    for r in m["rows"]:
        assert m["cundall"][r["backend"]][str(r["vertices"])] == r["cundall"]
    for k in v:
        assert m["ratio_neural_over_exact"][k] == pytest.approx(nn[k] / ex[k])
    assert (d / "vertex_sweep.png").stat().st_size > 0
