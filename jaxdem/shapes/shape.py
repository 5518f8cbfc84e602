"""`Shape`: a particle's watertight triangle mesh in the canonical frame (docs/PHYSICS.md §1).

Canonical frame: centroid at the origin, principal axes of inertia along x, y, z with ascending
principal moments, scaled so the volume-equivalent diameter d_eq is 1. Every later stage (exact
geometry, nets, engine) works in this frame and scales by a particle's physical d_eq.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
import trimesh
from numpy.typing import NDArray

from .validate import validate_mesh

UNIT_VOLUME = np.pi / 6.0  # volume of the sphere of diameter 1


def _canonical_transform(v: NDArray, f: NDArray) -> tuple[NDArray, NDArray, float]:
    """Centroid c, rotation R (rows = principal axes) and scale s: x' = s R (x - c)."""
    m = trimesh.Trimesh(v, f, process=False)
    c = np.asarray(m.center_mass, float)
    inertia = np.asarray(m.moment_inertia, float)  # about the centroid, unit density
    _, vec = np.linalg.eigh(inertia)  # ascending principal moments
    r = vec.T.copy()
    x = (v - c) @ r.T
    skew = (x**3).sum(axis=0)  # fix each axis' sign by the third moment of the vertices
    for k in range(2):
        if skew[k] < 0:
            r[k] = -r[k]
    r[2] = np.cross(r[0], r[1])  # right-handed
    s = float((UNIT_VOLUME / abs(m.volume)) ** (1.0 / 3.0))
    return c, r, s


def _winding_number_at_origin(v: NDArray, f: NDArray) -> float:
    """Generalised winding number of the surface about the origin (1 inside, 0 outside)."""
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.einsum("ij,ij->i", a, np.cross(b, c))
    den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc
           + np.einsum("ij,ij->i", b, c) * la + np.einsum("ij,ij->i", c, a) * lb)
    return float(2.0 * np.arctan2(num, den).sum() / (4.0 * np.pi))


MESH_ATOL = 1e-9  # vertex tolerance of `Shape.same_mesh`, in d_eq


@dataclass(frozen=True, eq=False)
class Shape:
    """A canonical particle shape. Build with `Shape.from_mesh`, `Shape.from_file` or the library."""

    vertices: NDArray[np.float64]
    faces: NDArray[np.int64]
    name: str = "mesh"
    params: dict[str, Any] = field(default_factory=dict)

    # ---- construction -------------------------------------------------------------------
    @classmethod
    def from_mesh(cls, vertices: NDArray, faces: NDArray, name: str = "mesh",
                  params: dict[str, Any] | None = None) -> "Shape":
        """Validate a closed mesh (any pose and size) and bring it to the canonical frame."""
        v = np.asarray(vertices, dtype=np.float64)
        f = validate_mesh(v, faces)
        c, r, s = _canonical_transform(v, f)
        v = s * (v - c) @ r.T
        v = v + 0.0  # no negative zeros, so the content hash is stable
        p = dict(params or {})
        p.setdefault("source_d_eq", float(1.0 / s))
        return cls(np.ascontiguousarray(v), np.ascontiguousarray(f, dtype=np.int64), name, p)

    @classmethod
    def from_file(cls, path: str | Path, n_vertices: int | None = None) -> "Shape":
        """Load STL/OBJ/PLY (via trimesh), optionally remesh to `n_vertices` uniform triangles."""
        path = Path(path)
        if not path.is_file():
            raise ValueError(f"shape file {str(path)!r} does not exist or is not a file")
        try:
            mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as exc:  # trimesh raises many types for unreadable files
            raise ValueError(f"cannot read mesh file {str(path)!r}: {exc}") from exc
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise ValueError(f"{str(path)!r} holds no triangle mesh")
        mesh.merge_vertices()  # STL stores each triangle's corners separately
        v, f = np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64)
        params: dict[str, Any] = {"file": path.name}
        if n_vertices is not None:
            from .remesh import remesh

            f = validate_mesh(v, f)
            v, f = remesh(v, f, n_vertices)
            params["n_vertices"] = n_vertices
        return cls.from_mesh(v, f, name=path.stem, params=params)

    # ---- derived properties ---------------------------------------------------------------
    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    @cached_property
    def mesh(self) -> trimesh.Trimesh:
        """A trimesh view (not processed, so vertex order is kept)."""
        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @cached_property
    def volume(self) -> float:
        """Enclosed volume (pi/6 in the canonical frame)."""
        return float(self.mesh.volume)

    @cached_property
    def inertia(self) -> NDArray[np.float64]:
        """Principal moments of inertia per unit density, ascending, about the centroid."""
        return np.sort(np.linalg.eigvalsh(np.asarray(self.mesh.moment_inertia, float)))

    @cached_property
    def r_bound(self) -> float:
        """Radius of the bounding sphere about the centroid (farthest vertex)."""
        return float(np.linalg.norm(self.vertices, axis=1).max())

    @cached_property
    def r_inner(self) -> float:
        """Exact distance from the centroid to the nearest surface point (0 if it lies outside)."""
        if _winding_number_at_origin(self.vertices, self.faces) < 0.5:
            return 0.0
        tri = self.vertices[self.faces]
        closest = trimesh.triangles.closest_point(tri, np.zeros((len(tri), 3)))
        return float(np.linalg.norm(closest, axis=1).min())

    @cached_property
    def hash(self) -> str:
        """Stable content hash of the canonical mesh (ties trained nets to their shape)."""
        h = hashlib.sha256()
        h.update(np.round(self.vertices, 9).astype("<f8").tobytes())
        h.update(self.faces.astype("<i8").tobytes())
        return h.hexdigest()[:16]

    def same_mesh(self, other: "Shape", atol: float = MESH_ATOL) -> bool:
        """Same faces and vertices within `atol` (canonical frame, d_eq = 1).

        The identity to check nets and data against: a library shape rebuilt under another
        numpy or trimesh carries about 1e-12 of rounding noise, which can flip the hash (it rounds
        to 1e-9) but is far below anything the contact geometry resolves."""
        return other.hash == self.hash or (
            self.faces.shape == other.faces.shape and self.vertices.shape == other.vertices.shape
            and bool(np.array_equal(self.faces, other.faces))
            and bool(np.abs(self.vertices - other.vertices).max() <= atol))

    def edge_lengths(self) -> NDArray[np.float64]:
        return np.asarray(self.mesh.edges_unique_length, float)

    def min_angles_deg(self) -> NDArray[np.float64]:
        """Smallest interior angle of each triangle, in degrees (mesh quality)."""
        return np.degrees(np.asarray(self.mesh.face_angles, float).min(axis=1))

    def describe(self) -> dict[str, Any]:
        """JSON-able summary (stored in dataset and net metadata)."""
        return {
            "name": self.name, "params": self.params, "hash": self.hash,
            "n_vertices": self.n_vertices, "n_faces": int(len(self.faces)),
            "volume": self.volume, "inertia": self.inertia.tolist(),
            "r_inner": self.r_inner, "r_bound": self.r_bound,
        }

    # ---- persistence ------------------------------------------------------------------------
    def save(self, path: str | Path) -> None:
        """Write vertices, faces and metadata to one .npz (exact round trip)."""
        np.savez(path, vertices=self.vertices, faces=self.faces,
                 meta=json.dumps({"name": self.name, "params": self.params}))

    @classmethod
    def load(cls, path: str | Path) -> "Shape":
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            return cls(np.array(z["vertices"]), np.array(z["faces"]), meta["name"], meta["params"])

    # Shapes are compared and hashed by content, so they can key caches of built geometry.
    def __eq__(self, other: object) -> bool:
        return isinstance(other, Shape) and other.hash == self.hash

    def __hash__(self) -> int:
        return hash(self.hash)

    def __repr__(self) -> str:
        return (f"Shape({self.name!r}, n_vertices={self.n_vertices}, r_inner={self.r_inner:.4f}, "
                f"r_bound={self.r_bound:.4f}, hash={self.hash})")
