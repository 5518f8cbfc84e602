"""Datasets: the paper's sampling ranges, reproducibility, atomic shards, resume, CLI errors."""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxdem.cli import main
from jaxdem.data import (SAMPLER_VERSION, generate_dataset, load_dataset, pb_bounds, pp_bounds,
                         sample_pp)
from jaxdem.data.dataset import shard_path
from jaxdem.data.sampling import shard_rng
from jaxdem.shapes import sand

ROOT = Path(__file__).resolve().parents[1]
ARGS = ["dataset", "--shape", "sand", "--n-vertices", "400", "--quiet"]


def test_sampling_follows_paper_bounds():
    s = sand(400, seed=0)
    lo, hi = pp_bounds(s)
    assert lo == pytest.approx(1.8 * s.r_inner) and hi == pytest.approx(2 * s.r_bound)
    x = sample_pp(shard_rng(0, "pp", 0), 20000, lo, hi)
    r = np.linalg.norm(x[:, :3], axis=1)
    assert r.min() >= lo and r.max() <= hi
    assert abs(np.mean(r) - 0.5 * (lo + hi)) < 0.01 * (hi - lo) * 3  # uniform in r
    d = x[:, :3] / r[:, None]
    assert np.abs(d.mean(axis=0)).max() < 0.03  # isotropic directions
    q = x[:, 3:]
    assert np.allclose(np.linalg.norm(q, axis=1), 1) and np.all(q[:, 0] >= 0)
    assert pb_bounds(s) == pytest.approx((0.9 * s.r_inner, s.r_bound))


def test_dataset_contents_and_reproducibility(tmp_path, capsys):
    a, b, c = tmp_path / "a", tmp_path / "b", tmp_path / "c"
    assert main(ARGS + ["--kind", "pp", "--samples", "600", "--seed", "7", "--out", str(a),
                        "--shard-size", "200", "--workers", "2", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert 0.2 < summary["contact_fraction"] < 0.9
    assert summary["samples_per_s"] > 0
    assert main(ARGS + ["--kind", "pp", "--samples", "600", "--seed", "7", "--out", str(b),
                        "--shard-size", "200", "--workers", "1"]) == 0
    assert main(ARGS + ["--kind", "pp", "--samples", "600", "--seed", "8", "--out", str(c),
                        "--shard-size", "200", "--workers", "1"]) == 0
    da, db, dc = load_dataset(a), load_dataset(b), load_dataset(c)
    meta = da.meta
    assert meta["shape_hash"] == sand(400, seed=0).hash and meta["n_vertices"] == sand(400).n_vertices
    assert meta["kind"] == "pp" and meta["seed"] == 7 and meta["sampler_version"] == SAMPLER_VERSION
    assert meta["input_names"] == ["x", "y", "z", "qw", "qx", "qy", "qz"]
    assert "normal" in meta["output_names"] and len(da) == 600
    np.testing.assert_array_equal(da.inputs, db.inputs)  # workers do not change the result
    np.testing.assert_array_equal(da.outputs["S"], db.outputs["S"])
    assert not np.array_equal(da.inputs, dc.inputs)
    assert np.array_equal(da.outputs["flag"], da.outputs["volume"] > 0)
    assert da.shape.hash == meta["shape_hash"]
    assert not list(a.glob(".*tmp*"))
    lo, hi = meta["bounds"]
    r = np.linalg.norm(da.inputs[:, :3], axis=1)
    assert r.min() >= lo and r.max() <= hi


def test_pb_dataset(tmp_path):
    out = tmp_path / "pb"
    assert main(ARGS + ["--kind", "pb", "--samples", "300", "--seed", "1", "--out", str(out),
                        "--shard-size", "100", "--workers", "2"]) == 0
    ds = load_dataset(out)
    assert ds.inputs.shape == (300, 4)
    f = ds.outputs["flag"]
    assert 0.2 < f.mean() < 0.95
    np.testing.assert_allclose(ds.outputs["normal"][f], ds.inputs[f, :3], atol=1e-9)


def _run(out, samples, shard, workers=1):
    cmd = [sys.executable, str(ROOT / "training" / "generate_dataset.py"), "--shape", "sand",
           "--kind", "pp", "--samples", str(samples), "--seed", "3", "--out", str(out),
           "--shard-size", str(shard), "--workers", str(workers), "--quiet"]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


@pytest.mark.slow
def test_killed_run_resumes_to_the_uninterrupted_result(tmp_path):
    ref, cut = tmp_path / "ref", tmp_path / "cut"
    samples, shard = 6000, 250
    p = _run(cut, samples, shard)
    t0 = time.time()
    while len(list(cut.glob("shard_*.npz"))) < 3 and time.time() - t0 < 120:
        time.sleep(0.01)
    p.send_signal(signal.SIGKILL)
    p.wait()
    n_before = len(list(cut.glob("shard_*.npz")))
    assert 3 <= n_before < samples // shard  # really stopped in the middle
    assert _run(cut, samples, shard, workers=2).wait() == 0
    assert _run(ref, samples, shard, workers=2).wait() == 0
    a, b = load_dataset(cut), load_dataset(ref)
    np.testing.assert_array_equal(a.inputs, b.inputs)
    for k in ("volume", "S", "G", "point"):
        np.testing.assert_array_equal(a.outputs[k], b.outputs[k])
    assert not list(cut.glob(".*tmp*"))


def test_a_dataset_resumes_with_its_stored_mesh_when_the_shape_is_rebuilt(tmp_path, rebuilt):
    """A resume under another numpy/trimesh (shape hash flipped by rounding noise) carries on with
    the mesh the samples were made with; a really different mesh is still refused."""
    s = sand(400, seed=0)
    kw = dict(workers=1, shard_size=100, progress=False)
    generate_dataset(s, "pb", 200, 3, tmp_path, **kw)
    first = load_dataset(tmp_path)
    shard_path(tmp_path, 1).unlink()
    generate_dataset(rebuilt(s), "pb", 200, 3, tmp_path, **kw)
    again = load_dataset(tmp_path)
    assert again.meta["shape_hash"] == s.hash and again.shape.hash == s.hash
    np.testing.assert_array_equal(again.outputs["volume"], first.outputs["volume"])
    with pytest.raises(ValueError, match="differs in shape_hash"):
        generate_dataset(rebuilt(s, shift=1e-6), "pb", 200, 3, tmp_path, **kw)


def _err(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    return code, err


@pytest.mark.parametrize("argv,needle", [
    (["--kind", "pp", "--samples", "-5", "--seed", "0"], "--samples must be positive"),
    (["--kind", "pp", "--samples", "ten", "--seed", "0"], "must be an integer"),
    (["--kind", "xx", "--samples", "5", "--seed", "0"], "invalid choice"),
])
def test_bad_arguments_give_one_line_and_code_2(tmp_path, capsys, argv, needle):
    code, err = _err(capsys, ARGS + argv + ["--out", str(tmp_path / "o")])
    assert code == 2 and len(err) == 1 and err[0].startswith("jaxdem: error:") and needle in err[0]


def test_bad_shapes_and_files(tmp_path, capsys):
    base = ["dataset", "--kind", "pp", "--samples", "5", "--seed", "0", "--out", str(tmp_path / "o")]
    code, err = _err(capsys, base + ["--shape", "banana"])
    assert code == 2 and len(err) == 1 and "unknown shape 'banana'" in err[0]
    code, err = _err(capsys, base + ["--shape", str(tmp_path / "nope.stl")])
    assert code == 2 and len(err) == 1 and "does not exist" in err[0]
    junk = tmp_path / "junk.stl"
    junk.write_bytes(b"\x00garbage")
    code, err = _err(capsys, base + ["--shape", str(junk)])
    assert code == 2 and len(err) == 1
    code, err = _err(capsys, base + ["--shape", "sand", "--n-vertices", "20"])
    assert code == 2 and "n_vertices" in err[0]


def test_refuses_to_mix_datasets(tmp_path, capsys):
    out = tmp_path / "d"
    assert main(ARGS + ["--kind", "pb", "--samples", "50", "--seed", "0", "--out", str(out)]) == 0
    code, err = _err(capsys, ARGS + ["--kind", "pb", "--samples", "50", "--seed", "1", "--out", str(out)])
    assert code == 2 and "different dataset" in err[0] and "seed" in err[0]


def test_console_script_exit_code(tmp_path):
    exe = Path(sys.executable).with_name("jaxdem")
    r = subprocess.run([str(exe), "dataset", "--shape", "sand", "--kind", "pp", "--samples", "0",
                        "--seed", "0", "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
