"""Contact of convex meshes by GJK: the verdict equals manifold3d's on poses around contact, and
nets that detect by hull ask it where their classifier is unsure, in evaluation and in a run."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxdem.contact.convex import hull_vertices, overlaps
from jaxdem.data.sampling import pp_bounds, sample_pp
from jaxdem.geometry.exact import exact_pair_contacts
from jaxdem.nets import ContactNets, detecting_by_hull, pretrained
from jaxdem.nets.model import HULL_SURE
from jaxdem.quaternions import quat_to_matrix
from jaxdem.shapes import Shape, ellipsoid, sand, sphere


def _hull(shape, name: str):
    """The convex hull of a mesh as a shape (a remeshed ellipsoid has dents of 1e-5)."""
    h = shape.mesh.convex_hull
    return Shape.from_mesh(np.asarray(h.vertices), np.asarray(h.faces), name)


def _poses(shape_a, shape_b, scale_b: float, n: int, seed: int) -> np.ndarray:
    lo, hi = pp_bounds(shape_a, shape_b, scale_b)
    return sample_pp(np.random.default_rng(seed), n, lo, hi)


def _gjk(shape_a, shape_b, scale_b: float, x: np.ndarray) -> np.ndarray:
    with jax.enable_x64(True):
        q = jnp.asarray(x[:, 3:7])
        rot = quat_to_matrix(q / jnp.linalg.norm(q, axis=-1, keepdims=True))
        va = jnp.asarray(hull_vertices(shape_a), jnp.float64)
        vb = jnp.asarray(hull_vertices(shape_b, scale_b), jnp.float64)
        return np.asarray(jax.jit(overlaps)(jnp.asarray(x[:, :3]), rot, va, vb))


@pytest.mark.slow
@pytest.mark.parametrize("pair", ["sphere", "ellipsoids"])
def test_gjk_verdict_equals_manifold3d_around_contact(pair):
    """On poses of the paper's sampler (centre distances between the inner- and bounding-sphere
    tangencies, where contact turns on the facets) GJK and the mesh Boolean agree pose by pose:
    two spheres, and an ellipsoid against a smaller, other one."""
    a, b, s = ((sphere(400), sphere(400), 1.0) if pair == "sphere" else
               (_hull(ellipsoid(1.0, 0.8, 0.6, 200), "a"), _hull(ellipsoid(1.0, 0.9, 0.5, 150), "b"),
                0.7))
    x = _poses(a, b, s, 600, 3)
    truth = exact_pair_contacts(a, b, x[:, :3], x[:, 3:7], s, workers=1).flag
    assert 0.05 < truth.mean() < 0.995  # both verdicts are exercised
    np.testing.assert_array_equal(_gjk(a, b, s, x), truth)


def test_gjk_is_refused_for_a_mesh_that_is_not_convex():
    with pytest.raises(ValueError, match="not convex.*detect='classifier'"):
        hull_vertices(sand(400, seed=0))
    with pytest.raises(ValueError, match="not convex"):
        detecting_by_hull(pretrained("sand"))


@pytest.fixture(scope="module")
def hull_nets(tmp_path_factory):
    """The shipped sphere nets detecting by hull, saved and loaded back."""
    path = tmp_path_factory.mktemp("hull") / "nets"
    detecting_by_hull(pretrained("sphere")).save(path)
    return ContactNets.load(path)


@pytest.mark.slow
def test_hull_nets_ask_gjk_exactly_where_the_classifier_is_unsure(hull_nets):
    """The classifier's verdict where it is sure, GJK's elsewhere; more accurate than the
    classifier alone on the same poses, and exact on the unsure ones."""
    s = sphere(400)
    x = _poses(s, s, 1.0, 3000, 11)
    truth = exact_pair_contacts(s, s, x[:, :3], x[:, 3:7], workers=1).flag
    with jax.enable_x64(True):
        pos, quat = jnp.asarray(x[:, :3], jnp.float32), jnp.asarray(x[:, 3:7], jnp.float32)
        p_cls = np.asarray(pretrained("sphere").predict_pair(pos, quat)["flag"])
        p_hull = np.asarray(hull_nets.predict_pair(pos, quat)["flag"])
    unsure = np.abs(p_cls - 0.5) < HULL_SURE - 0.5
    assert 0 < unsure.sum() < 0.1 * len(x)
    np.testing.assert_array_equal(p_hull[~unsure], p_cls[~unsure])
    np.testing.assert_array_equal(p_hull[unsure] > 0.5, truth[unsure])
    wrong_cls, wrong_hull = np.sum((p_cls > 0.5) != truth), np.sum((p_hull > 0.5) != truth)
    assert wrong_hull < wrong_cls and wrong_hull <= 1


@pytest.mark.slow
def test_a_run_with_hull_nets_flags_the_contacts_gjk_finds(hull_nets):
    """In the backend the unsure candidates go through GJK in their own buffer: flagged rows are
    the classifier's sure contacts and GJK's overlaps among the unsure, nothing else."""
    from jaxdem.contact.neural import pair_buffers, pair_kind

    s = sphere(400)
    x = _poses(s, s, 1.0, 400, 5)
    net = hull_nets.nets["pp"]
    assert pair_buffers(net) == ("candidates", "contacts", "hull")
    with jax.enable_x64(True):
        n = len(x)
        gdef, params = nnx.split(net)
        zero, ident = jnp.zeros((n, 3)), jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1))
        xb, qb = jnp.asarray(x[:, :3]), jnp.asarray(x[:, 3:7])
        out, src, live, unsure, (_, nk, nh) = pair_kind(gdef, params, zero, ident, xb, qb,
                                                        jnp.ones(n), jnp.ones(n, bool),
                                                        jnp.zeros(n, bool), (n, n, n))
        pred = net.predict(net.features(jnp.asarray(x, jnp.float32)))
    expect = (np.asarray(pred["flag"]) > 0.5) & (np.asarray(pred["volume"]) > 0)
    rows = np.asarray(out["flag"])
    assert 0 < int(nh) < int(nk) and not np.asarray(unsure).any()
    np.testing.assert_array_equal(np.sort(np.asarray(src)[rows]), np.nonzero(expect)[0])
