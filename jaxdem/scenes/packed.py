"""A dense packed state of grains in a box, made once and cached, and the benchmarks' scene
of it (`packed_simulation`, registered as "packed").

Sand grains (the default) are made in two passes, both with this engine (at 1 cm; other sizes
are scaled): spheres of d_eq rain into the box under gravity (analytic sphere backend, light
damping, cheap), then sand grains with uniform random orientations replace them and settle
under gravity with the shipped neural nets. Another grain with shipped nets of its name (bolt,
sphere) starts instead stacked in loose columns with random orientations, each raised until
exact geometry finds no overlap (touching spheres would make elongated grains overlap deeply),
and falls and settles under gravity with those nets. Positions and quaternions are cached in
an .npz keyed by every input (written atomically); the mesh resolution is not part of the key,
so the 400- and 5000-vertex benchmarks share one packing of the same grain. The packings the
benchmarks and tests use (60 grains in a 4 cm box, 2400 in the paper's 10 cm box) are shipped
in `packings/` (made by `ship`), so that a fresh machine does not spend minutes (60 grains) to
an hour (2400) making them.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import sys
from pathlib import Path

import numpy as np

from ..cache import cache_dir
from ..rotations import random_quaternions
from ..shapes import Shape, sand
from .registry import register_scene

VERSION = 2
REFERENCE_D = 0.01  # m: the grain size packings are made at (the paper's)
SIMULATED = 2400  # grains: larger packings tile copies of a simulated one
SHIPPED = Path(__file__).parent / "packings"  # packings made by `ship`, read before the cache
LATTICE = 1.3  # d_eq: the spacing of the lattice other grains are placed on before they settle


def _box_scene(side: float, height: float, damping: float = 0.7):
    from ..engine import Scene

    sc = Scene.paper(gravity=(0.0, 0.0, -9.81), damping=damping)
    sc.add_box((0.0, 0.0, 0.0), (side, side, height))
    return sc


def _rain_spheres(n: int, d: float, side: float, rng: np.random.Generator, log) -> np.ndarray:
    """Centres of n spheres of diameter d settled in a side x side box (sphere backend)."""
    from ..engine import Simulation

    per = int(side / (1.05 * d))
    k = np.arange(n)
    lattice = np.c_[(k % per + 0.5), (k // per % per + 0.5), (k // per ** 2 + 0.5)] * 1.05 * d
    lattice[:, :2] += rng.uniform(-0.02, 0.02, (n, 2)) * d
    sc = _box_scene(side, 10 * side, damping=0.2)  # c = 0.7 would slow the free fall to 0.3 g
    sc.add_spheres(d, lattice)
    sim = Simulation(sc, dt=2e-5)
    for _ in range(50):
        out = sim.run(1000, chunk=1000, log=log, work=50 * 1000 * n)
        if out["max_speed"][-1] < 0.05:
            break
    log(f"spheres settled: max speed {out['max_speed'][-1]:.2e} m/s at t = {float(sim.state.t):.3f} s")
    return np.asarray(sim.state.x)


def grain_shape(grain: str) -> Shape:
    """The mesh of a packed grain other than sand: that of the shipped nets of its name, which
    settle it (a packing's key names the grain, so it is this mesh whatever rebuilds it)."""
    from ..nets import available_pretrained, pretrained

    if grain not in available_pretrained():
        raise ValueError(f"no packing of {grain!r} grains: packings are made of sand or of a grain "
                         f"with shipped nets of its name ({', '.join(available_pretrained())})")
    return pretrained(grain).shape


def _placed_grains(n: int, grain: Shape, d_eq: float, side: float,
                   rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Centres and quaternions of n grains stacked in columns about LATTICE d_eq apart across the
    side x side box, each with a random orientation (redrawn where the box walls would cut it)
    set on the column's top and raised in steps of a tenth of d_eq until exact geometry finds
    no overlap with the grains placed before it: a loose start that settles without the deep
    overlaps touching spheres would give elongated grains."""
    from ..geometry.exact import exact_pair_contact
    from ..rotations import quat_conj, quat_mul, quat_to_matrix

    per = max(1, int(side / (LATTICE * d_eq)))
    centre = (np.arange(per) + 0.5) * side / per
    columns = np.stack(np.meshgrid(centre, centre, indexing="ij"), -1).reshape(-1, 2)
    tops = np.zeros(len(columns))
    x, q = np.zeros((n, 3)), np.zeros((n, 4))
    reach = 2.0 * grain.r_bound * d_eq

    def overlaps(i: int, xi: np.ndarray, qi: np.ndarray) -> bool:
        near = np.flatnonzero(np.linalg.norm(x[:i] - xi, axis=1) < reach)
        return any(exact_pair_contact(
            grain, grain, quat_to_matrix(q[j]).T @ (xi - x[j]) / d_eq,
            quat_mul(quat_conj(q[j]), qi)).flag for j in near)

    for i in range(n):
        c = i % len(columns)
        for _ in range(100):
            qi = random_quaternions(rng, 1)[0]
            v = d_eq * grain.vertices @ quat_to_matrix(qi).T
            lo, hi = columns[c] + v[:, :2].min(0), columns[c] + v[:, :2].max(0)
            if lo.min() > 0.0 and hi.max() < side:
                break
        else:
            raise ValueError(f"the {side:g} m box is too narrow for {grain.name} grains of "
                             f"{d_eq:g} m: give a wider box (side)")
        xi = np.r_[columns[c], tops[c] - v[:, 2].min() + 0.02 * d_eq]
        while overlaps(i, xi, qi):
            xi[2] += 0.1 * d_eq
        x[i], q[i] = xi, qi
        tops[c] = xi[2] + v[:, 2].max()
    return x, q


def _settle_grains(x: np.ndarray, q: np.ndarray, d_eq: float, side: float, log,
                   grain: str = "sand", chunks: int = 10, folder: Path | None = None) -> tuple:
    """Grains at x, q relaxed and settled under gravity with the shipped nets of the grain's
    name (`sand`, the paper's tier: the cached packing is the one every benchmark state starts
    from), at most `chunks` runs of 1000 steps, until the fastest grain is under 2 cm/s. Sand
    starts at the rained spheres' centres (touching spheres make overlapping grains, within
    the nets' range). With `folder`, each run's end is checkpointed there and a call that finds
    a checkpoint resumes from it."""
    from ..engine import Simulation
    from ..engine.checkpoint import save_leg
    from ..nets import pretrained

    nets = pretrained(grain)
    sc = _box_scene(side, 10 * side)
    sc.add_particles(sand(400) if grain == "sand" else nets.shape, d_eq, x, q)
    sim = Simulation(sc, dt=1e-5, nets=nets)
    if folder is not None and (folder / "checkpoint" / "sim.json").exists():
        sim.restore(folder / "checkpoint")
        log(f"grains: resumed at t = {float(sim.state.t):.3f} s from {folder}")
    while int(sim.state.step) < 1000 * chunks:
        if int(sim.state.step) and np.linalg.norm(np.asarray(sim.state.v), axis=1).max() < 0.02:
            break
        out = sim.run(1000, chunk=1000, log=log, work=10 * 1000 * len(x))
        log(f"grains: t = {float(sim.state.t):.3f} s, max speed {out['max_speed'][-1]:.2e} m/s, "
            f"{out['contacts_pp'][-1] / len(x):.2f} contacts per grain")
        if folder is not None:
            save_leg(sim, folder)
    return np.asarray(sim.state.x), np.asarray(sim.state.q)


def packed_grains(n: int = 2400, d_eq: float = 0.01, side: float = 0.1, seed: int = 0,
                  log=print, shipped: bool = True, grain: str = "sand") -> dict:
    """Positions (n, 3), quaternions (n, 4) and the box side of n settled grains: sand, or
    another grain with shipped nets of its name (`grain_shape`). Grains of another size get the
    packing of REFERENCE_D grains in a box scaled alike, scaled up: under F = kn V A at the
    paper's kn the overlaps of a settling start store an energy per mass that grows as d^3
    (they launch 10 cm grains at 20 m/s, measured); the scaled packing keeps the contacts a
    benchmark step evaluates and is at rest under `similar_kn`."""
    import jax

    if n > SIMULATED:
        return tiled(n, d_eq, side, seed, log, grain=grain)
    if d_eq != REFERENCE_D:
        k = d_eq / REFERENCE_D
        ref = packed_grains(n=n, d_eq=REFERENCE_D, side=round(side / k, 12), seed=seed, log=log,
                            grain=grain)
        return {"x": k * ref["x"], "q": ref["q"], "side": side, "path": ref["path"]}
    key = {"n": n, "d_eq": d_eq, "side": side, "seed": seed, "version": VERSION}
    key = json.dumps(key if grain == "sand" else {**key, "grain": grain}, sort_keys=True)
    name = f"packed_{hashlib.sha1(key.encode()).hexdigest()[:12]}.npz"
    path = cache_dir() / name
    if shipped and (SHIPPED / name).exists():
        path = SHIPPED / name
    if path.exists():
        z = np.load(path)
        return {"x": z["x"], "q": z["q"], "side": float(z["side"]), "path": str(path)}
    what = "grains" if grain == "sand" else f"{grain} grains"
    log(f"making the packing of {n} {what} in a {side:g} m box once (minutes; cached as {path})")
    rng = np.random.default_rng(seed)
    with jax.enable_x64(True):
        if grain == "sand":
            x, q = _settle_grains(_rain_spheres(n, d_eq, side, rng, log),
                                  random_quaternions(rng, n), d_eq, side, log)
        else:  # long (an hour for 1000 bolts): made in legs that resume
            legs = cache_dir() / f"{path.stem}.legs"
            x, q = _settle_grains(*_placed_grains(n, grain_shape(grain), d_eq, side, rng), d_eq,
                                  side, log, grain=grain, chunks=200, folder=legs)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")  # processes making it at once do not clash
    np.savez(tmp, x=x, q=q, side=side, key=key)
    os.replace(tmp, path)
    if grain != "sand":
        shutil.rmtree(legs, ignore_errors=True)
    return {"x": x, "q": q, "side": side, "path": str(path)}


def ship(n: int, side: float, seed: int = 0, log=print, grain: str = "sand") -> Path:
    """Make the packing of n 1-cm grains (sand, or `grain`) in a box of `side` (the cache's,
    else made now, not a shipped one) and copy it into `packings/`; returns its path there."""
    made = Path(packed_grains(n=n, side=side, seed=seed, log=log, shipped=False,
                              grain=grain)["path"])
    SHIPPED.mkdir(exist_ok=True)
    return Path(shutil.copyfile(made, SHIPPED / made.name))


def _stderr(*args) -> None:
    """Progress of a packing being made, kept off stdout (where benchmarks print JSON)."""
    print(*args, file=sys.stderr, flush=True)


def default_side(n: int) -> float:
    """The box side (m) that gives n grains of 1 cm the height of 2400 in a 0.1 m box."""
    return 0.1 if n == SIMULATED else round(0.1 * (n / SIMULATED) ** 0.5, 6)


def tiled(n: int, d_eq: float, side: float, seed: int = 0, log=print,
          limit: int = SIMULATED, grain: str = "sand") -> dict:
    """n grains in a side x side box as t x t copies of one simulated packing of at most
    `limit` grains in a box of side / t, side by side (the copies meet where the simulated
    packing met its side walls: contacts as deep as its wall contacts), the highest extra
    grains dropped. Settling 1e5 grains takes days here; a tiled packing has the contacts per
    grain, and so the cost per grain, of the packing it repeats."""
    t = int(np.ceil((n / limit) ** 0.5))
    base = packed_grains(n=-(-n // t ** 2), d_eq=d_eq, side=round(side / t, 12), seed=seed, log=log,
                         grain=grain)
    shift = np.array([[i, j, 0.0] for i in range(t) for j in range(t)]) * base["side"]
    x = (base["x"][None] + shift[:, None]).reshape(-1, 3)
    q = np.tile(base["q"], (t * t, 1))
    keep = np.sort(np.argsort(x[:, 2], kind="stable")[:n])
    return {"x": x[keep], "q": q[keep], "side": side, "path": base["path"]}


def similar_kn(d_eq: float, kn: float = 1e14) -> float:
    """kn for grains of d_eq under which the packing of REFERENCE_D grains at `kn`, scaled up to
    d_eq, is still at rest: F = kn V A grows as kn d^5 and the weight as d^3, so kn ~ d^-2. (At
    the paper's 1e14, 10 cm grains at a scaled packing's overlaps fly apart; the paper does not
    give Sec. 5.2's kn, and the step's cost does not depend on it.)"""
    return kn * (REFERENCE_D / d_eq) ** 2


def packed_simulation(backend: str, n: int, vertices: int, threads: int, dt: float = 1e-5,
                      nets: str | None = None, d_eq: float = 0.01, side: float = 0.1,
                      fallback: str | None = "exact", tolerance: float = 0.0,
                      kt: float | None = None, dtype=None, devices: int | None = None,
                      grain: str = "sand"):
    """A Simulation of the cached packed state of n grains of d_eq in a box of `side`: sand at
    `vertices` vertices, or another `grain` (`grain_shape`); `nets`: a nets directory or
    shipped name (default: the shipped nets of the grain's name);
    `tolerance`: the exact backend's (0: every candidate every step); `kt`: tangential
    stiffness (default the paper's printed 1e5, at which the benchmarks' figures were measured); `dtype`: the state's and step's float type (float64);
    `devices`: split the pair work over that many devices (`engine.partition`)."""
    import jax
    import jax.numpy as jnp

    from ..engine import Scene, Simulation
    from ..nets import load_nets

    packed = packed_grains(n=n, d_eq=d_eq, side=side, log=_stderr, grain=grain)
    side = packed["side"]
    shape = sand(vertices) if grain == "sand" else grain_shape(grain)
    with jax.enable_x64(True):
        sc = Scene.paper(gravity=(0.0, 0.0, -9.81), kn=similar_kn(d_eq),
                         **({} if kt is None else {"kt": kt}))
        sc.add_box((0.0, 0.0, 0.0), (side, side, 10 * side))
        sc.add_particles(shape, d_eq, packed["x"], packed["q"])
        bundle = None
        if backend == "neural":
            bundle = load_nets(nets or grain)
            if grain == "sand" and vertices != 400:
                bundle = retabled(bundle, shape)
        return Simulation(sc, dt=dt, backend=backend, nets=bundle, workers=threads,
                          fallback=fallback, tolerance=tolerance, devices=devices,
                          dtype=jnp.float64 if dtype is None else dtype)


def retabled(nets, shape):
    """The shipped sand nets with their direction tables rebuilt from `shape` (the same grain at
    another mesh resolution): a timing stand-in, since the nets' cost does not depend on the mesh."""
    from ..nets.bundle import ContactNets
    from ..nets.features import direction_table

    table = direction_table(shape.vertices, shape.faces)
    for net in nets.nets.values():
        net.table_a.value = table
    return ContactNets(shape, nets.nets, dict(nets.meta, retabled_for=shape.hash))


register_scene("packed", packed_simulation)
