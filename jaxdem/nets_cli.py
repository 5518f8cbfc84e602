"""`jaxdem nets build SHAPE --out DIR`: the nets of a library shape or a mesh file, made, tested
and reported in one resumable command (`jaxdem.nets.build`)."""

from __future__ import annotations

import argparse


def add_parser(sub: "argparse._SubParsersAction", positive) -> None:
    """`jaxdem nets build` and its options."""
    n = sub.add_parser("nets", help="make nets for a shape (datasets, training, test report)")
    what = n.add_subparsers(dest="nets_command", required=True, metavar="build")
    b = what.add_parser("build", help="datasets, guide, pp and pb nets and a test report for a "
                                      "shape, resumable (rerun the same command to go on)")
    b.add_argument("shape", help="sphere, sand, bolt, ellipsoid, superquadric, or a STL/OBJ/PLY "
                                 "file (any scale and pose: it is centred, aligned and scaled)")
    b.add_argument("--out", required=True, help="build directory; its nets/ is what --nets takes")
    b.add_argument("--quick", action="store_true",
                   help="a fifth of the data and fewer epochs: about 4 minutes on 2 cores, sand "
                        "pp accuracy 99.1 %%, MAE 1.2e-2 (docs/BENCHMARKS.md; default: the "
                        "shipped nets' recipe, about 35 minutes)")
    b.add_argument("--samples", type=positive("--samples"), default=None,
                   help="paper-sampler pp poses (the other sets in proportion; default: the "
                        "recipe's, 1,000,000 or 200,000 with --quick)")
    b.add_argument("--n-vertices", type=positive("--n-vertices"), default=400,
                   help="the mesh is remeshed to this many vertices (the runs must use the same)")
    b.add_argument("--shape-seed", type=int, default=0, help="seed of the sand grain's surface")
    b.add_argument("--shape-b", default=None,
                   help="pair nets (pp only) against this second shape, for mixtures")
    b.add_argument("--scale-b", type=float, default=1.0,
                   help="pair nets (pp only) against a grain this many times larger (d_B / d_A)")
    b.add_argument("--workers", type=positive("--workers"), default=None,
                   help="dataset worker processes (default: all cores)")
    b.add_argument("--quiet", action="store_true", help="no progress bars inside the steps")


def cmd_nets(args: argparse.Namespace) -> int:
    import json
    import sys
    from pathlib import Path

    from .nets.build import FULL, QUICK, StepFailed, build
    from .shapes import make_shape

    params = {"seed": args.shape_seed} if args.shape == "sand" else {}
    make_shape(args.shape, args.n_vertices, **params)  # a bad mesh fails here, before any step
    recipe = QUICK if args.quick else FULL
    if args.samples is not None:
        recipe = recipe.scaled(args.samples)
    shape_args = ["--shape", args.shape, "--n-vertices", str(args.n_vertices), "--shape-seed",
                  str(args.shape_seed)]
    pair = args.shape_b is not None or args.scale_b != 1.0
    if args.shape_b is not None:
        shape_args += ["--shape-b", args.shape_b]
    if args.scale_b != 1.0:
        shape_args += ["--scale-b", str(args.scale_b)]
    if args.workers is not None:
        shape_args += ["--workers", str(args.workers)]
    try:
        metrics = build(shape_args, args.out, recipe, pair=pair, quiet=args.quiet)
    except StepFailed as exc:
        print(f"jaxdem: error: {exc}", file=sys.stderr)
        return 1
    out = Path(args.out)
    print(f"nets -> {out / 'nets'}: " + "; ".join(
        f"{k} accuracy {m['accuracy']:.2f} %, mean MAE {m['mae_mean']:.2e}" for k, m in metrics.items()))
    use = json.loads((out / "report.json").read_text())["shape"]["use"]
    nv = "" if args.n_vertices == 400 else f" --n-vertices {args.n_vertices}"
    print(f"report: {out / 'report.md'}; run with `{use}{nv}`")
    return 0
