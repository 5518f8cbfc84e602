"""Command line: `jaxdem <command> ...`. Bad arguments print one line and exit with code 2."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Sequence


class UsageError(Exception):
    """A bad argument: reported as one line, exit code 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line instead of usage + message
        raise UsageError(message)


def _positive(name: str):
    def conv(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name} must be an integer, got {text!r}") from None
        if value <= 0:
            raise argparse.ArgumentTypeError(f"{name} must be positive, got {value}")
        return value

    return conv


def _add_shape_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--shape", required=True,
                   help="sphere, sand, bolt, ellipsoid, superquadric, or a STL/OBJ/PLY path")
    p.add_argument("--n-vertices", type=_positive("--n-vertices"), default=400)
    p.add_argument("--shape-seed", type=int, default=0, help="seed of the sand grain's surface")
    p.add_argument("--axes", type=float, nargs=3, metavar=("A", "B", "C"),
                   help="semi-axes (ellipsoid, superquadric)")
    p.add_argument("--eps", type=float, nargs=3, metavar=("EX", "EY", "EZ"),
                   help="superquadric exponents (paper Fig. 32)")


def shape_from_args(args: argparse.Namespace):
    """Build the Shape named on the command line."""
    from .shapes import make_shape

    params: dict = {}
    if args.shape == "sand":
        params["seed"] = args.shape_seed
    if args.axes and args.shape in ("ellipsoid", "superquadric"):
        params.update(a=args.axes[0], b=args.axes[1], c=args.axes[2])
    if args.eps and args.shape == "superquadric":
        params["eps"] = tuple(args.eps)
    return make_shape(args.shape, args.n_vertices, **params)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="jaxdem", description="Differentiable DEM for polyhedral particles.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)

    d = sub.add_parser("dataset", help="sample contact poses and their exact geometry (paper 2.5)")
    _add_shape_args(d)
    d.add_argument("--kind", choices=["pp", "pb"], required=True)
    d.add_argument("--shape-b", default=None,
                   help="pp between two shapes: the cue's shape (same --n-vertices; default a copy)")
    d.add_argument("--shape-b-seed", type=int, default=None,
                   help="seed of the cue's sand surface (default --shape-seed)")
    d.add_argument("--scale-b", type=float, default=1.0,
                   help="pp between two sizes: the cue's d_eq over the object's (default 1)")
    d.add_argument("--samples", type=_positive("--samples"), required=True)
    d.add_argument("--seed", type=int, required=True)
    d.add_argument("--out", required=True, help="dataset directory (resumed if it exists)")
    d.add_argument("--workers", type=_positive("--workers"), default=None,
                   help="worker processes (default: all cores)")
    d.add_argument("--shard-size", type=_positive("--shard-size"), default=5000)
    d.add_argument("--sampler", choices=["paper", "shallow"], default="paper",
                   help="paper: centre distance uniform between the inner- and bounding-sphere "
                        "tangencies (Sec. 2.5); shallow: near misses and contacts 0-5 %% of d_eq "
                        "deep, an equal share per depth band (where dense states live)")
    d.add_argument("--guide", default=None,
                   help="nets of this shape: keep only poses their classifier is unsure about "
                        "(boundary-guided training data; never use such a set for testing)")
    d.add_argument("--band", type=float, default=0.02,
                   help="with --guide: keep poses with band < p(contact) < 1 - band")
    d.add_argument("--plot", default=None, help="write a statistics PNG here")
    d.add_argument("--json", action="store_true", help="print the summary as JSON")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    t = sub.add_parser("train", help="train the classifier and regressor of one kind")
    t.add_argument("--data", required=True, nargs="+",
                   help="dataset directories from `jaxdem dataset` (one shape and kind; combined)")
    t.add_argument("--kind", choices=["pp", "pb"], required=True)
    t.add_argument("--out", required=True, help="nets directory (created, extended or resumed)")
    t.add_argument("--epochs", type=_positive("--epochs"), default=100)
    t.add_argument("--batch-size", type=_positive("--batch-size"), default=128)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--patience", type=_positive("--patience"), default=10)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--cls-width", type=_positive("--cls-width"), default=32)
    t.add_argument("--cls-depth", type=_positive("--cls-depth"), default=5)
    t.add_argument("--reg-width", type=_positive("--reg-width"), default=None,
                   help="default 128 (pp) or 64 (pb), paper Table 1")
    t.add_argument("--reg-depth", type=_positive("--reg-depth"), default=5)
    t.add_argument("--activation", choices=["relu", "tanh", "silu", "gelu", "softplus"], default="silu")
    t.add_argument("--huber-delta", type=float, default=None,
                   help="regressor loss: Huber with this delta (normalised units) instead of MSE")
    t.add_argument("--relative-floor", type=float, default=None,
                   help="regressor loss: errors of sqrt V and sqrt A relative to their true "
                        "value floored at this (unit frame, e.g. 0.003), so shallow contacts "
                        "weigh as much as deep ones")
    t.add_argument("--patch", type=int, default=0, metavar="K",
                   help="pp: add the radial overlaps of the two surfaces along K x K rays about "
                        "the centre line to the features (e.g. 7), which resolve shallow "
                        "contacts a few facets across; 0: the centre line's features only")
    t.add_argument("--patch-steps", type=int, default=None, metavar="N",
                   help="--patch: fixed-point steps for where each ray enters the other grain "
                        "(default 3; 1 costs half the table lookups)")
    t.add_argument("--quad", type=int, default=0, metavar="K",
                   help="pp: add the ray quadrature's estimate of the contact fields on a K x K "
                        "grid over the lens (e.g. 8) to the regressor's features; the regressor "
                        "then learns only its error; 0: none")
    t.add_argument("--quad-coarse", type=int, default=7, metavar="C",
                   help="--quad: C x C coarse rays that find the lens")
    t.add_argument("--quad-newton", type=int, default=1, metavar="N",
                   help="--quad: Newton steps for where each ray enters the other grain")
    t.add_argument("--detect", choices=["classifier", "rays", "hull"], default="classifier",
                   help="what decides contact in a run: the classifier; with --quad the "
                        "quadrature's rays (an overlap where they find one; ten times fewer wrong "
                        "flags at rest); for convex meshes hull: GJK's exact verdict where the "
                        "classifier is unsure")
    t.add_argument("--keep-classifier", action="store_true",
                   help="train the regressor alone and keep the classifier of the nets already "
                        "in --out (e.g. a copy of shipped nets): the patch is the regressor's")
    t.add_argument("--net", choices=["regressor", "potential"], default="regressor",
                   help="pp: classifier + regressor (the paper's), or an energy-conserving "
                        "potential net (--reg-* sizes it; a Sobolev loss on V, S and G)")
    t.add_argument("--grad-weight", type=float, default=1.0,
                   help="--net potential: weight of the S and G terms against the value term")
    t.add_argument("--quiet", action="store_true")

    e = sub.add_parser("evaluate", help="accuracy and MAE of nets on datasets")
    e.add_argument("--nets", required=True,
                   help="nets directory from `jaxdem train`, or shipped nets: sphere, sand, bolt")
    e.add_argument("--data", required=True, nargs="+", help="dataset directories (pp and/or pb)")
    e.add_argument("--plots", default=None, help="directory for predicted-vs-exact PNGs")
    e.add_argument("--json", action="store_true")
    _add_run_parser(sub)
    from .nets_cli import add_parser as add_nets_parser

    add_nets_parser(sub, _positive)
    c = sub.add_parser("compare", help="runs of one scenario side by side: their curves overlaid "
                                       "and a table of their metrics against the first run's")
    c.add_argument("runs", nargs="+", metavar="RUN",
                   help="two or more run directories (metrics.json; curves.npz or series.npz), "
                        "the first the reference")
    c.add_argument("--out", required=True, help="directory for compare.md and the PNGs")
    b = sub.add_parser("bench", help="measure speed")
    b.add_argument("what", choices=["cundall", "gradients", "ensemble", "energy", "tolerance",
                                      "fidelity", "shard"],
                   help="cundall: steps x particles / second on a cached dense packing of sand "
                        "grains; gradients: reverse-mode derivatives of a run against finite "
                        "differences (max_rel_error) and reverse-mode memory per step; "
                        "ensemble: a vmapped friction ensemble against its members one by one "
                        "(speedup); energy: total energy of an undamped, frictionless "
                        "many-grain collision (energy_drift); tolerance: incremental exact "
                        "geometry per tolerance on a dense state (Cundall number, fraction "
                        "evaluated, force errors against exact); fidelity: the nets against "
                        "exact geometry on every candidate of a dense state (flag, volume, force "
                        "and normal errors, by overlap depth; nets of another grain than sand, "
                        "such as bolt, on a packing of that grain); shard: one scene's pair work split "
                        "over devices, seconds per step and the difference from one device "
                        "(strong and weak scaling)")
    b.add_argument("--contact", choices=["regressor", "potential", "exact", "hybrid", "quadrature"],
                   default="regressor",
                   help="energy: the pp model (default nets sand-fast or sand-potential)")
    b.add_argument("--state", choices=["packed", "settled", "collapse", "triaxial"],
                   default="packed",
                   help="cundall, tolerance, fidelity: the packing at rest under the nets, the same at "
                        "rest under exact geometry, its collapse 0.1 s after its x+ wall opened, "
                        "or the paper-size dense triaxial specimen at 3 %% axial strain (each "
                        "made once and cached; settled: hours, resumable)")
    b.add_argument("--tol", type=float, default=0.0,
                   help="exact and hybrid backends (cundall, energy): evaluate a pair again only once it "
                        "has moved tol x its overlap depth since its last evaluation (0: every "
                        "step; 0.3 keeps force errors under 0.1 %% on dense states)")
    b.add_argument("--tols", type=float, nargs="+", default=[0.0, 0.05, 0.1, 0.2, 0.3, 0.5],
                   help="tolerance: the tolerances measured")
    b.add_argument("--energy-steps", type=int, default=3000,
                   help="tolerance: steps of the undamped 8-grain collision whose energy drift "
                        "each row reports (0: none)")
    b.add_argument("--backend", choices=["neural", "exact", "hybrid", "quadrature", "quadrature_fast",
                                         "sphere"],
                   default=None,
                   help="default neural (tolerance: exact); hybrid: the nets' classifier "
                        "detects, exact geometry resolves (cundall, tolerance); quadrature: "
                        "ray quadrature of the overlap on the shapes' direction tables "
                        "(cundall, fidelity; quadrature_fast: a coarser fine grid); sphere: "
                        "gradients only")
    b.add_argument("--n", type=_positive("--n"), default=2400)
    b.add_argument("--vertices", type=_positive("--vertices"), default=400)
    b.add_argument("--steps", type=_positive("--steps"), default=None,
                   help="steps timed (cundall, default 100) or differentiated (gradients, 1000)")
    b.add_argument("--repeats", type=_positive("--repeats"), default=1,
                   help="cundall: time the steps this many times and report the median")
    b.add_argument("--threads", type=_positive("--threads"), default=None,
                   help="cores to use (default: all); the exact backend's worker processes too")
    b.add_argument("--nets", default=None, help="neural: a nets directory or shipped name (default sand)")
    b.add_argument("--d-eq", type=float, default=0.01, help="grain size (m)")
    b.add_argument("--side", type=float, default=None,
                   help="box side of the packing (m; default 0.1 for 2400 grains, scaled with "
                        "sqrt(n) to keep the packing's height; ensemble: 0.04); beyond 2400 "
                        "grains the packing tiles copies of a simulated one")
    b.add_argument("--dt", type=float, default=1e-5)
    b.add_argument("--members", type=_positive("--members"), default=16, help="ensemble members")
    b.add_argument("--dtype", choices=["float64", "float32"], default="float64",
                   help="cundall (packed state), energy: the state's and step's float type")
    b.add_argument("--devices", type=_positive("--devices"), default=None,
                   help="ensemble: split the members over this many devices; shard: split one "
                        "scene's pair work over 1, 2, 4, ... up to this many (default 4); on a "
                        "CPU the process is given this many host devices")
    b.add_argument("--fixed-neighbours", action="store_true",
                   help="ensemble: keep the initial neighbour pairs (checked: drift < skin / 2)")
    b.add_argument("--json", action="store_true")
    return parser


def _add_run_parser(sub: "argparse._SubParsersAction") -> None:
    """`jaxdem run NAME`: the names, presets and per-scenario options from the scenario
    registry (`scenarios.registry`), so that a registered scenario is offered as it is."""
    from scenarios import registry

    known = [registry.get(name) for name in registry.names()]

    def taking(option: str) -> str:
        return _taking(registry, option) or "none"

    presets = list(dict.fromkeys(p for sc in known for p in sc.presets))
    both = ", ".join(sc.name for sc in known if "both" in sc.backends) or "none"
    epilog = "scenarios (presets) and the metrics a run prints:\n" + "\n".join(
        f"  {sc.name} ({', '.join(sc.presets)})"
        + "".join(f"\n    {key}: {meaning}" for key, meaning in sc.metrics.items()) for sc in known)
    r = sub.add_parser("run", help="run a scene or one of the paper's experiments", epilog=epilog,
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    r.add_argument("scene", choices=[sc.name for sc in known],  # argparse %-formats help
                   help="; ".join(f"{sc.name}: {sc.description}" for sc in known).replace("%", "%%"))
    r.add_argument("--backend", choices=["neural", "exact", "quadrature", "quadrature_fast", "both"],
                   default="neural",
                   help="quadrature: ray quadrature of the overlaps on the shapes' direction "
                        "tables (pure JAX, no nets; quadrature_fast: a coarser fine grid); "
                        f"both: {both} only (measures the two side by side)")
    r.add_argument("--preset", choices=presets, default="quick",
                   help="paper: the paper's sizes; quick: scaled down, minutes on 2 cores")
    r.add_argument("--density", choices=["dense", "loose"], default="dense", help=taking("density"))
    r.add_argument("--nets", default=None, nargs="+",
                   help=f"neural: a nets directory (e.g. from `jaxdem nets build`) or shipped "
                        f"name; a mixture takes each species' and the pair's ({taking('nets')})")
    r.add_argument("--shape", default=None,
                   help=f"the grains: a library shape or a STL/OBJ/PLY file (default sand; "
                        f"{taking('shape')})")
    r.add_argument("--n-vertices", type=_positive("--n-vertices"), default=None,
                   help="--shape's mesh is remeshed to this many vertices (default 400)")
    r.add_argument("--shape-b", default=None, help="a second species of this shape (a mixture)")
    r.add_argument("--fraction-b", type=float, default=None,
                   help="the share of grains of the second species (e.g. 0.3)")
    r.add_argument("--scale-b", type=float, default=None,
                   help="the second species' size over the first's (default 1)")
    r.add_argument("--out", required=True, help="output directory (resumed if it holds a run)")
    r.add_argument("--n", type=_positive("--n"), default=None, help="number of grains")
    r.add_argument("--steps", type=_positive("--steps"), default=None,
                   help=f"{taking('steps')}: steps to run (default: the preset's)")
    r.add_argument("--dt", type=float, default=None)
    r.add_argument("--tol", type=float, default=None,
                   help=f"exact backend ({taking('tol')}): evaluate a pair again only once it "
                        "has moved tol x its overlap depth since its last evaluation (default 0: "
                        "every step; 0.3 keeps force errors under 0.1 %% on dense states)")
    r.add_argument("--workers", type=_positive("--workers"), default=None,
                   help=f"exact backend ({taking('workers')}): manifold3d worker processes "
                        "(default 2)")
    r.add_argument("--seed", type=int, default=0, help=taking("seed"))
    r.add_argument("--no-progress", dest="progress", action="store_false",
                   help=f"no progress bar (simulated time, Cundall number, ETA per stage) on "
                        f"stderr ({taking('progress')})")
    r.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a preset field, e.g. --set duration=0.3 --set side=0.03 (JSON values)")


def _bench(args: argparse.Namespace) -> int:
    from .bench_cli import cmd_bench

    return cmd_bench(args)


def cmd_train(args: argparse.Namespace) -> int:
    from .train_cli import cmd_train as train

    return train(args)


def cmd_evaluate(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .data import load_dataset
    from .nets import evaluate, load_nets
    from .nets.plot import plot_predictions

    nets = load_nets(args.nets)
    report = {}
    for d in args.data:
        ds = load_dataset(d)
        if not nets.fits(ds):
            raise ValueError(f"{d} was made for shapes {ds.pair_key()}, the nets for "
                             f"{nets.pair_key()}: evaluate on data of the same shapes")
        net = nets._net(ds.kind)
        if getattr(net, "potential", None) is not None:  # a potential net: no regressor plots
            from .nets.potential import evaluate_potential

            report[ds.kind] = evaluate_potential(net, ds)
            continue
        report[ds.kind] = evaluate(net, ds)
        if args.plots:
            report[ds.kind]["plot"] = str(plot_predictions(net, ds, Path(args.plots) / f"{ds.kind}.png"))
    if args.json:
        print(json.dumps(report, indent=1))
    else:
        for kind, r in report.items():
            print(f"{kind}: accuracy {r['accuracy']:.2f} %, mean MAE {r['mae_mean']:.3e} "
                  f"on {r['contacts']} contacts of {r['samples']}")
    return 0


def cmd_dataset(args: argparse.Namespace) -> int:
    from .data import generate_dataset, load_dataset
    from .data.plot import plot_dataset

    shape = shape_from_args(args)
    shape_b = None
    if args.shape_b is not None:
        seed_b = args.shape_seed if args.shape_b_seed is None else args.shape_b_seed
        shape_b = shape_from_args(argparse.Namespace(**{**vars(args), "shape": args.shape_b,
                                                        "shape_seed": seed_b}))
    guide = None
    if args.guide:
        from .nets import load_nets

        guide = load_nets(args.guide)
    if not 0.0 < args.band < 0.5:
        raise ValueError(f"--band {args.band} must lie in (0, 0.5)")
    summary = generate_dataset(shape, args.kind, args.samples, args.seed, args.out,
                               workers=args.workers, shard_size=args.shard_size,
                               progress=not args.quiet, guide=guide, band=args.band,
                               shape_b=shape_b, scale_b=args.scale_b, sampler=args.sampler)
    if args.plot:
        summary["plot"] = str(plot_dataset(load_dataset(args.out), args.plot))
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0
    pair = (f" against {summary['shape_b'] or summary['shape']} x {summary['scale_b']:g}"
            if summary["shape_b"] or summary["scale_b"] != 1.0 else "")
    print(f"{summary['shape']} ({summary['n_vertices']} v, hash {summary['shape_hash']}){pair} "
          f"{summary['kind']}: {summary['samples']} samples in {args.out}")
    print(f"  contact fraction {summary['contact_fraction']:.4f}; new samples "
          f"{summary['new_samples']} in {summary['seconds']:.1f} s = "
          f"{summary['samples_per_s']:.0f} samples/s on {summary['workers']} workers")
    for col, (lo, hi) in summary["ranges"].items():
        print(f"  {col:12s} [{lo: .5g}, {hi: .5g}]")
    if args.plot:
        print(f"  plot: {summary['plot']}")
    return 0


def cmd_run(args: argparse.Namespace) -> int:
    from scenarios import registry
    from scenarios.common import GRAINS

    sc = registry.get(args.scene)
    if args.backend not in sc.backends:
        takers = ", ".join(n for n in registry.names() if args.backend in registry.get(n).backends)
        raise ValueError(f"--backend {args.backend} is for {takers}; {sc.name} takes "
                         f"{' or '.join(sc.backends)}")
    for flag in ("tol", "workers"):
        if getattr(args, flag) is not None and flag not in sc.options:
            raise ValueError(f"--{flag} is for {_taking(registry, flag)}, not {sc.name}")
    grains = {k: getattr(args, k) for k in GRAINS if getattr(args, k) is not None}
    if grains and "shape" not in sc.options:
        raise ValueError(f"--{next(iter(grains)).replace('_', '-')} is for "
                         f"{_taking(registry, 'shape')}, not {sc.name}")
    kw = {"n": args.n, "dt": args.dt, **{k: getattr(args, k) for k in sc.options if k != "shape"},
          **grains, **_overrides(args.set)}
    if isinstance(kw.get("nets"), list) and len(kw["nets"]) == 1:
        kw["nets"] = kw["nets"][0]
    m = sc.run(args.backend, args.preset, args.out, **kw)
    print(f"{sc.name} ({args.backend}, {args.preset}) -> {args.out}: " + ", ".join(
        f"{k} {m[k]:.4g}" if isinstance(m[k], float) else f"{k} {m[k]}" for k in sc.metrics if k in m))
    return 0


def _taking(registry, option: str) -> str:
    """The registered scenarios that take the `jaxdem run` option `option`."""
    return ", ".join(n for n in registry.names() if option in registry.get(n).options)


def _overrides(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, sep, text = item.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {item!r}: write KEY=VALUE, e.g. --set duration=0.3")
        try:
            out[key] = json.loads(text)
        except json.JSONDecodeError:
            out[key] = text
    return out


def _nets(args: argparse.Namespace) -> int:
    from .nets_cli import cmd_nets

    return cmd_nets(args)


def cmd_compare(args: argparse.Namespace) -> int:
    from .compare import compare

    path = compare(args.runs, args.out)
    print(path.read_text())
    return 0


COMMANDS = {"dataset": cmd_dataset, "train": cmd_train, "evaluate": cmd_evaluate, "run": cmd_run,
            "bench": _bench, "nets": _nets, "compare": cmd_compare}


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        return COMMANDS[args.command](args)
    except (UsageError, ValueError, FileNotFoundError) as exc:
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f"jaxdem: error: {msg}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
