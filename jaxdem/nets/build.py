"""Nets for any grain in one resumable recipe: the paper's datasets, a guide net and the poses it is
unsure about, the pp and pb trainings, and an evaluation on fresh-seed test data with a report.

    jaxdem nets build my_grain.stl --out nets/my_grain [--quick]

Each step is a `jaxdem` command run once (`steps.json` in the output records it) and each command
resumes itself, so an interrupted build goes on where it stopped when run again. Layout of --out:
    data/     the datasets (pp_s1, pb_s1, pp_guided_s2; tests pp_t1001, pb_t1001)
    guide/    the guide nets       nets/   the nets to pass as --nets (or the folder itself)
    plots/    predicted against exact geometry per kind       report.md, report.json
Two-shape or two-size pair nets (--shape-b, --scale-b) are pp nets only: each grain's walls and
own contacts are in its own build.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable

# The paper's Fig. 14: (accuracy %, mean MAE) of its nets on its test data.
PAPER_FIG14 = {"sphere": {"pp": (99.25, 3.10e-3), "pb": (99.73, 2.41e-3)},
               "sand": {"pp": (96.29, 1.73e-2), "pb": (99.48, 4.66e-3)},
               "bolt": {"pp": (94.87, 4.79e-2), "pb": (99.12, 1.33e-2)}}
# Samples per second of each kind of step on 2 cores, measured on the shipped recipe; the ETAs.
RATE = {"pp": 2500.0, "pb": 2100.0, "guided": 900.0, "train": 1.0e5, "start": 8.0}


@dataclass(frozen=True)
class Recipe:
    """Dataset sizes and training options of one build. `samples`: pp, pb (paper sampler, seed
    1), pp_test, pb_test (seed 1001), guided (pp poses the guide is unsure about, seed 2)."""

    name: str
    samples: dict[str, int]
    guide: tuple[str, ...]
    train: dict[str, tuple[str, ...]]

    def scaled(self, pp: int) -> "Recipe":
        """The same recipe with `pp` paper-sampler pp samples and every other size in proportion,
        no test set under 200 poses and no training set under 1000 (two batches of 512 after
        the held-out tenth)."""
        k = pp / self.samples["pp"]
        least = {"pp": 1000, "pb": 1000}
        return replace(self, samples={key: max(least.get(key, 200), int(round(n * k)))
                                      for key, n in self.samples.items()})


_TRAIN = ("--batch-size", "512", "--lr", "2e-3", "--patience", "10", "--huber-delta", "0.1")
# The recipe of the shipped sphere, sand and bolt nets.
FULL = Recipe("full", {"pp": 1_000_000, "pb": 500_000, "pp_test": 100_000, "pb_test": 50_000,
                       "guided": 300_000},
              ("--epochs", "12", "--batch-size", "512", "--lr", "2e-3", "--cls-width", "128",
               "--reg-width", "64"),
              {"pp": ("--epochs", "40", *_TRAIN, "--cls-width", "128", "--reg-width", "128"),
               "pb": ("--epochs", "40", *_TRAIN, "--cls-width", "64", "--reg-width", "128")})
# About 4 minutes on 2 cores: a fifth of the data, fewer epochs (docs/BENCHMARKS.md, its accuracy).
QUICK = Recipe("quick", {"pp": 200_000, "pb": 60_000, "pp_test": 20_000, "pb_test": 10_000,
                         "guided": 40_000},
               ("--epochs", "4", "--batch-size", "512", "--lr", "3e-3", "--cls-width", "64",
                "--reg-width", "64"),
               {"pp": ("--epochs", "25", *_TRAIN, "--cls-width", "64", "--reg-width", "128"),
                "pb": ("--epochs", "25", *_TRAIN, "--cls-width", "32", "--reg-width", "64")})


class StepFailed(RuntimeError):
    """A step's command exited with an error (it printed why); the build resumes when rerun."""


@dataclass(frozen=True)
class Step:
    """One `jaxdem` command of a build, its title and its expected seconds on 2 cores."""

    name: str
    title: str
    argv: tuple[str, ...]
    seconds: float
    capture: bool = False


def plan(shape_args: list[str], recipe: Recipe, out: Path, pair: bool = False,
         data: Callable[[str], Path] | None = None, guide: Path | None = None) -> list[Step]:
    """The build's steps. `shape_args` are `jaxdem dataset`'s shape options (with --shape-b and
    --scale-b for pair nets, `pair` True: pp only, no guide). Dataset `part` (e.g. pp_s1) goes
    to data(part) (default out/data/part), the guide to `guide` (default out/guide), the nets
    to out/nets."""
    n = recipe.samples
    where = data or (lambda part: out / "data" / part)
    guide = out / "guide" if guide is None else guide

    def dataset(part: str, kind: str, samples: int, seed: int, *extra: str) -> Step:
        guided = "--guide" in extra
        return Step("data_pp_guided" if guided else f"data_{part}", f"{kind} dataset {part} ({samples:,} poses, seed {seed})",
                    ("dataset", *shape_args, "--kind", kind, "--samples", str(samples), "--seed",
                     str(seed), "--out", str(where(part)), *extra),
                    samples / RATE["guided" if guided else kind] + RATE["start"])

    def train(kind: str, parts: list[str], target: Path, args: tuple[str, ...]) -> Step:
        size = sum(n["guided" if "guided" in p else kind] for p in parts)
        epochs = int(args[args.index("--epochs") + 1])
        name = "guide" if target == guide else f"train_{kind}"
        return Step(name, f"{'guide' if name == 'guide' else kind} nets ({epochs} epochs on "
                          f"{size:,} poses)",
                    ("train", "--data", *(str(where(p)) for p in parts), "--kind", kind, "--out",
                     str(target), *args), size * epochs / RATE["train"] + RATE["start"])

    kinds = ("pp",) if pair else ("pp", "pb")
    steps = [dataset(f"{k}_s1", k, n[k], 1) for k in kinds]
    steps += [dataset(f"{k}_t1001", k, n[f"{k}_test"], 1001) for k in kinds]
    pp_parts = ["pp_s1"]
    if not pair:
        steps.append(train("pp", ["pp_s1"], guide, recipe.guide))
        steps.append(dataset("pp_guided_s2", "pp", n["guided"], 2, "--guide", str(guide)))
        pp_parts.append("pp_guided_s2")
    steps += [train("pp", pp_parts, out / "nets", recipe.train["pp"])]
    if not pair:
        steps.append(train("pb", ["pb_s1"], out / "nets", recipe.train["pb"]))
    steps.append(Step("evaluate", "evaluation on the fresh-seed test data",
                      ("evaluate", "--nets", str(out / "nets"), "--data",
                       *(str(where(f"{k}_t1001")) for k in kinds), "--plots", str(out / "plots"),
                       "--json"), 2 * RATE["start"], capture=True))
    return steps


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m} min {s:02d} s" if m else f"{s} s"


@dataclass
class Runner:
    """Runs steps once each in subprocesses (`python -m jaxdem.cli`), recording each command, its
    wall time and (captured steps) its output in `log` (atomically), and printing the step count, the expected time of the
    step and of the rest of the build (scaled by how the finished steps compared)."""

    log: Path
    quiet: bool = False
    echo: Callable[[str], None] = field(default=lambda s: print(s, flush=True))

    def __post_init__(self) -> None:
        self.done = json.loads(self.log.read_text()) if self.log.exists() else {}

    def run_all(self, steps: list[Step]) -> dict[str, str]:
        """Every step in turn; the captured output of `capture` steps by name."""
        out, pace = {}, []
        for i, st in enumerate(steps, 1):
            if st.name in self.done:
                self.echo(f"[{i}/{len(steps)}] {st.title}: done before "
                          f"({_clock(self.done[st.name]['seconds'])})")
                out[st.name] = self.done[st.name].get("stdout", "")
                continue
            k = sum(pace) / len(pace) if pace else 1.0
            rest = sum(s.seconds for s in steps[i - 1:] if s.name not in self.done)
            self.echo(f"[{i}/{len(steps)}] {st.title}: about {_clock(k * st.seconds)}, the build "
                      f"about {_clock(k * rest)} more")
            t = time.perf_counter()
            out[st.name] = self.command(list(st.argv) + (["--quiet"] if self.quiet else []),
                                        st.capture)
            took = time.perf_counter() - t
            pace.append(took / st.seconds)
            self.done[st.name] = {"command": "jaxdem " + " ".join(st.argv),
                                  "seconds": round(took, 1),
                                  **({"stdout": out[st.name]} if st.capture else {})}
            tmp = self.log.with_name(f".{self.log.name}.tmp")
            tmp.write_text(json.dumps(self.done, indent=1))
            tmp.replace(self.log)
        return out

    @staticmethod
    def command(argv: list[str], capture: bool) -> str:
        """One `jaxdem` command in a fresh process; its stdout when captured."""
        if argv[0] == "evaluate":
            argv = [a for a in argv if a != "--quiet"]
        res = subprocess.run([sys.executable, "-m", "jaxdem.cli", *argv], text=True,
                             stdout=subprocess.PIPE if capture else None)
        if res.returncode:
            raise StepFailed(f"`jaxdem {' '.join(argv)}` failed (exit {res.returncode}); fix "
                             "what it printed and run the build again: it resumes")
        return res.stdout or ""


def report(metrics: dict, recipe: Recipe, steps: dict, shape: dict, out: Path) -> str:
    """report.md: accuracy and mean MAE per kind beside the paper's Fig. 14, the plots, the
    recipe and the steps' commands and times."""
    rows = ["| kind | accuracy % | mean MAE | paper sphere | paper sand | paper bolt |",
            "|---|---:|---:|---|---|---|"]
    for kind, m in metrics.items():
        paper = " | ".join(f"{PAPER_FIG14[s][kind][0]:.2f} % / {PAPER_FIG14[s][kind][1]:.2e}"
                           for s in ("sphere", "sand", "bolt"))
        rows.append(f"| {kind} | {m['accuracy']:.2f} | {m['mae_mean']:.2e} | {paper} |")
    total = sum(s["seconds"] for s in steps.values())
    lines = [f"# {'Pair nets' if shape['pair'] else 'Nets'} for {shape['name']}{shape['pair']}", "",
             f"Shape: {shape['name']} ({shape['n_vertices']} vertices, hash {shape['hash']}). "
             f"Recipe `{recipe.name}`: {', '.join(f'{k} {v:,}' for k, v in recipe.samples.items())} "
             f"poses. Built in {_clock(total)}.", "",
             "Accuracy over all test poses, mean MAE over true contacts (unit-size frame), on "
             "fresh-seed test data no step trained on, beside the paper's Fig. 14:", "", *rows, "",
             *(f"![{k}](plots/{k}.png)" for k in metrics), "",
             f"Use: `{shape['use']}` (with this build's --n-vertices).", "", "Steps:", "",
             *(f"- `{s['command']}` ({_clock(s['seconds'])})" for s in steps.values()), ""]
    return "\n".join(lines)


def usage(shape_args: list[str], out: Path, pair: bool) -> str:
    """The `jaxdem run` command that uses the build's nets: its grain, or for pair nets a
    mixture of the two species with each one's own nets beside the pair's."""
    arg = lambda flag: shape_args[shape_args.index(flag) + 1] if flag in shape_args else None  # noqa: E731
    run = f"jaxdem run packing --shape {arg('--shape')}"
    if not pair:
        return f"{run} --nets {out}"
    b = "" if arg("--shape-b") is None else f" --shape-b {arg('--shape-b')}"
    scale = "" if arg("--scale-b") is None else f" --scale-b {arg('--scale-b')}"
    own = "NETS_A" if b == "" else "NETS_A NETS_B"
    return f"{run}{b}{scale} --fraction-b 0.3 --nets {own} {out}"


def build(shape_args: list[str], out: str | Path, recipe: Recipe = FULL, pair: bool = False,
          quiet: bool = False, echo: Callable[[str], None] = print) -> dict:
    """Run (or resume) the whole build into `out`; returns the test metrics per kind and writes
    report.md and report.json."""
    from .bundle import load_nets

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runner = Runner(out / "steps.json", quiet, echo)
    captured = runner.run_all(plan(shape_args, recipe, out, pair))
    metrics = json.loads(captured["evaluate"])
    for m in metrics.values():
        m.pop("plot", None)
    nets = load_nets(out / "nets")
    info = {"name": nets.shape.name, "n_vertices": nets.shape.n_vertices, "hash": nets.shape.hash,
            "pair": "", "use": usage(shape_args, out, pair)}
    if pair:
        b = nets.shape_b.name if nets.shape_b is not None else nets.shape.name
        info["pair"] = f" against {b} at {nets.scale_b:g} times its size"
    steps = {k: {"command": v["command"], "seconds": v["seconds"]} for k, v in runner.done.items()}
    text = report(metrics, recipe, steps, info, out)
    for name, body in (("report.md", text), ("report.json", json.dumps(
            {"shape": info, "recipe": recipe.name, "samples": recipe.samples, "metrics": metrics,
             "steps": steps}, indent=1))):
        tmp = out / f".{name}.tmp"
        tmp.write_text(body)
        tmp.replace(out / name)
    return metrics
