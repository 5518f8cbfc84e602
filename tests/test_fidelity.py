"""The fidelity audit: contact rows of one state compared contact by contact. A model against
itself has no error; a known change of the rows (a volume scaled, a contact dropped, a normal
turned) gives the error it must; the nets against manifold3d on a small pile count the same
contacts the two evaluations hold."""

from dataclasses import replace

import jax
import numpy as np
import pytest

from jaxdem.engine import Scene, Simulation
from jaxdem.nets.fidelity import BANDS, compare, pair_candidates, wall_candidates
from jaxdem.rotations import random_quaternions
from jaxdem.shapes import sand

SHAPE = sand(400)


def _pile(backend: str) -> Simulation:
    """Eight randomly oriented grains on a jittered lattice of 0.95 d_eq resting on a floor:
    grain pairs and grain-wall rows, some candidates touching and some not."""
    rng = np.random.default_rng(3)
    x = np.array([[i, j, k] for i in range(2) for j in range(2) for k in range(2)], float) * 0.0095
    x += rng.normal(0, 0.0005, x.shape) + np.array([0.01, 0.01, 0.0048])
    sc = Scene(gravity=(0, 0, -9.81))
    sc.add_particles(SHAPE, 0.01, x, np.asarray(random_quaternions(rng, 8)))
    sc.add_wall((0, 0, 0), (0, 0, 1))
    with jax.enable_x64(True):
        return Simulation(sc, dt=1e-5, backend=backend, workers=1)


@pytest.fixture(scope="module")
def exact():
    return _pile("exact")


def _candidates(sim) -> dict:
    m, s = sim.model, sim.state
    x, rb = np.asarray(s.x), np.asarray(m.r_bound)
    return {"pp": pair_candidates(x, rb, np.asarray(sim.nbrs.idx), m.n),
            "pb": wall_candidates(x, rb, np.asarray(s.walls.x), np.asarray(m.walls.normal),
                                  np.asarray(s.walls.on))}


def test_rows_against_themselves_have_no_error(exact):
    d = np.asarray(exact.model.d_eq)
    out = compare(exact.rows, exact.rows, d, _candidates(exact))
    live = {k: int(np.sum(np.asarray(r.live))) for k, r in exact.rows.items()}
    assert live["pp"] >= 4 and live["pb"] >= 2
    assert out["contacts"] == live["pp"] + live["pb"] and out["missed"] == out["extra"] == 0
    assert out["flag_error"] == 0 and out["volume_error"] == 0 and out["force_error"] == 0
    assert out["normal_error_deg"] < 1e-5
    assert sum(b["contacts"] for b in out["bands"]) == out["contacts"]
    assert abs(sum(b["force_share"] or 0 for b in out["bands"]) - 1) < 1e-12


def test_a_known_change_gives_its_error(exact):
    """Volumes 10 % larger, forces with them, one contact dropped, normals turned by 3 deg."""
    d = np.asarray(exact.model.d_eq)
    r = exact.rows["pp"]
    live = np.asarray(r.live)
    first = np.flatnonzero(live)[0]
    c, s = np.cos(np.radians(3.0)), np.sin(np.radians(3.0))
    n = np.where(live[:, None], np.asarray(r.geo.normal), [1.0, 0.0, 0.0])
    axis = np.cross(n, [0.0, 0.0, 1.0])
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    turned = c * n + s * np.cross(axis, n)  # n rotated by 3 deg about an axis normal to it
    dropped = live.copy()
    dropped[first] = False
    geo = replace(r.geo, live=dropped, volume=1.1 * np.asarray(r.geo.volume), normal=turned)
    changed = {"pp": replace(r, geo=geo, fn=1.1 * np.asarray(r.fn))}
    out = compare(changed, {"pp": r}, d, {"pp": 100})
    vol, fn = np.asarray(r.geo.volume)[live], np.asarray(r.fn)[live]
    v_first, f_first = np.asarray(r.geo.volume)[first], np.asarray(r.fn)[first]
    assert out["missed"] == 1 and out["extra"] == 0 and out["flag_error"] == 0.01
    np.testing.assert_allclose(out["volume_error"],
                               (0.1 * (vol.sum() - v_first) + v_first) / vol.sum(), rtol=1e-9)
    np.testing.assert_allclose(out["force_error"],
                               (0.1 * (fn.sum() - f_first) + f_first) / fn.sum(), rtol=1e-9)
    np.testing.assert_allclose(out["normal_error_deg"], 3.0, rtol=1e-6)
    # swapping which grain is first turns the normal around and changes nothing
    swapped = replace(r, i=r.j, j=r.i, geo=replace(r.geo, normal=-np.asarray(r.geo.normal)))
    again = compare({"pp": swapped}, {"pp": r}, d, {"pp": 100})
    assert again["force_error"] == 0 and again["normal_error_deg"] < 1e-5


def test_a_moved_point_gives_its_point_and_moment_error(exact):
    """Every grain pair's point moved by 0.02 d_eq across its normal: point error 0.02, and the
    normal force's moments about both grains change by F times that lever arm, exactly."""
    d = np.asarray(exact.model.d_eq)
    x = np.asarray(exact.state.x)
    r = exact.rows["pp"]
    live = np.asarray(r.live)
    n = np.asarray(r.geo.normal)
    side = np.cross(n, [0.0, 0.0, 1.0])
    side /= np.maximum(np.linalg.norm(side, axis=1, keepdims=True), 1e-300)
    moved = replace(r, geo=replace(r.geo, point=np.asarray(r.geo.point) + 0.02 * 0.01 * side))
    same = compare({"pp": r}, {"pp": r}, d, {"pp": 100}, x)
    out = compare({"pp": moved}, {"pp": r}, d, {"pp": 100}, x)
    assert same["point_error"] == 0 and same["moment_error"] == 0
    np.testing.assert_allclose(out["point_error"], 0.02, rtol=1e-9)
    fn, i, j, p = (np.asarray(a)[live] for a in (r.fn, r.i, r.j, r.geo.point))
    f = fn[:, None] * n[live]
    ref = np.linalg.norm(np.cross(p - x[i], f), axis=1) + np.linalg.norm(np.cross(p - x[j], f), axis=1)
    np.testing.assert_allclose(out["moment_error"], 2 * np.sum(fn * 0.0002) / ref.sum(), rtol=1e-6)
    assert "moment_error" not in compare({"pp": r}, {"pp": r}, d, {"pp": 100})  # no centroids


def test_depth_bands_split_the_contacts_by_lens_depth(exact):
    d = np.asarray(exact.model.d_eq)
    out = compare(exact.rows, exact.rows, d, _candidates(exact))
    depth = []
    for r in exact.rows.values():
        live = np.asarray(r.live)
        depth += list(2 * np.asarray(r.geo.volume)[live] / np.asarray(r.geo.area)[live] / 0.01)
    for b, lo, hi in zip(out["bands"], BANDS[:-1], BANDS[1:]):
        assert b["contacts"] == sum(lo <= x < hi for x in depth)


def test_the_nets_against_exact_on_the_pile(exact):
    """Every contact either model holds is counted once: contacts = exact's, missed and extra
    the differences of the two sets of contacts."""
    neural = _pile("neural")
    d = np.asarray(exact.model.d_eq)
    out = compare(neural.rows, exact.rows, d, _candidates(exact))

    def pairs(rows):
        live = np.asarray(rows.live)
        i, j = np.asarray(rows.i)[live], np.asarray(rows.j)[live]
        return set(zip(np.minimum(i, j), np.maximum(i, j)))

    a, b = pairs(neural.rows["pp"]), pairs(exact.rows["pp"])
    assert out["pp"]["contacts"] == len(b)
    assert out["pp"]["missed"] == len(b - a) and out["pp"]["extra"] == len(a - b)
    assert 0 < out["pp"]["force_error"] < 2 and out["pp"]["normal_error_deg"] < 30
    assert out["candidates"] == out["pp"]["candidates"] + out["pb"]["candidates"] >= len(a | b)


def test_cli_bench_fidelity_on_the_packed_state(capsys):
    """`jaxdem bench fidelity --json` on the small cached packing: every candidate is counted
    once, the bands add up to the totals, and the nets err (they are not exact)."""
    import json

    from jaxdem.cli import main

    assert main(["bench", "fidelity", "--nets", "sand-fast", "--state", "packed", "--n", "60",
                 "--side", "0.04", "--json"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["state"] == "packed" and m["n"] == 60 and m["contacts"] > 50
    assert m["candidates"] == m["pp"]["candidates"] + m["pb"]["candidates"]
    assert m["contacts"] == m["pp"]["contacts"] + m["pb"]["contacts"]
    assert sum(b["contacts"] for b in m["bands"]) == m["contacts"]
    assert 0 < m["flag_error"] < 0.2 and 0.01 < m["force_error"] < 2


def test_cli_bench_fidelity_audits_bolt_nets_on_a_packing_of_bolts(capsys):
    """Nets of another grain are audited on a packing of that grain (the shipped 40 bolts):
    every candidate counted once, the bands adding up, the nets erring; the sand states are
    refused for them, naming the state that exists."""
    import json

    from jaxdem.cli import main

    args = ["bench", "fidelity", "--nets", "bolt", "--n", "40", "--side", "0.04", "--json"]
    assert main([*args, "--state", "packed"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["state"] == "packed" and m["n"] == 40 and m["nets"] == "bolt" and m["contacts"] > 40
    assert m["candidates"] == m["pp"]["candidates"] + m["pb"]["candidates"]
    assert sum(b["contacts"] for b in m["bands"]) == m["contacts"]
    assert 0 < m["flag_error"] < 0.2 and 0.01 < m["force_error"] < 2
    assert main([*args, "--state", "settled"]) == 2
    assert "use --state packed" in capsys.readouterr().err


def test_cli_bench_fidelity_audits_the_quadrature_backend(capsys):
    """`jaxdem bench fidelity --backend quadrature` on the small cached packing: the ray
    quadrature's normal forces are within 6 % of manifold3d's (the sand-fast nets': 0.88 on
    the grain pairs, test above), it sees no contact manifold3d does not, and its walls are
    the exact mesh clipping."""
    import json

    from jaxdem.cli import main

    assert main(["bench", "fidelity", "--backend", "quadrature", "--state", "packed", "--n", "60",
                 "--side", "0.04", "--json"]) == 0
    m = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert m["backend"] == "quadrature" and m["contacts"] > 50
    assert m["pp"]["force_error"] < 0.06 and m["pp"]["extra"] == 0
    assert m["pb"]["force_error"] < 1e-9 and m["normal_error_deg"] < 1.0


def test_patch_regressor_cuts_the_force_error_at_rest():
    """The shipped fast patch tier against the fast tier it starts from (same classifier) on
    the small cached packing, both against manifold3d: the patch regressor's grain-pair force
    error is under half the fast tier's (0.29 against 0.88 when measured), and its wall model,
    taken from `sand`, errs less than the fast tier's."""
    from jaxdem.bench import fidelity

    kw = dict(state="packed", n=60, side=0.04)
    base, patch = fidelity(nets="sand-fast", **kw), fidelity(nets="sand-fast-patch", **kw)
    assert patch["pp"]["force_error"] < 0.5 * base["pp"]["force_error"]
    assert patch["pp"]["force_error"] < 0.45 and patch["volume_error"] < base["volume_error"]
    assert patch["pb"]["force_error"] < base["pb"]["force_error"]


def test_quadrature_regressor_cuts_the_patch_tiers_force_error_at_rest():
    """The shipped fast quadrature tier on the small cached packing against manifold3d: its
    grain-pair force error is under 0.4 of the fast patch tier's (0.086 against 0.25 when
    measured) and under 0.12, and its walls, clipped exactly for want of a wall model, agree
    with the reference's clipping to round-off."""
    from jaxdem.bench import fidelity

    kw = dict(state="packed", n=60, side=0.04)
    patch, quad = fidelity(nets="sand-fast-patch", **kw), fidelity(nets="sand-fast-quad", **kw)
    assert quad["pp"]["force_error"] < min(0.12, 0.4 * patch["pp"]["force_error"])
    assert quad["pb"]["force_error"] < 1e-9 and quad["pb"]["missed"] == quad["pb"]["extra"] == 0


def test_the_quadrature_nets_hold_a_pile_at_rest_within_a_tenth_of_exact_geometry():
    """The 250-grain column at rest under exact geometry (a finished run kept in runs/),
    restored under the fast quadrature tier and under exact geometry: on that one state the
    nets' summed normal-force error is under 0.1 (0.065 when measured; `sand-fast` erred by
    1.7 there) and their walls, clipped exactly, agree with the reference's."""
    from pathlib import Path

    import scenarios  # noqa: F401
    from jaxdem.bench import against_exact
    from scenarios.column_collapse import at_rest

    run = Path(__file__).resolve().parents[1] / "runs" / "collapse_column_exact"
    with jax.enable_x64(True):
        m = against_exact(at_rest(run, "neural", "sand-fast-quad"), at_rest(run, "exact"))
    assert m["n"] == 250 and m["t"] > 6.0 and m["contacts"] > 500
    assert m["force_error"] < 0.1 and m["pp"]["force_error"] < 0.15
    assert m["pb"]["force_error"] < 1e-9
    with pytest.raises(ValueError, match="no finished column collapse"):
        at_rest(run.parent / "no_such_run", "exact")
