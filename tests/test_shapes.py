"""Shapes: canonical frame, vertex counts, triangle quality, analytic properties, bad meshes."""

import warnings

import numpy as np
import pytest
import trimesh

from jaxdem.rotations import quat_to_matrix, random_quaternions
from jaxdem.shapes import Shape, bolt, ellipsoid, sand, sphere, superquadric, validate_mesh

UNIT = np.pi / 6

CASES = [(sphere, {}), (sand, {"seed": 3}), (ellipsoid, {}), (superquadric, {}), (bolt, {})]


@pytest.mark.parametrize("fn,kw", CASES, ids=[c[0].__name__ for c in CASES])
@pytest.mark.parametrize("n", [200, 1000])
def test_library_counts_quality_and_canonical_frame(fn, kw, n):
    s = fn(n_vertices=n, **kw)
    assert abs(s.n_vertices / n - 1) <= 0.03
    assert s.mesh.is_watertight and s.mesh.is_winding_consistent
    assert s.volume == pytest.approx(UNIT, rel=1e-9)
    assert np.allclose(s.mesh.center_mass, 0, atol=1e-9)
    inertia = np.asarray(s.mesh.moment_inertia)
    assert np.allclose(inertia - np.diag(np.diag(inertia)), 0, atol=1e-9)
    assert np.all(np.diff(np.diag(inertia)) >= -1e-12)  # ascending principal moments
    e = s.edge_lengths()
    assert e.std() / e.mean() < 0.25  # uniform triangles
    assert np.percentile(s.min_angles_deg(), 1) > (12 if fn is bolt and n == 200 else 20)
    assert 0 < s.r_inner < s.r_bound


def test_top_of_vertex_range():
    s = sand(n_vertices=5000, seed=0)
    assert abs(s.n_vertices / 5000 - 1) <= 0.03
    assert np.percentile(s.min_angles_deg(), 1) > 30


def test_sphere_analytic_properties():
    s = sphere(1000)
    # Solid sphere of diameter 1: I = (2/5) m r^2 = pi/60 per unit density.
    assert np.allclose(s.inertia, np.pi / 60, rtol=5e-3)
    assert s.r_bound == pytest.approx(0.5, rel=5e-3)
    # Convex mesh around the origin: distance to the surface = nearest face plane.
    t = s.vertices[s.faces]
    nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    plane_d = np.abs(np.einsum("ij,ij->i", nrm / np.linalg.norm(nrm, axis=1, keepdims=True), t[:, 0]))
    assert s.r_inner == pytest.approx(plane_d.min(), abs=1e-12)
    assert s.r_inner < np.linalg.norm(s.vertices, axis=1).min()


def test_r_inner_is_exact_surface_distance_for_concave_bolt():
    s = bolt(400)
    rng = np.random.default_rng(0)
    t = s.vertices[s.faces]
    w = rng.dirichlet([1, 1, 1], size=(len(t), 20))
    pts = np.einsum("fkc,fcx->fkx", w, t).reshape(-1, 3)
    dmin = np.linalg.norm(pts, axis=1).min()
    assert s.r_inner <= dmin + 1e-12
    assert s.r_inner > 0.97 * dmin  # dense sampling comes close to the exact minimum


def test_ellipsoid_axes_sorted_and_proportions_kept():
    s = ellipsoid(0.6, 1.0, 0.8, n_vertices=1000)
    ext = np.ptp(s.vertices, axis=0)
    assert ext[0] > ext[1] > ext[2]  # smallest moment (longest axis) along x
    assert np.allclose(ext / ext[0], [1.0, 0.8, 0.6], atol=0.01)


def test_sand_is_star_shaped_with_aspect_near_one():
    s = sand(400, seed=0)
    ext = np.ptp(s.vertices, axis=0)
    assert 1.0 < ext[0] / ext[2] < 1.5
    assert np.linalg.norm(s.vertices, axis=1).min() > 0.3  # no spikes into the centre
    t = s.vertices[s.faces]
    nrm = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    assert np.all(np.einsum("ij,ij->i", nrm, t.mean(axis=1)) > 0)  # every face seen from the centroid


def test_bolt_is_concave_with_sharp_edges():
    s = bolt(1000)
    assert s.volume / s.mesh.convex_hull.volume < 0.85
    sharp = np.degrees(s.mesh.face_adjacency_angles) > 60
    assert sharp.sum() > 50  # hexagon and shaft-end creases survive remeshing


def test_canonical_frame_is_pose_and_scale_invariant():
    s = sand(400, seed=1)
    rng = np.random.default_rng(5)
    r = quat_to_matrix(random_quaternions(rng, 1)[0])
    moved = 0.037 * s.vertices @ r.T + np.array([1.0, -2.0, 0.5])
    back = Shape.from_mesh(moved, s.faces, name="sand")
    assert np.allclose(back.vertices, s.vertices, atol=1e-9)
    assert back.same_mesh(s)  # the hash may differ: rounding noise, see below
    assert back.params["source_d_eq"] == pytest.approx(0.037, rel=1e-9)


def test_hash_is_stable_and_discriminating(tmp_path):
    a = sand(400, seed=2)
    sand.cache_clear()
    assert sand(400, seed=2).hash == a.hash
    assert sand(400, seed=4).hash != a.hash
    a.save(tmp_path / "a.npz")
    assert Shape.load(tmp_path / "a.npz").hash == a.hash


def test_a_mesh_rebuilt_with_rounding_noise_is_the_same_mesh(rebuilt):
    """Another numpy or trimesh rebuilds a library shape with ~1e-12 of noise, which flipped the
    bolt's hash in CI (2026-12-16). `same_mesh` is the identity; the hash is only a cache key."""
    s = sand(400, seed=0)
    near, far = rebuilt(s), rebuilt(s, shift=1e-6)
    assert near.same_mesh(s) and s.same_mesh(near)
    assert not far.same_mesh(s) and not sand(400, seed=4).same_mesh(s)


@pytest.mark.parametrize("ext", ["stl", "obj", "ply"])
def test_from_file_roundtrip_and_remesh(tmp_path, ext):
    s = sand(400, seed=0)
    path = tmp_path / f"grain.{ext}"
    trimesh.Trimesh(s.vertices * 0.01 + 3.0, s.faces, process=False).export(path)
    t = Shape.from_file(path)
    assert t.volume == pytest.approx(UNIT, rel=1e-9)
    assert np.allclose(t.inertia, s.inertia, rtol=1e-5)
    assert t.params["source_d_eq"] == pytest.approx(0.01, rel=1e-5)
    r = Shape.from_file(path, n_vertices=300)
    assert abs(r.n_vertices / 300 - 1) <= 0.03
    assert np.allclose(r.inertia, s.inertia, rtol=0.02)


def test_from_file_errors(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        Shape.from_file(tmp_path / "missing.stl")
    bad = tmp_path / "bad.stl"
    bad.write_bytes(b"this is not a mesh")
    with pytest.raises(ValueError):
        Shape.from_file(bad)


def _tet():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    return v, f


def test_bad_mesh_open():
    v, f = _tet()
    with pytest.raises(ValueError, match="not watertight.*fill_holes"):
        validate_mesh(np.vstack([v, [[1, 1, 1]]]), np.vstack([f[:3], [[1, 2, 4]]]))


def test_bad_mesh_non_manifold():
    v, f = _tet()
    v2 = np.vstack([v, [[1, 1, -1]]])
    f2 = np.vstack([f, [[0, 1, 4], [1, 2, 4], [2, 0, 4]]])  # a second solid glued on face 0-1-2
    with pytest.raises(ValueError, match="non-manifold"):
        validate_mesh(v2, f2)


def test_bad_mesh_self_intersecting():
    s = sphere(200)
    v = s.vertices.copy()
    k = int(np.argmax(v[:, 2]))
    v[k] = [0.0, 0.0, -0.9]  # drag the north pole through the south side
    with pytest.raises(ValueError, match="self-intersects"):
        validate_mesh(v, s.faces)


def test_bad_mesh_zero_volume():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    with pytest.raises(ValueError, match="zero volume"):
        validate_mesh(v, f)


def test_bad_mesh_inconsistent_winding_and_parts():
    v, f = _tet()
    f2 = f.copy()
    f2[0] = f2[0][::-1]
    with pytest.raises(ValueError, match="consistently oriented.*fix_winding"):
        validate_mesh(v, f2)
    with pytest.raises(ValueError, match="2 disconnected parts"):
        validate_mesh(np.vstack([v, v + 5]), np.vstack([f, f + 4]))


def test_inverted_mesh_is_repaired_with_warning():
    s = sphere(200)
    with pytest.warns(UserWarning, match="inverted"):
        t = Shape.from_mesh(s.vertices, s.faces[:, ::-1])
    assert t.volume == pytest.approx(UNIT, rel=1e-9)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        with pytest.raises(ValueError, match="inverted"):
            validate_mesh(s.vertices, s.faces[:, ::-1], repair_inverted=False)
