"""The shallow sampler: near misses and contacts stratified by the exact lens depth. Each
stratum gets its equal share, every kept pose's label is manifold3d's, a plane's depth is the
drawn one, and a dataset made with it records its sampler, resumes to the same poses and refuses
to mix with the paper's."""

import numpy as np
import pytest

from jaxdem.data import generate_dataset, load_dataset, pb_bounds, pp_bounds
from jaxdem.data.dataset import compute_outputs, shallow_shard, shard_path
from jaxdem.data.sampling import (SHALLOW_BANDS, SHALLOW_VERSION, WINDOW, depth_strata,
                                  sample_pb_window, support)
from jaxdem.shapes import sand

SHAPE = sand(400)


def test_depth_strata():
    flag = np.array([False, True, True, True, True, True])
    depth = np.array([0.0, 0.001, 0.007, 0.015, 0.03, 0.2])
    np.testing.assert_array_equal(depth_strata(flag, depth / 2, np.ones(6)), [0, 1, 2, 3, 4, -1])


@pytest.mark.parametrize("kind", ["pp", "pb"])
def test_every_stratum_gets_its_share_with_exact_labels(kind):
    bounds = pp_bounds(SHAPE) if kind == "pp" else pb_bounds(SHAPE)
    x, out = shallow_shard(SHAPE, None, 1.0, kind, 7, 0, 250, bounds)
    k = depth_strata(out["flag"], out["volume"], out["area"])
    np.testing.assert_array_equal(np.bincount(k, minlength=len(SHALLOW_BANDS) + 1), 50)
    fresh = compute_outputs(SHAPE, kind, x[:40])
    for f in ("flag", "volume", "area"):
        np.testing.assert_allclose(out[f][:40], fresh[f], rtol=1e-12, atol=1e-15)


def test_plane_poses_have_the_drawn_depth():
    x = sample_pb_window(np.random.default_rng(1), 300, SHAPE.vertices, pb_bounds(SHAPE)[1])
    depth = support(SHAPE.vertices, x[:, :3]) - x[:, 3]
    assert WINDOW[0] - 1e-12 <= depth.min() and depth.max() <= WINDOW[1] + 1e-12
    np.testing.assert_array_equal(compute_outputs(SHAPE, "pb", x)["flag"], depth > 0)


def test_a_shallow_dataset_records_its_sampler_and_resumes(tmp_path):
    out = tmp_path / "shallow"
    kw = dict(workers=1, shard_size=100, progress=False)
    generate_dataset(SHAPE, "pp", 300, 5, out, sampler="shallow", **kw)
    first = load_dataset(out)
    assert first.meta["sampler_version"] == SHALLOW_VERSION
    np.testing.assert_array_equal(first.inputs[:100],
                                  shallow_shard(SHAPE, None, 1.0, "pp", 5, 0, 100,
                                                first.meta["bounds"])[0])
    shard_path(out, 1).unlink()
    generate_dataset(SHAPE, "pp", 300, 5, out, sampler="shallow", **kw)
    np.testing.assert_array_equal(load_dataset(out).inputs, first.inputs)
    with pytest.raises(ValueError, match="different dataset"):
        generate_dataset(SHAPE, "pp", 300, 5, out, **kw)
