"""Triaxial compression (paper Sec. 4.3, Figs. 25-27): a specimen (height / base = `aspect`;
the paper's is 0.1 x 0.1 x 0.2 m) compacted isotropically by five servo walls to 100 kPa, then
sheared by the top wall at constant speed while the four lateral walls hold 100 kPa, to 30 %
axial strain. Unlike the paper, which packs the specimen under gravity, the grains start on a
lattice without gravity (the usual DEM preparation of an element test); density is set in
that compaction: dense specimens are compacted frictionless, loose ones with mu = 0.5; the
shear runs at the paper's mu = 0.3. kn is 1e16 N/m^5, not the paper's 1e14: at 100 kPa the
paper's stiffness lets 1 cm grains overlap by about 7 % of d_eq, which shrinks the specimen to
a porosity near 0.2 (measured); at 1e16 the overlap is about 1.6 %. Stress and strain come from
the walls, which are frictionless like a membrane (the Love-Weber average of the contacts is
reported beside them at the end). Every run keeps its compacted specimen (`specimen/`); a run
given `--set specimen=DIR` skips the compaction, relaxes DIR's specimen under its own contact
model for `relax` seconds with the five servo walls, and shears it, so that several contact
models shear one specimen."""

from __future__ import annotations

import json
import os
from pathlib import Path

import jax
import numpy as np

from jaxdem import analysis
from jaxdem.compare import write_curves
from jaxdem.engine.checkpoint import save_leg
from jaxdem.scenes import register_scene
from .common import KT, RHO, Recorder, add_grains, atomic_json, config, contact_summary, \
    grain_species, lattice, lattice_spacing, plot_series, presize, scenario_nets, \
    simulation_options, write_metrics
from .registry import Scenario, register

PRESETS = {
    "paper": {"n": 2150, "aspect": 2.0, "kn": 1e16, "isotropic": 0.5, "speed": 0.005, "strain": 0.3,
              "dt": 1e-5, "every": 2000, "vtk_every": 25, "gain": 2e-6, "nets": "sand",
              "specimen": None, "relax": 0.02},
    "quick": {"n": 150, "aspect": 1.0, "kn": 1e16, "isotropic": 0.1, "speed": 0.1, "strain": 0.3,
              "dt": 1e-5, "every": 500, "vtk_every": 20, "gain": 4e-6, "nets": "sand-fast",
              "specimen": None, "relax": 0.005},
}
DENSITY = {"dense": 0.0, "loose": 0.5}  # friction during the isotropic compaction
D_EQ, STRESS, MU, TOP = 0.01, 1e5, 0.3, 5


def build(cfg: dict, backend: str, nets=None, **kw):
    """The specimen's Simulation on its lattice; `kw`: more Simulation options (tolerance,
    workers)."""
    from jaxdem.engine import Scene, Simulation

    species = grain_species(cfg)
    rng = np.random.default_rng(cfg["seed"])
    spacing = lattice_spacing(cfg, species, D_EQ)
    k = int(np.ceil((cfg["n"] / cfg["aspect"]) ** (1 / 3)))  # lattice sites per base edge
    side = k * spacing
    x = lattice(cfg["n"], (0, 0, 0), (side, side, 0), spacing, rng)
    scene = Scene(gravity=(0, 0, 0), mu=DENSITY[cfg["density"]], kn=cfg["kn"], kt=KT, wall_mu=0.0)
    scene.add_box((0, 0, 0), (side, side, spacing * np.ceil(cfg["n"] / k ** 2)),
                  top=True, servo_stress=STRESS, servo_gain=cfg["gain"])
    shapes = add_grains(scene, species, cfg.get("fraction_b", 0.0), D_EQ, x, rng)
    sim = Simulation(scene, dt=cfg["dt"], backend=backend, nets=scenario_nets(cfg, backend, nets),
                     **{**simulation_options(cfg), **kw})
    presize(sim)
    return sim, shapes


def cell(wall_x: np.ndarray) -> np.ndarray:
    """Side lengths (3,) of the box from its wall positions (x-, x+, y-, y+, z-, z+)."""
    return np.array([wall_x[2 * a + 1, a] - wall_x[2 * a, a] for a in range(3)])


class _Triaxial(Recorder):
    def extra(self, contacts: dict) -> dict:
        s = self.sim.wall_stress()
        sides = cell(np.asarray(self.sim.state.walls.x))
        sig = np.array([0.5 * (s[0] + s[1]), 0.5 * (s[2] + s[3]), 0.5 * (s[4] + s[5])])
        p = sig.mean()
        solid = float(np.sum(np.asarray(self.sim.model.mass))) / RHO
        return {"sigma": sig, "p": p, "q": sig[2] - 0.5 * (sig[0] + sig[1]),
                "volume": float(np.prod(sides)), "height": sides[2],
                "porosity": 1.0 - solid / float(np.prod(sides))}


def love_weber(rec: Recorder) -> np.ndarray:
    """Love-Weber stress of the specimen from its contacts. A wall's lever runs from the grain's
    centroid to where the force's line of action meets the wall plane (the reported contact
    point is the line's point nearest the centroid, which is no lever)."""
    s = rec.sim.state
    c = rec.sim.contacts()
    x, wx = np.asarray(s.x), np.asarray(s.walls.x)
    wn = np.asarray(rec.sim.model.walls.normal)
    pp, pb = c["pp"], c["pb"]
    f = pp["fn"][:, None] * pp["normal"] + pp["ft"]
    fw = -pb["fn"][:, None] * pb["normal"] + pb["ft"]
    t = np.sum((pb["point"] - wx[pb["w"]]) * wn[pb["w"]], -1)
    on_wall = pb["point"] + t[:, None] * pb["normal"]
    return analysis.love_weber_stress(x[pp["j"]] - x[pp["i"]], f, float(np.prod(cell(wx))),
                                      on_wall - x[pb["p"]], fw)


SPECIMEN_KEYS = ("n", "aspect", "kn", "isotropic", "dt", "gain", "seed", "density")


def _start_from(sim, run_dir: Path, cfg: dict) -> None:
    """Restore the compacted specimen of the triaxial run in `run_dir` (same specimen settings)."""
    prog = run_dir / "progress.json"
    if not (run_dir / "specimen").exists() or not prog.exists():
        raise ValueError(f"--set specimen={run_dir}: no compacted specimen there; give the folder "
                         "of a triaxial run whose isotropic compaction has finished")
    theirs = json.loads(prog.read_text())["config"]
    if theirs.get("specimen"):
        raise ValueError(f"--set specimen={run_dir}: that run started from {theirs['specimen']}; "
                         "give that folder instead")
    diff = [k for k in SPECIMEN_KEYS if theirs.get(k) != cfg.get(k)]
    if diff:
        raise ValueError(f"--set specimen={run_dir}: that specimen has " + ", ".join(
            f"{k} = {theirs.get(k)}" for k in diff) + ", this run " + ", ".join(
            f"{k} = {cfg.get(k)}" for k in diff) + "; give both the same settings")
    sim.restore(run_dir / "specimen")


def _keep_specimen(sim, out: Path) -> None:
    """Save the compacted specimen once (atomically) for runs that start from it."""
    if (out / "specimen").exists():
        return
    sim.save(out / ".specimen.tmp")
    os.replace(out / ".specimen.tmp", out / "specimen")


def run(backend: str = "neural", preset: str = "quick", out: str | Path = "out/triaxial",
        nets=None, seed: int = 0, density: str = "dense", log=print, progress: bool = False,
        **overrides) -> dict:
    """Prepare, compact isotropically, shear; writes the outputs, returns the metrics."""
    if density not in DENSITY:
        raise ValueError(f"unknown density {density!r}: use {sorted(DENSITY)}")
    cfg = config(PRESETS, preset, backend, nets, seed=seed, density=density, overrides=overrides)
    out = Path(out)
    with jax.enable_x64(True):
        sim, shapes = build(cfg, backend, nets)
        rec = _Triaxial(sim, shapes, out, cfg, cfg["every"], cfg["vtk_every"], log=log,
                        extendable=("strain",), progress=progress)
        if cfg["specimen"] and not rec.resumed:
            _start_from(sim, Path(cfg["specimen"]), cfg)
        compaction = cfg["relax"] if cfg["specimen"] else cfg["isotropic"]
        rec.stage("isotropic", int(round(compaction / cfg["dt"])))
        if not cfg["specimen"] and not rec.progress["stages"].get("shear"):
            _keep_specimen(sim, out)
        h0 = rec.value("height_isotropic", lambda: rec.series["height"][-1])
        v0 = rec.value("volume_isotropic", lambda: rec.series["volume"][-1])
        n0 = rec.value("porosity_isotropic", lambda: rec.series["porosity"][-1])

        rec.stage("shear", int(round(cfg["strain"] * h0 / cfg["speed"] / cfg["dt"])),
                  setup=lambda: _sheared_on(sim, cfg))
        rec.frame()
        rec.checkpoint()
        ser = rec.arrays()
        on = ser["stage"] == "shear"
        axial = (h0 - ser["height"][on]) / h0
        ratio = ser["q"][on] / ser["p"][on]
        ev = np.log(v0 / ser["volume"][on])
        lw = love_weber(rec)
        p_lw, q_lw = analysis.p_q(lw)
        peak = int(np.argmax(ratio))
        metrics = {"scenario": "triaxial", **cfg, "porosity_isotropic": n0,
                   "height_isotropic": h0, "q_over_p_peak": float(ratio[peak]),
                   "axial_strain_at_peak": float(axial[peak]),
                   "volumetric_strain_at_peak": float(ev[peak]),
                   "q_over_p_final": float(np.mean(ratio[-max(1, len(ratio) // 10):])),
                   "volumetric_strain_final": float(ev[-1]),
                   "volumetric_strain_min": float(ev.min()),
                   "axial_strain_final": float(axial[-1]),
                   "lateral_stress_final": float(np.mean(ser["sigma"][on][-1][:2])),
                   "p_love_weber": p_lw, "q_love_weber": q_lw,
                   "p_walls_final": float(ser["p"][-1]), "q_walls_final": float(ser["q"][-1]),
                   "inertial_number": analysis.inertial_number(cfg["speed"] / h0, D_EQ, STRESS, RHO),
                   **contact_summary(sim.contacts()), **rec.timing()}
        title = f"triaxial ({density}), {backend}, {cfg['n']} grains"
        shear_ser = {"axial": axial, "q_over_p": ratio, "ev": ev, "porosity": ser["porosity"][on]}
        write_curves(out, axial, "axial strain", {"q_over_p": ratio, "volumetric_strain": ev,
                                                   "porosity": ser["porosity"][on]})
        metrics["plots"] = [str(plot_series(shear_ser, [("q_over_p", "q / p"),
                                                        ("ev", "volumetric strain ln(V0/V)"),
                                                        ("porosity", "porosity")],
                                            out / "triaxial.png", title, x="axial",
                                            xlabel="axial strain"))]
    write_metrics(out, metrics)
    return metrics


EXACT_STEPS, EXACT_TOL, EXACT_LEG = 1000, 0.05, 250  # the sheared specimen's shear continued
# under incremental exact geometry: the nets' state is not in balance under exact forces (the
# first exact step sets grains moving at 0.4 m/s on average); after 1000 steps the mean speed has
# fallen about tenfold, and backends are compared in shear under exact forces


def _sheared_on(sim, cfg: dict) -> None:
    """The shear stage's friction and top-wall motion on a restored specimen."""
    sim.set_material(mu=MU)
    sim.set_wall(TOP, velocity=(0.0, 0.0, -cfg["speed"]))


def exact_sheared(base: Path, threads: int = 2, log=print) -> Path:
    """The specimen cached in `base` sheared on for `EXACT_STEPS` steps under incremental exact
    geometry (tolerance `EXACT_TOL`), in resumable legs of `EXACT_LEG` steps (the checkpoint
    swapped in atomically: its step count is the progress); returns the folder holding its
    checkpoint."""
    folder = base / f"exact_{EXACT_TOL:g}_{EXACT_STEPS}"
    if (folder / "done.json").exists():
        return folder
    cfg = json.loads((base / "progress.json").read_text())["config"]
    start = json.loads((base / "progress.json").read_text())["steps"]
    resumed = (folder / "checkpoint" / "sim.json").exists()
    with jax.enable_x64(True):
        sim, _ = build(cfg, "exact", None, tolerance=EXACT_TOL, workers=threads)
        sim.restore((folder if resumed else base) / "checkpoint")
        _sheared_on(sim, cfg)
        while (done := int(sim.state.step) - start) < EXACT_STEPS:
            sim.run(min(EXACT_LEG, EXACT_STEPS - done), log=lambda *_: None)
            save_leg(sim, folder)
            log(f"sheared on under exact geometry: {int(sim.state.step) - start} of "
                f"{EXACT_STEPS} steps, mean speed "
                f"{np.mean(np.linalg.norm(np.asarray(sim.state.v), axis=1)):.3g} m/s")
        speed = float(np.mean(np.linalg.norm(np.asarray(sim.state.v), axis=1)))
    atomic_json(folder / "done.json", {"steps": EXACT_STEPS, "tol": EXACT_TOL,
                                        "mean_speed": speed})
    return folder


def sheared(backend: str, tolerance: float = 0.0, threads: int = 2, nets=None,
            density: str = "dense", strain: float = 0.03, log=print):
    """A Simulation of `backend` at the paper-size specimen in shear: compacted and sheared
    to `strain` at 0.05 m/s with the sand-fast nets once (about 15 minutes on 2 cores; the run
    resumes if interrupted), sheared on under exact geometry (`exact_sheared`, about 2 minutes),
    cached, and restored with the shear stage's friction and top-wall motion, so that every
    backend is compared on one state in shear under exact forces. `nets`: a neural backend's."""
    from jaxdem.cache import cache_dir

    out = cache_dir() / f"triaxial_{density}_{strain:g}"
    if not (out / "metrics.json").exists():
        log(f"making the sheared specimen in {out}")
        run("neural", "paper", out, nets="sand-fast", density=density, log=log, speed=0.05,
            strain=strain, vtk_every=0)
    state = exact_sheared(out, threads, log)
    cfg = json.loads((out / "progress.json").read_text())["config"]
    with jax.enable_x64(True):
        sim, _ = build(cfg, backend, nets, tolerance=tolerance, workers=threads)
        sim.restore(state / "checkpoint")
        _sheared_on(sim, cfg)
    return sim


register_scene("triaxial_shear", sheared)

register(Scenario(
    "triaxial", "a specimen compacted to 100 kPa, then sheared to 30 % axial strain (paper Sec. 4.3)",
    PRESETS, run,
    metrics={"q_over_p_peak": "peak stress ratio q / p",
             "q_over_p_final": "stress ratio over the last tenth of the shear",
             "volumetric_strain_final": "ln(V0 / V) at the end (negative: dilated)",
             "cundall": "steps x grains / wall second"},
    options=("nets", "seed", "density", "tol", "workers", "shape", "progress")))
