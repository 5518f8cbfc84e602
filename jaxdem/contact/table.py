"""The kernel tables of a scene: pair kinds (species a <= b) -> pair kernel, species -> wall
kernel, built once from the scene's species and the chosen backend (the MJX collision
driver's dispatch table, keyed by species instead of geometry type).

    backend   mesh species                                  spheres
    neural    NeuralPair / PotentialPair per kind,          SpherePair, SphereWall
              NeuralWall per species (ExactWall for nets
              without a wall model); with fallback='exact'
              wrapped in FallbackPair / FallbackWall
    exact     one ExactPair for all kinds (IncrementalExact  (spheres are always analytic)
              with a tolerance > 0), ExactWall
    hybrid    HybridPair per kind (the nets' classifier
              detects, IncrementalExact resolves), ExactWall
    NAME      a kernel registered as NAME (`@kernel`) whose class builds its own pair kernels,
              `for_pair(species_a, species_b, label)`, and optionally `for_wall(species, label)`
              (else walls as above: analytic for spheres, mesh clipping for meshes)
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

from ..shapes import Shape
from . import neural, quadrature_kernels  # noqa: F401  (quadrature_kernels registers its backends)
from .fallback import FallbackPair, FallbackWall
from .kernels import (KERNELS, ExactPair, ExactWall, HybridPair, IncrementalExact, NeuralPair,
                      NeuralWall, PotentialPair, SpherePair, SphereWall)

BUILT_IN = ("auto", "neural", "exact", "hybrid")

Species = tuple[Shape | None, float]  # (shape or None for an analytic sphere, d_eq)


@dataclass(frozen=True)
class Table:
    """Static dispatch of a Model: distinct kernels, which kernel each kind / species uses, and
    the orientation of each pair kind (True: the higher species is the nets' object)."""

    kind: tuple[tuple[int, ...], ...] = ()  # [a][b] -> kind index
    reversed: tuple[bool, ...] = ()  # per kind
    pair: tuple = ()  # distinct pair kernels
    pair_of: tuple[int, ...] = ()  # per kind: index into `pair`
    wall: tuple = ()  # distinct wall kernels
    wall_of: tuple[int, ...] = ()  # per species: index into `wall`


def kinds(n_species: int) -> tuple[tuple[tuple[int, ...], ...], list[tuple[int, int]]]:
    """The kinds (a <= b) of n species and the table [a][b] -> kind index."""
    ks = [(a, b) for a in range(n_species) for b in range(a, n_species)]
    table = tuple(tuple(ks.index((min(a, b), max(a, b))) for b in range(n_species))
                  for a in range(n_species))
    return table, ks


def _distinct(per: list) -> tuple[tuple, tuple[int, ...]]:
    """(distinct entries in order of appearance, each position's index among them)."""
    out: list = []
    for k in per:
        if k not in out:
            out.append(k)
    return tuple(out), tuple(out.index(k) for k in per)


def build(species: list[Species], backend: str, pairs: bool, walls: bool, nets, workers: int,
          fallback: str | None, confidence: float, tolerance: float = 0.0) -> tuple[Table, tuple, tuple]:
    """(Table, pair kernels' params, wall kernels' params) of a scene. `pairs`/`walls`: the
    scene has that interaction (else its table is empty: not traced, not evaluated).
    `tolerance` > 0: the exact backend's pairs are evaluated incrementally (IncrementalExact)."""
    from flax import nnx

    from ..nets.potential import PotentialNet
    from ..nets.resolve import pair_nets, shape_nets

    table, ks = kinds(len(species))
    single = len(ks) == 1
    spheres = all(s is None for s, _ in species)
    pair_k: list = []
    pair_p: list = []
    rev = [False] * len(ks)
    custom = custom_kernel(backend)
    if pairs and custom is not None:
        pair_k = [custom.for_pair(species[a], species[b], "" if single else f"{a}-{b}") for a, b in ks]
        pair_p = [None] * len(ks)
    elif pairs and (spheres or backend == "exact"):
        spec = tuple((species[a][0], species[b][0], species[b][1] / species[a][1]) for a, b in ks)
        if spheres:
            k = SpherePair()
        elif tolerance > 0:
            k = IncrementalExact(spec, float(tolerance), int(workers))
        else:
            k = ExactPair(spec, int(workers))
        pair_k, pair_p = [k] * len(ks), [None] * len(ks)
    elif pairs and backend == "hybrid":
        for n_kind, (a, b) in enumerate(ks):
            bundle, rev[n_kind] = pair_nets(species[a], species[b], nets)
            if isinstance(bundle.nets["pp"], PotentialNet):
                raise ValueError("backend='hybrid' detects contacts with the nets' classifier, "
                                 "which a potential net has not: give regressor nets (e.g. 'sand')")
            graphdef, params = nnx.split(bundle.nets["pp"])
            label = "" if single else f"{a}-{b}"
            pair_k.append(HybridPair(graphdef, IncrementalExact(
                _oriented(species, ks, n_kind, rev[n_kind]), float(tolerance), int(workers),
                label=label), label=label))
            pair_p.append(params)
    elif pairs:
        conf = confidence if fallback == "exact" else 0.0
        for n_kind, (a, b) in enumerate(ks):
            bundle, rev[n_kind] = pair_nets(species[a], species[b], nets)
            graphdef, params = nnx.split(bundle.nets["pp"])
            label = "" if single else f"{a}-{b}"
            if isinstance(bundle.nets["pp"], PotentialNet):
                k: Any = PotentialPair(graphdef, label=label)
            else:
                k = NeuralPair(graphdef, conf, label=label,
                               buffers=neural.pair_buffers(bundle.nets["pp"]))
            if fallback == "exact":
                k = FallbackPair(k, ExactPair(_oriented(species, ks, n_kind, rev[n_kind]),
                                              int(workers), buffers=()))
            pair_k.append(k)
            pair_p.append(params)
    wall_k: list = []
    wall_p: list = []
    if walls:
        for s, (shape, _) in enumerate(species):
            label = "" if len(species) == 1 else str(s)
            if custom is not None and hasattr(custom, "for_wall"):
                k, p = custom.for_wall(species[s], label), None
            elif shape is None:
                k, p = SphereWall(), None
            elif backend in ("exact", "hybrid") or custom is not None or \
                    "pb" not in shape_nets(shape, nets).nets:  # nets without a wall model
                k, p = ExactWall(shape, label=label), None
            else:
                graphdef, p = nnx.split(shape_nets(shape, nets).nets["pb"])
                k = NeuralWall(graphdef, confidence if fallback == "exact" else 0.0, label=label)
                if fallback == "exact":
                    k = FallbackWall(k, ExactWall(shape, label=label))
            wall_k.append(k)
            wall_p.append(p)
    pair, pair_of = _distinct(pair_k)
    wall, wall_of = _distinct(wall_k)
    return (Table(kind=table, reversed=tuple(rev), pair=pair, pair_of=pair_of, wall=wall,
                  wall_of=wall_of),
            tuple(pair_p[pair_of.index(g)] for g in range(len(pair))),
            tuple(wall_p[wall_of.index(g)] for g in range(len(wall))))


def _oriented(species: list[Species], ks: list[tuple[int, int]], n_kind: int,
              rev: bool) -> tuple:
    """The exact kernel's kinds for kind n_kind alone (None elsewhere), oriented as the nets."""
    a, b = ks[n_kind][::-1] if rev else ks[n_kind]
    spec: list = [None] * len(ks)
    spec[n_kind] = (species[a][0], species[b][0], species[b][1] / species[a][1])
    return tuple(spec)


def custom_kernel(backend: str):
    """The registered kernel class a backend name selects (None for the built-in choices);
    a ValueError naming the choices for a name that is neither."""
    if backend in BUILT_IN:
        return None
    cls = KERNELS.get(backend)
    if cls is None or not hasattr(cls, "for_pair"):
        known = sorted(k for k, c in KERNELS.items() if hasattr(c, "for_pair"))
        raise ValueError(f"unknown backend {backend!r}: use auto, neural or exact, or a kernel "
                         f"registered with @kernel and a for_pair constructor ({known or 'none'})")
    return cls


def without_fallback(table: Table) -> Table:
    """The table with every fallback wrapper replaced by its primary kernel (a pure-JAX,
    differentiable run of the same nets)."""
    unwrap = lambda ks: tuple(getattr(k, "primary", k) for k in ks)  # noqa: E731
    return replace(table, pair=unwrap(table.pair), wall=unwrap(table.wall))


def with_confidence(table: Table, confidence: float) -> Table:
    """The table with the nets' confidence threshold set to `confidence` (their unsure verdicts
    go to the fallback's exact geometry)."""
    def conf(k):
        if hasattr(k, "primary") and hasattr(k.primary, "confidence"):
            return replace(k, primary=replace(k.primary, confidence=float(confidence)))
        return k
    return replace(table, pair=tuple(map(conf, table.pair)), wall=tuple(map(conf, table.wall)))
