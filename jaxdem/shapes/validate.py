"""Checks that a triangle mesh is a valid closed solid; each defect raises ValueError with its fix.

A particle must be one watertight, 2-manifold, consistently oriented, non-self-intersecting
surface enclosing positive volume: the contact-volume model (overlap volumes, area vectors S,
moment vectors G) is only defined for such solids.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree


def _signed_volume(v: NDArray, f: NDArray) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float(np.einsum("ij,ij->i", a, np.cross(b, c)).sum() / 6.0)


def _edge_counts(f: NDArray) -> tuple[NDArray, NDArray]:
    """Unique undirected edges and how many faces share each."""
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)


def _n_components(n_vertices: int, f: NDArray) -> int:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]]])
    used = np.unique(f)
    g = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n_vertices, n_vertices))
    _, labels = connected_components(g, directed=False)
    return len(np.unique(labels[used]))


def self_intersections(v: NDArray, f: NDArray, eps: float = 1e-9) -> int:
    """Number of (edge, triangle) crossings between triangles that share no vertex.

    Broad phase: bounding spheres of triangles (k-d tree); narrow phase: Moller-Trumbore
    segment-triangle tests with strict interiors, so touching neighbours do not count.
    """
    tri = v[f]
    cen = tri.mean(axis=1)
    rad = np.linalg.norm(tri - cen[:, None], axis=2).max(axis=1)
    pairs = cKDTree(cen).query_pairs(2.0 * rad.max() + 1e-12, output_type="ndarray")
    if len(pairs) == 0:
        return 0
    i, j = pairs[:, 0], pairs[:, 1]
    close = np.linalg.norm(cen[i] - cen[j], axis=1) <= rad[i] + rad[j]
    share = (f[i][:, :, None] == f[j][:, None, :]).any(axis=(1, 2))
    i, j = i[close & ~share], j[close & ~share]
    if len(i) == 0:
        return 0
    hits = 0
    for s_idx, t_idx in ((i, j), (j, i)):
        ts = tri[t_idx]
        for k in range(3):
            p0 = tri[s_idx, k]
            d = tri[s_idx, (k + 1) % 3] - p0
            e1, e2 = ts[:, 1] - ts[:, 0], ts[:, 2] - ts[:, 0]
            h = np.cross(d, e2)
            a = np.einsum("ij,ij->i", e1, h)
            ok = np.abs(a) > 1e-300
            inv = np.where(ok, 1.0 / np.where(ok, a, 1.0), 0.0)
            s = p0 - ts[:, 0]
            u = inv * np.einsum("ij,ij->i", s, h)
            q = np.cross(s, e1)
            w = inv * np.einsum("ij,ij->i", d, q)
            t = inv * np.einsum("ij,ij->i", e2, q)
            hit = ok & (u > eps) & (w > eps) & (u + w < 1 - eps) & (t > eps) & (t < 1 - eps)
            hits += int(hit.sum())
    return hits


def validate_mesh(vertices: NDArray, faces: NDArray, repair_inverted: bool = True) -> NDArray:
    """Return the faces of a valid closed solid (flipped if the mesh was inside out).

    Raises ValueError naming the first defect found and how to fix it.
    """
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) < 4:
        raise ValueError(
            f"mesh arrays have shapes {v.shape} and {f.shape}: expected vertices (n, 3) and "
            "at least 4 triangular faces (m, 3)"
        )
    if not np.isfinite(v).all():
        raise ValueError("mesh has NaN or infinite vertex coordinates: fix or drop those vertices")
    if f.min() < 0 or f.max() >= len(v):
        raise ValueError("mesh faces index vertices that do not exist: rebuild the face array")
    tri = v[f]
    area2 = np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    scale = float(np.ptp(v, axis=0).max())
    if scale <= 0:
        raise ValueError("mesh has zero volume: all vertices coincide")
    n_degen = int((area2 <= 1e-14 * scale**2).sum())
    if n_degen:
        raise ValueError(
            f"mesh has {n_degen} degenerate (zero-area) faces: remove them, e.g. "
            "mesh.update_faces(mesh.nondegenerate_faces()) in trimesh, then merge vertices"
        )
    edges, counts = _edge_counts(f)
    if (counts > 2).any():
        raise ValueError(
            f"mesh is non-manifold: {int((counts > 2).sum())} edges are shared by more than two "
            "faces; split the touching parts or repair the mesh (e.g. pymeshfix) before use"
        )
    if (counts == 1).any():
        raise ValueError(
            f"mesh is not watertight: {int((counts == 1).sum())} boundary edges (holes); close "
            "them, e.g. trimesh.repair.fill_holes(mesh) or pymeshfix, or re-export a closed solid"
        )
    directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    if len(np.unique(directed, axis=0)) != len(directed):
        raise ValueError(
            "mesh faces are not consistently oriented (some are flipped): fix the winding, "
            "e.g. trimesh.repair.fix_winding(mesh)"
        )
    n_comp = _n_components(len(v), f)
    if n_comp != 1:
        raise ValueError(
            f"mesh has {n_comp} disconnected parts: a particle must be one solid; split it "
            "(trimesh mesh.split()) and use each part as its own shape"
        )
    vol = _signed_volume(v, f)
    if abs(vol) <= 1e-9 * scale**3:
        raise ValueError(
            f"mesh encloses zero volume ({vol:.3e} for extent {scale:.3e}): it is flat or "
            "collapsed; supply a closed solid"
        )
    n_cross = self_intersections(v, f)
    if n_cross:
        raise ValueError(
            f"mesh self-intersects ({n_cross} edge-triangle crossings): repair it, e.g. with "
            "pymeshfix or by remeshing the outer surface"
        )
    if vol < 0:
        if not repair_inverted:
            raise ValueError("mesh is inverted (faces wound inward): flip the faces (mesh.invert())")
        warnings.warn("mesh was inverted (faces wound inward, negative volume); flipped the faces",
                      stacklevel=3)
        f = f[:, ::-1].copy()
    return f
