"""Star-shaped parts of a grain, for geometry that integrates along rays from a centroid.

The ray quadrature (`jaxdem.contact.quadrature`) and the direction tables see a grain from its
centroid and need every ray from there to cross the surface once: a grain star-shaped about its
centroid. A closed polyhedron is star-shaped about c exactly when c lies behind the plane of
every face (its kernel is the intersection of the faces' inner half-spaces), so `front_area`
decides it without a ray cast. A grain that is not (a bolt: its head overhangs its shaft) is
cut into parts that are: `star_parts` tries the planes of the faces that fail the test (the
underside of the head, for a bolt), keeps the cut that leaves the least area in front of its
parts' centroids, and cuts again until every part passes. The parts' interiors are disjoint,
so the overlap volume of two grains is the sum over their parts' pairs.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

STAR_TOL = 1e-4  # area fraction in front of its centroid below which a part counts as star-shaped
MAX_PARTS = 8
PLANES = 24  # candidate cut planes tried per cut: the largest planes of failing faces
CUT_SHIFT = 1e-6  # unit frame: a cut just off a face plane, so that no face lies in the cut


@dataclass(frozen=True, eq=False)
class Part:
    """One star-shaped part of a grain in the grain's unit frame: its mesh about its own
    centroid, where that centroid lies (`offset`), and the radius of its bounding sphere about
    it. Hashed by identity: the parts of a shape come from one cached `star_parts` call."""

    vertices: np.ndarray
    faces: np.ndarray
    offset: np.ndarray
    r_bound: float


def _faces(v: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(unit outward normals, areas) of the triangles."""
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    a = np.linalg.norm(n, axis=1)
    return n / np.maximum(a, 1e-300)[:, None], 0.5 * a


def centroid(v: np.ndarray, f: np.ndarray) -> np.ndarray:
    """The volume centroid of a closed mesh (signed tetrahedra from the origin)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    vol = np.einsum("ij,ij->i", a, np.cross(b, c)) / 6.0
    return (vol[:, None] * (a + b + c) / 4.0).sum(0) / vol.sum()


def front_area(v: np.ndarray, f: np.ndarray, c: np.ndarray) -> tuple[float, np.ndarray]:
    """(fraction of the surface area whose face planes have c in front, those faces' mask):
    zero exactly when the mesh is star-shaped about c."""
    n, a = _faces(v, f)
    front = np.einsum("ij,ij->i", n, c - v[f[:, 0]]) > 1e-12
    return float(a[front].sum() / a.sum()), front


def _manifold(v: np.ndarray, f: np.ndarray):
    import manifold3d as m3

    return m3.Manifold(m3.Mesh64(vert_properties=np.ascontiguousarray(v, np.float64),
                                 tri_verts=np.ascontiguousarray(f, np.uint32)))


def _pieces(m) -> list[tuple[np.ndarray, np.ndarray]]:
    """(vertices, faces) of each connected component of a manifold."""
    out = []
    for c in m.decompose():
        mesh = c.to_mesh64()
        v, f = np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts, np.int64)
        if len(f):
            out.append((v, f))
    return out


def _score(pieces: list) -> float:
    """Summed area fraction in front of each piece's centroid, weighted by the piece's area."""
    total = sum(_faces(v, f)[1].sum() for v, f in pieces)
    return sum(front_area(v, f, centroid(v, f))[0] * _faces(v, f)[1].sum()
               for v, f in pieces) / total


def _cut(v: np.ndarray, f: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """The mesh cut by the best of the planes of its failing faces (`front_area` about its
    centroid), each tried just in front of and just behind itself: the pieces whose summed
    front area is least."""
    _, front = front_area(v, f, centroid(v, f))
    n, a = _faces(v, f)
    off = np.einsum("ij,ij->i", n, v[f[:, 0]])
    keys = np.round(np.c_[n, off], 6)[front]
    planes, inv = np.unique(keys, axis=0, return_inverse=True)
    weight = np.bincount(inv.ravel(), weights=a[front])
    m = _manifold(v, f)
    best, out = np.inf, []
    for k in np.argsort(-weight)[:PLANES]:
        normal, d = planes[k, :3], planes[k, 3]
        for shift in (CUT_SHIFT, -CUT_SHIFT):
            pieces = [p for half in m.split_by_plane(normal, d + shift) for p in _pieces(half)]
            if len(pieces) < 2:
                continue
            s = _score(pieces)
            if s < best:
                best, out = s, pieces
    return out


@lru_cache(maxsize=16)
def star_parts(shape) -> tuple[Part, ...]:
    """The star-shaped parts of `shape` (one, the grain itself, where it is star-shaped about
    its centroid), each about its own centroid; raises where MAX_PARTS cuts do not make every
    part star-shaped."""
    v0, f0 = shape.vertices, shape.faces
    if front_area(v0, f0, np.zeros(3))[0] <= STAR_TOL:  # the canonical frame is about the centroid
        return (Part(v0, f0, np.zeros(3), float(np.linalg.norm(v0, axis=1).max())),)
    todo, done = [(v0, f0)], []
    while todo:
        v, f = todo.pop()
        c = centroid(v, f)
        if front_area(v, f, c)[0] <= STAR_TOL:
            done.append((v, f, c))
            continue
        pieces = _cut(v, f)
        if not pieces or len(todo) + len(done) + len(pieces) > MAX_PARTS:
            raise ValueError(f"{shape.name}: no cuts along its face planes make it star-shaped "
                             f"parts (at most {MAX_PARTS}), so ray quadrature cannot integrate it: "
                             "use backend 'exact' or 'neural' for it")
        todo.extend(pieces)
    return tuple(Part(v - c, f, c, float(np.linalg.norm(v - c, axis=1).max())) for v, f, c in done)
