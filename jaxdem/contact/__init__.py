"""Contact backends (Stage 3, in progress): analytic spheres so far."""
