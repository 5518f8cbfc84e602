"""Out-of-distribution audit: the nets against manifold3d on the contacts a real run meets.

The nets were trained on poses between inner-sphere and bounding-sphere tangency (paper
Sec. 2.5). A run can leave that range (inner spheres overlapping: fast impacts, soft contacts)
or sit where the classifier is unsure (p near 0.5: grazing contacts). `audit_pairs` takes the
grain-grain candidates of a Simulation's current state (bounding spheres overlapping),
classifies them with the nets and computes them exactly, and reports how many are out of
range or unsure at each confidence level, and how the nets' errors split between the
confident and the unsure ones: what `Simulation(fallback="exact", confidence=c)` would send to
the exact backend, and what that would fix.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..contact.neural import relative_pose
from ..geometry import exact_pair_contacts


def candidate_poses(sim) -> dict[str, np.ndarray]:
    """Unit-frame poses (rel (M, 3), q_rel (M, 4)) of a one-species Simulation's grain-grain
    candidates, and which of them lie beyond the nets' training range."""
    m, s = sim.model, sim.state
    if len(sim.scene.groups) != 1 or sim.scene.groups[0].shape is None:
        raise ValueError("audit_pairs takes a scene of one mesh species")
    idx = np.asarray(sim.nbrs.idx)
    i, j = idx[0], idx[1]
    ok = (i < m.n) & (j < m.n)
    i, j = i[ok], j[ok]
    x, q = np.asarray(s.x), np.asarray(s.q)
    dist = np.linalg.norm(x[j] - x[i], axis=1)
    rb, rt, d = np.asarray(m.r_bound), np.asarray(m.r_trained), np.asarray(m.d_eq)
    cand = dist < rb[i] + rb[j]
    i, j = i[cand], j[cand]
    with jax.enable_x64(True):
        rel, q_rel = relative_pose(jnp.asarray(x[i]), jnp.asarray(q[i]), jnp.asarray(x[j]),
                                   jnp.asarray(q[j]), jnp.asarray(d[i]))
    return {"rel": np.asarray(rel), "q_rel": np.asarray(q_rel),
            "deep": dist[cand] < rt[i] + rt[j]}


def audit_pairs(sim, nets, confidences=(0.6, 0.8, 0.9, 0.95, 0.99), workers: int = 2) -> dict:
    """Counts and error rates of the nets on the current candidates (see the module doc)."""
    c = candidate_poses(sim)
    shape = sim.scene.groups[0].shape
    pred = nets.predict_pair(jnp.asarray(c["rel"], jnp.float32), jnp.asarray(c["q_rel"], jnp.float32))
    p, v_net = np.asarray(pred["flag"], float), np.asarray(pred["volume"], float)
    ex = exact_pair_contacts(shape, shape, c["rel"], c["q_rel"], workers=workers)
    truth, deep = np.asarray(ex.flag, bool), c["deep"]
    wrong = (p > 0.5) != truth
    v_err = np.abs(np.where(p > 0.5, v_net, 0.0) - np.where(truth, ex.volume, 0.0))
    n = len(p)
    rows = []
    for conf in confidences:
        unsure = np.maximum(p, 1 - p) < conf
        sent = unsure | deep
        rows.append({"confidence": conf, "unsure_fraction": float(unsure.mean()) if n else 0.0,
                     "sent_fraction": float(sent.mean()) if n else 0.0,
                     "errors_caught": float(wrong[sent].sum() / max(wrong.sum(), 1)),
                     "error_rate_after": float(wrong[~sent].sum() / max(n, 1)),
                     "volume_error_after": float(v_err[~sent].sum() / max(ex.volume[truth].sum(), 1e-300))})
    return {"candidates": n, "contacts": int(truth.sum()), "out_of_range": int(deep.sum()),
            "error_rate": float(wrong.mean()) if n else 0.0,
            "volume_error": float(v_err.sum() / max(ex.volume[truth].sum(), 1e-300)),
            "levels": rows}
