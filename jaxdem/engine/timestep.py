"""The critical time step of the contact-volume law: 2 sqrt(m_eff / k) with k = dF/d(delta)
of two equal spheres at a given overlap, or at the peak overlap of an impact."""

from __future__ import annotations

import math

import numpy as np

from .model import Model


def impact_overlap(model: Model, speed: float, k: int | None = None) -> float:
    """Peak overlap depth / d of a head-on impact of two particles like particle k (default: the
    smallest; as equal spheres) at `speed` each: kinetic energy of the reduced mass = the volume
    law's kn V^2 / 2."""
    k = int(np.argmin(np.asarray(model.mass))) if k is None else k
    d, m = float(model.d_eq[k]), float(model.mass[k])
    return lens_depth(math.sqrt(2 * 0.5 * (0.5 * m) * (2 * speed) ** 2 / float(model.kn)), d)


def lens_depth(volume: float, d: float) -> float:
    """Overlap depth / d of two equal spheres of diameter d whose lens has `volume`
    (V = pi delta^2 (3 d - delta) / 12, inverted by bisection)."""
    lo, hi = 0.0, d
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if math.pi * mid ** 2 * (3 * d - mid) / 12 < volume else (lo, mid)
    return lo / d


def critical_dt(model: Model, overlap: float = 0.05, speed: float | None = None) -> float:
    """Estimated critical step: the least over the particle species of 2 sqrt(m_eff / k), with
    k = dF/d(delta) of two equal spheres of the species' size at an overlap of `overlap` d_eq, or
    at the peak overlap of an impact at `speed` if that is deeper (F = kn V A stiffens as
    delta^2); m_eff is the pair's reduced mass m / 2 when the scene has pairs, else m. At a
    given relative overlap k / m grows with d, so the largest grains usually set the step."""
    species = np.unique(np.c_[np.asarray(model.d_eq), np.asarray(model.mass)], axis=0,
                        return_index=True)[1]
    return min(_species_dt(model, int(k), overlap, speed) for k in species)


def _species_dt(model: Model, k: int, overlap: float, speed: float | None) -> float:
    """critical_dt's estimate for particles like particle k."""
    if speed is not None:
        overlap = max(overlap, impact_overlap(model, speed, k))
    r = 0.5 * float(model.d_eq[k])
    delta = overlap * 2 * r
    area = math.pi * (r * delta - delta ** 2 / 4)
    vol = math.pi * delta ** 2 * (6 * r - delta) / 12
    stiff = float(model.kn) * (area ** 2 + vol * math.pi * (r - delta / 2))
    m = float(model.mass[k]) * (0.5 if model.pp_backend is not None else 1.0)
    return 2.0 * math.sqrt(m / stiff)
