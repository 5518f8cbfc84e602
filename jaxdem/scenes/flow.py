"""The cached packing collapsing: its box's x+ wall taken away, the grains run out along x for
`flow` seconds (made once with the shipped sand-fast nets and cached as a checkpoint), a dense
granular flow with fast, short-lived contacts; registered as "collapse". The state a scene of
another backend starts from, so that backends are compared on one flowing state."""

from __future__ import annotations

import hashlib
import json
import os
import shutil

from ..cache import cache_dir
from .packed import packed_grains, packed_simulation
from .registry import register_scene

GATE = 1  # the box's walls are x-, x+, y-, y+, floor: x+ opens
VERSION = 1


def _flowing_state(n: int, d_eq: float, side: float, dt: float, flow: float, threads: int, log):
    """The checkpoint folder of the packing after `flow` seconds of collapse (made if absent,
    written to a temporary folder and renamed, so an interrupted make leaves nothing)."""
    key = json.dumps({"n": n, "d_eq": d_eq, "side": side, "dt": dt, "flow": flow,
                      "packing": os.path.basename(packed_grains(n=n, d_eq=d_eq, side=side,
                                                                log=log)["path"]),
                      "version": VERSION}, sort_keys=True)
    path = cache_dir() / f"collapse_{hashlib.sha1(key.encode()).hexdigest()[:12]}"
    if (path / "sim.json").exists():
        return path
    sim = packed_simulation("neural", n, 400, threads, dt=dt, nets="sand-fast", d_eq=d_eq,
                            side=side)
    sim.remove_wall(GATE)
    steps = int(round(flow / dt))
    out = sim.run(steps, chunk=2000, log=log)
    log(f"collapse: t = {flow:g} s after the gate opened, mean of the max speed "
        f"{float(out['max_speed'][-100:].mean()):.3g} m/s")
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    sim.save(tmp)
    os.replace(tmp, path)
    return path


def collapse_simulation(backend: str, n: int = 2400, vertices: int = 400, threads: int = 2,
                        dt: float = 1e-5, nets: str | None = None, d_eq: float = 0.01,
                        side: float = 0.1, fallback: str | None = "exact",
                        tolerance: float = 0.0, flow: float = 0.1, log=print):
    """A Simulation of `backend` at the cached collapse of the packed state `flow` seconds
    after its x+ wall opened (positions, velocities and springs as the nets left them)."""
    path = _flowing_state(n, d_eq, side, dt, flow, threads, log)
    sim = packed_simulation(backend, n, vertices, threads, dt=dt, nets=nets, d_eq=d_eq,
                            side=side, fallback=fallback, tolerance=tolerance)
    sim.remove_wall(GATE)
    sim.restore(path)
    return sim


register_scene("collapse", collapse_simulation)
