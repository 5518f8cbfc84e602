"""The README's Python blocks run as written: all of them, in order, in one fresh process (a
reader pastes them one after another), in an empty folder."""

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"

pytestmark = [pytest.mark.timeout(1500), pytest.mark.slow]


def blocks() -> list[str]:
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def test_the_readme_has_a_quickstart_and_its_blocks_run_as_written(tmp_path):
    """Every ```python block, joined in order, runs without error; the quickstart leaves its
    plot, the shapes block reads the mesh file it wrote, the checkpoint block its checkpoint."""
    code = blocks()
    assert len(code) >= 5 and "Simulation(" in code[0] and "savefig" in code[0]
    script = "\n\n".join(code)
    out = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True,
                         text=True, timeout=1400,
                         env={**os.environ, "MPLBACKEND": "Agg", "JAX_PLATFORMS": "cpu"})
    assert out.returncode == 0, out.stderr[-4000:]
    assert (tmp_path / "settling.png").stat().st_size > 10_000
    assert (tmp_path / "scan.stl").exists() and (tmp_path / "ck").exists()
