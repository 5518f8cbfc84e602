import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")


@pytest.fixture
def rebuilt():
    """A copy of a shape as another numpy/trimesh rebuilds it: one vertex moved by under 1e-9
    (MESH_ATOL) across a rounding boundary of the content hash, so the hash differs."""
    from jaxdem.shapes import Shape

    def make(shape, shift: float = 0.0):
        v = shape.vertices.copy()
        x, r = v[0, 0], round(v[0, 0], 9)
        side = 1.0 if x >= r else -1.0
        v[0, 0] = r + side * (0.5e-9 + 1e-12) + shift  # just past the next rounding boundary
        out = Shape(v, shape.faces.copy(), shape.name, dict(shape.params))
        assert out.hash != shape.hash and abs(v[0, 0] - x) <= 1e-9 + abs(shift)
        return out

    return make


@pytest.fixture(scope="session")
def quick_run():
    """`jaxdem run SCENE --preset quick --out DIR ARGS...` -> (DIR, its metrics)."""
    import json

    from jaxdem.cli import main

    def run(scene: str, out, *args: str):
        assert main(["run", scene, "--preset", "quick", "--out", str(out), *args]) == 0
        return out, json.loads((out / "metrics.json").read_text())

    return run
