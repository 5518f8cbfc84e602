"""Contact nets end to end: data -> train -> evaluate -> save -> load -> identical predictions."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from flax import nnx

from jaxdem.cli import main
from jaxdem.data import concat_datasets, generate_dataset, load_dataset
from jaxdem.nets import ContactNets, NetConfig, TrainConfig, evaluate, train
from jaxdem.nets.model import ContactNet
from jaxdem.nets.features import (MeshGeometry, cube_directions, direction_table, lookup,
                                  pair_features, plane_features, radial_hit)
from jaxdem.quaternions import quat_to_matrix
from jaxdem.rotations import random_directions, random_quaternions
from jaxdem.shapes import sand, sphere

FAST = dict(batch_size=64, cls=NetConfig(32, 3), reg=NetConfig(64, 3), patience=50)


# 18 s to make: every test on it is marked slow, so `make test-fast` never builds it
@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("nets")
    s = sand(400, seed=0)
    generate_dataset(s, "pp", 5000, 21, root / "pp", workers=2, shard_size=1000, progress=False)
    generate_dataset(s, "pp", 1500, 22, root / "pp_test", workers=2, shard_size=500, progress=False)
    generate_dataset(s, "pb", 3000, 21, root / "pb", workers=2, shard_size=1000, progress=False)
    return root, s


def test_rotation_features_have_no_quaternion_seam():
    g = direction_table(sand(400).vertices, sand(400).faces)
    q = random_quaternions(np.random.default_rng(0), 50)
    p = np.ones((50, 3))
    np.testing.assert_allclose(pair_features(p, q, g), pair_features(p, -q, g), atol=1e-6)


@pytest.mark.slow
def test_gap_features_bracket_the_contact_flag(data):
    """Radial gap > 0 implies contact and support gap < 0 implies none (pp and pb), up to the
    direction table's interpolation error."""
    root, s = data
    table = direction_table(s.vertices, s.faces)
    for kind in ("pp", "pb"):
        ds = load_dataset(root / kind)
        x = ds.inputs
        f = np.asarray(pair_features(x[:, :3], x[:, 3:], table) if kind == "pp"
                       else plane_features(x[:, :3], x[:, 3], table))
        radial_gap, support_gap = (f[:, 14], f[:, 15]) if kind == "pp" else (f[:, 5], f[:, 4])
        flag = ds.outputs["flag"]
        assert flag[radial_gap > 5e-3].all() and not flag[support_gap < -5e-3].any()
        assert 0.3 < np.mean(radial_gap > 0) < np.mean(flag)  # informative, but not the whole story


def test_direction_table_interpolates_the_exact_ray_casts():
    """Off-node directions: the table's rho, h and normal match exact ray casts and the exact
    support function; for a sphere rho lies between r_inner and r_bound."""
    for s in (sand(400), sphere(400)):
        table = direction_table(s.vertices, s.faces)
        d = jnp.asarray(random_directions(np.random.default_rng(1), 2000), jnp.float32)
        got = np.asarray(lookup(jnp.asarray(table), d))
        g = MeshGeometry.of(s.vertices, s.faces)
        rho, nrm = (np.asarray(a) for a in radial_hit(g, d))
        h = np.max(np.asarray(d) @ s.vertices.T, axis=1)
        assert np.median(np.abs(got[:, 0] - rho)) < 2e-3 and np.max(np.abs(got[:, 0] - rho)) < 2e-2
        assert np.max(np.abs(got[:, 1] - h)) < 5e-3 and np.all(got[:, 1] >= rho - 5e-3)
        assert np.median(np.sum(got[:, 2:] * nrm, axis=1)) > 0.995
    assert s.r_inner - 1e-3 <= got[:, 0].min() and got[:, 0].max() <= s.r_bound + 1e-3
    nodes = cube_directions(4).reshape(-1, 3)
    np.testing.assert_allclose(np.linalg.norm(nodes, axis=1), 1.0)
    assert len(np.unique(np.round(nodes, 9), axis=0)) == 6 * 4 ** 2 + 2  # faces share edge nodes


@pytest.mark.slow
def test_train_evaluate_save_load(data, tmp_path):
    root, s = data
    ds, test = load_dataset(root / "pp"), load_dataset(root / "pp_test")
    net, info = train(ds, TrainConfig(epochs=6, **FAST), progress=False)
    hist = [h["val_loss"] for h in info["history"]]
    assert hist[-1] < 0.8 * hist[0]  # it learns
    m = evaluate(net, test)
    base_acc = 100 * max(test.outputs["flag"].mean(), 1 - test.outputs["flag"].mean())
    assert m["accuracy"] > base_acc + 20  # far better than always guessing the majority class
    c = test.outputs["flag"]
    naive = np.mean(np.abs(test.outputs["volume"][c] - test.outputs["volume"][c].mean()))
    assert m["mae"]["volume"] < 0.5 * naive
    bundle = ContactNets(s, {"pp": net}, {"metrics": {"pp": m}})
    bundle.save(tmp_path / "nets")
    back = ContactNets.load(tmp_path / "nets", shape=s)
    x = jnp.asarray(test.inputs[:200])
    a = jax.jit(bundle.predict_pair)(x[:, :3], x[:, 3:])
    b = jax.jit(back.predict_pair)(x[:, :3], x[:, 3:])
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    v = jax.vmap(back.predict_pair)(x[:, :3], x[:, 3:])
    np.testing.assert_allclose(v["volume"], b["volume"], rtol=1e-5, atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(b["normal"], axis=1), 1.0, atol=1e-5)
    with pytest.raises(ValueError, match="trained for shape"):
        ContactNets.load(tmp_path / "nets", shape=sphere(400))
    with pytest.raises(ValueError, match="no 'pb' model"):
        back.predict_plane(jnp.array([0.0, 0.0, 1.0]), jnp.array(0.4))


def _neural_backend_adds_the_patch_on_contacts_only(net, inputs: np.ndarray) -> None:
    """The backend's split path (base features and classifier on every candidate, the patch
    on the predicted contacts) gives what the nets predict from the full features."""
    from flax import nnx

    from jaxdem.contact.neural import pair_kind

    x = jnp.asarray(inputs, jnp.float32)
    n = len(inputs)
    gdef, params = nnx.split(net)
    zero, ident = jnp.zeros((n, 3)), jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1))
    out, src, live, *_ = pair_kind(gdef, params, zero, ident, x[:, :3], x[:, 3:], jnp.ones(n),
                                   jnp.ones(n, bool), jnp.zeros(n, bool), (n, n))
    full = net.predict(net.features(x))
    np.testing.assert_array_equal(np.asarray(net.with_patch(x, net.features(x, patch=False))),
                                  np.asarray(net.features(x)))
    rows = np.asarray(live)
    assert rows.sum() == int(np.sum(np.asarray(full["flag"]) > 0.5)) > 0
    np.testing.assert_allclose(np.asarray(out["volume"])[rows],
                               np.asarray(full["volume"])[np.asarray(src)[rows]], rtol=1e-5, atol=1e-9)


def _rays_decide_contact(net, inputs: np.ndarray) -> None:
    """The same net detecting by rays (`detect="rays"`): the backend flags exactly the poses
    its rays find overlapping, with the volumes the net predicts there, and none is unsure."""
    from flax import nnx

    from jaxdem.contact.neural import pair_kind

    rays = nnx.clone(net)
    rays.detect = "rays"
    x = jnp.asarray(inputs, jnp.float32)
    n = len(inputs)
    gdef, params = nnx.split(rays)
    zero, ident = jnp.zeros((n, 3)), jnp.tile(jnp.array([1.0, 0.0, 0.0, 0.0]), (n, 1))
    out, src, live, unsure, (_, nk, _) = pair_kind(gdef, params, zero, ident, x[:, :3],
                                                   x[:, 3:], jnp.ones(n), jnp.ones(n, bool),
                                                   jnp.zeros(n, bool), (n, n))
    full = rays.predict(rays.features(x))
    flag = np.asarray(full["flag"]) > 0.5
    rows = np.asarray(out["flag"])
    assert not np.asarray(unsure).any() and int(nk) >= flag.sum() > 0
    np.testing.assert_array_equal(np.sort(np.asarray(src)[rows]), np.nonzero(flag)[0])
    np.testing.assert_allclose(np.asarray(out["volume"])[rows],
                               np.asarray(full["volume"])[np.asarray(src)[rows]], rtol=1e-5, atol=1e-9)
    est = np.asarray(rays.baseline(rays.features(x)))[:, 0]
    assert np.all(est[flag] > 0)  # no contact where the rays find no overlap


@pytest.mark.slow
def test_patch_nets_train_save_and_load_with_their_patch(data, tmp_path):
    """`jaxdem train --patch K`: pp nets on the centre line's features and a K x K patch of
    radial overlaps; the bundle records K and restores nets that predict the same."""
    root, s = data
    ds, test = load_dataset(root / "pp"), load_dataset(root / "pp_test")
    net, _ = train(ds, TrainConfig(epochs=3, patch=3, patch_steps=1, **FAST), progress=False)
    assert net.patch == 3 and net.patch_steps == 1 and net.regressor.x_mean[...].shape == (22 + 9,)
    assert net.classifier.x_mean[...].shape == (22,)  # the classifier reads the base features
    assert evaluate(net, test)["accuracy"] > 90
    _neural_backend_adds_the_patch_on_contacts_only(net, test.inputs[:200])
    ContactNets(s, {"pp": net}, {}).save(tmp_path / "nets")
    meta = json.loads((tmp_path / "nets" / "meta.json").read_text())
    assert meta["kinds"]["pp"]["patch"] == 3 and meta["kinds"]["pp"]["patch_steps"] == 1
    back = ContactNets.load(tmp_path / "nets")
    assert back.nets["pp"].patch_steps == 1
    x = jnp.asarray(test.inputs[:100])
    a, b = net.predict(net.features(x)), back.nets["pp"].predict(back.nets["pp"].features(x))
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    with pytest.raises(ValueError, match="for pp nets only"):
        train(load_dataset(root / "pb"), TrainConfig(epochs=1, patch=3, **FAST), progress=False)


@pytest.mark.slow
def test_quadrature_nets_learn_the_error_of_the_quadrature_estimate(data, tmp_path):
    """`jaxdem train --quad K`: the pp regressor reads the ray quadrature's estimate of its
    targets and adds to it; with its MLP's output zeroed it predicts the quadrature's fields
    exactly, which are within a few percent of manifold3d's volumes; the bundle restores it."""
    from jaxdem.contact import quadrature as Q

    root, s = data
    ds, test = load_dataset(root / "pp"), load_dataset(root / "pp_test")
    net, _ = train(ds, TrainConfig(epochs=3, quad=6, quad_coarse=5, **FAST), progress=False)
    assert net.quad == Q.Rays(coarse=5, fine=6, newton=1)
    assert net.regressor.x_mean[...].shape == (22 + 8,) and net.classifier.x_mean[...].shape == (22,)
    assert evaluate(net, test)["accuracy"] > 90
    _neural_backend_adds_the_patch_on_contacts_only(net, test.inputs[:200])
    _rays_decide_contact(net, test.inputs[:200])
    c = test.outputs["flag"].astype(bool)
    x = jnp.asarray(test.inputs[c][:300], jnp.float32)
    zero = nnx.clone(net)
    zero.regressor.out.kernel[...] = jnp.zeros_like(zero.regressor.out.kernel[...])
    zero.regressor.out.bias[...] = jnp.zeros_like(zero.regressor.out.bias[...])
    zero.regressor.y_mean[...] = jnp.zeros_like(zero.regressor.y_mean[...])
    got = zero.regress(zero.features(x))
    t = jnp.asarray(Q.rho_table(s, net.quad.table))
    rot = quat_to_matrix(x[:, 3:] / jnp.linalg.norm(x[:, 3:], axis=-1, keepdims=True))
    f = Q.fields(x, *Q.lens(x[:, :3], rot, t, t, net.quad)[:2], t, t, net.quad)
    np.testing.assert_allclose(np.asarray(got["volume"]), np.asarray(f["volume"]), rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(np.asarray(got["area"]), np.asarray(f["area"]), rtol=1e-5, atol=1e-9)
    true_v = test.outputs["volume"][c][:300]
    assert np.abs(np.asarray(got["volume"]) - true_v).sum() / true_v.sum() < 0.1
    # the MLP has learned part of the estimate's error already (0.046 against 0.050 when measured)
    assert evaluate(net, test)["mae_mean"] < 0.95 * evaluate(zero, test)["mae_mean"]
    ContactNets(s, {"pp": net}, {}).save(tmp_path / "nets")
    meta = json.loads((tmp_path / "nets" / "meta.json").read_text())
    assert meta["kinds"]["pp"]["quad"]["fine"] == 6
    back = ContactNets.load(tmp_path / "nets").nets["pp"]
    assert back.quad == net.quad and back.detect == "classifier"
    rays = nnx.clone(net)
    rays.detect = "rays"
    ContactNets(s, {"pp": rays}, {}).save(tmp_path / "rays")
    assert ContactNets.load(tmp_path / "rays").nets["pp"].detect == "rays"
    with pytest.raises(ValueError, match="detect='rays'"):
        ContactNet("pp", NetConfig(8, 1), NetConfig(8, 1), nnx.Rngs(0), np.zeros((6, 5, 5, 3)),
                   detect="rays")
    a, b = net.predict(net.features(x)), back.predict(back.features(x))
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    with pytest.raises(ValueError, match="pp feature"):
        train(load_dataset(root / "pb"), TrainConfig(epochs=1, quad=4, **FAST), progress=False)


@pytest.mark.slow
def test_resumed_training_equals_uninterrupted(data, tmp_path):
    root, _ = data
    ds = load_dataset(root / "pb")
    cfg = TrainConfig(epochs=4, **FAST)
    full, _ = train(ds, cfg, progress=False)
    part_state = tmp_path / "ck"
    _, part = train(ds, cfg, ckpt=part_state, progress=False, stop_after=2)  # then "killed"
    assert part["epochs_run"] == 2
    resumed, info = train(ds, cfg, ckpt=part_state, progress=False, log=lambda *_: None)
    assert info["epochs_run"] == 4
    x = jnp.asarray(np.c_[np.eye(3), [0.4, 0.45, 0.5]].astype(np.float32))
    a, b = full.predict(full.features(x)), resumed.predict(resumed.features(x))
    for k in a:
        np.testing.assert_allclose(np.asarray(a[k]), np.asarray(b[k]), rtol=1e-6, atol=1e-7)


@pytest.mark.slow
def test_cli_train_and_evaluate(data, tmp_path, capsys):
    root, _ = data
    out = tmp_path / "nets"
    for kind in ("pp", "pb"):
        assert main(["train", "--data", str(root / kind), "--kind", kind, "--out", str(out),
                     "--epochs", "2", "--batch-size", "64", "--reg-depth", "3", "--quiet"]) == 0
    capsys.readouterr()
    assert main(["evaluate", "--nets", str(out), "--data", str(root / "pp_test"), str(root / "pb"),
                 "--plots", str(tmp_path / "plots"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert set(rep) == {"pp", "pb"}
    for kind in rep:
        assert 0 <= rep[kind]["accuracy"] <= 100 and rep[kind]["mae_mean"] > 0
        assert (tmp_path / "plots" / f"{kind}.png").stat().st_size > 1000
    assert len(json.loads((out / "epochs_pp.json").read_text())) == 2
    assert main(["train", "--data", str(root / "pb"), "--kind", "pp", "--out", str(out)]) == 2
    _keep_classifier(root, out, tmp_path, capsys)
    back = ContactNets.load(out)
    assert back.shape is not None and back.shape.hash == back.shape_hash  # the mesh travels along
    assert main(["evaluate", "--nets", "no-such-nets", "--data", str(root / "pb")]) == 2
    assert "neither a nets directory nor shipped nets" in capsys.readouterr().err


def _keep_classifier(root, out, tmp_path, capsys) -> None:
    """`jaxdem train --patch 3 --keep-classifier`: a new patch regressor beside the classifier
    of the nets in --out, whose weights and recorded size are kept; refused where --out holds
    no classifier, naming the fix."""
    before = ContactNets.load(out).nets["pp"].classifier
    assert main(["train", "--data", str(root / "pp"), "--kind", "pp", "--out", str(out),
                 "--epochs", "1", "--patch", "3", "--keep-classifier", "--quiet"]) == 2
    assert "holds a training run with other settings" in capsys.readouterr().err
    import shutil

    shutil.rmtree(out / "train_pp")  # the run above, of other settings, is not resumed
    assert main(["train", "--data", str(root / "pp"), "--kind", "pp", "--out", str(out),
                 "--epochs", "1", "--batch-size", "64", "--patch", "3", "--cls-width", "8",
                 "--keep-classifier", "--quiet"]) == 0
    after = ContactNets.load(out)
    net = after.nets["pp"]
    assert net.patch == 3 and net.regressor.x_mean[...].shape == (22 + 9,)
    for a, b in zip(jax.tree.leaves(nnx.state(before)), jax.tree.leaves(nnx.state(net.classifier))):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    cfg = after.meta["training"]["pp"]["config"]["cls"]
    assert cfg["width"] == 32 and after.meta["training"]["pp"]["best_val_nll"] is None
    assert main(["train", "--data", str(root / "pp"), "--kind", "pp", "--out",
                 str(tmp_path / "empty"), "--epochs", "1", "--keep-classifier"]) == 2
    assert "which holds none" in capsys.readouterr().err


@pytest.mark.slow
def test_boundary_guided_dataset(data, tmp_path):
    """Guided samples are the poses the guide is unsure about, and their data trains with the rest."""
    root, s = data
    net, _ = train(load_dataset(root / "pp"), TrainConfig(epochs=3, **FAST), progress=False)
    guide = ContactNets(s, {"pp": net})
    generate_dataset(s, "pp", 600, 5, tmp_path / "g", workers=2, shard_size=300, progress=False,
                     guide=guide, band=0.1)
    g = load_dataset(tmp_path / "g")
    p = np.asarray(net.predict(net.features(jnp.asarray(g.inputs, jnp.float32)))["flag"])
    assert np.all((p > 0.1) & (p < 0.9))
    assert g.meta["guide"] == {"nets": guide.digest(), "band": 0.1}
    paper = load_dataset(root / "pp")
    # unsure poses straddle the contact boundary: contacts there are far smaller than typical ones
    assert np.median(g.outputs["volume"][g.outputs["flag"]]) < 0.2 * np.median(
        paper.outputs["volume"][paper.outputs["flag"]])
    both = concat_datasets([paper, g])
    assert len(both) == len(paper) + 600 and len(both.meta["parts"]) == 2
    with pytest.raises(ValueError, match="one shape .pair, size ratio. and kind"):
        concat_datasets([paper, load_dataset(root / "pb")])
    other, _ = train(load_dataset(root / "pp"), TrainConfig(epochs=2, **FAST), progress=False)
    with pytest.raises(ValueError, match="different dataset"):  # resuming with other guide nets
        generate_dataset(s, "pp", 600, 5, tmp_path / "g", workers=2, shard_size=300,
                         progress=False, guide=ContactNets(s, {"pp": other}), band=0.1)


@pytest.mark.slow
def test_cli_trains_evaluates_and_resumes_a_potential_net(data, tmp_path, capsys):
    """`jaxdem train --net potential`: the Sobolev loss falls, a second call with more epochs
    resumes the first, the bundle reloads with the same predictions, and `evaluate` reports the
    errors of S and G (the net's gradient) besides the regressor's fields."""
    from jaxdem.nets.potential import PotentialNet

    root, _ = data
    out = tmp_path / "pot"
    args = ["train", "--data", str(root / "pp"), "--kind", "pp", "--out", str(out), "--net",
            "potential", "--batch-size", "64", "--reg-width", "32", "--reg-depth", "2"]
    assert main(args + ["--epochs", "2", "--quiet"]) == 0
    assert main(args + ["--epochs", "4", "--quiet"]) == 0
    hist = json.loads((out / "epochs_pp.json").read_text())
    assert [h["epoch"] for h in hist] == [1, 2, 3, 4]  # resumed after epoch 2
    assert hist[-1]["val_loss"] < hist[0]["val_loss"]
    back = ContactNets.load(out)
    assert isinstance(back.nets["pp"], PotentialNet) and back.contact == "potential"
    pose = jnp.asarray(load_dataset(root / "pp_test").inputs[:50], jnp.float32)
    got = back.predict_pair(pose[:, :3], pose[:, 3:])
    assert set(got) == {"flag", "volume", "area", "point", "normal"}
    assert np.all(np.isfinite(np.asarray(got["volume"])))
    capsys.readouterr()
    assert main(["evaluate", "--nets", str(out), "--data", str(root / "pp_test"), "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)["pp"]
    assert rep["accuracy"] > 70 and 0 < rep["rel_error_S"] < 1
    assert main(["train", "--data", str(root / "pb"), "--kind", "pb", "--out", str(out),
                 "--net", "potential"]) == 2  # walls keep the regressor
