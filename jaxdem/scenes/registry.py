"""Small ready-made scenes by name: `scene("drop", backend="exact", n=2)` builds one.

A scene is a builder `build(**kw) -> Simulation` returning a ready Simulation (particles,
walls, material, nets and buffers set); the caller only runs it. Builders register
themselves when their module is imported (`jaxdem.scenes` imports them all), so the benchmarks,
the derivative checks and the tests make their scenes in one place.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable

if TYPE_CHECKING:
    from ..engine import Simulation

SceneBuilder = Callable[..., "Simulation"]

_SCENES: dict[str, SceneBuilder] = {}


def register_scene(name: str, build: SceneBuilder) -> SceneBuilder:
    """Register `build` under `name` (which must be free); returns `build`."""
    if name in _SCENES:
        raise ValueError(f"a scene named {name!r} is already registered")
    _SCENES[name] = build
    return build


def unregister_scene(name: str) -> None:
    """Remove the scene `name` (a test's own scene, once the test is done)."""
    _builder(name)
    del _SCENES[name]


def scene_names() -> tuple[str, ...]:
    """The registered scenes' names, in registration order."""
    return tuple(_SCENES)


def scene(name: str, **kw) -> Simulation:
    """The Simulation the builder of `name` makes from the keyword arguments `kw`."""
    return _builder(name)(**kw)


def _builder(name: str) -> SceneBuilder:
    if name not in _SCENES:
        raise ValueError(f"unknown scene {name!r}: the registered scenes are {', '.join(_SCENES)}")
    return _SCENES[name]
