"""Pair nets between two species (here one sand grain against a copy at 0.6 its size): data, features,
training, bundle and the engine's use of them in both orientations, checked against the exact
backend."""

import numpy as np
import pytest

from jaxdem.data import generate_dataset, load_dataset
from jaxdem.data.sampling import pp_bounds
from jaxdem.engine import Scene, Simulation
from jaxdem.geometry import exact_pair_contacts
from jaxdem.nets import ContactNets, NetConfig, TrainConfig, evaluate, train
from jaxdem.shapes import sand

SCALE = 0.6
D = 0.01


# 85 s to make: every test on it is marked slow, so `make test-fast` never builds it
@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    root = tmp_path_factory.mktemp("pair")
    grain = sand(400)
    generate_dataset(grain, "pp", 40_000, 1, root / "train", workers=2, progress=False, scale_b=SCALE)
    generate_dataset(grain, "pp", 5000, 2, root / "test", workers=2, progress=False, scale_b=SCALE)
    ds = load_dataset(root / "train")
    net, _ = train(ds, TrainConfig(epochs=30, patience=100, cls=NetConfig(32, 3),
                                   reg=NetConfig(64, 3)), progress=False)
    ContactNets(grain, {"pp": net}, {}, None, SCALE).save(root / "nets")
    return grain, ds, load_dataset(root / "test"), net, ContactNets.load(root / "nets")


@pytest.mark.slow
def test_pair_data_samples_the_pairs_bounds_and_matches_exact_geometry(pair):
    grain, ds, _, _, _ = pair
    assert ds.pair_key() == (grain.hash, grain.hash, SCALE) and ds.shape_b is None
    lo, hi = pp_bounds(grain, None, SCALE)
    assert lo == pytest.approx(0.9 * (1 + SCALE) * grain.r_inner)
    assert hi == pytest.approx((1 + SCALE) * grain.r_bound)
    r = np.linalg.norm(ds.inputs[:, :3], axis=1)
    assert lo <= r.min() and r.max() <= hi
    g = exact_pair_contacts(grain, grain, ds.inputs[:50, :3], ds.inputs[:50, 3:7], scale_b=SCALE)
    np.testing.assert_allclose(g.volume, ds.outputs["volume"][:50], rtol=1e-12, atol=1e-15)


@pytest.mark.slow
def test_scaled_table_gap_features_bracket_the_contact_flag(pair):
    """B's table scaled by d_B/d_A: a positive radial gap means a contact, a negative support gap
    none (up to the table's interpolation), as for one size."""
    _, ds, _, net, _ = pair
    f = np.asarray(net.features(ds.inputs[:5000].astype(np.float32)))
    flag = ds.outputs["flag"][:5000]
    radial, support = f[:, 14], f[:, 15]
    assert flag[radial > 2e-3].mean() > 0.999
    assert (~flag[support < -2e-3]).mean() > 0.999
    np.testing.assert_allclose(net.table_b[...][..., :2], SCALE * net.table_a[...][..., :2])


@pytest.mark.slow
def test_pair_nets_are_accurate_and_survive_a_round_trip(pair):
    _, _, test, net, loaded = pair
    r = evaluate(loaded.nets["pp"], test)
    assert r["accuracy"] > 96.0 and r["mae"]["volume"] < 3e-3
    assert loaded.is_pair and loaded.pair_key() == net_key(pair)
    x = test.inputs[:64].astype(np.float32)
    a, b = net.predict(net.features(x)), loaded.nets["pp"].predict(loaded.nets["pp"].features(x))
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))


def net_key(pair):
    return (pair[0].hash, pair[0].hash, SCALE)


def _collision(big_first: bool, backend: str, nets):
    sc = Scene(gravity=(0, 0, 0), damping=0.0, kt=0.0)
    big = ([0, 0, 0], D, [0.2, 0, 0])
    small = ([0.85 * D, 0.1 * D, 0], SCALE * D, [-0.2, 0, 0])
    for x, d, v in ((big, small) if big_first else (small, big)):
        sc.add_particles(sand(400), d, [x], velocities=[v])
    sim = Simulation(sc, dt=1e-5, backend=backend, nets=nets)
    out = sim.run(3000, chunk=1000)
    v = np.asarray(sim.state.v)
    m = np.asarray(sim.model.mass)
    np.testing.assert_allclose((m[:, None] * v).sum(0), (m[:, None] * np.asarray(
        [b[2] for b in ((big, small) if big_first else (small, big))])).sum(0), atol=1e-16)
    assert out["contacts_pp"].max() == 1 and out["contacts_pp"][-1] == 0
    return (v if big_first else v[::-1]), out


@pytest.mark.slow
def test_engine_uses_pair_nets_in_both_orientations_and_agrees_with_exact(pair):
    nets = pair[4]
    v_ab, out = _collision(True, "neural", [nets])
    v_ba, _ = _collision(False, "neural", [nets])  # small grain is species 0: nets reversed
    np.testing.assert_allclose(v_ab, v_ba, rtol=1e-9, atol=1e-12)
    v_ex, out_ex = _collision(True, "exact", None)
    a, b = v_ex[1], v_ab[1]
    e, e_ex = (o["kinetic"] + o["elastic"] for o in (out, out_ex))
    assert abs(e_ex[-1] / e_ex[0] - 1) < 1e-4 and abs(e[-1] / e[0] - 1) < 0.05
    assert np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b) > 0.95
    assert np.linalg.norm(b) == pytest.approx(np.linalg.norm(a), rel=0.15)


@pytest.mark.slow
def test_cli_makes_and_trains_pair_data_between_two_shapes(tmp_path, capsys):
    from jaxdem.cli import main
    from jaxdem.shapes import make_shape

    data, nets = str(tmp_path / "d"), str(tmp_path / "n")
    assert main(["dataset", "--shape", "sand", "--shape-b", "sphere", "--scale-b", "1.5", "--kind",
                 "pp", "--samples", "2000", "--seed", "3", "--out", data, "--quiet"]) == 0
    assert "against sphere x 1.5" in capsys.readouterr().out
    ds = load_dataset(data)
    ball = make_shape("sphere", 400)
    assert ds.pair_key() == (sand(400).hash, ball.hash, 1.5) and ds.shape_b.hash == ball.hash
    assert main(["train", "--data", data, "--kind", "pp", "--out", nets, "--epochs", "2",
                 "--quiet"]) == 0
    b = ContactNets.load(nets)
    assert b.is_pair and b.matches(sand(400), ball, 1.5) and not b.matches(ball, sand(400), 1.5)
    assert main(["dataset", "--shape", "sand", "--scale-b", "2", "--kind", "pb", "--samples",
                 "10", "--seed", "0", "--out", str(tmp_path / "bad"), "--quiet"]) == 2
    assert "pair (pp) data only" in capsys.readouterr().err
