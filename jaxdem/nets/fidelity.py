"""Fidelity of contact rows against a reference on one state: the nets against manifold3d.

Two evaluations of the same configuration (the nets' rows and exact rows) are matched contact
by contact (grain pair i < j, or grain and wall) and compared where either has a contact:
    flag_error    (missed + extra) / candidates (the pairs both models were asked about)
    volume_error  sum |V - V_ref| / sum V_ref
    force_error   sum |F - F_ref| / sum F_ref, F = kn V A the normal force's magnitude
    normal_error  the angle between the normals, weighted by F_ref, where both have a contact
    point_error   |p - p_ref| / d_eq of the point where the force acts, weighted by F_ref, where
                  both have a contact
    moment_error  sum |M - M_ref| / sum |M_ref| over both grains of a contact (one for a wall),
                  M = (p - x) x F n the normal force's moment about the grain's centroid: what
                  turns the grains (with states: `x` given to `compare`)
and the same split by overlap depth 2 V / A (the depth of a shallow lens) in units of the
grain's d_eq: the reference's depth, or the nets' for a contact only the nets see. Dense
states at rest are carried by contacts 1-2 % of d_eq deep; a sampler spread over all depths
says little about those, so the bands are the measure that matters there.
"""

from __future__ import annotations

import numpy as np

BANDS = (0.0, 0.005, 0.01, 0.02, 0.05, np.inf)  # overlap depth / d_eq
WALL = np.int64(1) << 62  # keys of grain-wall contacts, apart from the grain pairs'


def contact_table(rows, d_eq: np.ndarray, pair: bool, x: np.ndarray | None = None
                  ) -> dict[str, np.ndarray]:
    """The live rows of one evaluation of one kind as NumPy columns keyed by contact: key
    (grain pair i < j, or grain and wall), volume, force, normal (i -> j, or grain -> wall),
    depth 2 V/A in units of the first grain's d_eq, the point where the force acts, that
    d_eq, and with the centroids x the force's moment about each grain's (2, 3)."""
    live = np.asarray(rows.live)
    i, j = np.asarray(rows.i)[live], np.asarray(rows.j)[live]
    normal = np.asarray(rows.geo.normal)[live]
    if pair:
        swap = i > j
        i, j = np.where(swap, j, i), np.where(swap, i, j)
        normal = np.where(swap[:, None], -normal, normal)
    vol, area = np.asarray(rows.geo.volume)[live], np.asarray(rows.geo.area)[live]
    depth = 2.0 * vol / np.maximum(area, 1e-300) / d_eq[i]
    key = i.astype(np.int64) * (1 << 32) + j.astype(np.int64) + (0 if pair else WALL)
    force, point = np.asarray(rows.fn)[live], np.asarray(rows.geo.point)[live]
    out = {"key": key, "volume": vol, "force": force, "normal": normal, "depth": depth,
           "point": point, "d": d_eq[i]}
    if x is not None:  # on i the force is -F n (n points from i), on j +F n
        f = force[:, None] * normal
        m_i = -np.cross(point - x[i], f)
        m_j = np.cross(point - x[j], f) if pair else np.zeros_like(m_i)
        out["moment"] = np.stack([m_i, m_j], 1)
    return out


def tables(rows: dict, d_eq: np.ndarray, x: np.ndarray | None = None
           ) -> dict[str, dict[str, np.ndarray]]:
    """`contact_table` of each kind of a Simulation's rows ({"pp": ..., "pb": ...})."""
    return {kind: contact_table(r, d_eq, kind == "pp", x) for kind, r in rows.items()}


def _joined(parts: list[dict]) -> dict[str, np.ndarray]:
    return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}


def _aligned(a: dict, b: dict) -> tuple[dict, dict, np.ndarray, np.ndarray]:
    """Both tables on the union of their keys (zeros where one has no contact), and which
    rows each has."""
    keys = np.union1d(a["key"], b["key"])

    def spread(t):
        at = np.searchsorted(keys, t["key"])
        has = np.zeros(len(keys), bool)
        has[at] = True
        out = {k: np.zeros((len(keys),) + v.shape[1:]) for k, v in t.items() if k != "key"}
        for k in out:
            out[k][at] = t[k]
        return out, has

    (ta, ha), (tb, hb) = spread(a), spread(b)
    return ta, tb, ha, hb


def _ratio(num: float, den: float) -> float | None:
    """num / den, or None where the reference has nothing to compare with."""
    return float(num / den) if den > 0 else None


def _errors(ta: dict, tb: dict, ha: np.ndarray, hb: np.ndarray, sel: np.ndarray) -> dict:
    both = sel & ha & hb
    fa, fb = ta["force"], tb["force"]
    na, nb = ta["normal"][both], tb["normal"][both]
    angle = np.degrees(np.arctan2(np.linalg.norm(np.cross(na, nb), axis=1), np.sum(na * nb, 1)))
    shift = np.linalg.norm(ta["point"] - tb["point"], axis=1)[both] / tb["d"][both]
    moment = {}
    if "moment" in tb:
        m_err = np.linalg.norm(ta["moment"] - tb["moment"], axis=2).sum(1)
        moment = {"moment_error": _ratio(m_err[sel].sum(),
                                         np.linalg.norm(tb["moment"], axis=2).sum(1)[sel].sum())}
    return {"contacts": int((sel & hb).sum()), "missed": int((sel & hb & ~ha).sum()),
            "extra": int((sel & ha & ~hb).sum()),
            "volume_error": _ratio(np.abs(ta["volume"] - tb["volume"])[sel].sum(),
                                   tb["volume"][sel].sum()),
            "force_error": _ratio(np.abs(fa - fb)[sel].sum(), fb[sel].sum()),
            "normal_error_deg": _ratio(np.sum(angle * fb[both]), fb[both].sum()),
            "point_error": _ratio(np.sum(shift * fb[both]), fb[both].sum()), **moment,
            "force_share": _ratio(fb[sel].sum(), fb.sum())}


def _compared(a: dict, b: dict, candidates: int) -> dict:
    ta, tb, ha, hb = _aligned(a, b)
    depth = np.where(hb, tb["depth"], ta["depth"])
    total = _errors(ta, tb, ha, hb, np.ones(len(depth), bool))
    bands = [{"depth_from": lo, "depth_to": hi,
              **_errors(ta, tb, ha, hb, (depth >= lo) & (depth < hi))}
             for lo, hi in zip(BANDS[:-1], BANDS[1:])]
    return {"candidates": int(candidates),
            "flag_error": (total["missed"] + total["extra"]) / max(candidates, 1),
            **total, "bands": bands}


def compare(rows: dict, ref: dict, d_eq: np.ndarray, candidates: dict[str, int],
            x: np.ndarray | None = None) -> dict:
    """Rows {"pp", "pb"} of one evaluation against the reference's of the same state (see the
    module doc): over all contacts, and the same for each kind; `candidates` per kind; `x`
    the grains' centroids (for the moments)."""
    kinds = sorted(set(ref) & set(rows))
    a, b = tables(rows, d_eq, x), tables(ref, d_eq, x)
    out = _compared(_joined([a[k] for k in kinds]), _joined([b[k] for k in kinds]),
                    sum(candidates[k] for k in kinds))
    return {**out, **{k: _compared(a[k], b[k], candidates[k]) for k in kinds}}


def pair_candidates(x: np.ndarray, r_bound: np.ndarray, idx: np.ndarray, n: int) -> int:
    """Grain pairs of the neighbour list whose bounding spheres overlap (each pair once,
    whichever way round the list holds it)."""
    i, j = idx
    ok = (i < n) & (j < n) & (i != j)
    i, j = np.minimum(i[ok], j[ok]), np.maximum(i[ok], j[ok])
    near = np.linalg.norm(x[j] - x[i], axis=1) < r_bound[i] + r_bound[j]
    return len(np.unique(i[near].astype(np.int64) * n + j[near]))


def wall_candidates(x: np.ndarray, r_bound: np.ndarray, wall_x: np.ndarray,
                    wall_n: np.ndarray, on: np.ndarray) -> int:
    """Grain-wall pairs whose bounding sphere reaches a present wall's plane (normals into
    the domain)."""
    dist = np.einsum("pwk,wk->pw", x[:, None, :] - wall_x[None], wall_n)
    return int(np.sum((dist < r_bound[:, None]) & (on[None] > 0)))
