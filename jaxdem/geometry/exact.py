"""Exact contact geometry between meshes with manifold3d ("GeoDEM", docs/PHYSICS.md §2).

For a pair, O = A ∩ B is computed by a mesh Boolean in A's canonical unit frame. The faces of O
that come from B's surface (manifold3d keeps face provenance: `run_original_id`) give

    S = ∫_{∂B∩A} n_B dS,   G = ∫_{∂B∩A} x × n_B dS,

so that dV/du_B = S and dV/dθ_B = G (θ: small rotation of B about A's centroid). Derived fields:
area = |S|, normal = -S/|S| (from A to B), point = S × G / |S|² (the line of action's point
nearest A's centroid), and the overlap's volume centroid. A full inclusion has S = 0: there
area = 0, normal = 0 and point = centroid.

For the incremental kernel the Boolean also gives the Hessian of V in B's pose change
z = (du, dθ) (dθ: B's rotation about its own centroid), exactly, from the rim where ∂A meets
∂B: along a rim edge of A's face normal n_a and B's face normal n_b the patch ∂B∩A grows by
-(n_a · v) / sin φ per unit length when B's points move with v = du + dθ × (x - u_B), so

    z^T H z = (dθ × S) · du - Σ_rim ∫ (n_b · v)(n_a · v) / sin φ dl,

(the first term from the normals turning with B; sin φ = |n_a × n_b|), integrated exactly by
Simpson's rule along each straight edge (docs/PHYSICS.md §3).

For a plane boundary {x · n >= d} (the wall's solid side; n points from the particle to the wall,
d the signed centroid-plane distance) the wall plays B's role: S = -n A_section.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
import atexit
import os
import shutil
import tempfile
from functools import lru_cache
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..rotations import quat_to_matrix
from ..shapes import Shape

Array = NDArray[np.float64]
FIELDS = ("flag", "volume", "area", "normal", "point", "centroid", "S", "G")


@dataclass(frozen=True)
class ContactGeometry:
    """Contact fields of one contact (scalars / 3-vectors) or of a batch (leading axis)."""

    flag: NDArray[np.bool_]
    volume: Array
    area: Array
    normal: Array
    point: Array
    centroid: Array
    S: Array
    G: Array

    def as_dict(self) -> dict[str, np.ndarray]:
        return {f.name: getattr(self, f.name) for f in fields(self)}

    def __len__(self) -> int:
        return int(np.size(self.flag))


def _cross(a: Array, b: Array) -> Array:
    """Row-wise cross product (cheaper than np.cross for the small arrays of one contact)."""
    a0, a1, a2 = a[:, 0], a[:, 1], a[:, 2]
    b0, b1, b2 = b[:, 0], b[:, 1], b[:, 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=1)


def _moments(verts: Array, tri: NDArray, b_rows: list[slice]) -> tuple[float, Array, Array, Array]:
    """Volume, volume centroid, S and G of a closed mesh; faces in `b_rows` lie on ∂B."""
    x = verts[tri]  # (m, 3 corners, 3)
    p0, p1, p2 = x[:, 0], x[:, 1], x[:, 2]
    cr = _cross(p1 - p0, p2 - p0)  # twice the area vectors
    tet = (p0 * cr).sum(axis=1) / 6.0  # signed tetra volumes with apex at the origin
    vol = float(tet.sum())
    if vol <= 0.0:
        return 0.0, np.zeros(3), np.zeros(3), np.zeros(3)
    csum = p0 + p1 + p2
    centroid = tet @ csum / (4.0 * vol)
    av = np.concatenate([cr[r] for r in b_rows]) * 0.5
    c = np.concatenate([csum[r] for r in b_rows]) / 3.0
    return vol, centroid, av.sum(axis=0), _cross(c, av).sum(axis=0)  # G exact for flat faces


def _rim(tri: NDArray, is_b: NDArray) -> tuple[NDArray, NDArray, NDArray]:
    """The rim edges of a closed mesh whose faces `is_b` lie on ∂B and the others on ∂A: their
    two vertex indices (E, 2), A's face and B's face (E,). Empty if the mesh is not closed."""
    e = tri[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    face = np.repeat(np.arange(len(tri)), 3)
    key = np.sort(e, axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, face = key[order], face[order]
    if len(key) % 2 or not np.array_equal(key[0::2], key[1::2]):
        return np.zeros((0, 2), int), np.zeros(0, int), np.zeros(0, int)
    f1, f2 = face[0::2], face[1::2]
    rim = is_b[f1] != is_b[f2]
    f1, f2 = f1[rim], f2[rim]
    return key[0::2][rim], np.where(is_b[f1], f2, f1), np.where(is_b[f1], f1, f2)


def _hessian(verts: Array, tri: NDArray, b_rows: list[slice], u_b: Array, S: Array) -> Array:
    """The 6 x 6 Hessian of V in z = (du, dθ) (B's rotation about its centroid u_b) of the
    overlap mesh (module docstring); faces `b_rows` lie on ∂B."""
    is_b = np.zeros(len(tri), bool)
    for r in b_rows:
        is_b[r] = True
    cr = _cross(verts[tri[:, 1]] - verts[tri[:, 0]], verts[tri[:, 2]] - verts[tri[:, 0]])
    n = cr / np.maximum(np.sqrt((cr * cr).sum(axis=1)), 1e-300)[:, None]
    ends, fa, fb = _rim(tri, is_b)
    p, q, na, nb = verts[ends[:, 0]], verts[ends[:, 1]], n[fa], n[fb]
    length = np.sqrt(((q - p) ** 2).sum(axis=1))
    weight = length / np.maximum(np.sqrt((_cross(na, nb) ** 2).sum(axis=1)), 1e-6)
    h = np.zeros((6, 6))
    for w, x in ((1 / 6, p), (2 / 3, 0.5 * (p + q)), (1 / 6, q)):  # Simpson along each edge
        r = x - u_b
        a = np.concatenate([na, _cross(r, na)], axis=1)
        b = np.concatenate([nb, _cross(r, nb)], axis=1) * (w * weight)[:, None]
        h -= 0.5 * (b.T @ a + a.T @ b)
    sx = np.array([[0.0, -S[2], S[1]], [S[2], 0.0, -S[0]], [-S[1], S[0], 0.0]])
    h[:3, 3:] -= 0.5 * sx
    h[3:, :3] += 0.5 * sx
    return h


NO_CONTACT = (False, 0.0, 0.0, np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3))
NO_HESSIAN = np.zeros((6, 6))


def _derived(vol: float, centroid: Array, S: Array, G: Array) -> tuple:
    """All contact fields from V, centroid, S and G."""
    if vol <= 0.0:
        return NO_CONTACT
    area = float(np.sqrt(S @ S))
    if area <= 1e-14:  # B inside A (or A inside B): no boundary, no normal
        return True, vol, 0.0, np.zeros(3), centroid, centroid, S, G
    return True, vol, area, -S / area, _cross(S[None], G[None])[0] / area**2, centroid, S, G


def _runs(out, wanted_id: int) -> list[slice]:
    """Face-row slices of the runs of `out` whose faces come from the solid `wanted_id`."""
    idx = np.asarray(out.run_index) // 3  # run_index counts entries of tri_verts.ravel()
    ids = np.asarray(out.run_original_id)
    return [slice(int(idx[k]), int(idx[k + 1])) for k in range(len(ids)) if ids[k] == wanted_id]


def _pose_matrices(pos: Array, quat: Array) -> Array:
    m = np.empty((len(pos), 3, 4))
    m[:, :, :3], m[:, :, 3] = quat_to_matrix(quat), pos
    return m


class _PairKernel:
    """manifold3d solids of A (identity) and B (a fresh original id), built once per shape pair."""

    def __init__(self, shape_a: Shape, shape_b: Shape, scale_b: float = 1.0):
        import manifold3d as m3

        def solid(s: Shape, k: float):
            return m3.Manifold(m3.Mesh64(vert_properties=np.ascontiguousarray(s.vertices * k),
                                         tri_verts=s.faces.astype(np.uint64))).as_original()

        self.a = solid(shape_a, 1.0)
        self.b = solid(shape_b, float(scale_b))
        self.a_id, self.b_id = self.a.original_id(), self.b.original_id()
        self.r_a = shape_a.r_bound
        self.reach = shape_a.r_bound + scale_b * shape_b.r_bound

    def pair(self, m: Array) -> tuple:
        """Contact of B placed by the 3x4 matrix m = [R | t] (in A's frame)."""
        return self.expansion(m, hessian=False)[0]

    def expansion(self, m: Array, hessian: bool = True) -> tuple[tuple, Array]:
        """Contact of B placed by m and the Hessian of V in B's pose change (zero without)."""
        if m[0, 3] ** 2 + m[1, 3] ** 2 + m[2, 3] ** 2 >= self.reach**2:  # bounding spheres apart
            return NO_CONTACT, NO_HESSIAN
        out = (self.a ^ self.b.transform(m)).to_mesh64()
        tri = np.asarray(out.tri_verts).astype(np.int64)
        if len(tri) == 0:
            return NO_CONTACT, NO_HESSIAN
        verts, b_rows = np.asarray(out.vert_properties)[:, :3], _runs(out, self.b_id)
        row = _derived(*_moments(verts, tri, b_rows))
        if not (hessian and row[0]):
            return row, NO_HESSIAN
        return row, _hessian(verts, tri, b_rows, m[:, 3], row[6])

    def gap(self, m: Array, search: float) -> float:
        """Smallest distance between A and B placed by m, capped at `search` (0 where they
        touch): how far the pair may move before it can come into contact."""
        if m[0, 3] ** 2 + m[1, 3] ** 2 + m[2, 3] ** 2 >= (self.reach + search) ** 2:
            return float(search)
        return float(min(self.a.min_gap(self.b.transform(m), float(search)), search))

    def plane(self, normal: Array, distance: float) -> tuple:
        """Contact of the half-space {x · normal >= distance}."""
        if distance >= self.r_a:  # plane beyond the bounding sphere
            return NO_CONTACT
        out = self.a.trim_by_plane(tuple(normal), float(distance)).to_mesh64()
        tri = np.asarray(out.tri_verts)
        if len(tri) == 0:
            return NO_CONTACT
        # S and G of the wall side follow from ∮ n dS = 0 and ∮ x × n dS = 0 over ∂O.
        vol, centroid, s_a, g_a = _moments(np.asarray(out.vert_properties)[:, :3], tri,
                                           _runs(out, self.a_id))
        return _derived(vol, centroid, -s_a, -g_a)


@lru_cache(maxsize=32)
def _kernel(shape_a: Shape, shape_b: Shape | None, scale_b: float) -> _PairKernel:
    return _PairKernel(shape_a, shape_b if shape_b is not None else shape_a, scale_b)


def _pack(rows: list[tuple]) -> ContactGeometry:
    cols = list(zip(*rows)) if rows else [[] for _ in FIELDS]
    arrs = [np.asarray(c, dtype=bool if k == 0 else float) for k, c in enumerate(cols)]
    if not rows:
        arrs = [a.reshape((0,) + ((3,) if k >= 3 else ())) for k, a in enumerate(arrs)]
    return ContactGeometry(*arrs)


def exact_pair_contact(shape_a: Shape, shape_b: Shape, rel_pos: ArrayLike, rel_quat: ArrayLike,
                       scale_b: float = 1.0) -> ContactGeometry:
    """Exact contact of B (pose in A's canonical unit frame; size scale_b = d_B / d_A) on A."""
    k = _kernel(shape_a, shape_b, float(scale_b))
    row = k.pair(_pose_matrices(np.reshape(rel_pos, (1, 3)), np.reshape(rel_quat, (1, 4)))[0])
    return ContactGeometry(*(np.asarray(x) for x in row))


def exact_plane_contact(shape: Shape, normal: ArrayLike, distance: float) -> ContactGeometry:
    """Exact contact of the half-space {x · n >= distance} (particle frame, unit size)."""
    n = np.asarray(normal, float)
    n = n / np.linalg.norm(n)
    row = _kernel(shape, None, 1.0).plane(n, float(distance))
    return ContactGeometry(*(np.asarray(x) for x in row))


# ---- batched evaluation over a process pool -------------------------------------------------
# Worker tasks name shapes by content hash; each shape is written once to a per-process folder
# that the workers read on first use, so a step's task carries poses, not meshes.
_SHAPE_DIR: dict[str, Path] = {}


def _publish(shape: Shape) -> tuple[str, str]:
    """(folder, hash) under which workers find `shape`; written once, atomically."""
    if "dir" not in _SHAPE_DIR:
        _SHAPE_DIR["dir"] = Path(tempfile.mkdtemp(prefix="jaxdem-shapes-"))
        atexit.register(shutil.rmtree, _SHAPE_DIR["dir"], True)
    path = _SHAPE_DIR["dir"] / f"{shape.hash}.npz"
    if not path.exists():
        tmp = path.with_suffix(".tmp.npz")
        shape.save(tmp)
        os.replace(tmp, path)
    return str(_SHAPE_DIR["dir"]), shape.hash


@lru_cache(maxsize=32)
def _shape(ref: tuple[str, str]) -> Shape:
    return Shape.load(Path(ref[0]) / f"{ref[1]}.npz")


def _pair_rows(args: tuple) -> list[tuple]:
    ref_a, ref_b, scale_b, pos, quat, search = args
    k = _kernel(_shape(ref_a), _shape(ref_b), scale_b)
    if search <= 0:
        return [k.pair(m) for m in _pose_matrices(pos, quat)]
    out = []
    for m in _pose_matrices(pos, quat):
        row, h = k.expansion(m)
        out.append(row + ((0.0 if row[0] else k.gap(m, search)), h))
    return out


def _plane_rows(args: tuple) -> list[tuple]:
    ref, normals, dists = args
    k = _kernel(_shape(ref), None, 1.0)
    return [k.plane(n, d) for n, d in zip(normals, dists)]


def default_workers() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


_POOLS: dict[int, object] = {}


def mp_context():
    """Fork while JAX is not loaded (fast, no `if __name__ == "__main__"` guard needed); spawn
    once JAX runs threads, since forking a multi-threaded process can deadlock."""
    import multiprocessing as mp
    import sys

    return mp.get_context("spawn" if "jax" in sys.modules else "fork")


def _pool(workers: int):
    """A persistent worker pool; each worker caches the manifold3d solids it has built."""
    if workers not in _POOLS:
        _POOLS[workers] = mp_context().Pool(workers)
    return _POOLS[workers]


def _run_batched(fn, chunks: list[tuple], workers: int) -> list[tuple]:
    if workers <= 1 or len(chunks) <= 1:
        return [r for c in chunks for r in fn(c)]
    return [r for part in _pool(workers).map(fn, chunks) for r in part]


def _split(n: int, workers: int, min_chunk: int = 64) -> list[slice]:
    k = max(1, min(4 * workers, n // min_chunk))
    edges = np.linspace(0, n, k + 1).astype(int)
    return [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]


def _pair_chunks(shape_a: Shape, shape_b: Shape, rel_pos: ArrayLike, rel_quat: ArrayLike,
                 scale_b: float, workers: int | None, search: float) -> tuple[list, int]:
    pos, quat = np.asarray(rel_pos, float).reshape(-1, 3), np.asarray(rel_quat, float).reshape(-1, 4)
    if len(pos) != len(quat):
        raise ValueError(f"rel_pos has {len(pos)} poses but rel_quat {len(quat)}")
    w = default_workers() if workers is None else int(workers)
    ra, rb = _publish(shape_a), _publish(shape_b)
    return [(ra, rb, float(scale_b), pos[s], quat[s], float(search)) for s in _split(len(pos), w)], w


def exact_pair_contacts(shape_a: Shape, shape_b: Shape, rel_pos: ArrayLike, rel_quat: ArrayLike,
                        scale_b: float = 1.0, workers: int | None = None) -> ContactGeometry:
    """Batched `exact_pair_contact` over poses (N, 3) and (N, 4), spread over worker processes."""
    chunks, w = _pair_chunks(shape_a, shape_b, rel_pos, rel_quat, scale_b, workers, 0.0)
    return _pack(_run_batched(_pair_rows, chunks, w))


def exact_pair_expansions(shape_a: Shape, shape_b: Shape, rel_pos: ArrayLike, rel_quat: ArrayLike,
                          scale_b: float = 1.0, search: float = 0.05,
                          workers: int | None = None) -> tuple[ContactGeometry, Array, Array]:
    """`exact_pair_contacts`, the gap between the meshes of the poses without contact (capped
    at `search`, 0 for contacts), and the Hessian (N, 6, 6) of V in B's pose change (zero
    without contact), in one pass over the worker pool: what an expansion of V needs."""
    if search <= 0:
        raise ValueError(f"search must be positive (the largest gap reported), got {search}")
    chunks, w = _pair_chunks(shape_a, shape_b, rel_pos, rel_quat, scale_b, workers, search)
    rows = _run_batched(_pair_rows, chunks, w)
    return (_pack([r[:-2] for r in rows]), np.asarray([r[-2] for r in rows], float),
            np.asarray([r[-1] for r in rows], float).reshape(-1, 6, 6))


def exact_plane_contacts(shape: Shape, normals: ArrayLike, distances: ArrayLike,
                         workers: int | None = None) -> ContactGeometry:
    """Batched `exact_plane_contact` over normals (N, 3) and distances (N,)."""
    n = np.asarray(normals, float).reshape(-1, 3)
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    d = np.asarray(distances, float).reshape(-1)
    if len(n) != len(d):
        raise ValueError(f"normals has {len(n)} rows but distances {len(d)}")
    w = default_workers() if workers is None else int(workers)
    ref = _publish(shape)
    chunks = [(ref, n[s], d[s]) for s in _split(len(n), w)]
    return _pack(_run_batched(_plane_rows, chunks, w))
