"""Shape library: sphere, sand, bolt, ellipsoid, superquadric, each at a chosen vertex count.

Star-shaped shapes are a radius function r(u) over unit directions u: a fine icosphere is mapped
onto the surface, remeshed to uniform triangles at the requested count, and the vertices are
snapped back onto the exact surface. The bolt is built by CSG (manifold3d) and remeshed with its
sharp creases kept as feature lines.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any, Callable

import numpy as np
import trimesh
from numpy.typing import NDArray
from scipy.special import sph_harm_y

from .remesh import remesh
from .shape import Shape

RadiusFn = Callable[[NDArray], NDArray]


def _check_n(n_vertices: int) -> int:
    n = int(n_vertices)
    if n < 100 or n > 20000:
        raise ValueError(f"n_vertices={n_vertices} is out of range: use 100 to 20000")
    return n


def _star_shaped(radius: RadiusFn, n_vertices: int, name: str, params: dict[str, Any]) -> Shape:
    n = _check_n(n_vertices)
    ico = trimesh.creation.icosphere(subdivisions=5 if n <= 1500 else 6)
    u = ico.vertices / np.linalg.norm(ico.vertices, axis=1, keepdims=True)
    v, f = remesh(radius(u)[:, None] * u, ico.faces, n, feature_angle_deg=None)
    d = v / np.linalg.norm(v, axis=1, keepdims=True)
    v = radius(d)[:, None] * d  # exactly on the analytic surface
    return Shape.from_mesh(v, f, name=name, params={**params, "n_vertices": n})


@lru_cache(maxsize=64)
def sphere(n_vertices: int = 400) -> Shape:
    """Sphere of diameter 1 (after canonical scaling the faceted volume is exactly pi/6)."""
    return _star_shaped(lambda u: np.full(len(u), 0.5), n_vertices, "sphere", {})


@lru_cache(maxsize=64)
def ellipsoid(a: float = 1.0, b: float = 0.8, c: float = 0.6, n_vertices: int = 400) -> Shape:
    """Ellipsoid with semi-axes proportional to (a, b, c)."""
    if min(a, b, c) <= 0:
        raise ValueError(f"ellipsoid semi-axes must be positive, got {(a, b, c)}")
    axes = np.array([a, b, c], float)
    return _star_shaped(lambda u: 1.0 / np.sqrt(((u / axes) ** 2).sum(axis=1)), n_vertices,
                        "ellipsoid", {"a": a, "b": b, "c": c})


@lru_cache(maxsize=64)
def superquadric(a: float = 1.0, b: float = 1.0, c: float = 1.0,
                 eps: tuple[float, float, float] = (0.5, 0.5, 0.5),
                 n_vertices: int = 400) -> Shape:
    """Superquadric |x/a|^(2/ex) + |y/b|^(2/ey) + |z/c|^(2/ez) = 1 (paper Fig. 32).

    eps = 1 gives an ellipsoid, eps < 1 boxier shapes; eps must lie in [0.2, 1.5].
    """
    e = np.asarray(eps, float)
    if min(a, b, c) <= 0 or e.shape != (3,) or e.min() < 0.2 or e.max() > 1.5:
        raise ValueError(f"superquadric needs positive a, b, c and 3 exponents in [0.2, 1.5]; "
                         f"got {(a, b, c)}, {eps}")
    axes, p = np.array([a, b, c], float), 2.0 / e

    def radius(u: NDArray) -> NDArray:
        g = lambda t: (np.abs(t[:, None] * u / axes) ** p).sum(axis=1) - 1.0  # noqa: E731
        lo, hi = np.zeros(len(u)), np.full(len(u), 2.0 * axes.max())
        for _ in range(60):  # bisection on the monotone radial equation
            mid = 0.5 * (lo + hi)
            pos = g(mid) > 0
            hi, lo = np.where(pos, mid, hi), np.where(pos, lo, mid)
        return 0.5 * (lo + hi)

    return _star_shaped(radius, n_vertices, "superquadric",
                        {"a": a, "b": b, "c": c, "eps": [float(x) for x in e]})


def sand_radius(seed: int, l_max: int = 8) -> RadiusFn:
    """Random smooth star-shaped grain: log r is a real spherical-harmonic series whose
    amplitudes decay as l^-2 (the spectrum reported for natural sand), aspect ratio near 1."""
    rng = np.random.default_rng(seed)
    coef = [(l, m, rng.normal() * 0.16 * (l / 2.0) ** -2.0)
            for l in range(2, l_max + 1) for m in range(-l, l + 1)]

    def radius(u: NDArray) -> NDArray:
        theta = np.arccos(np.clip(u[:, 2], -1, 1))
        phi = np.arctan2(u[:, 1], u[:, 0])
        f = np.zeros(len(u))
        for l, m, c in coef:
            y = sph_harm_y(l, abs(m), theta, phi)
            f += c * (np.sqrt(2) * (y.imag if m < 0 else y.real) if m else y.real)
        return np.exp(f)

    return radius


@lru_cache(maxsize=64)
def sand(n_vertices: int = 400, seed: int = 0) -> Shape:
    """A sand-like grain (star-shaped, smooth random surface, aspect ratio near 1)."""
    return _star_shaped(sand_radius(int(seed)), n_vertices, "sand", {"seed": int(seed)})


@lru_cache(maxsize=16)
def bolt(n_vertices: int = 1000) -> Shape:
    """A concave bolt: hexagonal head (across flats 1.5 d, height 0.65 d) on a round shaft
    (diameter d, length 3 d), sharp edges kept as feature lines."""
    import manifold3d as m3

    n = _check_n(n_vertices)
    head = m3.Manifold.cylinder(0.65, 0.75 / np.cos(np.pi / 6), 0.75 / np.cos(np.pi / 6), 6)
    shaft = m3.Manifold.cylinder(3.0, 0.5, 0.5, 96).translate((0.0, 0.0, -3.0))
    mesh = (head + shaft).to_mesh64()
    v, f = remesh(np.asarray(mesh.vert_properties)[:, :3], np.asarray(mesh.tri_verts), n,
                  feature_angle_deg=30.0)
    return Shape.from_mesh(v, f, name="bolt", params={"n_vertices": n})


LIBRARY: dict[str, Callable[..., Shape]] = {
    "sphere": sphere, "sand": sand, "bolt": bolt, "ellipsoid": ellipsoid,
    "superquadric": superquadric,
}


def make_shape(name: str, n_vertices: int, **params: Any) -> Shape:
    """A library shape by name, or a mesh file (STL/OBJ/PLY) remeshed to n_vertices."""
    if name in LIBRARY:
        return LIBRARY[name](n_vertices=n_vertices, **params)
    if name.lower().endswith((".stl", ".obj", ".ply", ".off")):
        return Shape.from_file(name, n_vertices=n_vertices)
    raise ValueError(f"unknown shape {name!r}: use one of {sorted(LIBRARY)} or a path to an "
                     "STL/OBJ/PLY file")
