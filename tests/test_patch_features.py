"""The patch features: radial overlaps of two grains along rays about the centre line, from the
direction tables, against exact ray casts on the meshes."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.nets.features import (PATCH_FLOOR, MeshGeometry, direction_table, n_features,
                                  pair_features, patch_rays, radial_hit, radial_overlaps)
from jaxdem.quaternions import quat_to_matrix
from jaxdem.rotations import random_directions, random_quaternions
from jaxdem.shapes import sand


def _first_crossing(tri: np.ndarray, rays: np.ndarray) -> np.ndarray:
    """Distance from the origin along each unit ray to its first crossing of the triangles
    (Moller-Trumbore; inf where it misses)."""
    v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    pv = np.cross(rays[:, None, :], e2[None])
    det = np.sum(pv * e1[None], -1)
    inv = 1.0 / np.where(np.abs(det) < 1e-15, 1e-15, det)
    tv = -v0[None]
    u = np.sum(tv * pv, -1) * inv
    qv = np.cross(tv, e1[None])
    v = np.sum(rays[:, None, :] * qv, -1) * inv
    t = np.sum(e2[None] * qv, -1) * inv
    ok = (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 0)
    return np.where(ok, t, np.inf).min(axis=1)


def test_patch_rays_span_a_cap_about_the_centre_line():
    u = jnp.asarray(random_directions(np.random.default_rng(0), 20))
    rays = np.asarray(patch_rays(u, 5))
    assert rays.shape == (20, 25, 3)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=-1), 1.0, atol=1e-6)
    np.testing.assert_allclose(rays[:, 12], u, atol=1e-6)  # the middle ray is the centre line
    angle = np.degrees(np.arccos(np.clip(np.einsum("nki,ni->nk", rays, u), -1, 1)))
    assert angle.max() == pytest.approx(np.degrees(np.arctan(np.sqrt(2) * np.tan(np.radians(25)))), rel=1e-4)
    assert n_features("pp", 5) == 22 + 25 and n_features("pb", 0) == 6


def test_radial_overlaps_match_exact_ray_casts():
    """Near-contact poses of two sand grains: where a ray meets B, rho_A(u) - t_B(u) from the
    tables equals the exact crossings of the meshes (A's farthest from its centroid, B's first)
    to the tables' interpolation error; the features hold them after the centre line's."""
    s = sand(400)
    table = jnp.asarray(direction_table(s.vertices, s.faces))
    rng = np.random.default_rng(3)
    n, k = 40, 5
    p = 0.95 * random_directions(rng, n)
    q = random_quaternions(rng, n)
    rot = np.asarray(quat_to_matrix(jnp.asarray(q)))
    got = np.asarray(radial_overlaps(jnp.asarray(p), jnp.asarray(rot), table, table, k))
    rays = np.asarray(patch_rays(jnp.asarray(p / np.linalg.norm(p, axis=1, keepdims=True)), k))
    rho_a = np.asarray(radial_hit(MeshGeometry.of(s.vertices, s.faces), jnp.asarray(rays))[0])
    hit, want = np.zeros((n, k * k), bool), np.full((n, k * k), -PATCH_FLOOR)
    for i in range(n):
        t = _first_crossing((s.vertices @ rot[i].T + p[i])[s.faces], rays[i].astype(float))
        hit[i] = np.isfinite(t)
        want[i] = np.maximum(rho_a[i] - np.where(hit[i], t, np.inf), -PATCH_FLOOR)
    close = hit & (want > -0.8 * PATCH_FLOOR)  # rays that meet B near A's surface
    assert close.sum() > 200 and (want > 0).sum() > 50  # overlaps and gaps both sampled
    err = np.abs(got - want)[close]
    assert np.median(err) < 1e-3 and np.percentile(err, 95) < 3e-3 and np.max(err) < 3e-2
    assert np.all(got >= -PATCH_FLOOR - 1e-6)
    np.testing.assert_allclose(got[~hit], -PATCH_FLOOR, atol=1e-6)  # rays that miss B
    f = np.asarray(pair_features(jnp.asarray(p), jnp.asarray(q), table, patch=k))
    np.testing.assert_allclose(f[:, 22:], got, atol=1e-5)
    one = np.asarray(radial_overlaps(jnp.asarray(p), jnp.asarray(rot), table, table, k, steps=1))
    assert np.median(np.abs(one - want)[close]) < 5e-3  # one step: near, not converged
    assert np.max(np.abs(one - got)) > 1e-4
    np.testing.assert_array_equal(f[:, :22], np.asarray(pair_features(jnp.asarray(p), jnp.asarray(q), table)))
