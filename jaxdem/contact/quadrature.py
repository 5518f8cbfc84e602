"""Overlap geometry by ray quadrature: the `quadrature` backend's pair geometry, in pure JAX.

Seen from A's centroid, a ray u crosses A's surface at rho_A(u) and enters B at t_B(u); where
t_B < rho_A the ray runs through the overlap, so

    V = integral over directions of (rho_A^3 - t_B^3) / 3 where t_B < rho_A

(both grains star-shaped about their centroids, as the direction tables already assume). rho
comes from each shape's cube-map table of exact ray casts (`jaxdem.nets.features`, finer than
the nets' table), bilinear with its analytic gradient; t_B by Newton's method on
f(t) = |w| - rho_B(w / |w|), w = R^T (t u - p) the ray's point in B's frame, started where the
ray enters a sphere about B's centroid.

The integral runs in two passes over gnomonic grids of rays: a coarse grid over a cap about the
centre line (wider for a deep overlap) finds the lens, the rays whose point on A's surface lies
inside B; a fine grid over the lens's extent integrates it. S = dV/dp (area |S|, normal -S/|S|)
and G = dV/dtheta (theta a small rotation of B about its centroid) follow ray by ray from the
implicit function theorem, the line of action and the twist couple as for the potential nets
(`jaxdem.nets.potential`): the force and moment are the gradient of 1/2 k_n V^2 of the
quadrature's V, with the grids held where the coarse pass put them.

Accuracy is set by the fine grid (`Rays.fine`) and the table (`Rays.table`): on dense states
the summed normal-force error against manifold3d is 2-3 % (docs/BENCHMARKS.md, docs/PHYSICS.md
§3a).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import jax
import jax.numpy as jnp
import numpy as np

from ..nets.features import lookup_rho
from ..numerics import safe_norm
from ..quaternions import quat_to_matrix

Array = jax.Array


@dataclass(frozen=True)
class Rays:
    """The quadrature's resolution: coarse x coarse rays over a cap of at least `half_angle`
    degrees about the centre line, fine x fine over the lens found, `newton` steps for where a
    ray enters B, and the direction table's cells per cube-face edge; `from_surface`: Newton
    starts on A's surface instead of on a sphere about B's centroid (which, for an elongated
    or flat B, starts rays far from B's surface: parts of grains)."""

    coarse: int = 7
    fine: int = 16
    half_angle: float = 25.0
    newton: int = 2
    table: int = 96
    from_surface: bool = False  # Newton for the entry into B starts on A's surface

    def __post_init__(self):
        for name in ("coarse", "fine", "newton", "table"):
            if int(getattr(self, name)) < 1:
                raise ValueError(f"Rays.{name} must be a positive integer, got "
                                 f"{getattr(self, name)}")
        if not 0.0 < self.half_angle < 80.0:
            raise ValueError(f"Rays.half_angle must lie in (0, 80) degrees, got {self.half_angle}")


CHUNK = 512  # pairs per pass: the rays of a chunk stay in cache (30 % faster than one pass)
LENS_MARGIN = 1.3  # the coarse cap's half-angle over the centre-line estimate of the lens's
CAP_MAX = 70.0  # degrees: the widest coarse cap
STEP_MAX = 0.05  # largest Newton step (unit frame): a ray that misses B runs off, not back
NEAR = 0.01  # a pair goes to the fine pass when a coarse ray comes this close to overlapping


@lru_cache(maxsize=16)
def rho_table(shape, n: int, scale: float = 1.0) -> np.ndarray:
    """(6, n+1, n+1, 1) float32 table of the radial extent rho of `shape` at `scale` times its
    size (exact ray casts at the nodes of a cube map)."""
    from ..nets.features import direction_table

    with jax.ensure_compile_time_eval():  # a table asked for while a step is traced
        table = direction_table(shape.vertices, shape.faces, n)
    return (table[..., :1] * scale).astype(np.float32)


@lru_cache(maxsize=32)
def part_rho_table(part, n: int, scale: float = 1.0) -> np.ndarray:
    """`rho_table` of a star-shaped part of a grain (`jaxdem.shapes.parts.Part`) about its own
    centroid, at `scale` times its size."""
    from ..nets.features import direction_table

    with jax.ensure_compile_time_eval():
        table = direction_table(part.vertices, part.faces, n)
    return (table[..., :1] * scale).astype(np.float32)


def _frame(c: Array) -> tuple[Array, Array]:
    """Two unit vectors completing unit c (…, 3) to a right-handed frame."""
    ref = jnp.where(jnp.abs(c[..., :1]) < 0.9, jnp.asarray([1.0, 0.0, 0.0], c.dtype),
                    jnp.asarray([0.0, 1.0, 0.0], c.dtype))
    e1 = jnp.cross(c, ref)
    e1 = e1 / jnp.linalg.norm(e1, axis=-1, keepdims=True)
    return e1, jnp.cross(c, e1)


def grid(centre: Array, half: Array, k: int) -> tuple[Array, Array]:
    """(rays (…, k^2, 3), solid angles (…, k^2)) of the k x k cells of the gnomonic square
    [-half, half]^2 (tangent units) about unit `centre`, one ray through each cell's middle."""
    g = (np.arange(k) + 0.5) / k * 2.0 - 1.0
    a, b = (jnp.asarray(v.ravel(), centre.dtype) for v in np.meshgrid(g, g, indexing="ij"))
    a, b = a * half[..., None], b * half[..., None]
    e1, e2 = _frame(centre)
    r = centre[..., None, :] + a[..., None] * e1[..., None, :] + b[..., None] * e2[..., None, :]
    w = jnp.square(2.0 * half[..., None] / k) / (1.0 + a * a + b * b) ** 1.5
    return r / jnp.linalg.norm(r, axis=-1, keepdims=True), w


def rho_and_gradient(table: Array, w: Array) -> tuple[Array, Array]:
    """rho(w / |w|) from a (6, n+1, n+1, 1) table (bilinear on the cube face, as
    `jaxdem.nets.features.lookup_rho`) and its gradient in w (…, 3), from the same four nodes:
    the gnomonic face coordinates w_other / |w_major| do not depend on |w|."""
    n = table.shape[1] - 1
    x0, x1, x2 = w[..., 0], w[..., 1], w[..., 2]
    ax = jnp.abs(w)
    on0 = (ax[..., 0] >= ax[..., 1]) & (ax[..., 0] >= ax[..., 2])
    on1 = ~on0 & (ax[..., 1] >= ax[..., 2])
    pick = lambda v0, v1, v2: jnp.where(on0, v0, jnp.where(on1, v1, v2))  # noqa: E731
    major = pick(x0, x1, x2)  # the face's axis, then its two in-face axes (features.FACE_AXES)
    o0, o1 = pick(x1, x0, x0), pick(x2, x2, x1)
    inv = 1.0 / jnp.abs(major)
    uv = jnp.stack([o0, o1], -1) * inv[..., None]
    x = (uv + 1.0) * (0.5 * n)
    i0 = jnp.clip(jnp.floor(x), 0, n - 1).astype(jnp.int32)
    fx = x - i0
    flat = table.reshape(-1)
    face = 2 * pick(0, 1, 2) + (major < 0)
    base = face * (n + 1) ** 2 + i0[..., 0] * (n + 1) + i0[..., 1]
    f00, f10 = flat[base], flat[base + n + 1]
    f01, f11 = flat[base + 1], flat[base + n + 2]
    wi, wj = fx[..., 0], fx[..., 1]
    rho = (1 - wi) * ((1 - wj) * f00 + wj * f01) + wi * ((1 - wj) * f10 + wj * f11)
    du = 0.5 * n * inv * ((1 - wj) * (f10 - f00) + wj * (f11 - f01))
    dv = 0.5 * n * inv * ((1 - wi) * (f01 - f00) + wi * (f11 - f10))
    dm = -(du * o0 + dv * o1) / major  # d rho / d major
    grad = jnp.stack([pick(dm, du, du), pick(du, dm, dv), pick(dv, dv, dm)], -1)
    return rho, grad


def _into_b(t: Array, rays: Array, rel: Array, rot: Array, table_b: Array) -> tuple[Array, Array]:
    """(f, its gradient in the world point) at distance t along rays (…, k, 3) from A's
    centroid: f = |w| - rho_B(w / |w|), w = R^T (t u - p) the point in B's frame, negative
    inside B; the gradient is R grad_w f."""
    y = t[..., None] * rays - rel[..., None, :]
    w = jnp.einsum("...ki,...ij->...kj", y, rot)
    rho, grad = rho_and_gradient(table_b, w)
    nw = jnp.linalg.norm(w, axis=-1)
    return nw - rho, jnp.einsum("...ij,...kj->...ki", rot, w / nw[..., None] - grad)


def _slope(df: Array, rays: Array) -> Array:
    """df/dt along the rays, kept below -0.05: f falls as a ray enters B (a grazing ray does
    not send Newton's step away)."""
    return jnp.minimum(jnp.sum(df * rays, -1), -0.05)


def _sphere_guess(ra: Array, rays: Array, rel: Array, rot: Array, table_b: Array) -> Array:
    """A first t_B for Newton: where each ray enters the sphere about B's centroid whose radius
    is rho_B towards A's surface point on the ray (rho_A where the ray misses that sphere), so
    that deep overlaps start near their root too."""
    y = ra[..., None] * rays - rel[..., None, :]
    rb = lookup_rho(table_b, jnp.einsum("...ki,...ij->...kj", y, rot))
    along = jnp.einsum("...ki,...i->...k", rays, rel)
    disc = rb ** 2 - (jnp.sum(rel * rel, -1)[..., None] - along ** 2)
    return jnp.where(disc > 0, along - jnp.sqrt(jnp.where(disc > 0, disc, 1.0)), ra)


def entry(rays: Array, rel: Array, rot: Array, table_a: Array, table_b: Array,
          steps: int, from_surface: bool = False) -> tuple[Array, Array, Array]:
    """(rho_A, t_B, df) along rays (…, k, 3) from A's centroid, B at rel with rotation rot:
    where each ray crosses A's surface and enters B (Newton on f from `_sphere_guess`, or with
    `from_surface` from A's surface point on the ray, steps capped at STEP_MAX; a ray that
    misses B runs off beyond rho_A), and f's gradient there, which gives t_B's derivatives in
    B's pose."""
    ra = lookup_rho(table_a, rays)
    t = ra if from_surface else _sphere_guess(ra, rays, rel, rot, table_b)
    for _ in range(steps):
        val, df = _into_b(t, rays, rel, rot, table_b)
        t = t + jnp.clip(-val / _slope(df, rays), -STEP_MAX, STEP_MAX)
    _, df = _into_b(t, rays, rel, rot, table_b)
    return ra, t, df


def _integral(rays: Array, w: Array, rel: Array, rot: Array, table_a: Array, table_b: Array,
              steps: int, from_surface: bool = False) -> tuple[Array, Array, Array]:
    """(V, S = dV/dp, G = dV/dtheta) of one grid of rays. With y = t u - p the ray's entry point
    relative to B's centroid, f's derivatives are df/dt = df . u, df/dp = -df and
    df/dtheta = df x y, so dt = -(df/dq) dq / (df/dt)."""
    ra, t, df = entry(rays, rel, rot, table_a, table_b, steps, from_surface)
    inside = ra > t
    tp = jnp.maximum(t, 0.0)
    dv = jnp.where(inside, (ra ** 3 - tp ** 3) / 3.0, 0.0)
    c = jnp.where(inside, w * tp ** 2 / _slope(df, rays), 0.0)  # dV = sum c df/dq dq
    y = t[..., None] * rays - rel[..., None, :]
    S = -jnp.einsum("...k,...ki->...i", c, df)
    G = jnp.einsum("...k,...ki->...i", c, jnp.cross(df, y))
    return jnp.sum(dv * w, -1), S, G


def lens(rel: Array, rot: Array, table_a: Array, table_b: Array,
         rays: Rays) -> tuple[Array, Array, Array]:
    """The coarse pass over poses (…): (centre, half-width in tangent units) of the fine grid
    over the lens, and whether the pair may overlap (a coarse ray within NEAR of it). The
    centre is the overlap-weighted mean of the coarse rays through the overlap (the deepest-
    reaching ray where none is), the width their extent about it plus one coarse cell. A ray
    runs through the overlap where A's surface point on it lies inside B, so one evaluation
    per coarse ray finds the lens."""
    dist = jnp.linalg.norm(rel, axis=-1)
    u = rel / dist[..., None]
    # a deep overlap's lens is wider than the fixed cap: two spheres whose radii sum to
    # rho_A + rho_B on the centre line meet at arccos(r / (rho_A + rho_B)) from it
    reach = lookup_rho(table_a, u) + lookup_rho(
        table_b, -jnp.einsum("...i,...ij->...j", u, rot))
    cos = jax.lax.stop_gradient(dist / jnp.maximum(reach, dist))  # where rays go, not V itself
    angle = jnp.arccos(jnp.minimum(cos, 1.0 - 1e-7))
    cap = jnp.tan(jnp.clip(LENS_MARGIN * angle, np.radians(rays.half_angle), np.radians(CAP_MAX)))
    r, _ = grid(u, cap, rays.coarse)
    val, df = _into_b(lookup_rho(table_a, r), r, rel, rot, table_b)
    gap = val / _slope(df, r)  # one Newton step's rho_A - t_B: positive where A's surface is in B
    pos = gap > 0
    best = jnp.take_along_axis(r, jnp.argmax(gap, -1)[..., None, None], -2)[..., 0, :]
    centre = jnp.einsum("...k,...ki->...i", jnp.where(pos, gap, 0.0), r)
    centre = jnp.where(jnp.any(pos, -1, keepdims=True), centre, best)
    centre = centre / jnp.linalg.norm(centre, axis=-1, keepdims=True)
    e1, e2 = _frame(centre)
    along = jnp.einsum("...ki,...i->...k", r, centre)
    offset = jnp.maximum(jnp.abs(jnp.einsum("...ki,...i->...k", r, e1)),
                         jnp.abs(jnp.einsum("...ki,...i->...k", r, e2))) / along
    half = jnp.max(jnp.where(pos, offset, 0.0), -1) + 2.0 * cap / rays.coarse
    return centre, half, jnp.max(gap, -1) > -NEAR


def vertex_lens(rel: Array, rot: Array, verts_a: Array, verts_b: Array, table_a: Array,
                table_b: Array, rays: Rays) -> tuple[Array, Array, Array]:
    """`lens` from the meshes' vertices instead of a cap about the centre line, for parts of
    grains (elongated or flat, whose lens may lie far off that line): the vertices of each
    within NEAR of being inside the other give the lens's mean direction from A's centroid and
    its extent about it (plus a coarse cell of margin); no such vertex, no contact near."""
    pb = jnp.einsum("...ij,kj->...ki", rot, verts_b) + rel[..., None, :]  # B's, in A's frame
    wa = jnp.einsum("...ki,...ij->...kj", verts_a - rel[..., None, :], rot)  # A's, in B's frame
    in_a = jnp.linalg.norm(pb, axis=-1) - lookup_rho(table_a, pb) < NEAR
    in_b = jnp.linalg.norm(wa, axis=-1) - lookup_rho(table_b, wa) < NEAR
    pts = jnp.concatenate([pb, jnp.broadcast_to(verts_a, wa.shape)], -2)
    near = jnp.concatenate([in_a, in_b], -1)
    d = pts / jnp.linalg.norm(pts, axis=-1, keepdims=True)
    centre = jnp.einsum("...k,...ki->...i", near.astype(d.dtype), d)
    any_near = jnp.any(near, -1)
    centre = jnp.where(any_near[..., None], centre, rel)
    centre = centre / jnp.linalg.norm(centre, axis=-1, keepdims=True)
    e1, e2 = _frame(centre)
    along = jnp.einsum("...ki,...i->...k", d, centre)
    offset = jnp.maximum(jnp.abs(jnp.einsum("...ki,...i->...k", d, e1)),
                         jnp.abs(jnp.einsum("...ki,...i->...k", d, e2))) / jnp.maximum(along, 0.1)
    cell = 2.0 * np.tan(np.radians(rays.half_angle)) / rays.coarse
    half = jnp.minimum(jnp.max(jnp.where(near, offset, 0.0), -1) * LENS_MARGIN + cell,
                       np.tan(np.radians(CAP_MAX)))
    return centre, half, any_near


def fields(pose: Array, centre: Array, half: Array, table_a: Array, table_b: Array,
           rays: Rays) -> dict[str, Array]:
    """Contact fields in A's unit frame of poses (M, 7) (B's position in A's unit frame and
    q_rel) on their fine grids about `centre`: volume, S = dV/dp, G = dV/dtheta (theta a small
    rotation of B about its centroid), area, normal (A -> B), point (on the line of action,
    nearest B's centroid), the twist couple (G . S / |S|^2 times S: the moment the line of
    action cannot carry)."""
    rel = pose[:, :3]
    rot = quat_to_matrix(pose[:, 3:7] / jnp.linalg.norm(pose[:, 3:7], axis=-1, keepdims=True))
    r, w = grid(centre, half, rays.fine)
    v, S, G = _integral(r, w, rel, rot, table_a, table_b, rays.newton, rays.from_surface)
    area = safe_norm(S)  # zero for a non-contact, with a finite derivative there
    ok = area > 0
    a2 = jnp.where(ok, area ** 2, 1.0)[:, None]
    return {"volume": v, "S": S, "G": G, "area": area,
            "normal": -S / jnp.where(ok, area, 1.0)[:, None],
            "point": rel + jnp.cross(S, G) / a2,
            "twist": jnp.sum(S * G, -1, keepdims=True) * S / a2}


def chunked(fn, *arrays: Array, chunk: int = CHUNK):
    """fn over the leading axis of `arrays` in chunks of `chunk` rows (`lax.map`), padded with
    copies of the first row: the same values as one pass, with a working set that fits the
    cache."""
    m = arrays[0].shape[0]
    if m <= chunk:
        return fn(*arrays)
    k = -(-m // chunk)

    def pad(a):
        return jnp.concatenate([a, jnp.broadcast_to(a[:1], (k * chunk - m,) + a.shape[1:])])

    out = jax.lax.map(lambda xs: fn(*xs), tuple(pad(a).reshape((k, chunk) + a.shape[1:])
                                                  for a in arrays))
    return jax.tree.map(lambda v: v.reshape((k * chunk,) + v.shape[2:])[:m], out)


def estimate(pose: Array, table_a: Array, table_b: Array, rays: Rays) -> Array:
    """(M, 8) the quadrature's contact fields of poses (M, 7) in the contact regressors' target
    layout (`jaxdem.nets.model.TARGETS["pp"]`): sqrt V, sqrt A, the foot of the line of action
    nearest A's centroid (3) and the normal (3); zeros of V, A and normal where it finds no
    overlap, or where its coarse pass finds none near (as the backend, which never resolves
    those). Nets that read it as features learn only its error (`ContactNet`, `quad`)."""
    rot = quat_to_matrix(pose[:, 3:7] / jnp.linalg.norm(pose[:, 3:7], axis=-1, keepdims=True))
    centre, half, close = lens(pose[:, :3], rot, table_a, table_b, rays)
    f = fields(pose, centre, half, table_a, table_b, rays)
    n = f["normal"]
    foot = f["point"] - jnp.sum(f["point"] * n, -1, keepdims=True) * n
    sv, sa = (jnp.where(close, _sqrt(f[k]), 0.0)[:, None] for k in ("volume", "area"))
    return jnp.concatenate([sv, sa, foot, jnp.where(close[:, None], n, 0.0)], -1)


def _sqrt(v: Array) -> Array:
    """sqrt of v >= 0 with a finite derivative at 0 (zero there), for runs under jax.grad."""
    pos = v > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, v, 1.0)), 0.0)
