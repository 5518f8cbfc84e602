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
    d.add_argument("--samples", type=_positive("--samples"), required=True)
    d.add_argument("--seed", type=int, required=True)
    d.add_argument("--out", required=True, help="dataset directory (resumed if it exists)")
    d.add_argument("--workers", type=_positive("--workers"), default=None,
                   help="worker processes (default: all cores)")
    d.add_argument("--shard-size", type=_positive("--shard-size"), default=10000)
    d.add_argument("--plot", default=None, help="write a statistics PNG here")
    d.add_argument("--json", action="store_true", help="print the summary as JSON")
    d.add_argument("--quiet", action="store_true", help="no progress bar")
    return parser


def cmd_dataset(args: argparse.Namespace) -> int:
    from .data import generate_dataset, load_dataset
    from .data.plot import plot_dataset

    shape = shape_from_args(args)
    summary = generate_dataset(shape, args.kind, args.samples, args.seed, args.out,
                               workers=args.workers, shard_size=args.shard_size,
                               progress=not args.quiet)
    if args.plot:
        summary["plot"] = str(plot_dataset(load_dataset(args.out), args.plot))
    if args.json:
        print(json.dumps(summary, indent=1))
        return 0
    print(f"{summary['shape']} ({summary['n_vertices']} v, hash {summary['shape_hash']}) "
          f"{summary['kind']}: {summary['samples']} samples in {args.out}")
    print(f"  contact fraction {summary['contact_fraction']:.4f}; new samples "
          f"{summary['new_samples']} in {summary['seconds']:.1f} s = "
          f"{summary['samples_per_s']:.0f} samples/s on {summary['workers']} workers")
    for col, (lo, hi) in summary["ranges"].items():
        print(f"  {col:12s} [{lo: .5g}, {hi: .5g}]")
    if args.plot:
        print(f"  plot: {summary['plot']}")
    return 0


COMMANDS = {"dataset": cmd_dataset}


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
