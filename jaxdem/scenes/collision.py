"""A cluster of sand grains thrown together without damping, friction or gravity: the scene of
`jaxdem bench energy`, whose total energy a conservative contact model keeps."""

from __future__ import annotations

import numpy as np

from ..rotations import random_quaternions
from ..shapes import sand
from .registry import register_scene


CONTACTS = ("regressor", "potential", "exact", "hybrid", "quadrature")


def collision_scene(contact: str, side: int = 3, speed: float = 0.2, seed: int = 0,
                    nets: str | None = None, d_eq: float = 0.01, dt: float = 1e-5,
                    tolerance: float = 0.0, workers: int = 2, dtype=None):
    """An undamped, frictionless, weightless cluster of side^3 sand grains on a lattice of
    spacing 1.5 d_eq (apart), randomly oriented, thrown at its centre at `speed` (plus 25 % random): the
    grains collide many times, in pairs and several at once, and fly apart. contact: 'regressor'
    (default nets sand-fast), 'potential' (sand-potential), 'exact' (manifold3d; with
    `tolerance` > 0 evaluated incrementally), 'hybrid' (the sand nets' classifier detects,
    exact geometry resolves) or 'quadrature' (ray quadrature of the overlap on the shape's
    direction table); `dtype`: the state's float type (float64)."""
    import jax
    import jax.numpy as jnp

    from ..engine import Scene, Simulation
    from ..nets import load_nets

    if contact not in CONTACTS:
        raise ValueError(f"contact must be one of {', '.join(CONTACTS)}, got {contact!r}")
    if tolerance and contact not in ("exact", "hybrid"):
        raise ValueError("tolerance applies to contact='exact' or 'hybrid' (incremental exact "
                         "geometry)")
    bundle = None
    if contact in ("regressor", "potential"):
        bundle = load_nets(nets or ("sand-potential" if contact == "potential" else "sand-fast"))
        if bundle.contact != contact:
            raise ValueError(f"nets {nets} hold a {bundle.contact} pp model, not a {contact}")
    dtype = jnp.float64 if dtype is None else dtype
    rng = np.random.default_rng(seed)
    g = (np.arange(side) - 0.5 * (side - 1)) * 1.5 * d_eq
    x = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    r = np.linalg.norm(x, axis=1, keepdims=True)
    v = -speed * x / np.where(r > 0, r, 1.0) + 0.25 * speed * rng.standard_normal(x.shape)
    q = np.asarray(random_quaternions(rng, len(x)))
    with jax.enable_x64(True):
        sc = Scene(gravity=(0.0, 0.0, 0.0), damping=0.0, mu=0.0, kt=0.0)
        sc.add_particles(sand(400), d_eq, x, q, velocities=v)
        if contact in ("exact", "hybrid"):
            return Simulation(sc, dt=dt, backend=contact, tolerance=tolerance, workers=workers,
                              nets=nets, dtype=dtype)
        if contact == "quadrature":
            return Simulation(sc, dt=dt, backend="quadrature", dtype=dtype)
        return Simulation(sc, dt=dt, backend="neural", nets=bundle, fallback=None, dtype=dtype)


register_scene("collision", collision_scene)
