#!/usr/bin/env python
"""Make the shipped nets of one shape with the project's own commands, step by step, resumable.

    nohup python training/pretrained.py sand > out/pretrained/sand.log 2>&1 &

Run from the repository root. The steps are those of `jaxdem nets build SHAPE` (jaxdem.nets.build,
its full recipe; finished steps are skipped on a rerun, and the commands resume):
  1. paper-sampler training data: pp 1,000,000 (seed 1), pb 500,000 (seed 1)
  2. fresh-seed test data: pp 100,000, pb 50,000 (seed 1001, never used in training)
  3. guide nets: a first pp model trained on the paper data
  4. boundary-guided pp data: 300,000 poses the guide is unsure about (seed 2)
  5. final nets: pp on paper + guided data, pb on paper data
  6. evaluation on the test data; the nets, their metrics and this recipe are copied into
     jaxdem/nets/pretrained/<shape>/
Variants train other nets on the same data; patch and quadrature variants (PATCHED) start from
shipped nets and train a regressor with patch or quadrature features beside their classifier on
the paper and shallow-sampler data; hull variants (HULLS) are shipped nets of a convex mesh
with GJK deciding their unsure pp verdicts (no training).
Datasets go to data/ (never committed), work files to out/pretrained/<shape>/.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
from dataclasses import replace
from pathlib import Path

from jaxdem.nets.build import FULL, Runner, Step, plan

ROOT = Path(__file__).resolve().parents[1]
SHAPES = {
    "sphere": ["--shape", "sphere", "--n-vertices", "400"],
    "sand": ["--shape", "sand", "--n-vertices", "400", "--shape-seed", "0"],
    "bolt": ["--shape", "bolt", "--n-vertices", "1000"],
}
# Smaller nets on the same data: the fast end of the speed/accuracy trade (benchmarks/nets_tradeoff.py)
VARIANTS = {"sand-fast": ("sand", {
    "pp": ["--epochs", "40", "--batch-size", "512", "--lr", "3e-3", "--patience", "10",
           "--cls-width", "32", "--cls-depth", "3", "--reg-width", "64", "--reg-depth", "3",
           "--huber-delta", "0.1"],
    "pb": ["--epochs", "40", "--batch-size", "512", "--lr", "3e-3", "--patience", "10",
           "--cls-width", "16", "--cls-depth", "3", "--reg-width", "32", "--reg-depth", "3",
           "--huber-delta", "0.1"]}),
    # the energy-conserving potential net (jaxdem/nets/potential.py) at sand-fast's regressor
    # size, with sand-fast's wall nets (walls keep the regressor)
    "sand-potential": ("sand", {
        "pp": ["--net", "potential", "--epochs", "40", "--batch-size", "512", "--lr", "3e-3",
               "--patience", "8", "--reg-width", "64", "--reg-depth", "3", "--activation", "silu"],
        "pb": ["--epochs", "40", "--batch-size", "512", "--lr", "3e-3", "--patience", "10",
               "--cls-width", "16", "--cls-depth", "3", "--reg-width", "32", "--reg-depth", "3",
               "--huber-delta", "0.1"]})}
# Patch regressors (docs/PHYSICS.md §4, "Patch features") beside the classifier of a shipped
# tier, trained on the paper data and the shallow sampler's with errors relative to the true
# value: the accurate end of the trade for states at rest. Per variant: the tier whose nets it
# starts from, the nets whose wall model it takes (a wall row is cheap, so the most accurate
# one; None: no wall model, walls clipped exactly), and the pp training options.
PATCHED = {
    "sand-patch": ("sand", "sand", [
        "--epochs", "40", "--batch-size", "512", "--lr", "2e-3", "--patience", "10",
        "--reg-width", "128", "--huber-delta", "0.1", "--relative-floor", "0.003",
        "--patch", "9", "--patch-steps", "1"]),
    "sand-fast-patch": ("sand-fast", "sand", [
        "--epochs", "40", "--batch-size", "512", "--lr", "3e-3", "--patience", "10",
        "--reg-width", "64", "--reg-depth", "3", "--huber-delta", "0.1",
        "--relative-floor", "0.003", "--patch", "7", "--patch-steps", "1"]),
    # regressors that correct the ray quadrature's estimate (docs/PHYSICS.md §4, "Quadrature
    # features") instead of reading a patch, without a wall model: walls clipped exactly; the
    # accurate one lets the rays decide contact (ten times fewer wrong flags at rest, a fifth
    # slower than its classifier on the dense packing), the fast one keeps the smaller
    # classifier (22 % faster than rays on a pile at rest)
    "sand-quad": ("sand", None, [
        "--epochs", "80", "--batch-size", "512", "--lr", "2e-3", "--patience", "10",
        "--reg-width", "128", "--huber-delta", "0.1", "--relative-floor", "0.003",
        "--quad", "12", "--quad-coarse", "7", "--quad-newton", "1", "--detect", "rays"]),
    "sand-fast-quad": ("sand-fast", None, [
        "--epochs", "80", "--batch-size", "512", "--lr", "3e-3", "--patience", "10",
        "--reg-width", "64", "--reg-depth", "3", "--huber-delta", "0.1",
        "--relative-floor", "0.003", "--quad", "8", "--quad-coarse", "7", "--quad-newton", "1"]),
    # the bolt's classifier and wall nets with a regressor twice as wide (256 x 5), trained on
    # the paper data and the shallow sampler's (patch features mislead on a mesh that is not
    # star-shaped: docs/BENCHMARKS.md)
    "bolt-wide": ("bolt", "bolt", [
        "--epochs", "50", "--batch-size", "512", "--lr", "2e-3", "--patience", "10",
        "--reg-width", "256", "--reg-depth", "5", "--huber-delta", "0.1"])}
SHALLOW = {"pp_shallow_s3": (3, 300_000), "pp_shallow_t1002": (1002, 50_000)}
# the same nets with their unsure pp verdicts decided by GJK (convex meshes; docs/PHYSICS.md §4,
# "Contact by GJK"): no training, the shipped tier they copy
HULLS = {"sphere-hull": "sphere"}
# the nets a scene of their mesh gets when it names none (meta.json "default"): the accurate
# quadrature tier for sand (force error within 5 % of exact geometry on dense states), the
# wide regressor for the bolt
DEFAULT = {"sand-quad", "sphere-hull", "bolt-wide"}


def data_dir(name: str, part: str) -> Path:
    nv = SHAPES[name][3]
    return ROOT / "data" / f"{name}{nv}_{part}"


def rel(p: Path) -> Path:
    return p.relative_to(ROOT)


def work_dir(name: str) -> Path:
    return Path("out") / "pretrained" / name


def make(name: str) -> dict:
    """The full recipe of shape `name`, or of a variant (its own nets on the base shape's data
    and guide, which the base recipe makes)."""
    base, train = VARIANTS.get(name, (name, None))
    recipe = FULL if train is None else replace(FULL, train={k: tuple(v) for k, v in train.items()})
    work = work_dir(name)
    work.mkdir(parents=True, exist_ok=True)
    if name != base and not (ROOT / work_dir(base) / "guide").exists():
        make(base)
    runner = Runner(work / "steps.json", quiet=True)
    if name != base:  # the base's data and guide
        made = Runner(work_dir(base) / "steps.json").done
        runner.done.update({k: v for k, v in made.items() if k.startswith(("data_", "guide"))})
    steps = plan([*SHAPES[base], "--workers", "2"], recipe, work,
                 data=lambda part: rel(data_dir(base, part)), guide=work_dir(base) / "guide")
    report = json.loads(runner.run_all(steps)["evaluate"])
    return ship(name, work / "nets", report, runner.done)


def start_nets(start: str, walls: str | None, out: Path) -> None:
    """The shipped nets `start` with the wall model of `walls` (None: none, so the scenes clip
    walls exactly), saved to `out`."""
    from jaxdem.nets import ContactNets, pretrained

    a = pretrained(start)
    meta = {k: v for k, v in a.meta.items() if k not in ("recipe", "test_metrics")}
    meta["training"] = {"pp": a.meta["training"]["pp"]}
    nets = {"pp": a.nets["pp"]}
    if walls is not None:
        w = pretrained(walls)
        meta["training"]["pb"], nets["pb"] = w.meta["training"]["pb"], w.nets["pb"]
    ContactNets(a.shape, nets, meta).save(out)


def make_patched(name: str) -> dict:
    """A patch variant: the shipped nets it starts from, copied, with a new pp regressor."""
    start, walls, train = PATCHED[name]
    base = VARIANTS.get(start, (start,))[0]
    work, shape = work_dir(name), [*SHAPES[base], "--workers", "2"]
    work.mkdir(parents=True, exist_ok=True)
    data = lambda part: str(rel(data_dir(base, part)))  # noqa: E731
    sets = (("pp_s1", "pp", 1, FULL.samples["pp"], ()),
            ("pp_t1001", "pp", 1001, FULL.samples["pp_test"], ()),
            ("pb_t1001", "pb", 1001, FULL.samples["pb_test"], ()),
            *((p, "pp", sd, k, ("--sampler", "shallow")) for p, (sd, k) in SHALLOW.items()))
    steps = [Step(f"data_{part}", f"{kind} dataset {part}",
                  ("dataset", *shape, "--kind", kind, "--samples", str(n), "--seed", str(seed),
                   *extra, "--out", data(part)), n / 2500) for part, kind, seed, n, extra in sets]
    nets = work / "nets"
    runner = Runner(work / "steps.json", quiet=True)
    runner.run_all(steps)
    if not (nets / "meta.json").exists():  # the pp classifier is kept
        start_nets(start, walls, nets)
    report = runner.run_all([
        Step("train_pp", "pp regressor", ("train", "--data", data("pp_s1"),
             data("pp_shallow_s3"), "--kind", "pp", "--out", str(nets), *train,
             "--keep-classifier"), 600),
        Step("evaluate", "evaluation", ("evaluate", "--nets", str(nets), "--data", data("pp_t1001"),
             *((data("pb_t1001"),) if walls else ()), "--plots", str(work / "plots"), "--json"),
             20, capture=True),
        Step("evaluate_shallow", "evaluation on shallow contacts",
             ("evaluate", "--nets", str(nets), "--data", data("pp_shallow_t1002"), "--json"), 20,
             capture=True)])
    metrics = json.loads(report["evaluate"])
    metrics["pp_shallow"] = json.loads(report["evaluate_shallow"])["pp"]
    return ship(name, nets, metrics, runner.done)


def test_sets(base: str) -> list[Step]:
    """The fresh-seed test datasets of shape `base` (pp and pb, seed 1001)."""
    shape = [*SHAPES[base], "--workers", "2"]
    return [Step(f"data_{kind}_t1001", f"{kind} dataset {kind}_t1001",
                 ("dataset", *shape, "--kind", kind, "--samples", str(FULL.samples[f"{kind}_test"]),
                  "--seed", "1001", "--out", str(rel(data_dir(base, f"{kind}_t1001")))),
                 FULL.samples[f"{kind}_test"] / 2500) for kind in ("pp", "pb")]


def make_hull(name: str) -> dict:
    """A hull variant: the shipped nets it names, deciding their unsure pp verdicts by GJK."""
    from jaxdem.nets import detecting_by_hull, pretrained

    base = HULLS[name]
    work = work_dir(name)
    work.mkdir(parents=True, exist_ok=True)
    runner = Runner(work / "steps.json", quiet=True)
    runner.run_all(test_sets(base))
    detecting_by_hull(pretrained(base)).save(work / "nets")
    report = runner.run_all([Step("evaluate", "evaluation", (
        "evaluate", "--nets", str(work / "nets"), "--data",
        *(str(rel(data_dir(base, f"{k}_t1001"))) for k in ("pp", "pb")), "--json"), 30,
        capture=True)])
    return ship(name, work / "nets", json.loads(report["evaluate"]), runner.done)


def ship(name: str, nets: Path, report: dict, steps: dict) -> dict:
    """Copy the nets (weights, normalisation, shape, epoch logs) into the package with their recipe."""
    dest = ROOT / "jaxdem" / "nets" / "pretrained" / name
    tmp = dest.with_name(f".{name}.tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    shutil.copytree(nets, tmp, ignore=shutil.ignore_patterns("train_*"))
    meta = json.loads((tmp / "meta.json").read_text())
    for kind in report:
        report[kind].pop("plot", None)
    meta["test_metrics"] = report
    meta.pop("default", None)
    if name in DEFAULT:
        meta["default"] = True
    meta["recipe"] = {"script": f"python training/pretrained.py {name}",
                      "steps": {k: {"command": v["command"], "seconds": v["seconds"]}
                                for k, v in steps.items()}}
    (tmp / "meta.json").write_text(json.dumps(meta, indent=1, sort_keys=True))
    shutil.rmtree(dest, ignore_errors=True)
    tmp.rename(dest)
    size = sum(f.stat().st_size for f in dest.rglob("*") if f.is_file())
    print(f"[{name}] shipped {rel(dest)} ({size / 1e6:.2f} MB): "
          + "; ".join(f"{k} accuracy {v['accuracy']:.2f} %, MAE {v['mae_mean']:.2e}" for k, v in report.items()))
    return report


def main() -> None:
    os.chdir(ROOT)  # the steps' paths are relative to the repository root
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("shapes", nargs="+",
                    choices=sorted(SHAPES) + sorted(VARIANTS) + sorted(PATCHED) + sorted(HULLS))
    for name in ap.parse_args().shapes:
        if name in HULLS:
            make_hull(name)
        else:
            make_patched(name) if name in PATCHED else make(name)


if __name__ == "__main__":
    main()
