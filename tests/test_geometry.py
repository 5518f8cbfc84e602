"""Exact contact geometry against analytic values, finite differences and symmetries."""

import manifold3d as m3
import numpy as np
import pytest

from jaxdem.geometry import (exact_pair_contact, exact_pair_contacts, exact_pair_expansions,
                             exact_plane_contact, exact_plane_contacts)
from jaxdem.rotations import (axis_angle_to_quat, quat_conj, quat_mul, quat_rotate,
                              quat_to_matrix, random_directions, random_quaternions)
from jaxdem.shapes import bolt, sand, sphere

R = 0.5
ID = np.array([1.0, 0, 0, 0])


def lens(d):
    """Two spheres of radius R at distance d: lens volume and contact-circle area."""
    return np.pi * (4 * R + d) * (2 * R - d) ** 2 / 12, np.pi * (R**2 - (d / 2) ** 2)


def cap(h):
    """Sphere cut by a plane at depth h: cap volume, section area, cap centroid height."""
    return (np.pi * h * h * (3 * R - h) / 3, np.pi * (2 * R * h - h * h),
            3 * (2 * R - h) ** 2 / (4 * (3 * R - h)))


def contacting_poses(shape, n, seed):
    rng = np.random.default_rng(seed)
    out = []
    while len(out) < n:
        p = random_directions(rng, 1)[0] * rng.uniform(1.8 * shape.r_inner, 2 * shape.r_bound)
        q = random_quaternions(rng, 1)[0]
        c = exact_pair_contact(shape, shape, p, q)
        if c.flag and c.volume > 1e-4:
            out.append((p, q, c))
    return out


@pytest.mark.parametrize("d", [0.6, 0.8, 0.9])
def test_sphere_lens_converges_to_analytic(d):
    v_exact, a_exact = lens(d)
    errs = []
    for n in (200, 1000, 5000):
        s = sphere(n)
        c = exact_pair_contact(s, s, [d, 0, 0], ID)
        errs.append((abs(c.volume / v_exact - 1), abs(c.area / a_exact - 1)))
        assert c.flag
        assert np.allclose(c.normal, [1, 0, 0], atol=5e-3)
        assert np.allclose(c.centroid, [d / 2, 0, 0], atol=5e-3)
        assert np.linalg.norm(c.point) < 5e-3  # line of action is the x axis: nearest point 0
    errs = np.array(errs)
    assert errs[-1].max() < 5e-3
    assert errs[-1, 0] < errs[0, 0] and errs[-1, 1] < errs[0, 1]


@pytest.mark.parametrize("h", [0.05, 0.2, 0.45])
def test_sphere_plane_cap_matches_analytic(h):
    v_exact, a_exact, z_exact = cap(h)
    s = sphere(5000)
    n = np.array([0.0, 0.6, 0.8])
    c = exact_plane_contact(s, n, R - h)
    assert c.flag
    assert c.volume == pytest.approx(v_exact, rel=5e-3)
    assert c.area == pytest.approx(a_exact, rel=5e-3)
    assert np.allclose(c.normal, n, atol=1e-9)  # the section is flat: exactly the plane normal
    assert np.allclose(c.centroid, z_exact * n, atol=2e-3)
    assert np.allclose(c.S, -c.area * n, atol=1e-12)


@pytest.mark.parametrize("make", [lambda: sand(400, seed=0), lambda: bolt(1000)], ids=["sand", "bolt"])
def test_finite_differences_dV_du_is_S_and_dV_dtheta_is_G(make):
    s = make()
    h = 1e-5
    for p, q, c in contacting_poses(s, 3, seed=1):
        fd_u = [(exact_pair_contact(s, s, p + h * e, q).volume
                 - exact_pair_contact(s, s, p - h * e, q).volume) / (2 * h) for e in np.eye(3)]
        fd_t = []
        for e in np.eye(3):  # rotate B about A's centroid by +-h
            qp, qm = axis_angle_to_quat(e, h), axis_angle_to_quat(e, -h)
            vp = exact_pair_contact(s, s, quat_rotate(qp, p), quat_mul(qp, q)).volume
            vm = exact_pair_contact(s, s, quat_rotate(qm, p), quat_mul(qm, q)).volume
            fd_t.append((vp - vm) / (2 * h))
        np.testing.assert_allclose(fd_u, c.S, rtol=1e-3, atol=1e-6)
        np.testing.assert_allclose(fd_t, c.G, rtol=1e-3, atol=1e-6)
        # Derived fields follow their definitions.
        assert c.area == pytest.approx(np.linalg.norm(c.S))
        np.testing.assert_allclose(c.normal, -c.S / np.linalg.norm(c.S))
        np.testing.assert_allclose(np.cross(c.point, c.S), c.G - c.S * (c.S @ c.G) / (c.S @ c.S),
                                   atol=1e-12)


@pytest.mark.parametrize("make", [lambda: sand(400, seed=0), lambda: bolt(1000)], ids=["sand", "bolt"])
def test_the_hessian_of_V_matches_second_differences_in_translation_and_rotation(make):
    """z.Hz of the Boolean's Hessian equals the second difference of V along z = (du, dtheta)
    (dtheta: B turned about its own centroid) over 0.2 % of the depth; on the sand grain, in
    translation over 5 % of the depth, the expansion V0 + J.z + z.Hz/2 leaves under a quarter
    of what the first-order one leaves (the bolt's flat faces meet edges within such a step)."""
    s = make()
    rng = np.random.default_rng(2)
    poses = contacting_poses(s, 3, seed=3)
    _, gap, hess = exact_pair_expansions(s, s, [p for p, _, _ in poses], [q for _, q, _ in poses],
                                         workers=1)
    assert np.all(gap == 0)
    for (p, q, c), h in zip(poses, hess):
        np.testing.assert_allclose(h, h.T, atol=1e-12)

        def volume(z):
            angle = np.linalg.norm(z[3:])
            turn = axis_angle_to_quat(z[3:], angle) if angle > 0 else ID
            return exact_pair_contact(s, s, p + z[:3], quat_mul(turn, q)).volume

        def scaled(z, fraction):  # B's surface moves by up to `fraction` of the depth
            depth = 2 * c.volume / c.area
            return z * fraction * depth / (np.linalg.norm(z[:3]) + np.linalg.norm(z[3:]) * s.r_bound)

        J = np.r_[c.S, c.G - np.cross(p, c.S)]
        for k in range(6):
            z = np.r_[c.S / c.area, 0, 0, 0] if k == 0 else rng.normal(size=6) * [1, 1, 1, 0, 0, 0] \
                if k < 3 else rng.normal(size=6) * [0, 0, 0, 1, 1, 1] if k < 5 else rng.normal(size=6)
            small = scaled(z, 0.002)
            assert small @ h @ small == pytest.approx(volume(small) - 2 * c.volume + volume(-small),
                                                      rel=0.01)
            if k < 3 and s.name == "sand":
                z = scaled(z, 0.05)
                first = volume(z) - c.volume - J @ z
                assert abs(first - 0.5 * z @ h @ z) < 0.25 * abs(first)


def test_plane_distance_derivative_is_section_area():
    s = sand(400, seed=0)
    n = np.array([0.3, -0.5, 0.81])
    n /= np.linalg.norm(n)
    h = 1e-6
    for d in (0.38, 0.45, 0.55):
        c = exact_plane_contact(s, n, d)
        fd = (exact_plane_contact(s, n, d + h).volume - exact_plane_contact(s, n, d - h).volume) / (2 * h)
        assert fd == pytest.approx(n @ c.S, rel=1e-4)  # dV/dd = n . S = -section area


@pytest.mark.parametrize("make", [lambda: sand(400, seed=0), lambda: bolt(400)], ids=["sand", "bolt"])
def test_swapping_particles_keeps_V_and_reverses_S(make):
    s = make()
    for p, q, c in contacting_poses(s, 3, seed=2):
        qi = quat_conj(q)
        pi = -quat_rotate(qi, p)  # A's pose in B's frame
        c2 = exact_pair_contact(s, s, pi, qi)
        assert c2.volume == pytest.approx(c.volume, rel=1e-9)
        np.testing.assert_allclose(quat_rotate(q, c2.S), -c.S, atol=1e-12)
        # G of A's faces about B's centroid, expressed in A's frame: -G_AB + t x S_AB.
        np.testing.assert_allclose(quat_rotate(q, c2.G), -c.G + np.cross(p, c.S), atol=1e-12)
        np.testing.assert_allclose(quat_rotate(q, c2.centroid) + p, c.centroid, atol=1e-9)


def test_volume_agrees_with_manifold_and_flags_are_consistent():
    s = sand(400, seed=0)
    rng = np.random.default_rng(3)
    n = 200
    pos = random_directions(rng, n) * rng.uniform(1.8 * s.r_inner, 2 * s.r_bound, n)[:, None]
    quat = random_quaternions(rng, n)
    res = exact_pair_contacts(s, s, pos, quat, workers=1)
    a = m3.Manifold(m3.Mesh64(vert_properties=s.vertices, tri_verts=s.faces.astype(np.uint64)))
    for k in range(0, n, 10):
        m = np.hstack([quat_to_matrix(quat[k]), pos[k][:, None]])
        assert res.volume[k] == pytest.approx((a ^ a.transform(m)).volume(), rel=1e-9, abs=1e-15)
    assert np.array_equal(res.flag, res.volume > 0)
    assert 0.2 < res.flag.mean() < 0.9
    assert np.all(res.area[~res.flag] == 0) and np.all(res.normal[~res.flag] == 0)


def test_disjoint_poses():
    s = bolt(400)
    far = exact_pair_contact(s, s, [2.5, 0, 0], ID)
    assert not far.flag and far.volume == 0 and np.all(far.S == 0)
    # Inside the bounding spheres but apart: two parallel bolts side by side.
    near = exact_pair_contact(s, s, [0.0, 0.0, 1.2], ID)
    assert np.linalg.norm([0, 0, 1.2]) < 2 * s.r_bound
    assert not near.flag and near.volume == 0
    tip = s.vertices[np.argmax(np.linalg.norm(s.vertices, axis=1))]
    u = tip / np.linalg.norm(tip)
    plane = exact_plane_contact(s, u, s.r_bound + 0.01)
    assert not plane.flag and plane.volume == 0
    grazing = exact_plane_contact(s, u, s.r_bound - 0.02)  # only the farthest corner reaches
    assert grazing.flag and 0 < grazing.volume < 1e-3


def test_full_inclusion_and_deep_overlap():
    big, small = sphere(1000), sphere(400)
    k = 0.3
    inside = exact_pair_contact(big, small, [0.05, 0.02, 0.0], ID, scale_b=k)
    assert inside.flag
    assert inside.volume == pytest.approx(np.pi / 6 * k**3, rel=1e-9)  # all of B
    assert inside.area < 1e-12 and np.all(inside.normal == 0)
    assert np.allclose(inside.point, [0.05, 0.02, 0.0], atol=1e-9)  # falls back to the centroid
    around = exact_pair_contact(small, big, [0.0, 0.03, 0.0], ID, scale_b=3.0)
    assert around.volume == pytest.approx(np.pi / 6, rel=1e-9) and around.area < 1e-12
    s = sand(400, seed=0)
    deep = exact_pair_contact(s, s, [0.05, 0.0, 0.0], axis_angle_to_quat([0, 0, 1], 0.3))
    assert 0.5 * np.pi / 6 < deep.volume < np.pi / 6
    h = 1e-5
    fd = (exact_pair_contact(s, s, [0.05 + h, 0, 0], axis_angle_to_quat([0, 0, 1], 0.3)).volume
          - exact_pair_contact(s, s, [0.05 - h, 0, 0], axis_angle_to_quat([0, 0, 1], 0.3)).volume) / (2 * h)
    assert fd == pytest.approx(deep.S[0], rel=1e-3, abs=1e-6)


def test_batched_equals_single_on_two_workers():
    s = sand(400, seed=0)
    rng = np.random.default_rng(4)
    n = 300
    pos = random_directions(rng, n) * rng.uniform(0.7, 1.2, n)[:, None]
    quat = random_quaternions(rng, n)
    batch = exact_pair_contacts(s, s, pos, quat, workers=2)
    for k in (0, 77, 299):
        one = exact_pair_contact(s, s, pos[k], quat[k])
        for f, v in one.as_dict().items():
            np.testing.assert_array_equal(getattr(batch, f)[k], v)
    normals, dists = random_directions(rng, n), rng.uniform(0.35, 0.65, n)
    pb = exact_plane_contacts(s, normals, dists, workers=2)
    assert len(pb) == n
    one = exact_plane_contact(s, normals[5], dists[5])
    assert pb.volume[5] == one.volume
