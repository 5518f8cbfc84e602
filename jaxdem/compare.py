"""`jaxdem compare A B [C ...]`: runs of one scenario side by side (e.g. exact against each
net, from the same start): their curves plotted together and a Markdown table of their scalar
metrics with each run's relative difference from the first (the reference).

Curves: a run directory may hold `curves.npz`, its scenario's result curves against the
scenario's own abscissa (key "x", label "x_label"; the triaxial test's against axial strain).
Where every run has one, those are overlaid; otherwise the time series (`series.npz`) the runs
share, against time.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

SKIP = {"plots", "rows", "interior_box", "command"}
CURVES = "curves.npz"


def write_curves(out: Path, x: np.ndarray, x_label: str, curves: dict[str, np.ndarray]) -> Path:
    """Write a run's result curves against its own abscissa (read by `compare`)."""
    path = Path(out) / CURVES
    np.savez(path, x=np.asarray(x), x_label=np.asarray(x_label),
             **{k: np.asarray(v) for k, v in curves.items()})
    return path


def _series(path: Path) -> dict:
    with np.load(path) as z:
        return {k: z[k] for k in z.files if z[k].dtype.kind == "f" and z[k].ndim == 1}


def _load(d: Path) -> tuple[dict, dict, dict | None]:
    """(metrics, time series, curves or None) of a run directory."""
    if not (d / "metrics.json").is_file():
        raise ValueError(f"{d} holds no metrics.json: run a scenario there first (jaxdem run ...)")
    metrics = json.loads((d / "metrics.json").read_text())
    series = _series(d / "series.npz") if (d / "series.npz").is_file() else {}
    curves = None
    if (d / CURVES).is_file():
        curves = _series(d / CURVES)
        with np.load(d / CURVES) as z:
            curves["x_label"] = str(z["x_label"])
    return metrics, series, curves


def _numeric(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def table(metrics: list[dict], names: list[str]) -> str:
    """Markdown rows of the metrics every run has: the values, then each later run's relative
    difference from the first ("–" where the first is zero); text metrics where they differ."""
    head = " | ".join(names)
    vs = " | ".join(f"{n} vs {names[0]}" for n in names[1:])
    lines = [f"| metric | {head} | {vs} |", "|---|" + "---|" * (2 * len(names) - 1)]
    blank = " |" * (len(names) - 1)
    for k in sorted(set.intersection(*(set(m) for m in metrics)) - SKIP):
        vals = [m[k] for m in metrics]
        if all(_numeric(v) for v in vals):
            ref = vals[0]
            rel = [f"{(v - ref) / ref:+.2%}" if ref else "–" for v in vals[1:]]
            lines.append(f"| {k} | " + " | ".join(f"{v:.5g}" for v in vals) + " | "
                         + " | ".join(rel) + " |")
        elif isinstance(vals[0], str) and len(set(map(str, vals))) > 1:
            lines.append(f"| {k} | " + " | ".join(map(str, vals)) + " |" + blank)
    return "\n".join(lines)


def plot(data: list[dict], names: list[str], x_key: str, x_label: str, path: Path) -> Path | None:
    """One panel per curve all runs hold, each run a line, against data[i][x_key]."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    shared = set.intersection(*(set(d) for d in data)) - {x_key, "x_label", "t", "step"}
    keys = sorted(shared)
    if not keys or any(x_key not in d for d in data):
        return None
    cols = min(3, len(keys))
    rows = -(-len(keys) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), squeeze=False)
    styles = ["-", "--", "-.", ":"]
    for ax, k in zip(axes.flat, keys):
        for i, (d, name) in enumerate(zip(data, names)):
            ax.plot(d[x_key], d[k], styles[i % len(styles)], label=name)
        ax.set_title(k, fontsize=9)
        ax.set_xlabel(x_label)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _name(d: Path, m: dict) -> str:
    nets = f", {m['nets']}" if m.get("backend") == "neural" and m.get("nets") else ""
    return f"{d.name} ({m.get('backend')}{nets})"


def compare(dirs, out) -> Path:
    """Write out/compare.md (the table) and out/compare.png (the curves) of two or more runs of
    one scenario, the first the reference; returns the .md."""
    dirs, out = [Path(d) for d in dirs], Path(out)
    if len(dirs) < 2:
        raise ValueError("give at least two run directories to compare")
    loaded = [_load(d) for d in dirs]
    scenarios = {m.get("scenario") for m, _, _ in loaded}
    if len(scenarios) > 1:
        ran = ", ".join(f"{d} ran {m.get('scenario')!r}" for d, (m, _, _) in zip(dirs, loaded))
        raise ValueError(f"{ran}: compare runs of one scenario")
    out.mkdir(parents=True, exist_ok=True)
    names = [_name(d, m) for d, (m, _, _) in zip(dirs, loaded)]
    curves = [c for _, _, c in loaded]
    if all(c is not None for c in curves):
        png = plot(curves, names, "x", curves[0]["x_label"], out / "compare.png")
    else:
        png = plot([s for _, s, _ in loaded], names, "t", "time (s)", out / "compare.png")
    metrics = [m for m, _, _ in loaded]
    text = (f"# {metrics[0].get('scenario')}: " + ", ".join(map(str, dirs)) + "\n\n"
            + table(metrics, names) + "\n" + (f"\n![curves]({png.name})\n" if png else ""))
    (out / "compare.md").write_text(text)
    return out / "compare.md"
