"""The contact law, composed of parts: each part is a small pure function of one contact's
kinematics that updates the normal force magnitude and the tangential force, and reports the
elastic energy it stores, so per-contact energy is at hand for audits.

    normal      F_n = kn V A (the contact-volume law; potential kn V^2 / 2)
    tangential  incremental spring: the stored F_t turned into the current tangent plane, then
                dF_t = -kt A v_t dt (energy |F_t|^2 / (2 kt A))
    coulomb     |F_t| <= mu F_n (stores nothing)

A Model names its parts in order (`Model.law`); a new part (rolling resistance, viscous
damping) is a function registered here with `@part("name")` and its name added to the law.
Local (Cundall) damping acts on each body's total force and torque: `local_damping`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from ..numerics import safe_norm, safe_unit

Array = jax.Array
DEFAULT = ("normal", "tangential", "coulomb")


@dataclass(frozen=True)
class Contact:
    """What the law sees of R contact rows (zero on rows that are not contacts)."""

    volume: Array  # (R,)
    area: Array  # (R,)
    normal: Array  # (R, 3)
    v_t: Array  # (R, 3) tangential relative velocity
    spring: Array  # (R, 3) the tangential force stored at the last step
    live: Array  # (R,) bool
    kn: Array
    kt: Array
    mu: Array  # () or (R,)
    dt: Array


class Force(NamedTuple):
    fn: Array  # (R,) normal force magnitude
    ft: Array  # (R, 3) tangential force


class Part(NamedTuple):
    force: Callable[[Contact, Force], Force]
    energy: Callable[[Contact, Force], Array]


PARTS: dict[str, Part] = {}


def part(name: str, energy: Callable[[Contact, Force], Array] | None = None):
    """Register a law part's force update under `name`, with the energy it stores (none: 0)."""
    def wrap(force: Callable[[Contact, Force], Force]):
        PARTS[name] = Part(force, energy or (lambda c, f: jnp.zeros_like(c.volume)))
        return force
    return wrap


@part("normal", energy=lambda c, f: 0.5 * c.kn * c.volume ** 2)
def normal(c: Contact, f: Force) -> Force:
    """F_n = kn V A along the normal: minus the gradient of kn V^2 / 2 (dV/du = S)."""
    return f._replace(fn=c.kn * c.volume * c.area)


def _spring_energy(c: Contact, f: Force) -> Array:
    stiff = c.kt * c.area
    return jnp.where(c.live & (stiff > 0), jnp.sum(f.ft * f.ft, -1) / (2 * jnp.where(stiff > 0, stiff, 1.0)), 0.0)


@part("tangential", energy=_spring_energy)
def tangential(c: Contact, f: Force) -> Force:
    """Incremental spring: the stored force turned into the current tangent plane (magnitude
    kept), incremented by -kt A v_t dt; zero on rows that are not contacts."""
    old = c.spring
    proj = old - jnp.sum(old * c.normal, -1, keepdims=True) * c.normal
    ft = safe_unit(proj) * safe_norm(old, keepdims=True)
    ft = ft - (c.kt * c.area * c.dt)[..., None] * c.v_t
    return f._replace(ft=jnp.where(c.live[:, None], ft, 0.0))


@part("coulomb")
def coulomb(c: Contact, f: Force) -> Force:
    """The tangential force capped at mu F_n (sliding)."""
    mag = safe_norm(f.ft, keepdims=True)
    cap = (c.mu * f.fn)[..., None]
    return f._replace(ft=jnp.where(mag > cap, f.ft * cap / jnp.where(mag > 0, mag, 1.0), f.ft))


def apply(parts: tuple[str, ...], c: Contact) -> tuple[Force, dict[str, Array]]:
    """The law's forces on R rows, and each part's stored energy per row."""
    unknown = [p for p in parts if p not in PARTS]
    if unknown:
        raise ValueError(f"unknown contact-law part(s) {unknown}: registered are {sorted(PARTS)}")
    f = Force(jnp.zeros_like(c.volume), jnp.zeros_like(c.normal))
    for p in parts:
        f = PARTS[p].force(c, f)
    return f, {p: PARTS[p].energy(c, f) for p in parts}


def local_damping(f: Array, rate: Array, c: Array) -> Array:
    """Local non-viscous (Cundall) damping of a body's total force or torque: each component
    loses c |f_i| against the sign of its rate."""
    return f - c * jnp.abs(f) * jnp.sign(rate)
