"""The quick triaxial test of the paper's experiments (dense and loose), end to end, with
physically sensible results; `jaxdem compare` of the two."""

import json

import numpy as np
import pytest

from jaxdem.cli import main

pytestmark = [pytest.mark.timeout(1800), pytest.mark.slow]


@pytest.fixture(scope="module")
def runs(tmp_path_factory, quick_run):
    root = tmp_path_factory.mktemp("triaxial")
    return {d: quick_run("triaxial", root / d, "--density", d) for d in ("dense", "loose")}


def test_triaxial_q_over_p_rises_then_levels_and_dense_dilates(runs):
    dense, loose = runs["dense"][1], runs["loose"][1]
    for m in (dense, loose):
        assert 0.5 < m["q_over_p_peak"] < 2.5 and m["q_over_p_final"] > 0.5
        assert m["axial_strain_final"] == pytest.approx(0.3, abs=0.02)
        assert m["lateral_stress_final"] == pytest.approx(1e5, rel=0.15)
        # the contacts' Love-Weber average equals the frictionless walls' stresses
        assert m["p_love_weber"] == pytest.approx(m["p_walls_final"], rel=0.03)
        assert m["q_love_weber"] == pytest.approx(m["q_walls_final"], rel=0.05)
    assert dense["porosity_isotropic"] < loose["porosity_isotropic"]
    assert 0.3 < dense["porosity_isotropic"] < 0.4
    # dense: a peak early (then softening) and dilation after it
    assert dense["axial_strain_at_peak"] < 0.15
    assert dense["q_over_p_final"] < 0.9 * dense["q_over_p_peak"]
    assert dense["volumetric_strain_final"] < dense["volumetric_strain_at_peak"] - 0.02
    assert dense["q_over_p_peak"] > loose["q_over_p_peak"]


def test_compare_writes_a_table_and_plots(runs, tmp_path):
    a, b = runs["dense"][0], runs["loose"][0]
    assert main(["compare", str(a), str(b), str(a), "--out", str(tmp_path)]) == 0
    text = (tmp_path / "compare.md").read_text()
    assert "q_over_p_peak" in text and (tmp_path / "compare.png").stat().st_size > 0
    assert "| seed | 0 | 0 | 0 | – | – |" in text and "nan" not in text  # no relative change from 0
    dense, loose = (json.loads((d / "metrics.json").read_text()) for d in (a, b))
    rel = (loose["q_over_p_peak"] - dense["q_over_p_peak"]) / dense["q_over_p_peak"]
    row = next(r for r in text.splitlines() if r.startswith("| q_over_p_peak |"))
    assert row.split(" | ")[-2:] == [f"{rel:+.2%}", "+0.00% |"]
    with np.load(a / "curves.npz") as z:  # the curves against axial strain, from 0 to 30 %
        assert str(z["x_label"]) == "axial strain" and z["x"][-1] == pytest.approx(0.3, abs=0.02)
        assert np.max(z["q_over_p"]) == pytest.approx(dense["q_over_p_peak"])
    other = tmp_path / "other"  # a run of another scenario
    other.mkdir()
    (other / "metrics.json").write_text(json.dumps({"scenario": "packing", "porosity": 0.4}))
    assert main(["compare", str(a), str(other), "--out", str(tmp_path)]) == 2


def test_a_run_shears_another_run_s_compacted_specimen(runs, tmp_path, quick_run, capsys):
    """`--set specimen=DIR` starts from DIR's compacted state itself (its first sample is that
    state), relaxes it and shears it; a specimen of other settings is refused by name."""
    import numpy as np

    src = runs["dense"][0]
    with np.load(src / "series.npz") as z:
        end = int(np.flatnonzero(z["stage"] == "isotropic")[-1])
        specimen = {k: z[k][end] for k in ("porosity", "height", "wall_x")}
    out, m = quick_run("triaxial", tmp_path / "from", "--density", "dense", "--set",
                       f"specimen={src}", "--set", "strain=0.01")
    with np.load(out / "series.npz") as z:
        assert z["porosity"][0] == specimen["porosity"] and z["height"][0] == specimen["height"]
        np.testing.assert_array_equal(z["wall_x"][0], specimen["wall_x"])
        relax = z["stage"] == "isotropic"
        assert int(z["step"][relax][-1] - z["step"][0]) == 500  # relax: 0.005 s
    assert m["steps"] < 0.2 * runs["dense"][1]["steps"]  # no compaction of its own
    assert m["porosity_isotropic"] == pytest.approx(specimen["porosity"], abs=0.01)
    assert m["axial_strain_final"] == pytest.approx(0.01, abs=0.005)
    assert not (out / "specimen").exists()
    capsys.readouterr()
    assert main(["run", "triaxial", "--preset", "quick", "--density", "loose", "--set",
                 f"specimen={src}", "--out", str(tmp_path / "loose")]) != 0
    assert "that specimen has density = dense, this run density = loose" in capsys.readouterr().err
