"""The scenarios by name: each module of `scenarios/` registers its `Scenario` when imported
(`scenarios/__init__.py` imports them all), and `jaxdem run NAME` offers exactly the
registered names, with their descriptions, presets and options."""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Iterator, Mapping


@dataclass(frozen=True)
class Scenario:
    """A named experiment, run as `run(backend, preset, out, **kw) -> metrics`.

    presets: preset name -> config (every scenario has "quick"); `kw` holds the `jaxdem run`
    options listed in `options` and preset fields to override (n, dt, `--set KEY=VALUE`).
    metrics: the headline metrics (key -> meaning) the command prints after a run.
    backends: the `--backend` values it takes ("both": neural and exact side by side;
    "quadrature", "quadrature_fast": ray quadrature of the overlaps, pure JAX).
    """

    name: str
    description: str
    presets: Mapping[str, dict]
    run: Callable[..., dict]
    metrics: Mapping[str, str] = field(default_factory=dict)
    options: tuple[str, ...] = ("nets", "seed")
    backends: tuple[str, ...] = ("neural", "exact", "quadrature", "quadrature_fast")


_REGISTRY: dict[str, Scenario] = {}


def register(scenario: Scenario) -> Scenario:
    """Add `scenario` under its name (which must be free); returns it."""
    if scenario.name in _REGISTRY:
        raise ValueError(f"a scenario named {scenario.name!r} is already registered")
    _REGISTRY[scenario.name] = scenario
    return scenario


def unregister(name: str) -> None:
    """Remove the scenario `name`."""
    get(name)
    del _REGISTRY[name]


@contextmanager
def registered(scenario: Scenario) -> Iterator[Scenario]:
    """`scenario` registered for the duration of the block (a test's own scenario)."""
    register(scenario)
    try:
        yield scenario
    finally:
        unregister(scenario.name)


def get(name: str) -> Scenario:
    """The scenario registered as `name`."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown scenario {name!r}: the registered scenarios are "
                         f"{', '.join(_REGISTRY)}")
    return _REGISTRY[name]


def names() -> tuple[str, ...]:
    """The registered scenarios' names, in registration order."""
    return tuple(_REGISTRY)
