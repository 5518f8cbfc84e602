"""The cached packing settled again under exact contact geometry (registered as "settled"): a
dense state at rest for the exact contact law itself, where the nets' packing is not (their
forces there are tens of percent off, so exact forces set it creeping).

Made in legs, resumable: the packing's grains in a Simulation of the incremental exact backend
(tolerance `TOL`) with the scenarios' material (kt 3e9, so friction is mobilised) run `leg` steps
at a time; after each leg the checkpoint (State and springs) and progress.json (one row per leg)
are written atomically into the folder, and the same call resumes after the last leg. The state
is made once it is at rest: the mean grain speed at the end of a leg below `REST`.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

from ..cache import cache_dir
from ..engine.checkpoint import save_leg
from .packed import packed_grains, packed_simulation
from .registry import register_scene

TOL = 0.05  # the tolerance the state is settled at (force error 0.4 % on the packing)
KT = 3e9  # the scenarios' tangential stiffness (N/m^3)
REST = 2e-4  # m/s: the mean grain speed below which the state is at rest (a few rattlers at the
# free surface may still move; the nets' paper-size packing reached 1e-4 m/s)
T_MAX = 0.41  # s: a state still moving at this time, the time exact geometry took to come to
# rest from this start, is reported as it is (a model that creeps)
VERSION = 1


def settled_key(n: int, d_eq: float, side: float, dt: float, nets: str | None = None) -> dict:
    """What a settled state depends on (its folder's name and the check on resume); `nets`:
    settled by those nets instead of exact geometry (the same start, another contact model)."""
    key = {"n": n, "d_eq": d_eq, "side": side, "dt": dt, "tol": TOL, "kt": KT, "rest_mean": REST,
           "packing": os.path.basename(packed_grains(n=n, d_eq=d_eq, side=side)["path"]),
           "version": VERSION}
    return key if nets is None else {**key, "tol": 0.0, "nets": nets}


def default_folder(n: int = 2400, d_eq: float = 0.01, side: float = 0.1, dt: float = 1e-5,
                   nets: str | None = None) -> Path:
    """$JAXDEM_CACHE/settled_<hash of settled_key>."""
    key = json.dumps(settled_key(n, d_eq, side, dt, nets), sort_keys=True)
    return cache_dir() / f"settled_{hashlib.sha1(key.encode()).hexdigest()[:12]}"


# the settled state as made in legs for the benchmarks (2400 grains, 1 cm, 0.1 m box, 1e-5 s),
# kept in the repository: a clone has it without the hours of exact geometry
KEPT = Path(__file__).resolve().parents[2] / "runs" / "settled_packing"


def _made_folder(n: int, d_eq: float, side: float, dt: float) -> Path:
    """`default_folder`, or the repository's kept state (`KEPT`) where the cache does not hold
    this state made and the kept one is of the same key."""
    folder = default_folder(n, d_eq, side, dt)
    kept = _progress(KEPT)
    if not _progress(folder)["done"] and kept["done"] and \
            kept.get("key") == settled_key(n, d_eq, side, dt):
        return KEPT
    return folder


def _simulation(backend: str, n: int, vertices: int, threads: int, dt: float, nets,
                d_eq: float, side: float, tolerance: float, fallback="exact"):
    return packed_simulation(backend, n, vertices, threads, dt=dt, nets=nets, d_eq=d_eq,
                             side=side, tolerance=tolerance, fallback=fallback, kt=KT)


def _progress(folder: Path) -> dict:
    path = folder / "progress.json"
    return json.loads(path.read_text()) if path.exists() else {"legs": [], "done": False}


def _write_json(path: Path, obj: dict) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1))
    os.replace(tmp, path)


def settle(folder: Path, n: int = 2400, d_eq: float = 0.01, side: float = 0.1,
           dt: float = 1e-5, leg: int = 1000, hours: float | None = None, workers: int = 2,
           nets: str | None = None, log=print) -> dict:
    """Run legs until the state is at rest or `T_MAX` is reached (or, after at least one leg,
    `hours` of wall time have passed: the same call resumes); returns progress.json's content
    ("done": finished, "at_rest": the mean speed fell below `REST`). `nets`:
    a nets directory or shipped name to settle with instead of exact geometry."""
    import jax
    import numpy as np

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    key = settled_key(n, d_eq, side, dt, nets)
    prog = _progress(folder)
    if prog.get("key", key) != key:
        raise ValueError(f"{folder} holds a settled state of {prog['key']}, not {key}: "
                         "use another folder")
    if prog["done"]:
        return prog
    start = time.perf_counter()
    with jax.enable_x64(True):
        sim = _simulation("exact" if nets is None else "neural", n, 400, workers, dt, nets,
                          d_eq, side, key["tol"])
        if (folder / "checkpoint" / "sim.json").exists():
            sim.restore(folder / "checkpoint")
            log(f"settled: resumed {folder} at t = {float(sim.state.t):.4f} s")
        while True:  # at least one leg
            t0 = time.perf_counter()
            out = sim.run(leg, chunk=leg, log=log)
            seconds = time.perf_counter() - t0
            v = np.linalg.norm(np.asarray(sim.state.v), axis=1)
            row = {"t": float(sim.state.t), "step": int(sim.state.step), "seconds": seconds,
                   "cundall": leg * n / seconds, "max_speed": float(np.max(out["max_speed"])),
                   "mean_speed": float(v.mean()),
                   "refreshed_per_step": float(np.mean(out.get("refreshed", 0))),
                   "candidates_per_step": float(np.mean(out["candidates"])),
                   "contacts_per_grain": float(out["contacts_pp"][-1]) / n}
            at_rest = row["mean_speed"] < REST
            prog = {"key": key, "legs": prog["legs"] + [row], "at_rest": at_rest,
                    "done": at_rest or row["t"] >= T_MAX - 0.5 * dt}
            save_leg(sim, folder)
            _write_json(folder / "progress.json", prog)
            log(f"settled: t = {row['t']:.4f} s, max speed {row['max_speed']:.3g} m/s, mean "
                f"{row['mean_speed']:.3g} m/s, {row['refreshed_per_step']:.0f} Booleans a step, "
                f"{row['cundall']:.3g} Cundall")
            if prog["done"] or (hours is not None and time.perf_counter() - start > 3600 * hours):
                break
    return prog


def settled_simulation(backend: str, n: int = 2400, vertices: int = 400, threads: int = 2,
                       dt: float = 1e-5, nets: str | None = None, d_eq: float = 0.01,
                       side: float = 0.1, fallback: str | None = "exact",
                       tolerance: float = 0.0, folder: str | Path | None = None, log=print):
    """A Simulation of `backend` at the settled state (positions, velocities and springs); made
    first, in legs, if its folder (default `default_folder`) does not hold it at rest."""
    folder = Path(folder) if folder else _made_folder(n, d_eq, side, dt)
    if not _progress(folder)["done"]:
        log(f"settled: settling the packing under exact geometry into {folder} (hours on 2 "
            "cores; resumable)")
        settle(folder, n=n, d_eq=d_eq, side=side, dt=dt, workers=threads, log=log)
    return restored(folder, backend, n, vertices, threads, dt, nets, d_eq, side, fallback,
                    tolerance)


def restored(folder: Path, backend: str, n: int = 2400, vertices: int = 400, threads: int = 2,
             dt: float = 1e-5, nets: str | None = None, d_eq: float = 0.01, side: float = 0.1,
             fallback: str | None = "exact", tolerance: float = 0.0):
    """A Simulation of `backend` at the last leg's checkpoint in `folder` (at rest or not)."""
    sim = _simulation(backend, n, vertices, threads, dt, nets, d_eq, side, tolerance, fallback)
    sim.restore(Path(folder) / "checkpoint")
    return sim


register_scene("settled", settled_simulation)

