"""Random packing (paper Sec. 4.1, Figs. 15-21): sand grains inserted at once on a lattice
without overlap in a box open at the top, settling under gravity. Paper: 2400 grains of d_eq
0.01 m (400 vertices) in a 0.1 x 0.1 m box, about 1 s. Ours settle for 2 s: the lattice of
non-overlapping bounding spheres is 0.63 m tall, and at 1 s the measured mean speed was still
0.06 m/s (1e-4 m/s at 1.8 s)."""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

from jaxdem import analysis
from .common import MATERIAL, Recorder, add_grains, config, contact_summary, grain_species, lattice, \
    lattice_spacing, plot_force_distribution, plot_rose, plot_series, presize, scenario_nets, \
    simulation_options, write_metrics
from .registry import Scenario, register

PRESETS = {
    "paper": {"n": 2400, "side": 0.1, "duration": 2.0, "dt": 1e-5, "every": 1000, "vtk_every": 10,
              "nets": "sand", **MATERIAL},
    "quick": {"n": 200, "side": 0.06, "duration": 0.7, "dt": 2e-5, "every": 500, "vtk_every": 10,
              "nets": "sand-fast", **MATERIAL},
}
D_EQ = 0.01


def build(cfg: dict, backend: str, nets=None):
    """The Simulation of a packing: grains (`grain_species`: sand unless cfg names a shape or a
    mixture) on a lattice above the floor of an open box of cfg["side"] (x) by
    cfg.get("width", side) (y), of the friction and tangential stiffness
    cfg["mu"], cfg["wall_mu"] (None: mu) and cfg["kt"] (MATERIAL: the paper's)."""
    from jaxdem.engine import Scene, Simulation

    species = grain_species(cfg)
    rng = np.random.default_rng(cfg["seed"])
    side, width = cfg["side"], cfg.get("width", cfg["side"])  # x and y extents of the box
    x = lattice(cfg["n"], (0, 0, 0), (side, width, 0), lattice_spacing(cfg, species, D_EQ), rng)
    scene = Scene(gravity=(0, 0, -9.81), mu=cfg["mu"], wall_mu=cfg["wall_mu"], kt=cfg["kt"])
    scene.add_box((0, 0, 0), (side, width, 10 * max(side, width)))
    shapes = add_grains(scene, species, cfg.get("fraction_b", 0.0), D_EQ, x, rng)
    sim = Simulation(scene, dt=cfg["dt"], backend=backend, nets=scenario_nets(cfg, backend, nets),
                     **simulation_options(cfg))
    presize(sim)
    return sim, shapes


def assembly(rec: Recorder, side: float, width: float) -> tuple[float, float, np.ndarray]:
    """(porosity, surface, grain tops) of the grains in the box of side (x) by width (y): wall
    to wall, floor to the mean free-surface height (the highest grain top per d_eq-wide
    column, averaged), as the paper's assembly porosity."""
    s, m = rec.sim.state, rec.sim.model
    x, q = np.asarray(s.x), np.asarray(s.q)
    sp, d = np.asarray(m.species), np.asarray(m.d_eq)
    top = analysis.tops(rec.shapes, sp, d, x, q)
    surface = analysis.surface_height(x, top, (0, 0), (side, width), D_EQ)
    return analysis.porosity(rec.shapes, sp, d, x, q, (0, 0, 0), (side, width, surface)), surface, top


def packed_metrics(rec: Recorder, side: float, width: float) -> dict:
    """Porosity of the whole assembly (`assembly`) and of its interior (one d_eq from the
    walls and the floor, two below the surface: no wall effect), heights, speeds, unbalanced
    force ratio, force distribution and fabric."""
    s, m = rec.sim.state, rec.sim.model
    x, q = np.asarray(s.x), np.asarray(s.q)
    sp, d = np.asarray(m.species), np.asarray(m.d_eq)
    whole, surface, top = assembly(rec, side, width)
    inner = (D_EQ, D_EQ, D_EQ), (side - D_EQ, width - D_EQ, surface - 2 * D_EQ)
    c = rec.sim.contacts()
    ser = rec.arrays()
    last = slice(max(0, len(ser["t"]) * 4 // 5), None)  # the last fifth of the run
    return {"porosity": whole,
            "porosity_interior": analysis.porosity(rec.shapes, sp, d, x, q, *inner)
            if np.all(np.subtract(inner[1], inner[0]) > 0) else float("nan"),  # box 2 d_eq wide
            "surface": surface, "interior_box": [list(inner[0]), list(inner[1])],
            "height": float(top.max()), "height_mean": float(top.mean()),
            "speed_mean_final": float(ser["speed_mean"][-1]),
            "speed_max_final": float(ser["speed_max"][-1]),
            "unbalanced_final": float(ser["unbalanced"][-1]),
            "contacts_per_particle": 2 * len(c.get("pp", {"fn": []})["fn"]) / m.n,
            "fn_mean_cov_last_fifth": analysis.cov(ser["fn_mean_pp"][last]),
            **contact_summary(c), **rec.timing()}


def plots(rec: Recorder, out: Path, title: str) -> list[str]:
    ser = rec.arrays()
    c = rec.sim.contacts()
    files = [plot_series(ser, [("height_max", "max height (m)"), ("height_mean", "mean height (m)"),
                               ("speed_mean", "mean speed (m/s)"), ("unbalanced", "unbalanced force ratio")],
                         out / "packing.png", title, logy=("speed_mean", "unbalanced"))]
    if "pp" in c and len(c["pp"]["fn"]):
        files.append(plot_force_distribution(c["pp"]["fn"], out / "force_distribution.png", title))
        files.append(plot_rose(c["pp"]["normal"], c["pp"]["fn"], out / "fabric.png", title))
    return [str(f) for f in files]


def run(backend: str = "neural", preset: str = "quick", out: str | Path = "out/packing",
        nets=None, seed: int = 0, log=print, progress: bool = False,
        **overrides) -> dict:
    """Insert, settle, measure; writes metrics.json, series.npz, vtk/series.pvd and PNGs."""
    cfg = config(PRESETS, preset, backend, nets, seed=seed, overrides=overrides)
    out = Path(out)
    with jax.enable_x64(True):
        sim, shapes = build(cfg, backend, nets)
        rec = Recorder(sim, shapes, out, cfg, cfg["every"], cfg["vtk_every"], log=log,
                       extendable=("duration",), progress=progress)
        rec.stage("settle", int(round(cfg["duration"] / cfg["dt"])))
        rec.frame()
        rec.checkpoint()
        metrics = {"scenario": "packing", **cfg, **packed_metrics(rec, cfg["side"], cfg.get("width", cfg["side"]))}
        metrics["plots"] = plots(rec, out, f"packing, {backend}, {cfg['n']} grains")
    write_metrics(out, metrics)
    return metrics


register(Scenario(
    "packing", "sand grains inserted on a lattice settle in an open box (paper Sec. 4.1)",
    PRESETS, run,
    metrics={"porosity": "porosity of the assembly, wall to wall, floor to the mean surface",
             "height": "highest grain top (m)",
             "cundall": "steps x grains / wall second"},
    options=("nets", "seed", "tol", "workers", "shape", "progress")))
