"""Rigid-body kinematics and integration (docs/PHYSICS.md §5): quaternions (w, x, y, z) body -> world,
body-frame angular momentum with a diagonal (principal-axis) inertia, a symplectic splitting of the
free rotor, and the kick-drift-kick step.

Particles live in their shape's canonical frame, whose axes are the principal axes of inertia, so
the body-frame inertia is diag(I1, I2, I3). The free rotor H = sum_k Pi_k^2 / (2 I_k) is split into
three exactly solvable rotations about the body axes, composed symmetrically
(x/2, y/2, z, y/2, x/2; Dullweber, Leimkuhler and McLachlan 1997): the scheme is symplectic and
time-reversible, keeps |Pi| exactly, keeps the energy error bounded without drift, and reproduces
the intermediate-axis (Dzhanibekov) flip. The quaternion is renormalised after each rotation.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from ..quaternions import quat_mul, quat_to_matrix

Array = jax.Array


def to_body(q: Array, v: Array) -> Array:
    return jnp.einsum("...ji,...j->...i", quat_to_matrix(q), v)


def to_world(q: Array, v: Array) -> Array:
    return jnp.einsum("...ij,...j->...i", quat_to_matrix(q), v)


def _axis_rotation(q: Array, pi: Array, inertia: Array, axis: int, h: float) -> tuple[Array, Array]:
    """Exact flow of Pi_axis^2 / (2 I_axis) for time h: the body turns by theta = h Pi_a / I_a
    about body axis `axis`; the body-frame momentum turns by -theta about the same axis."""
    theta = h * pi[..., axis] / inertia[..., axis]
    c, s = jnp.cos(theta), jnp.sin(theta)
    b, d = [(1, 2), (0, 2), (0, 1)][axis]
    sign = 1.0 if axis != 1 else -1.0  # right-handed order (y, z), (z, x), (x, y)
    pb, pd = pi[..., b], pi[..., d]
    nb = c * pb + sign * s * pd
    nd = -sign * s * pb + c * pd
    pi = pi.at[..., b].set(nb).at[..., d].set(nd)
    half = 0.5 * theta
    dq = jnp.zeros(q.shape, q.dtype).at[..., 0].set(jnp.cos(half)).at[..., 1 + axis].set(jnp.sin(half))
    q = quat_mul(q, dq)
    return q / jnp.linalg.norm(q, axis=-1, keepdims=True), pi


def free_rotation(q: Array, pi: Array, inertia: Array, h: float) -> tuple[Array, Array]:
    """Advance orientation q and body angular momentum pi of free rotors by h (symmetric split)."""
    for axis, frac in ((0, 0.5), (1, 0.5), (2, 1.0), (1, 0.5), (0, 0.5)):
        q, pi = _axis_rotation(q, pi, inertia, axis, frac * h)
    return q, pi


def angular_velocity(q: Array, pi: Array, inertia: Array) -> Array:
    """World-frame angular velocity omega = R (Pi / I)."""
    return to_world(q, pi / inertia)


def kinetic_energy(mass: Array, v: Array, pi: Array, inertia: Array) -> Array:
    """Total translational plus rotational kinetic energy."""
    return 0.5 * jnp.sum(mass * jnp.sum(v * v, -1)) + 0.5 * jnp.sum(pi * pi / inertia)
