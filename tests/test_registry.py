"""The scenario registry (`scenarios.registry`) behind `jaxdem run`, and the registry of small
scenes (`jaxdem.scenes`): what is registered is offered by the command, runs, and leaves no
trace once unregistered."""

import inspect
import json
import re
from pathlib import Path

import jax
import numpy as np
import pytest

import scenarios
from jaxdem.cli import UsageError, build_parser, main
from jaxdem.engine import Scene, Simulation
from jaxdem.scenes import register_scene, scene, scene_names, unregister_scene
from scenarios.common import config, write_metrics
from scenarios.registry import Scenario, get, names, register, registered, unregister

D, G = 0.01, 9.81
TOY = "toy_spheres"
TOY_PRESETS = {"quick": {"n": 4, "steps": 400, "dt": 1e-4, "gap": 1e-4}}


def toy_run(backend: str = "neural", preset: str = "quick", out: str | Path = "out/toy",
            **overrides) -> dict:
    """n spheres of 1 cm released `gap` to 2.5 gap above a floor (analytic spheres, whatever
    the backend), run `steps` steps under the default local damping 0.7."""
    cfg = config(TOY_PRESETS, preset, backend, None, overrides=overrides)
    k = np.arange(cfg["n"])
    side = int(np.ceil(np.sqrt(cfg["n"])))
    x = np.c_[k % side * 1.5 * D, k // side * 1.5 * D,
              0.5 * D + cfg["gap"] * (1 + 1.5 * k / max(cfg["n"] - 1, 1))]
    with jax.enable_x64(True):
        sc = Scene(gravity=(0.0, 0.0, -G))
        sc.add_spheres(D, x)
        sc.add_wall((0.0, 0.0, 0.0), (0.0, 0.0, 1.0))
        sim = Simulation(sc, dt=cfg["dt"])
        series = sim.run(cfg["steps"], chunk=cfg["steps"], log=lambda *_: None)
        m = np.asarray(sim.model.mass)
        z, vz = np.asarray(sim.state.x[:, 2]), np.asarray(sim.state.v[:, 2])
        floor_force = -float(sim.state.walls.force[0, 2])
    metrics = {**cfg, "z_over_r": (z / (0.5 * D)).tolist(),
               "kinetic_max": float(series["kinetic"].max()),
               "kinetic_final": float(series["kinetic"][-1]),
               "released_energy": float(np.sum(m * G * (x[:, 2] - z))),
               "momentum_z_final": float(np.sum(m * vz)),
               "impact_momentum": float(np.sum(m * np.sqrt(2 * G * (x[:, 2] - 0.5 * D)))),
               "wall_force_over_weight": floor_force / (float(m.sum()) * G)}
    write_metrics(Path(out), metrics)
    return metrics


TOY_SCENARIO = Scenario(TOY, "a few spheres dropped on a floor (a test's own)", TOY_PRESETS,
                        toy_run, metrics={"wall_force_over_weight": "floor force / weight",
                                          "kinetic_final": "kinetic energy at the end (J)"},
                        options=())


def help_choices(capsys) -> list[str]:
    """The scenario names `jaxdem run --help` lists (its usage line's {a,b,...})."""
    capsys.readouterr()
    with pytest.raises(SystemExit) as done:
        main(["run", "--help"])
    assert done.value.code == 0
    usage = capsys.readouterr().out.split("\n\n")[0]
    return re.search(r"\{([^}]*)\}\s*$", usage).group(1).split(",")


def test_the_paper_experiments_and_the_drop_are_registered_in_order():
    assert names() == ("drop", "packing", "column_collapse", "triaxial", "vertex_sweep")
    assert get("triaxial") is scenarios.get("triaxial")
    assert get("packing").presets is scenarios.packing.PRESETS  # the module's own presets


@pytest.mark.parametrize("name", names())
def test_every_scenario_has_a_quick_preset_and_a_run_taking_its_options(name):
    sc = get(name)
    assert "quick" in sc.presets and callable(sc.run) and sc.description and sc.metrics
    params = inspect.signature(sc.run).parameters
    assert list(params)[:3] == ["backend", "preset", "out"]
    takes_any = any(p.kind is p.VAR_KEYWORD for p in params.values())
    flags = set(vars(build_parser().parse_args(["run", name, "--out", "x"])))
    for option in sc.options:  # each is a `jaxdem run` flag the run accepts
        assert option in flags and (option in params or takes_any)
    assert set(sc.backends) <= {"neural", "exact", "quadrature", "quadrature_fast", "both"}


def test_run_help_lists_exactly_the_registered_names(capsys):
    assert help_choices(capsys) == list(names())
    with pytest.raises(SystemExit):
        main(["run", "--help"])
    text = capsys.readouterr().out
    for name in names():
        assert f"{name}: {get(name).description}" in " ".join(text.split())
        assert f"  {name} ({', '.join(get(name).presets)})" in text


def test_bad_names_and_duplicates_are_refused_with_the_known_names():
    with pytest.raises(ValueError, match="unknown scenario 'nope'.*drop, packing, column_collapse"):
        get("nope")
    with pytest.raises(ValueError, match="already registered"):
        register(get("packing"))
    with pytest.raises(ValueError, match="unknown scenario"):
        unregister("nope")
    with pytest.raises(UsageError, match="invalid choice"):
        build_parser().parse_args(["run", "nope", "--out", "x"])


def test_the_cli_refuses_a_grain_option_the_scenario_does_not_take(tmp_path, capsys):
    assert main(["run", "drop", "--shape", "bolt", "--out", str(tmp_path)]) == 2
    assert "--shape is for packing, column_collapse, triaxial, not drop" in capsys.readouterr().err


def test_the_cli_refuses_a_backend_the_scenario_does_not_take(tmp_path, capsys):
    assert main(["run", "packing", "--backend", "both", "--out", str(tmp_path)]) == 2
    assert "--backend both is for vertex_sweep; packing takes neural or exact" in capsys.readouterr().err


@pytest.mark.parametrize("name, argv, call", [
    ("drop", ["--n", "2", "--steps", "100"], (("neural", "quick"), {"seed": 0, "steps": 100, "n": 2})),
    ("packing", ["--backend", "exact", "--tol", "0.05", "--set", "mu=0.5"],
     (("exact", "quick"), {"nets": None, "seed": 0, "tol": 0.05, "workers": None, "mu": 0.5,
                           "progress": True})),
    ("packing", ["--shape", "g.stl", "--nets", "A", "B", "AB", "--shape-b", "bolt",
                 "--fraction-b", "0.2", "--scale-b", "2", "--no-progress"],
     (("neural", "quick"), {"nets": ["A", "B", "AB"], "seed": 0, "tol": None, "workers": None,
                            "shape": "g.stl", "shape_b": "bolt", "fraction_b": 0.2,
                            "scale_b": 2.0, "progress": False})),
    ("column_collapse", ["--nets", "sand", "--seed", "3", "--set", "packing=DIR"],
     (("neural", "quick"), {"nets": "sand", "seed": 3, "tol": None, "workers": None,
                            "packing": "DIR", "progress": True})),
    ("triaxial", ["--preset", "paper", "--density", "loose", "--dt", "2e-5", "--workers", "1"],
     (("neural", "paper"), {"nets": None, "seed": 0, "density": "loose", "tol": None,
                            "workers": 1, "dt": 2e-5, "progress": True})),
    ("vertex_sweep", ["--backend", "both", "--set", "repeats=1"], (("both", "quick"), {"repeats": 1})),
])
def test_the_cli_gives_each_scenario_its_own_options(name, argv, call, monkeypatch, tmp_path):
    """`jaxdem run NAME` passes a scenario's run the options it declares, n, dt and --set."""
    from dataclasses import replace

    from scenarios import registry

    calls = []
    monkeypatch.setitem(registry._REGISTRY, name, replace(
        get(name), run=lambda *a, **kw: calls.append((a, kw)) or {}))
    assert main(["run", name, "--out", str(tmp_path), *argv]) == 0
    (args, kw), = calls
    expected_args, expected_kw = call
    assert args == (*expected_args, str(tmp_path))
    assert kw == {"n": None, "dt": None, **expected_kw}


def test_a_registered_toy_scenario_is_offered_runs_and_lands_then_is_gone(tmp_path, capsys):
    assert TOY not in names()
    with registered(TOY_SCENARIO):
        assert help_choices(capsys) == list(names()) and names()[-1] == TOY
        assert main(["run", TOY, "--out", str(tmp_path)]) == 0
        line = capsys.readouterr().out.strip().splitlines()[-1]
        assert line.startswith(f"{TOY} (neural, quick) -> {tmp_path}: wall_force_over_weight ")
    assert TOY not in names() and TOY not in help_choices(capsys)
    with pytest.raises(UsageError):
        build_parser().parse_args(["run", TOY, "--out", str(tmp_path)])
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["steps"] == 400 and m["n"] == 4
    # at rest on the floor: centres a radius up, less the static overlap (1.3 % of r)
    np.testing.assert_allclose(m["z_over_r"], 1.0, atol=0.03)
    assert max(m["z_over_r"]) < 1.0
    assert m["wall_force_over_weight"] == pytest.approx(1.0, abs=0.05)  # the floor bears them
    # damping only takes energy: the fall gives at most the released energy, nearly all lost
    assert 0 < m["kinetic_max"] < m["released_energy"]
    assert m["kinetic_final"] < 1e-3 * m["kinetic_max"]
    assert abs(m["momentum_z_final"]) < 0.02 * m["impact_momentum"]


def test_the_small_scenes_are_registered_and_the_drop_scene_falls():
    assert {"drop", "packed", "collision", "gradient"} <= set(scene_names())
    with jax.enable_x64(True):
        sim = scene("drop", backend="neural", n=1)
        z0 = float(sim.state.x[0, 2])
        out = sim.run(200, chunk=200, log=lambda *_: None)
        dz = z0 - float(sim.state.x[0, 2])
    assert type(sim).__name__ == "Simulation" and int(sim.state.step) == 200
    assert out["contacts_pb"].max() == 0  # still in the air at 2 ms
    # local damping 0.7 opposes the motion with 0.7 of the net force: the fall goes at 0.3 g
    assert dz / (0.5 * G * 0.002 ** 2) == pytest.approx(0.3, rel=0.03)


def test_a_scene_registers_builds_and_unregisters():
    def one_sphere(height: float = 0.02) -> Simulation:
        return Simulation(Scene().add_spheres(D, [[0.0, 0.0, height]]), dt=1e-5)

    register_scene("one_sphere", one_sphere)
    try:
        with pytest.raises(ValueError, match="already registered"):
            register_scene("one_sphere", one_sphere)
        assert float(scene("one_sphere", height=0.03).state.x[0, 2]) == pytest.approx(0.03)
    finally:
        unregister_scene("one_sphere")
    assert "one_sphere" not in scene_names()
    with pytest.raises(ValueError, match="unknown scene 'one_sphere': the registered scenes are .*drop"):
        scene("one_sphere")
