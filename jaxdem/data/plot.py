"""Statistics plot of a dataset: contact probability against distance and feature histograms."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..plotting import pyplot, save_figure
from .dataset import Dataset


def plot_dataset(ds: Dataset, png: str | Path) -> Path:
    """Write a 4-panel PNG: P(contact | distance), log10 V, contact area, normal components."""
    plt = pyplot()
    flag = ds.outputs["flag"]
    dist = np.linalg.norm(ds.inputs[:, :3], axis=1) if ds.kind == "pp" else ds.inputs[:, 3]
    fig, ax = plt.subplots(1, 4, figsize=(16, 3.6))
    bins = np.linspace(dist.min(), dist.max(), 31)
    idx = np.clip(np.digitize(dist, bins) - 1, 0, 29)
    prob = np.bincount(idx, weights=flag, minlength=30) / np.maximum(np.bincount(idx, minlength=30), 1)
    ax[0].plot(0.5 * (bins[1:] + bins[:-1]), prob, "o-")
    ax[0].set(xlabel="centre distance r" if ds.kind == "pp" else "plane distance d",
              ylabel="P(contact)", title=f"{ds.meta['shape']['name']} {ds.kind}: "
              f"{flag.mean():.1%} contacts of {len(ds)}")
    v = ds.outputs["volume"][flag]
    ax[1].hist(np.log10(v[v > 0]), bins=60)
    ax[1].set(xlabel="log10 overlap volume (unit frame)", ylabel="count")
    ax[2].hist(ds.outputs["area"][flag], bins=60)
    ax[2].set(xlabel="contact area |S|")
    key = "normal" if ds.kind == "pp" else "point"
    for j, c in enumerate("xyz"):
        ax[3].hist(ds.outputs[key][flag][:, j], bins=60, histtype="step", label=c)
    ax[3].set(xlabel=f"{key} components")
    ax[3].legend()
    return save_figure(fig, png, dpi=110)
