"""ParaView output: particle meshes and walls per frame (.vtu by meshio) and a .pvd time series.

Each frame writes `particles_<k>.vtu` (every particle's triangles in the world frame, with cell
data `id`, `species` and `speed`) and `walls_<k>.vtu` (each present wall as a square patch
over the domain, with `wall` and `stress`). `series.pvd` lists both as parts 0 and 1 of every
timestep; ParaView opens it as one animated multiblock data set.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from ..analysis import world_vertices


def particle_mesh(shapes, species, d_eq, x, q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(points (P, 3), triangles (T, 3), particle index of each triangle) of all particles."""
    species, d_eq, x, q = (np.asarray(a) for a in (species, d_eq, x, q))
    pts, tris, owner, base = [], [], [], 0
    order = np.argsort(species, kind="stable")
    for s, shape in enumerate(shapes):
        sel = order[species[order] == s]
        if not len(sel):
            continue
        v = world_vertices(shape, 1.0, np.zeros((len(sel), 3)), q[sel]) * d_eq[sel, None, None] \
            + x[sel, None, :]
        nv, nf = len(shape.vertices), len(shape.faces)
        pts.append(v.reshape(-1, 3))
        tris.append((shape.faces[None] + (base + nv * np.arange(len(sel)))[:, None, None]).reshape(-1, 3))
        owner.append(np.repeat(sel, nf))
        base += nv * len(sel)
    return np.concatenate(pts), np.concatenate(tris), np.concatenate(owner)


def wall_patches(points, normals, half: float) -> tuple[np.ndarray, np.ndarray]:
    """(corners (4W, 3), quads (W, 4)): a square of side 2 half centred at each wall point."""
    corners = []
    for p, n in zip(np.asarray(points, float), np.asarray(normals, float)):
        a = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        a /= np.linalg.norm(a)
        b = np.cross(n, a)
        corners += [p + half * (sa * a + sb * b) for sa, sb in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return np.asarray(corners).reshape(-1, 3), np.arange(4 * len(normals)).reshape(-1, 4)


def _write(path: Path, mesh) -> None:
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")
    mesh.write(tmp)
    os.replace(tmp, path)


def write_frame(directory, k: int, shapes, species, d_eq, x, q, v, wall_x, wall_n, wall_on,
                wall_stress, half: float) -> list[str]:
    """Frame k's two files (atomically); returns their names."""
    import meshio

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    pts, tris, owner = particle_mesh(shapes, species, d_eq, x, q)
    speed = np.linalg.norm(np.asarray(v, float), axis=1)
    parts = meshio.Mesh(pts, [("triangle", tris)], cell_data={
        "id": [owner.astype(np.int32)], "species": [np.asarray(species)[owner].astype(np.int32)],
        "speed": [speed[owner]]})
    names = [f"particles_{k:05d}.vtu", f"walls_{k:05d}.vtu"]
    _write(d / names[0], parts)
    on = np.flatnonzero(np.asarray(wall_on) > 0)
    corners, quads = wall_patches(np.asarray(wall_x)[on], np.asarray(wall_n)[on], half)
    walls = meshio.Mesh(corners if len(on) else np.zeros((0, 3)),
                        [("quad", quads if len(on) else np.zeros((0, 4), int))],
                        cell_data={"wall": [on.astype(np.int32)],
                                   "stress": [np.asarray(wall_stress, float)[on]]})
    _write(d / names[1], walls)
    return names


def write_pvd(directory, frames: list[tuple[float, list[str]]], name: str = "series.pvd") -> Path:
    """The .pvd index of the (time, [particles file, walls file]) frames whose files are in
    `directory` (atomically; a run resumed in a clone, which keeps no frames, lists its own)."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    root = ET.Element("VTKFile", type="Collection", version="0.1")
    col = ET.SubElement(root, "Collection")
    for t, files in frames:
        if all((d / f).exists() for f in files):
            for part, f in enumerate(files):
                ET.SubElement(col, "DataSet", timestep=f"{t:.9g}", part=str(part), file=f)
    path = d / name
    tmp = path.with_name(f".{name}.tmp")
    ET.ElementTree(root).write(tmp, xml_declaration=True)
    os.replace(tmp, path)
    return path
