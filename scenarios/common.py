"""What every scenario shares: grain insertion, a staged, resumable recorder of time series,
VTK frames and checkpoints, and the output files (metrics.json, series.npz, series.pvd, PNGs).

A scenario is a sequence of named stages (`Recorder.stage`). After every sample the recorder
appends the diagnostics to its series; every `checkpoint_every` samples (and after a sample
that ends CHECKPOINT_SECONDS of wall time since the last) it saves the State (orbax) and
`progress.json` atomically. Rerunning the same command resumes after the last checkpoint:
finished stages are skipped (their setup, which only changes walls and materials, is applied
again) and the current one continues.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Callable

import jax
import numpy as np
from tqdm import tqdm

from jaxdem import analysis
from jaxdem.engine import Scene
from jaxdem.rotations import random_quaternions
from jaxdem.shapes import Shape, make_shape

G = 9.81
RHO = 2650.0
# The Scene's default k_t: the paper's 1e5 read as N/m over a typical 1 cm grain contact area
# of 3e-5 m^2. Taken as N/m^3 in this code's law (dF_t = -k_t A v_t dt) it gives springs of
# 0.1-3 N/m (areas of 1e-6 to 3e-5 m^2), so soft that friction never mobilises (README, "Note
# on the paper's k_t").
KT = Scene.kt
# The contact law's settings a packing or collapse may change (`--set mu=0.5`): the paper's
# friction 0.3 between grains and against the walls (wall_mu None: mu; a list: one per wall), KT.
MATERIAL = {"mu": 0.3, "wall_mu": None, "kt": KT}


JITTER = 0.05  # the lattice's random offset per coordinate, in spacings


def lattice(n: int, lo, hi, spacing: float, rng: np.random.Generator, jitter: float = JITTER) -> np.ndarray:
    """n centres on a cubic lattice filling [lo, hi] in x and y, layer after layer upwards from
    lo[2], with a small random offset: grains inserted at once, without overlap."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    # sites per row; the rounding keeps k sites in a box of k * spacing (11 * s // s is 10.0)
    nx, ny = (int(np.floor((hi[k] - lo[k]) / spacing * (1 + 1e-9))) for k in (0, 1))
    if nx < 1 or ny < 1:
        raise ValueError(f"a box of {hi - lo} m holds no lattice site of spacing {spacing} m")
    k = np.arange(n)
    ix, iy, iz = k % nx, (k // nx) % ny, k // (nx * ny)
    pos = lo + spacing * (np.c_[ix, iy, iz] + 0.5)
    pos[:, :2] += 0.5 * ((hi[:2] - lo[:2]) - spacing * np.array([nx, ny]))  # centre in x, y
    return pos + rng.uniform(-jitter, jitter, pos.shape) * spacing


def scenario_nets(cfg: dict, backend: str, nets):
    """The nets of a neural run: given ones (a ContactNets, a directory or shipped name, or a
    list of them for a mixture), else cfg["nets"] (None: shipped nets found by mesh) (quick presets use the fast tier 'sand-fast'). A specimen restored
    from another run's configuration is so evaluated by the nets asked for, not its own."""
    from jaxdem.nets import load_nets

    if backend != "neural":
        return None
    nets = cfg["nets"] if nets is None else nets
    if isinstance(nets, (str, Path)):
        return load_nets(nets)
    if isinstance(nets, (list, tuple)):
        return [load_nets(x) if isinstance(x, (str, Path)) else x for x in nets]
    return nets


CHECKPOINT_SECONDS = 600.0  # a run also checkpoints after a sample this long after its last

# settings every scenario takes besides its preset's: the box's y extent (packings), and the
# exact backend's tolerance and worker processes (jaxdem.engine.Simulation)
ENGINE = ("width", "tol", "workers")
# The grains of a packing, collapse or triaxial run (`jaxdem run --shape ...`), kept in a run's
# configuration only when given (absent: 400-vertex sand): the shape, a library name or a mesh
# file remeshed to n_vertices, and a second species, a fraction_b of the grains of shape_b
# (absent: the same shape) at scale_b times the size.
GRAINS = ("shape", "n_vertices", "shape_b", "fraction_b", "scale_b")


def grain_species(cfg: dict) -> list[tuple[Shape, float]]:
    """(shape, size factor) of each of the run's one or two species of grain."""
    nv = int(cfg.get("n_vertices", 400))
    a = make_shape(cfg.get("shape", "sand"), nv)
    f = float(cfg.get("fraction_b", 0.0))
    if not 0.0 <= f < 1.0:
        raise ValueError(f"fraction_b {f} must lie in [0, 1): the share of grains of the second species")
    if f == 0.0:
        if cfg.get("shape_b") is not None or float(cfg.get("scale_b", 1.0)) != 1.0:
            raise ValueError("--shape-b / --scale-b define a second species: give its share "
                             "with --fraction-b (e.g. 0.3)")
        return [(a, 1.0)]
    b = a if cfg.get("shape_b") is None else make_shape(cfg["shape_b"], nv)
    scale = float(cfg.get("scale_b", 1.0))
    if scale <= 0 or (b.same_mesh(a) and scale == 1.0):
        raise ValueError("--fraction-b mixes in a second species: give it another shape "
                         "(--shape-b) or a positive size ratio other than 1 (--scale-b)")
    return [(a, 1.0), (b, scale)]


def lattice_spacing(cfg: dict, species: list[tuple[Shape, float]], d_eq: float) -> float:
    """Lattice spacing for grains of d_eq (times each species' size factor). The default sand
    grains keep the lattice the reference runs started from, 2.05 bounding radii (their meshes
    fill a third of the bounding sphere and do not touch at the start); named grains, which may
    fill theirs (spheres), get one wide enough that the lattice's jitter never lets two bounding
    spheres cross."""
    r = max(shape.r_bound * k for shape, k in species) * d_eq
    return 2.05 * r if not set(GRAINS) & set(cfg) else 2.05 * r / (1 - 2 * JITTER)


def add_grains(scene: Scene, species: list[tuple[Shape, float]], fraction_b: float,
               d_eq: float, x: np.ndarray, rng: np.random.Generator) -> list[Shape]:
    """Grains at the sites x, randomly oriented; with two species a random fraction_b of the
    sites holds the second. Returns the shapes, one per species, in the scene's order."""
    q = random_orientations(len(x), rng)
    if len(species) == 1:
        scene.add_particles(species[0][0], d_eq, x, q)
        return [species[0][0]]
    is_b = np.zeros(len(x), bool)
    is_b[rng.permutation(len(x))[:int(round(fraction_b * len(x)))]] = True
    for (shape, k), sel in zip(species, (~is_b, is_b)):
        scene.add_particles(shape, d_eq * k, x[sel], q[sel])
    return [shape for shape, _ in species]


def simulation_options(cfg: dict) -> dict:
    """The Simulation options a run's configuration sets (tolerance, workers)."""
    return {"tolerance": float(cfg.get("tol", 0.0)), "workers": int(cfg.get("workers", 2))}


def config(presets: dict, preset: str, backend: str, nets, **fields) -> dict:
    """A run's configuration: the preset, overrides that are not None, and the run's fields."""
    if preset not in presets:
        raise ValueError(f"unknown preset {preset!r}: use {sorted(presets)}")
    over = {k: v for k, v in fields.pop("overrides", {}).items() if v is not None}
    unknown = sorted(set(over) - set(presets[preset]) - set(ENGINE) - set(GRAINS))
    if unknown:
        raise ValueError(f"unknown setting(s) {unknown}: this scenario has {sorted(presets[preset])}")
    cfg = {**presets[preset], **over, "preset": preset, "backend": backend, **fields}
    if isinstance(nets, (str, Path)):
        cfg["nets"] = str(nets)
    elif isinstance(nets, (list, tuple)) and all(isinstance(x, (str, Path)) for x in nets):
        cfg["nets"] = [str(x) for x in nets]
    elif nets is not None:
        cfg["nets"] = "given"
    elif "shape" in over or "shape_b" in over:
        cfg["nets"] = None  # the preset's nets are sand's: the shipped nets of these meshes, if any
    return cfg


def presize(sim, per_particle: float = 1.0) -> None:
    """Buffers and neighbour slots sized for a dense packing of sand grains (about 5 candidate
    pairs, 3.3 contacts and 0.5 wall contacts per grain, times per_particle) before the grains
    pack: each growth on the way would cost a recompile."""
    n = sim.model.n
    sim.reserve(candidates=6 * per_particle * n, contacts=4 * per_particle * n,
                walls=max(1.0, per_particle) * n, neighbour_slots=8 * per_particle * n)


def random_orientations(n: int, rng: np.random.Generator) -> np.ndarray:
    return random_quaternions(rng, n)


def atomic_json(path: Path, obj) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=float))
    os.replace(tmp, path)


def write_metrics(out: Path, metrics: dict) -> None:
    atomic_json(Path(out) / "metrics.json", metrics)


class Recorder:
    """Runs a Simulation in stages, sampling diagnostics every `every` steps."""

    def __init__(self, sim, shapes, out, config: dict, every: int, vtk_every: int = 0,
                 checkpoint_every: int = 20, log: Callable[[str], None] = print,
                 extendable: tuple[str, ...] = (), progress: bool = False):
        """extendable: config keys that lengthen the last stage; a finished or interrupted run
        resumed with larger values of them (and nothing else changed) is extended. progress: a
        bar per stage on stderr (simulated time, Cundall number, ETA)."""
        self.progress_bar = progress
        self.sim, self.shapes, self.out = sim, list(shapes), Path(out)
        self.every, self.vtk_every, self.ckpt_every, self.log = every, vtk_every, checkpoint_every, log
        self.out.mkdir(parents=True, exist_ok=True)
        self.series: dict[str, list] = {}
        self.frames: list = []
        self.progress = {"config": config, "stages": {}, "values": {}, "samples": 0,
                         "seconds": 0.0, "steps": 0}
        self.resumed = False
        prog = self.out / "progress.json"
        if prog.exists():
            old = json.loads(prog.read_text())
            new = json.loads(json.dumps(config, default=float))
            longer = {k for k in extendable if new.get(k, 0) > old["config"].get(k, 0)}
            if {k: v for k, v in old["config"].items() if k not in longer} != \
                    {k: v for k, v in new.items() if k not in longer}:
                raise ValueError(f"{self.out} holds a run with another configuration: choose "
                                 f"another --out or delete the directory (only {list(extendable)} "
                                 "may grow, to extend it)")
            old["config"] = new
            self.progress = old
            self.sim.restore(self.out / "checkpoint")
            with np.load(self.out / "series.npz") as z:
                self.series = {k: list(z[k]) for k in z.files}
            self.frames = [tuple(f) for f in old.get("frames", [])]
            self.resumed = True
            log(f"resumed {self.out} at step {int(self.sim.state.step)}")

    # ---- stages --------------------------------------------------------------------------
    def value(self, name: str, compute: Callable[[], float]) -> float:
        """A number fixed once per run (e.g. a stage's step count from the specimen's height),
        stored so that a resumed run uses the same."""
        if name not in self.progress["values"]:
            self.progress["values"][name] = float(compute())
        return self.progress["values"][name]

    def stage(self, name: str, steps: int, setup: Callable[[], None] | None = None) -> None:
        """Run `steps` steps (rounded up to whole samples) after `setup()`."""
        if setup is not None:
            setup()
        total = -(-int(steps) // self.every)
        done = self.progress["stages"].get(name, 0)
        if done == 0 and not self.series:
            self.sample(name)  # the initial state
        saved = time.perf_counter()
        bar = tqdm(total=total, initial=done, desc=name, unit="sample", leave=True,
                   disable=not self.progress_bar or done >= total)
        for k in range(done, total):
            t0 = time.perf_counter()
            self.sim.run(self.every, chunk=self.every, log=self.log,
                         work=(total - k) * self.every * self.sim.model.n)
            jax.block_until_ready(self.sim.state.x)
            took = time.perf_counter() - t0
            self.progress["seconds"] += took
            self.progress["steps"] += self.every
            self.progress["stages"][name] = k + 1
            self.sample(name)
            bar.set_postfix_str(f"t {float(self.sim.state.t):.4g} s, Cundall "
                                f"{self.sim.model.n * self.every / took:.3g}", refresh=False)
            bar.update()
            due = (self.ckpt_every and (k + 1) % self.ckpt_every == 0) or \
                time.perf_counter() - saved > CHECKPOINT_SECONDS  # slow runs: by wall time too
            if due and k + 1 < total:
                self.checkpoint()
                saved = time.perf_counter()
        bar.close()
        self.progress["stages"][name] = total
        self.checkpoint()

    # ---- diagnostics ----------------------------------------------------------------------
    def contacts(self) -> dict:
        return self.sim.contacts()

    def sample(self, stage: str) -> None:
        s, m = self.sim.state, self.sim.model
        x, q, v = np.asarray(s.x), np.asarray(s.q), np.asarray(s.v)
        species, d = np.asarray(m.species), np.asarray(m.d_eq)
        top = analysis.tops(self.shapes, species, d, x, q)
        c = self.contacts()
        pp = c.get("pp", {"fn": np.zeros(0), "ft": np.zeros((0, 3)), "normal": np.zeros((0, 3))})
        pb = c.get("pb", {"fn": np.zeros(0), "ft": np.zeros((0, 3)), "normal": np.zeros((0, 3))})
        f_pp = pp["fn"][:, None] * pp["normal"] + pp["ft"]
        f_pb = -pb["fn"][:, None] * pb["normal"] + pb["ft"]
        fc = np.concatenate([f_pp, f_pb])
        net = analysis.net_forces(np.asarray(m.mass)[:, None] * np.asarray(m.gravity),
                                  pp.get("i", []), pp.get("j", []), f_pp, pb.get("p", []), f_pb)
        speed = np.linalg.norm(v, axis=1)
        row = {"t": float(s.t), "step": int(s.step), "stage": stage,
               "speed_mean": speed.mean(), "speed_min": speed.min(), "speed_max": speed.max(),
               "height_max": top.max(), "height_mean": top.mean(),
               "unbalanced": analysis.unbalanced_force_ratio(net, fc),
               "fn_mean_pp": float(pp["fn"].mean()) if len(pp["fn"]) else 0.0,
               "contacts_pp": len(pp["fn"]), "contacts_pb": len(pb["fn"]),
               "wall_x": np.asarray(s.walls.x), "wall_stress": self.sim.wall_stress()
               if m.n_walls else np.zeros(0)}
        row.update(self.extra(c))
        for k, val in row.items():
            self.series.setdefault(k, []).append(val)
        self.progress["samples"] += 1
        if self.vtk_every and (self.progress["samples"] - 1) % self.vtk_every == 0:
            self.frame()

    def extra(self, contacts: dict) -> dict:
        """Scenario-specific diagnostics of a sample (override)."""
        return {}

    def frame(self) -> None:
        """A VTK frame of the current state, unless the last frame already shows this time (the
        final frame of a run whose last sample wrote one, or of a finished run resumed)."""
        from jaxdem.io.vtk import write_frame

        s, m = self.sim.state, self.sim.model
        if self.frames and self.frames[-1][0] == float(s.t):
            return
        x = np.asarray(s.x)
        half = 0.75 * float(np.max(x.max(0) - x.min(0))) + 2 * float(np.max(np.asarray(m.d_eq)))
        names = write_frame(self.out / "vtk", len(self.frames), self.shapes, np.asarray(m.species),
                            np.asarray(m.d_eq), np.asarray(s.x), np.asarray(s.q), np.asarray(s.v),
                            np.asarray(s.walls.x), np.asarray(m.walls.normal), np.asarray(s.walls.on),
                            self.sim.wall_stress() if m.n_walls else np.zeros(0), half)
        self.frames.append((float(s.t), names))

    # ---- files ------------------------------------------------------------------------------
    def arrays(self) -> dict[str, np.ndarray]:
        return {k: np.asarray(v) for k, v in self.series.items()}

    def checkpoint(self) -> None:
        from jaxdem.io.vtk import write_pvd

        self.sim.save(self.out / "checkpoint")
        tmp = self.out / ".series.tmp.npz"
        np.savez(tmp, **self.arrays())
        os.replace(tmp, self.out / "series.npz")
        if self.frames:
            write_pvd(self.out / "vtk", self.frames)
        self.progress["frames"] = self.frames
        atomic_json(self.out / "progress.json", self.progress)

    def timing(self) -> dict:
        n = self.sim.model.n
        sec, steps = self.progress["seconds"], self.progress["steps"]
        return {"seconds": sec, "steps": steps,
                "cundall": analysis.cundall_number(steps, n, sec) if sec else float("nan")}


def save_figure(fig, path: Path, title: str | None = None, suptitle: bool = False) -> Path:
    """Title, tight layout, PNG at 120 dpi, close."""
    import matplotlib.pyplot as plt

    if title:
        (fig.suptitle if suptitle else fig.axes[0].set_title)(title)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_series(series: dict, keys: list[tuple[str, str]], path: Path, title: str,
                x: str = "t", xlabel: str = "time (s)", logy: tuple[str, ...] = ()) -> Path:
    """One panel per (key, label) against time, in the style of the paper's Figs. 15-18."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(keys), figsize=(4 * len(keys), 3.2), squeeze=False)
    for ax, (k, label) in zip(axes[0], keys):
        ax.plot(np.asarray(series[x]), np.asarray(series[k]), lw=1.2)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(label)
        if k in logy:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    return save_figure(fig, path, title, suptitle=True)


def plot_force_distribution(fn: np.ndarray, path: Path, title: str) -> Path:
    """Histogram of normal contact forces over their mean (paper Fig. 20 style)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    d = analysis.force_distribution(fn)
    fig, ax = plt.subplots(figsize=(4.5, 3.2))
    e = np.asarray(d["edges"])
    ax.bar(0.5 * (e[1:] + e[:-1]), d["density"], width=np.diff(e), alpha=0.7)
    ax.set_yscale("log")
    ax.set_xlabel("f / <f>")
    ax.set_ylabel("probability density")
    return save_figure(fig, path, f"{title}: weak {d['weak_fraction']:.2f}, strong "
                                  f"{d['strong_fraction']:.2f}")


def plot_rose(normals: np.ndarray, fn: np.ndarray, path: Path, title: str, bins: int = 24) -> Path:
    """Spherical histograms (rose diagrams) in the x-z plane of contact normals and of the mean
    normal force per direction (paper Fig. 21 style)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ang = np.arctan2(normals[:, 2], normals[:, 0]) % np.pi  # a normal and its opposite: one axis
    ang = np.concatenate([ang, ang + np.pi])
    f2 = np.concatenate([fn, fn])
    edges = np.linspace(0, 2 * np.pi, bins + 1)
    k = np.clip(np.digitize(ang, edges) - 1, 0, bins - 1)
    count = np.bincount(k, minlength=bins) / max(len(ang), 1)
    force = np.array([f2[k == b].mean() if np.any(k == b) else 0.0 for b in range(bins)])
    fig, axes = plt.subplots(1, 2, subplot_kw={"projection": "polar"}, figsize=(7, 3.5))
    for ax, val, lab in zip(axes, (count, force), ("contact normals", "mean normal force (N)")):
        ax.bar(0.5 * (edges[1:] + edges[:-1]), val, width=2 * np.pi / bins, alpha=0.7)
        ax.set_title(lab, fontsize=9)
    return save_figure(fig, path, title, suptitle=True)


def contact_summary(c: dict) -> dict:
    """Force distribution and fabric anisotropies of the pp contacts."""
    pp = c.get("pp")
    if pp is None or not len(pp["fn"]):
        return {}
    dist = analysis.force_distribution(pp["fn"])
    fab = analysis.fabric(pp["normal"], pp["fn"], pp["ft"])
    return {"fn_mean": dist["mean"],
            "weak_fraction": dist["weak_fraction"], "strong_fraction": dist["strong_fraction"],
            "fabric_ac": fab["ac"], "fabric_an": fab["an"], "fabric_at": fab["at"]}
