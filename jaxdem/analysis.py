"""Measurements of granular states (paper Sec. 4), as small NumPy functions of plain arrays.

Conventions: stress is positive in compression; contact rows give the force on the cue j
(pp: f = fn n + ft, normal n from i to j) and the branch vector l = x_j - x_i; wall rows give
the force on the particle and the lever r from its centroid to where the force's line of action
meets the wall plane (the engine's wall contact point).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .rotations import quat_to_matrix

Array = NDArray[np.float64]


# ---- geometry of the packing ------------------------------------------------------------------
def world_vertices(shape, d_eq: float, x: ArrayLike, q: ArrayLike) -> Array:
    """(n, v, 3) vertices of n copies of a unit shape at size d_eq, poses (x, q)."""
    r = quat_to_matrix(np.asarray(q, float))
    return np.asarray(x, float)[:, None, :] + d_eq * np.einsum("nij,vj->nvi", r, shape.vertices)


def tops(shapes, species: ArrayLike, d_eq: ArrayLike, x: ArrayLike, q: ArrayLike,
         axis: int = 2) -> Array:
    """Highest point of each particle's mesh along `axis` (m)."""
    species, d_eq, x, q = (np.asarray(a) for a in (species, d_eq, x, q))
    out = np.empty(len(x))
    for s, shape in enumerate(shapes):
        sel = np.flatnonzero(species == s)
        if len(sel):
            out[sel] = world_vertices(shape, 1.0, np.zeros((len(sel), 3)), q[sel])[..., axis].max(1) \
                * d_eq[sel] + x[sel, axis]
    return out


def solid_volume_in_box(shapes, species: ArrayLike, d_eq: ArrayLike, x: ArrayLike, q: ArrayLike,
                        lo: ArrayLike, hi: ArrayLike) -> float:
    """Volume of the particles' meshes inside the box [lo, hi] (m^3), exact by manifold3d
    Booleans (particles wholly inside or outside are counted without one)."""
    import manifold3d as m3

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    box = m3.Manifold.cube(tuple(hi - lo)).translate(tuple(lo))
    species, d_eq, x, q = (np.asarray(a) for a in (species, d_eq, x, q))
    total = 0.0
    for s, shape in enumerate(shapes):
        sel = np.flatnonzero(species == s)
        if not len(sel):
            continue
        solid = m3.Manifold(m3.Mesh64(vert_properties=np.ascontiguousarray(shape.vertices),
                                      tri_verts=shape.faces.astype(np.uint64)))
        vol = float(solid.volume())
        verts = world_vertices(shape, 1.0, np.zeros((len(sel), 3)), q[sel]) * d_eq[sel, None, None] \
            + x[sel, None, :]
        for k, p in enumerate(sel):
            vmin, vmax = verts[k].min(0), verts[k].max(0)
            if np.all(vmin >= lo) and np.all(vmax <= hi):
                total += vol * d_eq[p] ** 3
            elif np.all(vmax > lo) and np.all(vmin < hi):
                m = np.eye(4)[:3]
                m[:, :3] = quat_to_matrix(q[p]) * d_eq[p]
                m[:, 3] = x[p]
                total += float((solid.transform(m) ^ box).volume())
    return total


def porosity(shapes, species, d_eq, x, q, lo, hi) -> float:
    """1 - solid fraction of the box [lo, hi]."""
    return 1.0 - solid_volume_in_box(shapes, species, d_eq, x, q, lo, hi) / float(
        np.prod(np.asarray(hi, float) - np.asarray(lo, float)))


# ---- forces -----------------------------------------------------------------------------------
def net_forces(body_force: ArrayLike, pp_i: ArrayLike, pp_j: ArrayLike, pp_f: ArrayLike,
               pb_p: ArrayLike, pb_f: ArrayLike) -> Array:
    """Resultant force on each particle: its body force (n, 3), e.g. weight, plus the forces of
    its contacts (pp_f on j and -pp_f on i; pb_f on the particle pb_p). The engine's stored
    force also holds the local damping, which is not a force of the packing on the grain."""
    net = np.array(body_force, float)
    pp_f = np.asarray(pp_f, float).reshape(-1, 3)
    np.add.at(net, np.asarray(pp_j, int), pp_f)
    np.add.at(net, np.asarray(pp_i, int), -pp_f)
    np.add.at(net, np.asarray(pb_p, int), np.asarray(pb_f, float).reshape(-1, 3))
    return net


def unbalanced_force_ratio(net_force: ArrayLike, contact_force: ArrayLike) -> float:
    """Mean |net force| over particles / mean |contact force| over contacts (0 at equilibrium)."""
    fc = np.linalg.norm(np.asarray(contact_force, float), axis=-1)
    if not len(fc) or fc.mean() == 0:
        return float("nan")
    return float(np.linalg.norm(np.asarray(net_force, float), axis=-1).mean() / fc.mean())


def force_distribution(fn: ArrayLike, bins: int = 40, weak: float = 0.3, top: float = 7.0) -> dict:
    """Normal contact forces normalised by their mean: histogram (density over f / f_mean),
    the fraction of weak contacts (f < weak f_mean) and of strong ones (weak f_mean <= f <=
    top f_mean), as the paper's Sec. 4.1 splits them."""
    fn = np.asarray(fn, float)
    if not len(fn):
        return {"mean": 0.0, "weak_fraction": float("nan"), "strong_fraction": float("nan"),
                "edges": [], "density": []}
    r = fn / fn.mean()
    dens, edges = np.histogram(r, bins=bins, range=(0, max(4.0, float(r.max()))), density=True)
    return {"mean": float(fn.mean()), "weak_fraction": float(np.mean(r < weak)),
            "strong_fraction": float(np.mean((r >= weak) & (r <= top))), "edges": edges.tolist(),
            "density": dens.tolist()}


def _dev(t: Array) -> Array:
    return t - np.trace(t) / 3.0 * np.eye(3)


def anisotropy(a: Array) -> float:
    """Scalar magnitude sqrt(3/2 a:a) of a deviatoric anisotropy tensor."""
    return float(np.sqrt(1.5 * np.sum(a * a)))


def fabric(normal: ArrayLike, fn: ArrayLike, ft: ArrayLike) -> dict:
    """Second-order fabric tensors of contact normals and of normal and shear forces
    (Guo & Zhao 2013): phi = <n n>, a_c = 15/2 phi'; F^n = <fn n n / (1 + a_c:nn)>,
    a_n = 15/2 F^n' / tr F^n; F^t = <ft n / (1 + a_c:nn)>, a_t = 15/3 sym(F^t) / tr F^n."""
    n, fn, ft = (np.asarray(a, float) for a in (normal, fn, ft))
    phi = np.einsum("ci,cj->ij", n, n) / len(n)
    a_c = 7.5 * _dev(phi)
    w = 1.0 / (1.0 + np.einsum("ij,ci,cj->c", a_c, n, n))
    fn_t = np.einsum("c,ci,cj->ij", fn * w, n, n) / len(n)
    ft_t = np.einsum("ci,cj->ij", ft * w[:, None], n) / len(n)
    ft_t = 0.5 * (ft_t + ft_t.T)
    a_n = 7.5 * _dev(fn_t) / np.trace(fn_t)
    a_t = 5.0 * ft_t / np.trace(fn_t)
    return {"phi": phi, "a_c": a_c, "a_n": a_n, "a_t": a_t,
            "ac": anisotropy(a_c), "an": anisotropy(a_n), "at": anisotropy(_dev(a_t))}


def love_weber_stress(branch: ArrayLike, force: ArrayLike, volume: float,
                      lever: ArrayLike | None = None, wall_force: ArrayLike | None = None) -> Array:
    """Average stress (3, 3) of a volume: (1/V) [sum_pp l (x) f - sum_walls r (x) f_p],
    compression positive, symmetrised."""
    s = np.einsum("ci,cj->ij", np.asarray(branch, float), np.asarray(force, float))
    if lever is not None and len(lever):
        s -= np.einsum("ci,cj->ij", np.asarray(lever, float), np.asarray(wall_force, float))
    s /= volume
    return 0.5 * (s + s.T)


def p_q(stress: ArrayLike) -> tuple[float, float]:
    """Mean stress p = tr/3 and deviatoric q = sqrt(3/2 s:s)."""
    s = np.asarray(stress, float)
    p = float(np.trace(s) / 3.0)
    return p, float(np.sqrt(1.5 * np.sum(_dev(s) ** 2)))


def volumetric_strain(v0: float, v: float) -> float:
    """ln(V0 / V): positive in compaction, negative when the specimen dilates."""
    return float(np.log(v0 / v))


def inertial_number(strain_rate: float, d: float, p: float, density: float) -> float:
    """I = gamma_dot d / sqrt(p / rho): below ~1e-3 a test is quasi-static."""
    return float(abs(strain_rate) * d / np.sqrt(p / density))


def cov(series: ArrayLike) -> float:
    """Coefficient of variation std / |mean| of a time series (e.g. the mean contact force)."""
    s = np.asarray(series, float)
    return float(np.std(s) / abs(np.mean(s)))


def cundall_number(steps: int, particles: int, seconds: float) -> float:
    """Steps x particles per wall-clock second."""
    return steps * particles / seconds


# ---- free surface -----------------------------------------------------------------------------
def surface_profile(x: ArrayLike, top: ArrayLike, bin_width: float) -> tuple[Array, Array]:
    """(bin centres, highest top) of particles binned along the run-out coordinate x."""
    x, top = np.asarray(x, float), np.asarray(top, float)
    edges = np.arange(x.min(), x.max() + bin_width, bin_width)
    k = np.clip(np.digitize(x, edges) - 1, 0, len(edges) - 2)
    centres, heights = [], []
    for b in range(len(edges) - 1):
        if np.any(k == b):
            centres.append(0.5 * (edges[b] + edges[b + 1]))
            heights.append(top[k == b].max())
    return np.asarray(centres), np.asarray(heights)


def surface_height(x: ArrayLike, top: ArrayLike, lo, hi, bin_width: float) -> float:
    """Mean free-surface height of a packing: the highest top in each (x, y) column of
    `bin_width` over [lo, hi] (x, y), averaged over the columns that hold a grain."""
    x, top = np.asarray(x, float), np.asarray(top, float)
    nb = np.maximum(1, np.floor((np.asarray(hi, float)[:2] - np.asarray(lo, float)[:2]) / bin_width)).astype(int)
    k = np.clip(((x[:, :2] - np.asarray(lo, float)[:2]) / bin_width).astype(int), 0, nb - 1)
    best = np.full(nb, -np.inf)
    np.maximum.at(best, (k[:, 0], k[:, 1]), top)
    return float(best[np.isfinite(best)].mean())


def repose_angle(x: ArrayLike, top: ArrayLike, bin_width: float, lo: float = 0.15,
                 hi: float = 0.85) -> dict:
    """Angle of repose (degrees) from a least-squares line through the free-surface profile
    where it lies between lo and hi of the pile's height (away from the crest and the toe)."""
    c, h = surface_profile(x, top, bin_width)
    base, peak = h.min(), h.max()
    sel = (h >= base + lo * (peak - base)) & (h <= base + hi * (peak - base))
    if sel.sum() < 2:
        return {"angle_deg": float("nan"), "slope": float("nan"), "profile": (c, h), "fit": sel}
    slope, icpt = np.polyfit(c[sel], h[sel], 1)
    return {"angle_deg": float(np.degrees(np.arctan(abs(slope)))), "slope": float(slope),
            "intercept": float(icpt), "profile": (c, h), "fit": sel}
