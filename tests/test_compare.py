"""`jaxdem compare` of several runs: the table's relative differences from the first run, the
curves a scenario writes overlaid (else the shared time series), and refusals by name."""

import json

import numpy as np
import pytest

from jaxdem.compare import compare, table, write_curves


def _run(d, metrics, curves=True):
    d.mkdir()
    (d / "metrics.json").write_text(json.dumps({"scenario": "triaxial", **metrics}))
    t = np.linspace(0.0, 1.0, 11)
    np.savez(d / "series.npz", t=t, height=1.0 - 0.1 * t, stage=np.array(["shear"] * 11))
    if curves:
        write_curves(d, 0.3 * t, "axial strain", {"q_over_p": metrics["q_over_p_peak"] * t})
    return d


def test_the_table_gives_each_run_against_the_first():
    rows = table([{"a": 2.0, "seed": 0, "backend": "exact"}, {"a": 3.0, "seed": 0, "backend": "neural"},
                  {"a": 1.0, "seed": 0, "backend": "neural"}], ["x", "y", "z"]).splitlines()
    assert rows[0] == "| metric | x | y | z | y vs x | z vs x |"
    assert "| a | 2 | 3 | 1 | +50.00% | -50.00% |" in rows
    assert "| seed | 0 | 0 | 0 | – | – |" in rows  # no relative difference from zero
    assert "| backend | exact | neural | neural | | |" in rows


def test_compare_overlays_the_curves_or_else_the_time_series(tmp_path):
    runs = [_run(tmp_path / f"r{i}", {"q_over_p_peak": p, "backend": "neural", "nets": "sand"})
            for i, p in enumerate((1.0, 1.2, 0.9))]
    md = compare(runs, tmp_path / "cmp").read_text()
    assert "| q_over_p_peak | 1 | 1.2 | 0.9 | +20.00% | -10.00% |" in md
    assert "r1 (neural, sand)" in md and (tmp_path / "cmp" / "compare.png").stat().st_size > 0
    bare = _run(tmp_path / "bare", {"q_over_p_peak": 1.0}, curves=False)
    assert "![curves](compare.png)" in compare([runs[0], bare], tmp_path / "cmp2").read_text()


def test_compare_refuses_other_scenarios_and_a_single_run(tmp_path):
    a = _run(tmp_path / "a", {"q_over_p_peak": 1.0})
    other = tmp_path / "other"
    other.mkdir()
    (other / "metrics.json").write_text(json.dumps({"scenario": "packing"}))
    with pytest.raises(ValueError, match="compare runs of one scenario"):
        compare([a, other], tmp_path / "out")
    with pytest.raises(ValueError, match="at least two"):
        compare([a], tmp_path / "out")
    with pytest.raises(ValueError, match="holds no metrics.json"):
        compare([a, tmp_path / "missing"], tmp_path / "out")
