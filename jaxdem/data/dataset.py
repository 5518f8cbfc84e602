"""Sharded contact datasets: generation over worker processes, atomic shards, resume, loading.

Layout of a dataset directory:
    meta.json          shape hash and description, kind, seed, sampler version, feature names,
                       sampling bounds, sample and shard counts
    shape.npz          the canonical mesh the samples were made with (the object A)
    shape_b.npz        pp between two shapes: the cue B's mesh (size d_B / d_A = meta scale_b)
    shard_00000.npz    inputs (n, k) and one array per output field, written atomically

Shard k depends only on (seed, kind, k) (and, for a boundary-guided dataset, on the guide nets),
so a killed run resumes by making the missing shards and the result equals an uninterrupted run,
whatever the number of workers.

Boundary-guided datasets (`guide=` nets): candidates come from the paper's sampler and only those
the guide's classifier is unsure about (band < p(contact) < 1 - band) are kept and computed
exactly. They densify training data where the contact flag flips and contacts are tiny, the
poses the paper's uniform sampler covers thinly; the conditional label distribution is unchanged.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
from numpy.typing import NDArray

from ..geometry.exact import FIELDS, _kernel, _pose_matrices, default_workers, mp_context
from ..shapes import Shape
from .sampling import (INPUTS, KINDS, SAMPLER_VERSION, SHALLOW_BANDS, SHALLOW_VERSION,
                       depth_strata, pb_bounds, pp_bounds, sample_pb, sample_pb_window, sample_pp,
                       sample_pp_window, shard_rng)

OUTPUT_COLUMNS = {
    "flag": ["flag"], "volume": ["volume"], "area": ["area"],
    "point": ["point_x", "point_y", "point_z"], "normal": ["normal_x", "normal_y", "normal_z"],
    "centroid": ["centroid_x", "centroid_y", "centroid_z"],
    "S": ["S_x", "S_y", "S_z"], "G": ["G_x", "G_y", "G_z"],
}


def _atomic_write(path: Path, write) -> None:
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    with open(tmp, "wb") as fh:
        write(fh)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def _write_json(path: Path, obj: dict) -> None:
    _atomic_write(path, lambda fh: fh.write(json.dumps(obj, indent=1, sort_keys=True).encode()))


def shard_path(out: Path, index: int) -> Path:
    return out / f"shard_{index:05d}.npz"


def _shard_sizes(samples: int, shard_size: int) -> list[int]:
    full, rest = divmod(samples, shard_size)
    return [shard_size] * full + ([rest] if rest else [])


def compute_outputs(shape: Shape, kind: str, inputs: NDArray, shape_b: Shape | None = None,
                    scale_b: float = 1.0) -> dict[str, NDArray]:
    """Exact contact fields for sampled inputs, in this process (pp: cue B = shape_b scaled by
    scale_b, default a copy of A)."""
    k = _kernel(shape, shape_b, float(scale_b))
    if kind == "pp":
        rows = [k.pair(m) for m in _pose_matrices(inputs[:, :3], inputs[:, 3:7])]
    else:
        rows = [k.plane(x[:3], x[3]) for x in inputs]
    cols = list(zip(*rows))
    return {name: np.asarray(c, dtype=bool if name == "flag" else np.float64)
            for name, c in zip(FIELDS, cols)}


def _paper_inputs(kind: str, seed: int, index: int, n: int, bounds) -> NDArray:
    return (sample_pp if kind == "pp" else sample_pb)(shard_rng(seed, kind, index), n, *bounds)


def guided_inputs(guide, kind: str, seed: int, index: int, n: int, bounds, band: float) -> NDArray:
    """n paper-sampler poses on which the guide's classifier is unsure, drawn deterministically."""
    import jax
    import jax.numpy as jnp

    net = guide._net(kind)
    prob = jax.jit(lambda x: net.predict(net.features(x))["flag"])
    rng, kept, got = shard_rng(seed, kind, index), [], 0
    for _ in range(1000):
        x = (sample_pp if kind == "pp" else sample_pb)(rng, 20 * n, *bounds)
        p = np.asarray(prob(jnp.asarray(x, jnp.float32)))
        kept.append(x[(p > band) & (p < 1 - band)])
        got += len(kept[-1])
        if got >= n:
            return np.concatenate(kept)[:n]
    raise ValueError(f"the guide nets are unsure on only {got} of {20000 * n} candidates: widen "
                     f"the band (now {band}) or use the paper's sampler")


def shallow_shard(shape: Shape, shape_b: Shape | None, scale_b: float, kind: str, seed: int,
                  index: int, n: int, bounds, rounds: int = 100) -> tuple[NDArray, dict]:
    """(inputs, outputs) of n poses of the shallow sampler for shard `index`: candidates near
    touch (`sampling.sample_pp_window`, `sample_pb_window`) labelled by manifold3d, kept in
    drawing order until each stratum (misses, then each depth band) holds its equal share."""
    rng = shard_rng(seed, kind, index)
    strata = len(SHALLOW_BANDS) + 1
    quota = np.full(strata, n // strata) + (np.arange(strata) < n % strata)
    kept_in, kept_out = [], []
    for _ in range(rounds):
        if kind == "pb":
            x = sample_pb_window(rng, 2 * n, shape.vertices, bounds[1])
        else:
            x = sample_pp_window(rng, 2 * n, shape.vertices, scale_b * (shape_b or shape).vertices,
                                 bounds[1])
        out = compute_outputs(shape, kind, x, shape_b, scale_b)
        k = depth_strata(out["flag"], out["volume"], out["area"])
        take = np.zeros(len(x), bool)
        for j in range(strata):
            at = np.flatnonzero(k == j)[:quota[j]]
            take[at], quota[j] = True, quota[j] - len(at)
        kept_in.append(x[take])
        kept_out.append({f: v[take] for f, v in out.items()})
        if not quota.any():
            return np.concatenate(kept_in), {f: np.concatenate([o[f] for o in kept_out])
                                             for f in FIELDS}
    raise ValueError(f"the shallow sampler filled only {n - quota.sum()} of {n} poses in "
                     f"{rounds} rounds (short of {quota.tolist()} per stratum): this shape's "
                     "contacts rarely reach those depths near touch; use the paper sampler")


def _make_shard(job: tuple) -> tuple[int, int, int]:
    """Worker: compute and atomically write shard `index`; returns (index, n, contacts).
    `source`: None (the paper's sampler), the poses to label (guided), or "shallow" (the
    shallow sampler, which labels as it selects)."""
    shape, shape_b, scale_b, kind, seed, index, n, bounds, out, source = job
    if isinstance(source, str):
        inputs, outputs = shallow_shard(shape, shape_b, scale_b, kind, seed, index, n, bounds)
    else:
        inputs = _paper_inputs(kind, seed, index, n, bounds) if source is None else source
        outputs = compute_outputs(shape, kind, inputs, shape_b, scale_b)
    _atomic_write(shard_path(Path(out), index),
                  lambda fh: np.savez(fh, inputs=inputs, **outputs))
    return index, n, int(outputs["flag"].sum())


def _shard_ok(path: Path, n: int) -> bool:
    try:
        with np.load(path) as z:
            return z["inputs"].shape[0] == n and all(f in z for f in FIELDS)
    except Exception:  # truncated or foreign file: remake it
        return False


def _meta(shape: Shape, kind: str, samples: int, seed: int, shard_size: int,
          guide: dict | None, shape_b: Shape | None = None, scale_b: float = 1.0,
          sampler: str = "paper") -> dict[str, Any]:
    bounds = pp_bounds(shape, shape_b, scale_b) if kind == "pp" else pb_bounds(shape)
    version = SHALLOW_VERSION if sampler == "shallow" else \
        SAMPLER_VERSION if guide is None else GUIDED_VERSION
    return {
        "format": "jaxdem-contact-dataset/1", "kind": kind, "seed": int(seed),
        "samples": int(samples), "shard_size": int(shard_size),
        "sampler_version": version, "guide": guide,
        "shape_hash": shape.hash, "n_vertices": shape.n_vertices, "shape": shape.describe(),
        "input_names": INPUTS[kind], "output_names": OUTPUT_COLUMNS, "bounds": list(bounds),
        "frame": "object particle canonical frame, unit size (d_eq = 1)",
        "shape_b_hash": None if shape_b is None else shape_b.hash, "scale_b": float(scale_b),
        "shape_b": None if shape_b is None else shape_b.describe(),
    }


_IDENTITY_KEYS = ("format", "kind", "seed", "shard_size", "sampler_version", "shape_hash", "guide",
                  "shape_b_hash", "scale_b")
GUIDED_VERSION = f"{SAMPLER_VERSION}+boundary-guided/v1"


def _stored(path: Path, shape: Shape) -> Shape:
    """The mesh stored at `path` if it is `shape` up to rounding noise, else `shape`."""
    if path.is_file():
        kept = Shape.load(path)
        if kept.same_mesh(shape):
            return kept
    return shape


def generate_dataset(shape: Shape, kind: str, samples: int, seed: int, out: str | Path,
                     workers: int | None = None, shard_size: int = 5000,
                     progress: bool = True, guide=None, band: float = 0.02,
                     shape_b: Shape | None = None, scale_b: float = 1.0,
                     sampler: str = "paper") -> dict[str, Any]:
    """Make (or resume) a dataset; returns a summary (contact fraction, ranges, samples/s).

    `sampler`: "paper" (Sec. 2.5) or "shallow" (near misses and contacts stratified by lens
    depth, `sampling.SHALLOW_BANDS`: where dense states live).
    `guide`: ContactNets of this pair; keep only poses its classifier is unsure about.
    `shape_b`, `scale_b`: pp between two species, the cue B of shape_b (default a copy of A) at
    size d_B / d_A = scale_b; poses stay in A's unit frame.
    """
    if kind not in KINDS:
        raise ValueError(f"unknown kind {kind!r}: use 'pp' (particle-particle) or 'pb' (boundary)")
    if sampler not in ("paper", "shallow"):
        raise ValueError(f"unknown sampler {sampler!r}: use 'paper' or 'shallow'")
    if sampler == "shallow" and guide is not None:
        raise ValueError("a guide selects among the paper sampler's poses: leave it out with "
                         "the shallow sampler")
    if samples <= 0 or shard_size <= 0:
        raise ValueError(f"samples ({samples}) and shard size ({shard_size}) must be positive")
    if not scale_b > 0:
        raise ValueError(f"scale_b = d_B / d_A must be positive, got {scale_b}")
    if kind == "pb" and (shape_b is not None or scale_b != 1.0):
        raise ValueError("a second shape or size applies to pair (pp) data only: a wall has neither")
    if shape_b is not None and shape_b.same_mesh(shape):
        shape_b = None  # one shape at two sizes
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    if guide is not None:
        guide.check_pair(shape, shape_b, scale_b)
    guide_id = None if guide is None else {"nets": guide.digest(), "band": float(band)}
    old = out / "meta.json"
    if old.exists():  # resume with the meshes the samples were made with (a rebuilt shape may
        # differ by rounding noise, see Shape.same_mesh)
        shape = _stored(out / "shape.npz", shape)
        shape_b = None if shape_b is None else _stored(out / "shape_b.npz", shape_b)
    meta = _meta(shape, kind, samples, seed, shard_size, guide_id, shape_b, scale_b, sampler)
    if old.exists():
        prev = {"shape_b_hash": None, "scale_b": 1.0, **json.loads(old.read_text())}
        diff = [k for k in _IDENTITY_KEYS if prev.get(k) != meta[k]]
        if diff:
            raise ValueError(f"{out} already holds a different dataset (differs in {', '.join(diff)}): "
                             "choose another --out or delete the directory")
    for stale in out.glob(".shard_*.tmp-*"):
        stale.unlink()  # leftovers of a killed run
    _write_json(old, meta)
    if not (out / "shape.npz").exists():
        _atomic_write(out / "shape.npz", shape.save)
    if shape_b is not None and not (out / "shape_b.npz").exists():
        _atomic_write(out / "shape_b.npz", shape_b.save)

    sizes = _shard_sizes(samples, shard_size)
    todo = [(i, n) for i, n in enumerate(sizes) if not _shard_ok(shard_path(out, i), n)]
    for extra in sorted(out.glob("shard_*.npz"))[len(sizes):]:
        extra.unlink()  # the dataset was made larger before
    done = samples - sum(n for _, n in todo)
    def source(i: int, n: int):
        if sampler == "shallow":
            return "shallow"
        return None if guide is None else guided_inputs(guide, kind, seed, i, n, meta["bounds"],
                                                        band)

    jobs = [(shape, shape_b, float(scale_b), kind, seed, i, n, meta["bounds"], str(out),
             source(i, n)) for i, n in todo]
    w = max(1, min(default_workers() if workers is None else int(workers), len(jobs)))
    t0 = time.perf_counter()
    _run_jobs(jobs, w, samples, done, progress)
    seconds = time.perf_counter() - t0
    summary = summarize(load_dataset(out))
    summary.update(new_samples=samples - done, seconds=seconds, workers=w,
                   samples_per_s=(samples - done) / seconds if samples > done else float("nan"))
    return summary


def _run_jobs(jobs: list[tuple], workers: int, total: int, done: int, progress: bool) -> None:
    from tqdm import tqdm

    bar = tqdm(total=total, initial=done, unit="samples", disable=not progress, smoothing=0.1)
    if workers <= 1:
        for job in jobs:
            bar.update(_make_shard(job)[1])
    else:
        with mp_context().Pool(workers) as pool:
            for _, n, _ in pool.imap_unordered(_make_shard, jobs):
                bar.update(n)
    bar.close()


@dataclass(frozen=True)
class Dataset:
    """A loaded dataset: metadata, inputs (N, k) and output fields (flag, volume, ...)."""

    meta: dict[str, Any]
    inputs: NDArray[np.float64]
    outputs: dict[str, NDArray]
    path: Path

    @property
    def kind(self) -> str:
        return self.meta["kind"]

    @property
    def shape(self) -> Shape:
        return Shape.load(self.path / "shape.npz")

    @property
    def shape_b(self) -> Shape | None:
        """The cue's shape of pair data between two shapes (None: a copy of `shape`)."""
        return Shape.load(self.path / "shape_b.npz") if self.meta.get("shape_b_hash") else None

    @property
    def scale_b(self) -> float:
        """d_B / d_A of pair data (1 for one size)."""
        return float(self.meta.get("scale_b", 1.0))

    def pair_key(self) -> tuple[str, str, float]:
        """(shape A, shape B, d_B / d_A) hashes: what nets trained on this data apply to."""
        return (self.meta["shape_hash"], self.meta.get("shape_b_hash") or self.meta["shape_hash"],
                self.scale_b)

    def same_shapes(self, other: "Dataset") -> bool:
        """Same kind, meshes (`Shape.same_mesh`) and size ratio: the two may be combined."""
        a, b = self.shape, other.shape
        return (self.kind == other.kind and a.same_mesh(b)
                and (self.shape_b or a).same_mesh(other.shape_b or b)
                and abs(self.scale_b - other.scale_b) <= 1e-6 * self.scale_b)

    def __len__(self) -> int:
        return len(self.inputs)


def iter_shards(path: str | Path) -> Iterator[dict[str, NDArray]]:
    path = Path(path)
    meta = json.loads((path / "meta.json").read_text())
    for i, n in enumerate(_shard_sizes(meta["samples"], meta["shard_size"])):
        p = shard_path(path, i)
        if not _shard_ok(p, n):
            raise ValueError(f"{p} is missing or incomplete: rerun the same `jaxdem dataset` "
                             "command to resume")
        with np.load(p) as z:
            yield {k: z[k] for k in z.files}


def load_dataset(path: str | Path) -> Dataset:
    """Load every shard of a dataset directory into memory."""
    path = Path(path)
    if not (path / "meta.json").is_file():
        raise ValueError(f"{path} is not a jaxdem dataset (no meta.json)")
    meta = json.loads((path / "meta.json").read_text())
    shards = list(iter_shards(path))
    inputs = np.concatenate([s["inputs"] for s in shards])
    outputs = {f: np.concatenate([s[f] for s in shards]) for f in FIELDS}
    return Dataset(meta, inputs, outputs, path)


def concat_datasets(datasets: list[Dataset]) -> Dataset:
    """One training set from several datasets of the same shape and kind (e.g. paper-sampler plus
    boundary-guided); meta is the first's, with `parts` describing each."""
    first = datasets[0]
    for d in datasets[1:]:
        if not d.same_shapes(first):
            raise ValueError(f"{d.path} holds {d.kind} data for shapes {d.pair_key()}, "
                             f"{first.path} {first.kind} for {first.pair_key()}: "
                             "combine only datasets of one shape (pair, size ratio) and kind")
    if len(datasets) == 1:
        return first
    parts = [{k: d.meta.get(k) for k in ("seed", "samples", "sampler_version", "guide")}
             for d in datasets]
    meta = {**first.meta, "samples": sum(len(d) for d in datasets), "parts": parts,
            "sampler_version": "+".join(sorted({d.meta["sampler_version"] for d in datasets}))}
    return Dataset(meta, np.concatenate([d.inputs for d in datasets]),
                   {f: np.concatenate([d.outputs[f] for d in datasets]) for f in FIELDS}, first.path)


def summarize(ds: Dataset) -> dict[str, Any]:
    """Contact fraction and feature ranges over the contacts (what the nets must learn)."""
    flag = ds.outputs["flag"]
    ranges = {}
    for name, cols in OUTPUT_COLUMNS.items():
        if name == "flag":
            continue
        x = ds.outputs[name][flag].reshape(int(flag.sum()), -1)
        for j, col in enumerate(cols):
            ranges[col] = [float(x[:, j].min()), float(x[:, j].max())] if len(x) else [0.0, 0.0]
    return {"path": str(ds.path), "kind": ds.kind, "samples": len(ds), "shape": ds.meta["shape"]["name"],
            "n_vertices": ds.meta["n_vertices"], "shape_hash": ds.meta["shape_hash"],
            "shape_b": (ds.meta.get("shape_b") or {}).get("name"), "scale_b": ds.scale_b,
            "contact_fraction": float(flag.mean()), "ranges": ranges}
