"""jaxdem.analysis on cases computable by hand."""

import numpy as np
import pytest

from jaxdem import analysis
from jaxdem.shapes import make_shape

BALL = make_shape("sphere", 1000)
ID = np.array([[1.0, 0, 0, 0]])


def test_solid_volume_and_porosity_of_a_sphere_in_and_across_a_box():
    d = 0.02
    exact = np.pi / 6 * d ** 3
    inside = analysis.solid_volume_in_box([BALL], [0], [d], [[0, 0, 0]], ID, [-d] * 3, [d] * 3)
    assert inside == pytest.approx(exact, rel=5e-3)
    half = analysis.solid_volume_in_box([BALL], [0], [d], [[0, 0, 0]], ID, [0, -d, -d], [d, d, d])
    assert half == pytest.approx(exact / 2, rel=1e-2)
    far = analysis.solid_volume_in_box([BALL], [0], [d], [[5 * d, 0, 0]], ID, [-d] * 3, [d] * 3)
    assert far == 0.0
    phi = analysis.porosity([BALL], [0, 0], [d, d], [[0, 0, 0], [5 * d, 0, 0]], np.repeat(ID, 2, 0),
                            [-d] * 3, [d] * 3)
    assert phi == pytest.approx(1 - exact / (2 * d) ** 3, rel=1e-3)


def test_tops_of_rotated_particles():
    q = np.array([[np.cos(0.4), np.sin(0.4), 0, 0]])
    top = analysis.tops([BALL], [0], [0.2], [[0, 0, 1.0]], q)
    assert top[0] == pytest.approx(1.1, abs=2e-3)


def test_unbalanced_force_ratio_and_force_distribution():
    assert analysis.unbalanced_force_ratio(np.zeros((3, 3)), [[0, 0, 2.0]]) == 0.0
    assert analysis.unbalanced_force_ratio([[0, 0, 1.0], [0, 0, 3.0]], [[2.0, 0, 0]]) == 1.0
    # grain 1 rests on grain 0, which rests on the floor: weights 1 N; then the floor pushes 3 N
    weight = [[0, 0, -1.0], [0, 0, -1.0]]
    up = lambda f: [[0, 0, f]]  # noqa: E731
    assert np.allclose(analysis.net_forces(weight, [0], [1], up(1.0), [0], up(2.0)), 0.0)
    net = analysis.net_forces(weight, [0], [1], up(1.0), [0], up(3.0))
    assert np.allclose(net, [[0, 0, 1.0], [0, 0, 0]])
    assert analysis.unbalanced_force_ratio(net, up(1.0) + up(3.0)) == pytest.approx(0.25)
    d = analysis.force_distribution([0.1, 1.0, 1.9])
    assert d["mean"] == pytest.approx(1.0)
    assert d["weak_fraction"] == pytest.approx(1 / 3) and d["strong_fraction"] == pytest.approx(2 / 3)
    tail = analysis.force_distribution([0.5] * 8 + [1.0, 20.0])  # mean 2.5: 8 weak, 0.4, 8 (> 7)
    assert tail["weak_fraction"] == pytest.approx(0.8) and tail["strong_fraction"] == pytest.approx(0.1)
    assert np.sum(np.asarray(d["density"]) * np.diff(d["edges"])) == pytest.approx(1.0)


def test_fabric_of_isotropic_and_aligned_normals():
    axes = np.vstack([np.eye(3), -np.eye(3)])
    iso = analysis.fabric(axes, np.ones(6), np.zeros((6, 3)))
    np.testing.assert_allclose(iso["phi"], np.eye(3) / 3, atol=1e-15)
    assert iso["ac"] == pytest.approx(0, abs=1e-12) and iso["an"] == pytest.approx(0, abs=1e-12)
    up = analysis.fabric(np.array([[0, 0, 1.0], [0, 0, -1.0]]), np.ones(2), np.zeros((2, 3)))
    assert up["ac"] == pytest.approx(7.5)
    # isotropic normals, twice the force along z: F^n = diag(2, 2, 4)/6, a_n,zz = 15/2 (4/3)/8
    strong_z = analysis.fabric(axes, np.array([1, 1, 2, 1, 1, 2.0]), np.zeros((6, 3)))
    assert strong_z["a_n"][2, 2] == pytest.approx(1.25)
    # a shear force t along x on normals +-z: F^t_xz = <ft_x n_z> = 1, tr F^n = 1
    shear = analysis.fabric(np.array([[0, 0, 1.0], [0, 0, -1.0]]), np.ones(2),
                            np.array([[1.0, 0, 0], [-1.0, 0, 0]]))
    assert shear["a_t"][0, 2] == pytest.approx(5.0 * 0.5)


def test_love_weber_stress_of_a_compressed_pair_and_a_resting_grain():
    s = analysis.love_weber_stress([[0.01, 0, 0]], [[100.0, 0, 0]], 1e-6)
    assert s[0, 0] == pytest.approx(1e6) and np.count_nonzero(s) == 1
    w = analysis.love_weber_stress(np.zeros((0, 3)), np.zeros((0, 3)), 1e-6,
                                   lever=[[0, 0, -0.005]], wall_force=[[0, 0, 10.0]])
    assert w[2, 2] == pytest.approx(0.005 * 10 / 1e-6)
    p, q = analysis.p_q(np.diag([300.0, 100.0, 100.0]))
    assert p == pytest.approx(500 / 3) and q == pytest.approx(200.0)


def test_strain_inertial_number_cov_and_cundall():
    assert analysis.volumetric_strain(2.0, 1.0) == pytest.approx(np.log(2))
    assert analysis.inertial_number(0.05, 0.01, 1e5, 2650.0) == pytest.approx(0.05 * 0.01 / np.sqrt(1e5 / 2650))
    assert analysis.cov([2.0, 2.0, 2.0]) == 0.0 and analysis.cov([1.0, 3.0]) == pytest.approx(0.5)
    assert analysis.cundall_number(100, 2400, 2.0) == 120_000


def test_surface_height_averages_the_column_maxima():
    x = np.array([[0.5, 0.5, 0], [0.5, 0.5, 0], [1.5, 0.5, 0], [0.5, 1.5, 0]])
    top = np.array([1.0, 3.0, 2.0, 4.0])  # columns (0,0): 3, (1,0): 2, (0,1): 4; (1,1) empty
    assert analysis.surface_height(x, top, (0, 0), (2, 2), 1.0) == pytest.approx(3.0)


def test_repose_angle_of_a_synthetic_slope():
    rng = np.random.default_rng(0)
    x = rng.uniform(0, 0.2, 4000)
    z = np.maximum(0.0, 0.1 - np.tan(np.radians(30)) * x) * rng.uniform(0, 1, 4000)
    z[::5] = np.maximum(0.0, 0.1 - np.tan(np.radians(30)) * x[::5])  # the surface grains
    fit = analysis.repose_angle(x, z, bin_width=0.005)
    assert fit["angle_deg"] == pytest.approx(30.0, abs=1.0)


@pytest.mark.slow
def test_a_packing_in_a_box_that_is_not_square_is_measured_over_side_by_width(tmp_path):
    """The assembly's porosity box is side (x) by width (y): its solid fraction times that box
    is the grains' volume below the surface, counted in a box unbounded in y (side x side, the
    old error, would read a solid fraction half as large in this 0.04 x 0.02 m slot)."""
    import jax

    from scenarios import packing
    from scenarios.common import Recorder

    cfg = {**packing.PRESETS["quick"], "n": 12, "side": 0.04, "width": 0.02, "seed": 0}
    with jax.enable_x64(True):
        sim, shapes = packing.build(cfg, "exact")
        rec = Recorder(sim, shapes, tmp_path, cfg, every=1)
        phi, surface, _ = packing.assembly(rec, cfg["side"], cfg["width"])
        s, m = sim.state, sim.model
        solid = analysis.solid_volume_in_box(shapes, np.asarray(m.species), np.asarray(m.d_eq),
                                             np.asarray(s.x), np.asarray(s.q),
                                             (0, -1, 0), (cfg["side"], 1, surface))
    assert solid > 0
    assert (1 - phi) * cfg["side"] * cfg["width"] * surface == pytest.approx(solid, rel=1e-9)


def test_a_collapse_measures_its_creep_from_one_second_after_the_gate_to_the_end():
    from scenarios.column_collapse import rest_metrics

    t = np.r_[np.linspace(0, 0.9, 10), np.linspace(1.0, 6.0, 51)]  # packing, then the gate at 1 s
    stage = np.array(["pack"] * 10 + ["collapse"] * 51)
    fn = np.where(t < 2.0, 5.0, 1.0 + 0.1 * np.cos(t * 40))  # a flowing second, then at rest
    speed = np.where(t < 2.0, 0.3, 1e-3)
    m = rest_metrics({"t": t, "stage": stage, "fn_mean_pp": fn, "speed_mean": speed})
    rest = t >= 2.0 - 1e-9
    assert m["fn_mean_cov_rest"] == pytest.approx(np.std(fn[rest]) / np.mean(fn[rest]))
    assert m["speed_mean_rest"] == pytest.approx(1e-3)
    short = {k: v[:18] for k, v in {"t": t, "stage": stage, "fn_mean_pp": fn, "speed_mean": speed}.items()}
    assert np.isnan(rest_metrics(short)["fn_mean_cov_rest"])  # ends 0.7 s after the gate
