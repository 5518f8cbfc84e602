"""`jaxdem compare A B`: two runs of a scenario side by side (e.g. neural against exact): the
time series both hold, plotted together, and a Markdown table of their scalar metrics with the
differences."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

SKIP = {"plots", "rows", "interior_box", "command"}


def _load(d: Path) -> tuple[dict, dict]:
    if not (d / "metrics.json").is_file():
        raise ValueError(f"{d} holds no metrics.json: run a scenario there first (jaxdem run ...)")
    metrics = json.loads((d / "metrics.json").read_text())
    series = {}
    if (d / "series.npz").is_file():
        with np.load(d / "series.npz") as z:
            series = {k: z[k] for k in z.files if z[k].dtype.kind == "f" and z[k].ndim == 1}
    return metrics, series


def table(a: dict, b: dict, name_a: str, name_b: str) -> str:
    """Markdown rows of the numeric metrics of a and b: values, difference, relative difference."""
    lines = [f"| metric | {name_a} | {name_b} | b - a | (b - a) / a |", "|---|---|---|---|---|"]
    for k in sorted(set(a) & set(b)):
        va, vb = a[k], b[k]
        if k in SKIP or isinstance(va, bool) or not isinstance(va, (int, float)) \
                or not isinstance(vb, (int, float)):
            if va != vb and isinstance(va, str):
                lines.append(f"| {k} | {va} | {vb} | | |")
            continue
        rel = f"{(vb - va) / va:+.2%}" if va else "–"  # no relative difference from zero
        lines.append(f"| {k} | {va:.5g} | {vb:.5g} | {vb - va:.3g} | {rel} |")
    return "\n".join(lines)


def plot(sa: dict, sb: dict, name_a: str, name_b: str, path: Path) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = [k for k in sorted(set(sa) & set(sb)) if k not in ("t", "step")]
    if "t" not in sa or "t" not in sb or not keys:
        return None
    cols = 3
    rows = -(-len(keys) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4 * cols, 2.8 * rows), squeeze=False)
    for ax, k in zip(axes.flat, keys):
        ax.plot(sa["t"], sa[k], label=name_a)
        ax.plot(sb["t"], sb[k], "--", label=name_b)
        ax.set_title(k, fontsize=9)
        ax.set_xlabel("time (s)")
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(keys):]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def compare(dir_a, dir_b, out) -> Path:
    """Write out/compare.md (the table) and out/compare.png (the series); returns the .md."""
    da, db, out = Path(dir_a), Path(dir_b), Path(out)
    (ma, sa), (mb, sb) = _load(da), _load(db)
    if ma.get("scenario") != mb.get("scenario"):
        raise ValueError(f"{da} ran {ma.get('scenario')!r} and {db} {mb.get('scenario')!r}: "
                         "compare runs of one scenario")
    out.mkdir(parents=True, exist_ok=True)
    na, nb = f"{da.name} ({ma.get('backend')})", f"{db.name} ({mb.get('backend')})"
    png = plot(sa, sb, na, nb, out / "compare.png")
    text = (f"# {ma.get('scenario')}: {da} against {db}\n\n" + table(ma, mb, na, nb) + "\n"
            + (f"\n![series]({png.name})\n" if png else ""))
    (out / "compare.md").write_text(text)
    return out / "compare.md"
