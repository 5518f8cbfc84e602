"""`jaxdem bench WHAT`: the measurements of `jaxdem.bench` and `jaxdem.diff` behind the CLI,
printed as JSON (--json) or one line (a table for `tolerance`)."""

from __future__ import annotations

import argparse
import json


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import cundall, host_devices, limit_threads

    limit_threads(args.threads)
    host_devices(args.devices)
    if args.side is None:  # the packing's box: 2400 grains in 0.1 m, others at the same height
        from .scenes.packed import default_side

        args.side = 0.04 if args.what == "ensemble" else default_side(args.n)
    if args.backend is None:
        args.backend = "exact" if args.what == "tolerance" else "neural"
    if args.what == "gradients":
        return _bench_gradients(args)
    if args.what == "ensemble":
        return _bench_ensemble(args)
    if args.what == "energy":
        return _bench_energy(args)
    if args.what == "tolerance":
        return _bench_tolerance(args)
    if args.what == "fidelity":
        return _bench_fidelity(args)
    if args.what == "shard":
        return _bench_shard(args)
    if args.tol and args.backend not in ("exact", "hybrid"):
        raise ValueError("--tol applies to --backend exact or hybrid (incremental exact geometry)")
    if args.backend == "sphere":
        raise ValueError("bench cundall measures sand grains: --backend neural, exact, hybrid, "
                         "quadrature or quadrature_fast")
    m = cundall(args.backend, n=args.n, vertices=args.vertices, steps=args.steps or 100,
                threads=args.threads, nets=args.nets, d_eq=args.d_eq, side=args.side, dt=args.dt,
                repeats=args.repeats, tolerance=args.tol, state=args.state, dtype=args.dtype)
    return _report(args, m, lambda: (
        f"{m['backend']} ({m['dtype']}): {m['n']} grains x {m['steps']} steps in "
        f"{m['seconds']:.2f} s "
        f"(compile {m['compile_seconds']:.1f} s) on {m['threads']} threads: Cundall number "
        f"{m['cundall']:.3g}; {m['contacts_per_particle']:.2f} contacts per particle"))


def _report(args: argparse.Namespace, m: dict, line) -> int:
    """Print a bench result as JSON (--json) or as the one line `line()` makes of it."""
    print(json.dumps(m) if args.json else line())
    return 0


def _bench_ensemble(args: argparse.Namespace) -> int:
    from .bench import ensemble

    n = 60 if args.n == 2400 else args.n  # the default --n is the Cundall packing's
    m = ensemble(members=args.members, n=n, steps=args.steps or 200, nets=args.nets or "sand-fast",
                 side=args.side, threads=args.threads, fixed=args.fixed_neighbours,
                 devices=args.devices)
    return _report(args, m, lambda: (
        f"{m['members']} members x {m['n']} grains x {m['steps']} steps on {m['devices']} "
        f"device(s): ensemble "
        f"{m['ensemble_seconds']:.2f} s, one by one {m['sequential_seconds']:.2f} s: "
        f"speedup {m['speedup']:.2f}"))


def _bench_energy(args: argparse.Namespace) -> int:
    from .bench import energy

    m = energy(args.contact, steps=args.steps or 6000, nets=args.nets, dt=args.dt,
               tolerance=args.tol, dtype=args.dtype)
    return _report(args, m, lambda: (
        f"{m['contact']} ({m['dtype']}): {m['n']} grains, {m['steps']} steps, up to "
        f"{m['max_contacts']} "
        f"contacts at once: energy drift {m['energy_drift']:.2e} (largest deviation "
        f"{m['max_deviation']:.2e}), {m['ms_per_step']:.2f} ms/step"))


def _bench_tolerance(args: argparse.Namespace) -> int:
    from .bench import tolerance

    if args.backend not in ("exact", "hybrid"):
        raise ValueError("bench tolerance measures incremental exact geometry: --backend exact "
                         "or hybrid")
    rows = tolerance(tuple(args.tols), state=args.state, backend=args.backend, n=args.n,
                     vertices=args.vertices, steps=args.steps or 50, threads=args.threads,
                     d_eq=args.d_eq, side=args.side, dt=args.dt, energy_steps=args.energy_steps)
    if args.json:
        print(json.dumps(rows))
        return 0
    print("| tol | Cundall | evaluated | flagged | force error | p95 | normal (deg) | missed | "
          "energy drift |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['tol']:g} | {r['cundall']:.3g} | {r['refresh_fraction']:.4f} | "
              f"{r['flagged_fraction']:.3f} | {r['force_error']:.2e} | {r['force_error_p95']:.2e} | "
              f"{r['normal_error_deg']:.3f} | {r['missed']} | "
              f"{r.get('energy_drift', float('nan')):.2e} |")
    return 0


def _bench_fidelity(args: argparse.Namespace) -> int:
    from .bench import fidelity

    if args.backend in ("exact", "hybrid"):
        raise ValueError("bench fidelity audits a backend against exact geometry: give "
                         "--backend neural (the default; name the nets with --nets), quadrature or "
                         "quadrature_fast")
    m = fidelity(nets=args.nets or "sand", state=args.state, threads=args.threads, n=args.n,
                 d_eq=args.d_eq, side=args.side, backend=args.backend or "neural")
    if args.json:
        print(json.dumps(m))
        return 0

    def f(v, digits=3):
        return "–" if v is None else f"{v:.{digits}f}"

    print(f"{m['nets']} on the {m['state']} state ({m['n']} grains, {m['candidates']} "
          f"candidates): flag error {m['flag_error']:.4f}, volume error {m['volume_error']:.3f}, "
          f"force error {m['force_error']:.3f}, normal error {m['normal_error_deg']:.2f} deg "
          f"(grain pairs {m['pp']['force_error']:.3f}, walls "
          f"{f(m['pb']['force_error']) if 'pb' in m else '–'})")
    print("| depth / d_eq | contacts | force share | missed | extra | volume error | force error "
          "| normal (deg) |")
    print("|---|---|---|---|---|---|---|---|")
    for b in m["bands"]:
        print(f"| {b['depth_from']:g}–{b['depth_to']:g} | {b['contacts']} | {f(b['force_share'])} "
              f"| {b['missed']} | {b['extra']} | {f(b['volume_error'])} | {f(b['force_error'])} "
              f"| {f(b['normal_error_deg'], 2)} |")
    return 0


def _bench_shard(args: argparse.Namespace) -> int:
    from .bench import shard

    if args.backend not in ("neural", "exact", "hybrid"):
        raise ValueError("bench shard splits the pair work of sand grains: --backend neural, "
                         "exact or hybrid")
    rows = shard(devices=args.devices or 4, n=args.n, steps=args.steps or 20, nets=args.nets,
                 backend=args.backend, d_eq=args.d_eq, side=args.side, repeats=args.repeats)
    if args.json:
        print(json.dumps(rows))
        return 0
    print("| scaling | devices | grains | ms per step | Cundall | max_abs_diff (m) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['scaling']} | {r['devices']} | {r['n']} | {1e3 * r['seconds']:.1f} | "
              f"{r['cundall']:.3g} | {r['max_abs_diff']:.1e} |")
    return 0


def _bench_gradients(args: argparse.Namespace) -> int:
    from .diff import check_gradients, memory_per_step
    from .nets import load_nets

    if args.backend == "exact":
        raise ValueError("the exact backend has no derivative: --backend neural or sphere")
    nets = None if args.nets is None else load_nets(args.nets)
    m = check_gradients(args.backend, steps=args.steps or 1000, nets=nets,
                        log=(lambda *_: None) if args.json else print)
    m["memory"] = memory_per_step(args.backend, nets=nets, log=lambda *_: None)
    mem = m["memory"]["bytes_per_step"]
    return _report(args, m, lambda: (
        f"{m['backend']}, {m['steps']} steps: max relative error against finite differences "
        f"{m['max_rel_error']:.2e}; reverse-mode memory per step {mem['checkpointed']:.0f} B "
        f"checkpointed, {mem['plain']:.0f} B plain"))
