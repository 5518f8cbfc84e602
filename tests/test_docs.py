"""`make docs`: pdoc builds the API reference from the docstrings, a page per module with the
docstrings of its public names."""

import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.slow
ROOT = Path(__file__).resolve().parents[1]


def test_the_api_reference_builds_with_a_page_per_module(tmp_path):
    res = subprocess.run(["make", "-s", "docs", f"API_OUT={tmp_path}", f"PY={sys.executable}"],
                         cwd=ROOT, text=True, capture_output=True)
    assert res.returncode == 0, res.stderr[-2000:]
    assert f"API reference: {tmp_path}/index.html" in res.stdout
    modules = [p.relative_to(ROOT).with_suffix("") for p in (ROOT / "jaxdem").rglob("*.py")
               if p.name != "__init__.py"]
    missing = [str(m) for m in modules if not (tmp_path / m).with_suffix(".html").exists()]
    assert not missing
    page = (tmp_path / "jaxdem" / "engine" / "runner.html").read_text()
    assert "Simulation" in page and "checkpoint" in page
