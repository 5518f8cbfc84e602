"""The shipped nets: present, small, for the library's shapes, and accurate on fresh exact data."""

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.data import generate_dataset, load_dataset
from jaxdem.nets import available_pretrained, evaluate, pretrained
from jaxdem.nets.bundle import PRETRAINED_DIR
from jaxdem.rotations import quat_conj, quat_to_matrix
from jaxdem.shapes import bolt, sand, sphere

SHAPES = {"sphere": lambda: sphere(400), "sand": lambda: sand(400, seed=0), "bolt": lambda: bolt(1000),
          "sphere-hull": lambda: sphere(400),  # the sphere nets, GJK deciding their unsure poses
          "sand-fast": lambda: sand(400, seed=0),  # smaller nets for the same grain
          "sand-potential": lambda: sand(400, seed=0),  # the energy-conserving pp model
          "sand-patch": lambda: sand(400, seed=0),  # patch regressors for states at rest
          "sand-fast-patch": lambda: sand(400, seed=0),
          "sand-quad": lambda: sand(400, seed=0),  # regressors correcting the ray quadrature
          "sand-fast-quad": lambda: sand(400, seed=0),
          "bolt-wide": lambda: bolt(1000)}  # the bolt's regressor twice as wide
CLIPPED = {"sand-quad", "sand-fast-quad"}  # no wall model: the scenes clip walls exactly
# Bounds on 2,000 fresh pp / 1,000 pb samples: the full-size test set's metrics (docs/BENCHMARKS.md)
# minus a few standard errors of a sample this small.
FLOORS = {"sphere": {"pp": (99.0, 3e-3), "pb": (99.2, 1.5e-3)},
          "sphere-hull": {"pp": (99.8, 3e-3), "pb": (99.2, 1.5e-3)},
          "sand": {"pp": (98.4, 1.0e-2), "pb": (99.5, 1.5e-3)},
          "bolt": {"pp": (98.0, 2.5e-2), "pb": (99.5, 2e-3)},
          "sand-fast": {"pp": (98.4, 1.8e-2), "pb": (99.5, 4e-3)},
          "sand-potential": {"pp": (97.5, 1.4e-2), "pb": (99.5, 4e-3)},
          "sand-patch": {"pp": (98.4, 9e-3), "pb": (99.5, 1.5e-3)},
          "sand-fast-patch": {"pp": (98.4, 1.3e-2), "pb": (99.5, 4e-3)},
          "sand-quad": {"pp": (98.4, 9e-3)},
          "sand-fast-quad": {"pp": (98.4, 1.2e-2)},
          "bolt-wide": {"pp": (98.0, 2.1e-2), "pb": (99.5, 2e-3)}}


def test_all_shipped_and_small():
    assert available_pretrained() == ["bolt", "bolt-wide", "sand", "sand-fast", "sand-fast-patch",
                                      "sand-fast-quad", "sand-patch", "sand-potential",
                                      "sand-quad", "sphere", "sphere-hull"]
    size = sum(f.stat().st_size for f in PRETRAINED_DIR.rglob("*") if f.is_file())
    assert size < 20e6
    with pytest.raises(ValueError, match="no shipped nets named"):
        pretrained("cube")


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_shipped_nets_match_the_library_shape(name):
    """If the shape generator ever changes, the shipped nets no longer describe its meshes."""
    nets = pretrained(name)
    shape = SHAPES[name]()
    nets.check_shape(shape)
    kinds = {"pp"} if name in CLIPPED else {"pp", "pb"}
    assert nets.shape.same_mesh(shape) and set(nets.nets) == kinds
    meta = nets.meta
    assert meta["recipe"]["script"] == f"python training/pretrained.py {name}"
    assert meta["training"]["pp"]["data"]["samples"] >= 1_000_000
    assert set(meta["training"]) == kinds
    if "pb" in kinds:
        assert meta["training"]["pb"]["data"]["samples"] >= 500_000


# 30 s to make: every test on it is marked slow, so `make test-fast` never builds it
@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """Small exact test sets with a seed no shipped net was trained or tested on."""
    root = tmp_path_factory.mktemp("fresh")
    out = {}
    for name, make in SHAPES.items():
        if "-" in name:  # variants share their shape's data
            continue
        s = make()
        generate_dataset(s, "pp", 2000, 4242, root / f"{name}_pp", workers=2, shard_size=1000,
                         progress=False)
        generate_dataset(s, "pb", 1000, 4242, root / f"{name}_pb", workers=2, shard_size=500,
                         progress=False)
        out[name] = (load_dataset(root / f"{name}_pp"), load_dataset(root / f"{name}_pb"))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SHAPES))
def test_shipped_nets_accuracy_on_fresh_data(name, fresh):
    from jaxdem.nets.potential import PotentialNet, evaluate_potential

    nets = pretrained(name)
    for ds in fresh[name.split("-")[0]]:
        assert nets.fits(ds)  # data of the library shape, as `jaxdem evaluate` checks
        if ds.kind not in nets.nets:  # walls clipped exactly
            continue
        net = nets.nets[ds.kind]
        m = evaluate_potential(net, ds) if isinstance(net, PotentialNet) else evaluate(net, ds)
        acc, mae = FLOORS[name][ds.kind]
        assert m["accuracy"] >= acc, (name, ds.kind, m["accuracy"])
        assert m["mae_mean"] <= mae, (name, ds.kind, m["mae_mean"])


@pytest.mark.slow
def test_sand_nets_respect_particle_swap(fresh):
    """Identical grains: B seen from A and A seen from B overlap by the same volume, with the
    normal reversed (rotated into the other frame). The nets learned both views separately."""
    nets = pretrained("sand")
    ds = fresh["sand"][0]
    c = ds.outputs["flag"]
    p, q = ds.inputs[c, :3], ds.inputs[c, 3:]
    r = quat_to_matrix(q)
    p_swap = -np.einsum("nji,nj->ni", r, p)  # A's centre in B's frame: -R^T p
    f = jax.jit(nets.predict_pair)
    a, b = f(jnp.asarray(p), jnp.asarray(q)), f(jnp.asarray(p_swap), jnp.asarray(quat_conj(q)))
    v = ds.outputs["volume"][c]
    assert np.mean(np.abs(np.asarray(a["volume"]) - np.asarray(b["volume"]))) < 0.1 * v.mean()
    n_back = -np.einsum("nij,nj->ni", r, np.asarray(b["normal"]))
    cos = np.sum(n_back * np.asarray(a["normal"]), axis=1)
    assert np.median(cos) > 0.99


def test_predict_pair_is_jit_and_vmap_able():
    nets = pretrained("sand")
    p = jnp.array([[0.9, 0.1, 0.0], [1.3, 0.0, 0.0]])
    q = jnp.array([[1.0, 0.0, 0.0, 0.0]] * 2)
    a = jax.jit(nets.predict_pair)(p, q)
    b = jax.vmap(nets.predict_pair)(p, q)
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=1e-5, atol=1e-7)
    assert a["flag"][0] > 0.5 > a["flag"][1]  # overlapping at 0.9 d_eq, apart beyond 2 r_bound


def test_nets_directory_layout():
    for name in available_pretrained():
        d = Path(PRETRAINED_DIR / name)
        kinds = {"pp"} if name in CLIPPED else {"pp", "pb"}
        assert {"meta.json", "shape.npz", *kinds} <= {x.name for x in d.iterdir()}


def test_shipped_nets_are_found_by_shape():
    from jaxdem.nets.bundle import pretrained_for

    # a mesh gets the nets shipped as its default: the accurate quadrature tier for sand, GJK
    # deciding the unsure verdicts for the sphere, the wide regressor for the bolt
    assert [pretrained_for(make()) for make in SHAPES.values()] == \
        ["sphere-hull", "sand-quad", "bolt-wide", "sphere-hull"] + ["sand-quad"] * 6 + ["bolt-wide"]
    assert [n for n in available_pretrained() if pretrained(n).meta.get("default")] == \
        ["bolt-wide", "sand-quad", "sphere-hull"]
    assert pretrained_for(sand(400, seed=1)) is None  # another grain: no nets


def test_shipped_nets_accept_their_mesh_rebuilt_with_rounding_noise(rebuilt):
    """CI, 2026-12-16: a fresh install rebuilt the library bolt with 1e-12 of noise, its hash
    changed and the shipped bolt nets were refused. Meshes, not hashes, decide."""
    from jaxdem.nets.bundle import pretrained_for

    nets = pretrained("bolt")
    near, far = rebuilt(nets.shape), rebuilt(nets.shape, shift=1e-6)
    nets.check_shape(near)
    assert pretrained_for(near) == "bolt-wide" and nets.matches(near, near, 1.0)
    with pytest.raises(ValueError, match="nets were trained for shape"):
        nets.check_shape(far)
    assert pretrained_for(far) is None and not nets.matches(far, far, 1.0)


def test_nets_without_a_wall_model_say_that_walls_are_clipped():
    nets = pretrained("sand-fast-quad")
    with pytest.raises(ValueError, match="no 'pb' model .*clip walls exactly"):
        nets.predict_plane(jnp.array([0.0, 0.0, 1.0]), jnp.array(0.4))
