"""Isotropic remeshing to a target vertex count (Botsch-Kobbelt, via gpytoolbox).

Uniform, well-shaped triangles keep the exact contact geometry smooth in the pose and make the
vertex count a meaningful resolution parameter (the paper uses a weighted spherical CVT for the
same purpose). Sharp creases (dihedral angle above a threshold) are kept as feature lines.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

_TOL = 0.02  # accepted relative deviation from the requested vertex count


def _edge_length_for(area: float, n_vertices: int) -> float:
    # Closed triangle mesh: F ~ 2V, equilateral triangles of side h have area sqrt(3)/4 h^2.
    return float(np.sqrt(2.0 * area / (np.sqrt(3.0) * n_vertices)))


def _area(v: NDArray, f: NDArray) -> float:
    t = v[f]
    return float(0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


def remesh(vertices: NDArray, faces: NDArray, n_vertices: int, feature_angle_deg: float | None = 30.0,
           iterations: int = 20, max_tries: int = 12) -> tuple[NDArray, NDArray]:
    """Remesh a closed surface to about `n_vertices` uniform triangles (within 2 %)."""
    import gpytoolbox as gp

    if n_vertices < 50:
        raise ValueError(f"n_vertices={n_vertices} is too small for a particle mesh: use >= 50")
    v = np.array(vertices, dtype=np.float64, order="C")
    f = np.array(faces, dtype=np.int32, order="C")
    h = _edge_length_for(_area(v, f), n_vertices)
    lo, hi = 0.0, np.inf  # bracket on h: counts fall as h grows
    best: tuple[float, NDArray, NDArray] | None = None
    for _ in range(max_tries):
        u, g = gp.remesh_botsch(
            v, f, i=iterations, h=h, project=True,
            feature=np.array([], dtype=np.int32),
            detect_feature_edges=feature_angle_deg is not None,
            feature_dihedral_threshold=feature_angle_deg or 180.0,
        )
        err = len(u) / n_vertices - 1.0
        if best is None or abs(err) < abs(best[0]):
            best = (err, u, g)
        if abs(err) <= _TOL:
            break
        lo, hi = (h, hi) if err > 0 else (lo, h)
        h = 0.5 * (lo + hi) if lo > 0 and np.isfinite(hi) else h * np.sqrt(len(u) / n_vertices)
    assert best is not None
    return np.asarray(best[1], np.float64), np.asarray(best[2], np.int64)
