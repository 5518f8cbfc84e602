"""Two cubes of eight spheres sliding on a floor into each other: their first contacts lie
beyond the initial neighbour list's reach, so lists are rebuilt, at steps that depend on the
friction (the scene of the ensemble and device checks)."""

from __future__ import annotations

import numpy as np

from .registry import register_scene


def clusters_scene(d: float = 0.01, speed: float = 0.5, mu: float = 0.3, dt: float = 1e-5):
    """The float64 Simulation: spheres of diameter d in two 2 x 2 x 2 cubes 3.2 d apart on the
    floor, thrown at each other at `speed`, friction `mu`, gravity, no damping."""
    import jax

    from ..engine import Scene, Simulation

    g = (np.arange(2) - 0.5) * 1.05 * d
    cube = np.stack(np.meshgrid(g, g, g + 0.5 * d + 0.525 * d, indexing="ij"), -1).reshape(-1, 3)
    x = np.vstack([cube - [1.6 * d, 0, 0], cube + [1.6 * d, 0, 0]])
    v = np.repeat([[speed, 0.0, 0.0], [-speed, 0.0, 0.0]], len(cube), axis=0)
    with jax.enable_x64(True):
        sc = Scene(gravity=(0.0, 0.0, -9.81), damping=0.0, mu=mu, kt=3e9)
        sc.add_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
        sc.add_spheres(d, x, velocities=v)
        return Simulation(sc, dt=dt)


register_scene("clusters", clusters_scene)
