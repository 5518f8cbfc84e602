"""The paper's sampling of contact poses (Sec. 2.5, docs/PHYSICS.md §4), in the object's canonical frame.

Particle-particle: centre distance r uniform in [r_lower, r_upper], where r_lower is reached when
the inner spheres (0.9 r_inner) touch and r_upper when the bounding spheres touch; direction
uniform on the sphere; cue rotation uniform (Shoemake), canonical sign w >= 0.
Particle-boundary: distance d uniform between the inner-sphere and bounding-sphere tangencies,
plane normal uniform.

The shallow sampler puts the poses where dense states live instead, stratified by the exact
contact's depth 2 V / A (the lens depth) in units of d_eq: an equal share of near misses and of
contacts in each band of `SHALLOW_BANDS`. The paper's sampler spreads r over the whole range,
so contacts 1-2 % of d_eq deep, which carry most of the force in a packing at rest, are a few
percent of its poses. Candidates come from a window around where the pair starts to touch: the
projections of A and B onto the centre line u stop overlapping beyond h_A(u) + h_B(-u) (support
functions), and r is drawn at that bound less an overlap in `WINDOW`; manifold3d labels them,
and each band keeps its quota (`jaxdem.data.dataset`). Planes: d = h_A(n) less the depth, which
is the plane's depth exactly (a mesh's support is its hull's).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..rotations import quat_to_matrix, random_directions, random_quaternions
from ..shapes import Shape

SAMPLER_VERSION = "paper-sec2.5/v1"
SHALLOW_VERSION = "shallow-depth-strata/v1"
SHALLOW_BANDS = ((0.0, 0.005), (0.005, 0.01), (0.01, 0.02), (0.02, 0.05))  # lens depth / d_eq
WINDOW = (-0.01, 0.06)  # overlap of the projections on the centre line drawn for candidates
INNER_FRACTION = 0.9  # inner sphere radius = 0.9 r_inner (paper Sec. 2.5)
KINDS = ("pp", "pb")
INPUTS = {"pp": ["x", "y", "z", "qw", "qx", "qy", "qz"], "pb": ["nx", "ny", "nz", "d"]}


def pp_bounds(shape_a: Shape, shape_b: Shape | None = None, scale_b: float = 1.0) -> tuple[float, float]:
    """(r_lower, r_upper) of the centre distance for a pair, in A's unit frame."""
    b = shape_b or shape_a
    return (INNER_FRACTION * (shape_a.r_inner + scale_b * b.r_inner),
            shape_a.r_bound + scale_b * b.r_bound)


def pb_bounds(shape: Shape) -> tuple[float, float]:
    """(d_lower, d_upper) of the centroid-plane distance, in the unit frame."""
    return INNER_FRACTION * shape.r_inner, shape.r_bound


def shard_rng(seed: int, kind: str, index: int) -> np.random.Generator:
    """Independent stream per (seed, kind, shard): shards can be made in any order or resumed."""
    return np.random.default_rng(np.random.SeedSequence([int(seed), KINDS.index(kind), int(index)]))


def sample_pp(rng: np.random.Generator, n: int, r_lower: float, r_upper: float) -> NDArray:
    """Inputs (n, 7): cue position (x, y, z) then rotation (qw, qx, qy, qz)."""
    r = r_lower + rng.random(n) * (r_upper - r_lower)
    pos = random_directions(rng, n) * r[:, None]
    return np.concatenate([pos, random_quaternions(rng, n)], axis=1)


def sample_pb(rng: np.random.Generator, n: int, d_lower: float, d_upper: float) -> NDArray:
    """Inputs (n, 4): outward plane normal (nx, ny, nz) then signed distance d."""
    d = d_lower + rng.random(n) * (d_upper - d_lower)
    return np.concatenate([random_directions(rng, n), d[:, None]], axis=1)


def support(vertices: NDArray, directions: NDArray, chunk: int = 4096) -> NDArray:
    """h(u) = max over vertices of v . u for each row u of `directions` (n, 3), in chunks of
    rows so that the (rows, vertices) products stay small."""
    out = np.empty(len(directions))
    for i in range(0, len(directions), chunk):
        out[i:i + chunk] = np.max(directions[i:i + chunk] @ vertices.T, axis=1)
    return out


def sample_pp_window(rng: np.random.Generator, n: int, verts_a: NDArray, verts_b: NDArray,
                     r_upper: float, window=WINDOW) -> NDArray:
    """Inputs (n, 7) near touch: B along a uniform direction u at h_A(u) + h_B(-u) less an
    overlap uniform in `window` (at most r_upper, where the bounding spheres touch); `verts_b`
    in A's unit frame (scaled by d_B / d_A)."""
    u = np.asarray(random_directions(rng, n))
    q = np.asarray(random_quaternions(rng, n))
    rot = np.asarray(quat_to_matrix(q))
    u_b = np.einsum("nji,nj->ni", rot, -u)  # -u in B's frame
    r = support(verts_a, u) + support(verts_b, u_b) - (window[0] + rng.random(n) * np.ptp(window))
    return np.concatenate([u * np.minimum(r, r_upper)[:, None], q], axis=1)


def sample_pb_window(rng: np.random.Generator, n: int, verts: NDArray, d_upper: float,
                     window=WINDOW) -> NDArray:
    """Inputs (n, 4) near touch: a uniform plane normal n at h(n) less a depth uniform in
    `window` (at most d_upper, the bounding sphere's tangency)."""
    nrm = np.asarray(random_directions(rng, n))
    d = support(verts, nrm) - (window[0] + rng.random(n) * np.ptp(window))
    return np.concatenate([nrm, np.minimum(d, d_upper)[:, None]], axis=1)


def depth_strata(flag: NDArray, volume: NDArray, area: NDArray, bands=SHALLOW_BANDS) -> NDArray:
    """Stratum of each labelled pose: 0 a miss, k the contact's lens depth 2V/A in band k
    (1-based), -1 a contact deeper than the last band."""
    depth = 2.0 * volume / np.maximum(area, 1e-300)
    edges = np.asarray([b[0] for b in bands] + [bands[-1][1]])
    k = np.searchsorted(edges, depth, side="right")
    return np.where(flag, np.where(k > len(bands), -1, k), 0)
