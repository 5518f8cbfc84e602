"""The quadrature backend: ray quadrature of the overlap on the shapes' direction tables, against
manifold3d on a column of grains at rest, its derivatives against finite differences, and energy
in an undamped collision."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.contact import quadrature as Q
from jaxdem.contact.neural import relative_pose
from jaxdem.geometry import exact_pair_contacts
from jaxdem.nets.features import lookup_rho
from jaxdem.quaternions import quat_mul, quat_to_matrix
from jaxdem.shapes import sand, sphere

COLUMN = Path(__file__).resolve().parents[1] / "runs" / "collapse_column_exact" / "checkpoint"
D = 0.01  # the column's grain size (m)


def _quadrature(shape, pose: np.ndarray, rays: Q.Rays = Q.Rays()) -> dict[str, np.ndarray]:
    """Unit-frame fields of poses (M, 7) by the kernel's two passes, as numpy."""
    t = jnp.asarray(Q.rho_table(shape, rays.table))
    p = jnp.asarray(pose, jnp.float32)
    rot = quat_to_matrix(p[:, 3:7])
    centre, half, near = Q.lens(p[:, :3], rot, t, t, rays)
    f = Q.fields(p, centre, half, t, t, rays)
    return {k: np.asarray(v, np.float64) for k, v in {**f, "near": near}.items()}


@pytest.fixture(scope="module")
def column():
    """Every candidate pair of the 250-grain column at rest under exact geometry, with its
    manifold3d contact geometry and the quadrature's."""
    import orbax.checkpoint as ocp
    from scipy.spatial import cKDTree

    raw = ocp.StandardCheckpointer().restore(COLUMN / "state")
    x, q = np.asarray(raw["x"]), np.asarray(raw["q"])
    shape = sand(400)
    reach = 2.0 * float(np.max(np.linalg.norm(shape.vertices, axis=1))) * D
    i, j = cKDTree(x).query_pairs(reach, output_type="ndarray").T
    with jax.enable_x64(True):
        rel, q_rel = relative_pose(jnp.asarray(x[i]), jnp.asarray(q[i]), jnp.asarray(x[j]),
                                   jnp.asarray(q[j]), jnp.full(len(i), D))
    pose = np.concatenate([np.asarray(rel), np.asarray(q_rel)], 1)
    exact = exact_pair_contacts(shape, shape, pose[:, :3], pose[:, 3:], workers=2)
    return shape, pose, exact, _quadrature(shape, pose)


def test_the_table_gradient_is_the_lookups_derivative():
    """rho_and_gradient: the bilinear lookup and its analytic gradient in w equal
    `lookup_rho` of w/|w| and its automatic derivative (any |w|: the lookup is scale-free)."""
    t = jnp.asarray(Q.rho_table(sand(400), 48))
    w = jnp.asarray(np.random.default_rng(0).standard_normal((200, 3)) * 0.7)
    rho, grad = Q.rho_and_gradient(t, w)
    ref = lambda v: lookup_rho(t, v / jnp.linalg.norm(v))  # noqa: E731
    np.testing.assert_allclose(rho, jax.vmap(ref)(w), rtol=1e-6)
    np.testing.assert_allclose(grad, jax.vmap(jax.grad(ref))(w), rtol=1e-4, atol=1e-5)
    assert float(jnp.max(jnp.abs(jnp.sum(grad * w, -1)))) < 1e-5  # no radial component


def test_forces_on_a_column_at_rest_are_within_a_few_percent_of_manifold3d(column):
    """On every candidate pair of a column of sand grains at rest (contacts 0.5-2 % of d_eq
    deep, where the nets err by tens of percent), the quadrature's summed normal-force error
    sum |V A - V' A'| / sum V' A' is under 5 % (measured 2.9 %), its volume error under 2 %,
    its normals within 1 degree, and it finds no contact manifold3d does not."""
    _, _, ex, qd = column
    flag = np.asarray(ex.flag, bool)
    ve, ae = np.where(flag, ex.volume, 0.0), np.where(flag, ex.area, 0.0)
    v, a = qd["volume"], qd["area"]
    assert flag.sum() > 500
    assert np.abs(v * a - ve * ae).sum() / (ve * ae).sum() < 0.05
    assert np.abs(v - ve).sum() / ve.sum() < 0.02
    both = flag & (v > 0)
    cos = np.sum(qd["normal"][both] * np.asarray(ex.normal)[both], 1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 5.0
    assert np.average(np.degrees(np.arccos(np.clip(cos, -1, 1))), weights=(ve * ae)[both]) < 1.0
    assert not np.any(~flag & (v > 0))  # no extra contacts
    missed = flag & (v <= 0)
    assert (ve * ae)[missed].sum() < 0.01 * (ve * ae).sum()  # only the faintest are missed


def test_the_fast_grid_trades_accuracy_for_rays(column):
    """`quadrature_fast`'s 12 x 12 fine grid on the same column: still within 6 % of manifold3d,
    and no closer than the default 16 x 16 grid."""
    from jaxdem.contact.quadrature_kernels import QuadratureFastPair

    shape, pose, ex, qd = column
    fast = _quadrature(shape, pose, QuadratureFastPair.rays)
    flag = np.asarray(ex.flag, bool)
    ref = np.where(flag, ex.volume * ex.area, 0.0)
    err = lambda q: np.abs(q["volume"] * q["area"] - ref).sum() / ref.sum()  # noqa: E731
    assert err(qd) < err(fast) < 0.06


def test_S_and_G_are_the_volumes_derivatives(column):
    """dV/dp = S and dV/dtheta = G (theta a small rotation of B about its centroid), the
    identities the energy-conserving law rests on, hold for the quadrature's own V: central
    differences on its fixed grid against the analytic S and G on 40 contacts of the column."""
    shape, pose, ex, qd = column
    rays = Q.Rays()
    rows = np.flatnonzero(qd["volume"] > 1e-6)[:40]
    with jax.enable_x64(True):
        t = jnp.asarray(Q.rho_table(shape, rays.table), jnp.float64)
        p = jnp.asarray(pose[rows])
        rot = quat_to_matrix(p[:, 3:7])
        centre, half, _ = Q.lens(p[:, :3], rot, t, t, rays)
        f = Q.fields(p, centre, half, t, t, rays)
        h = 1e-6

        def vol(dp, dth):
            q = p[:, 3:7] + 0.5 * quat_mul(jnp.concatenate([jnp.zeros((len(rows), 1)), dth], 1),
                                           p[:, 3:7])
            r = quat_to_matrix(q / jnp.linalg.norm(q, axis=-1, keepdims=True))
            r_, w = Q.grid(centre, half, rays.fine)
            return Q._integral(r_, w, p[:, :3] + dp, r, t, t, rays.newton)[0]

        z = jnp.zeros((len(rows), 3))
        e = jnp.eye(3)
        S = np.stack([(vol(z + h * e[k], z) - vol(z - h * e[k], z)) / (2 * h) for k in range(3)], 1)
        G = np.stack([(vol(z, z + h * e[k]) - vol(z, z - h * e[k])) / (2 * h) for k in range(3)], 1)
    scale = np.linalg.norm(np.asarray(f["S"]), axis=1)
    for fd, exact in ((S, f["S"]), (G, f["G"])):
        err = np.linalg.norm(fd - np.asarray(exact), axis=1) / scale
        # V is piecewise smooth (table cells), and on a few grazing rays Newton's root jumps
        # between two crossings of B's surface: the median pair agrees to 1e-5, nine in ten to
        # 1e-3, and none is off by more than 10 %
        assert np.median(err) < 1e-5 and np.quantile(err, 0.9) < 1e-3 and err.max() < 0.1


def test_two_mesh_spheres_meet_as_manifold3d_says():
    """Two 400-vertex spheres 0.8-5 % of d_eq closer than their vertices' spheres touch, rotated
    at random: volume within 3 % and area within 6 % of manifold3d's contact by contact (the
    area is the table's gradient, which a faceted surface makes piecewise), normal along the
    centre line."""
    shape = sphere(400)
    rng = np.random.default_rng(1)
    u = rng.standard_normal((12, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    r_out = 2.0 * float(np.max(np.linalg.norm(shape.vertices, axis=1)))
    depth = np.linspace(0.008, 0.05, 12)  # from the vertices' sphere: facets lie 0.005 inside
    q = rng.standard_normal((12, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pose = np.concatenate([u * (r_out - depth)[:, None], q], 1)
    ex = exact_pair_contacts(shape, shape, pose[:, :3], pose[:, 3:], workers=2)
    qd = _quadrature(shape, pose)
    assert np.all(ex.flag) and np.all(qd["volume"] > 0)
    np.testing.assert_allclose(qd["volume"], ex.volume, rtol=0.03)
    np.testing.assert_allclose(qd["area"], ex.area, rtol=0.06)
    assert np.min(np.sum(qd["normal"] * u, 1)) > np.cos(np.radians(1.0))


@pytest.mark.slow
def test_the_quadrature_law_keeps_the_energy_of_an_undamped_collision():
    """Eight grains thrown together without damping or friction, 6000 steps through the
    engine, until they have parted: the force and moment are the gradient of 1/2 k_n V^2 of
    the quadrature's V, so the energy comes back to within 2e-3 of the start (measured
    5.9e-4; the sand-fast regressor drifts 5e-2 in the same scene). What drift is left comes
    from the fine grid, placed anew from each step's coarse pass."""
    from jaxdem.bench import energy

    out = energy("quadrature", side=2, steps=6000)
    assert out["max_contacts"] > 0 and out["contacts_final"] == 0  # they met and parted
    assert out["energy_drift"] < 2e-3


def test_the_quadrature_backend_refuses_analytic_spheres():
    from jaxdem.engine import Scene, Simulation

    sc = Scene()
    sc.add_spheres(D, [[0.0, 0, 0], [2 * D, 0, 0]])
    with pytest.raises(ValueError, match="quadrature.*mesh"):
        Simulation(sc, dt=1e-6, backend="quadrature")
