"""The paper's sampling of contact poses (Sec. 2.5, docs/PHYSICS.md §4), in the object's canonical frame.

Particle-particle: centre distance r uniform in [r_lower, r_upper], where r_lower is reached when
the inner spheres (0.9 r_inner) touch and r_upper when the bounding spheres touch; direction
uniform on the sphere; cue rotation uniform (Shoemake), canonical sign w >= 0.
Particle-boundary: distance d uniform between the inner-sphere and bounding-sphere tangencies,
plane normal uniform.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..rotations import random_directions, random_quaternions
from ..shapes import Shape

SAMPLER_VERSION = "paper-sec2.5/v1"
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
