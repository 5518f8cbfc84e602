"""Contact backends: analytic spheres, neural nets in world coordinates, exact manifold3d."""
