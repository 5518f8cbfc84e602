"""The scene of the derivative checks (`jaxdem.diff`): every kind of contact, smooth outcomes.

One grain slides on the floor at 0.2 m/s (friction decelerates it at mu g: its final x depends
on mu), one is dropped onto another that rests on the floor (pair and wall contacts whose
duration depends on kn), undamped so that the outcome is smooth (local damping's sign(v) is a
jump in the force whenever a velocity component changes sign).
"""

from __future__ import annotations

import numpy as np

from .registry import register_scene

D_EQ = 0.01
KT = 3e9  # N/m^3, as the scenarios (scenarios/README.md): the paper's 1e5 never mobilises friction


def _scene(backend: str, x, q, v, damping: float):
    from ..engine import Scene
    from ..shapes import sand

    sc = Scene(gravity=(0.0, 0.0, -9.81), damping=damping, mu=0.3, kt=KT)
    sc.add_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
    if backend == "sphere":
        sc.add_spheres(D_EQ, x, velocities=v)
    else:
        sc.add_particles(sand(400), D_EQ, x, q, velocities=v)
    return sc


def gradient_scene(backend: str = "sphere", nets=None):
    """The Simulation of the derivative checks (float64 when built under `jax.enable_x64`;
    spheres, or sand grains under the nets or the quadrature): grains A and B first settled on the floor (damped), then,
    undamped, A sent sliding along x at 0.2 m/s and C dropped at 0.3 m/s onto B from 0.2 mm
    above it."""
    from ..engine import Simulation
    from ..quaternions import quat_to_matrix
    from ..shapes import sand

    kw = ({} if backend == "sphere" else {"backend": "quadrature"} if backend == "quadrature"
          else {"backend": "neural", "nets": nets, "fallback": None})
    verts = None if backend == "sphere" else np.asarray(sand(400).vertices) * D_EQ
    low = 0.5 * D_EQ if verts is None else -float(verts[:, 2].min())
    x = np.array([[0.0, 0.0, low], [0.05, 0.0, low]])
    q = np.tile([1.0, 0.0, 0.0, 0.0], (2, 1))
    rest = Simulation(_scene(backend, x, q, np.zeros((2, 3)), 0.7), dt=1e-5, **kw)
    rest.run(3000, chunk=3000, log=lambda *_: None)
    x, q = np.asarray(rest.state.x), np.asarray(rest.state.q)
    top_b = x[1, 2] + (low if verts is None else float(np.max((verts @ quat_to_matrix(q[1]).T)[:, 2])))
    c = np.array([x[1, 0] + 0.0005, x[1, 1] + 0.001, top_b + low + 2e-4])
    v = np.array([[0.2, 0.0, 0.0], [0.0, 0.0, 0.0], [0.05, 0.0, -0.3]])
    sc = _scene(backend, np.vstack([x, c]), np.vstack([q, [1.0, 0.0, 0.0, 0.0]]), v, 0.0)
    return Simulation(sc, dt=1e-5, **kw)


register_scene("gradient", gradient_scene)
