"""Particle shapes: canonical watertight triangle meshes and a library of generators."""

from .library import LIBRARY, bolt, ellipsoid, make_shape, sand, sphere, superquadric
from .shape import Shape
from .validate import validate_mesh

__all__ = ["Shape", "LIBRARY", "make_shape", "sphere", "sand", "bolt", "ellipsoid",
           "superquadric", "validate_mesh"]
