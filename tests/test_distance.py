"""Signed distances between convex primitives: closed forms, coal, finite differences, symmetry.

coal (the maintained successor of hpp-fcl) is the independent reference where
it is present; the closed forms below need nothing but numpy. Where coal is
wrong (its EPA on some cylinder pairs, its sphere-cylinder penetration) the
tests say so and check against something else: a penetration depth is bounded
from above by the overlap of the two shapes along any direction, so an answer
whose normal's overlap equals its depth is certified conservative, and one no
deeper than coal's EPA (a lower bound where it converges) is exact.
"""

from __future__ import annotations

import numpy as np
import pytest

from tinode.kernels.distance import BOX, CAPSULE, CYLINDER, SPHERE, distances

NAMES = {SPHERE: "sphere", CAPSULE: "capsule", BOX: "box", CYLINDER: "cylinder"}
ORDERED = [(a, b) for a in range(4) for b in range(4)]
# Pairs whose penetration depth is exact (no cylinder beside a capsule, box or cylinder).
EXACT = {(a, b) for a, b in ORDERED if CYLINDER not in (a, b) or SPHERE in (a, b)}
N = 300


# ---------------------------------------------------------------- numpy references

def rotation(pose):
    """(..., 3, 3) rotations of (..., 7) poses x, y, z, qw, qx, qy, qz (q normalized here)."""
    q = pose[..., 3:] / np.linalg.norm(pose[..., 3:], axis=-1, keepdims=True)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack([np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
                     np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
                     np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1)], -2)


def local(pose, x):
    """World points x (N, 3) in the frames of poses (N, 7)."""
    return np.einsum("nji,nj->ni", rotation(pose), x - pose[:, :3])


def point_segment(l, h):
    """Distance of local points l (N, 3) to the segment z in [-h, h]."""
    return np.linalg.norm(l - np.stack([0 * h, 0 * h, np.clip(l[:, 2], -h, h)], 1), axis=1)


def sdf(t, size, pose, x):
    """Exact signed distance of world points x (N, 3) to shapes of one type t (inside < 0)."""
    l = local(pose, x)
    if t == SPHERE:
        return np.linalg.norm(l, axis=1) - size[:, 0]
    if t == CAPSULE:
        return point_segment(l, size[:, 1]) - size[:, 0]
    if t == BOX:
        q = np.abs(l) - size
    else:
        q = np.stack([np.hypot(l[:, 0], l[:, 1]) - size[:, 0], np.abs(l[:, 2]) - size[:, 1]], 1)
    return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(axis=1), 0)


def support_value(t, size, pose, u):
    """h(u) = max over the shape of u . x, radius included, for directions u (N, K, 3)."""
    l = np.einsum("nji,nkj->nki", rotation(pose), u)
    s = size[:, None, :]
    core = {SPHERE: lambda: 0 * l[..., 0],
            CAPSULE: lambda: s[..., 1] * np.abs(l[..., 2]),
            BOX: lambda: np.sum(np.abs(l) * s, axis=-1),
            CYLINDER: lambda: s[..., 0] * np.hypot(l[..., 0], l[..., 1]) + s[..., 1] * np.abs(l[..., 2])}[t]()
    radius = s[..., 0] if t in (SPHERE, CAPSULE) else 0
    return np.einsum("nkj,nj->nk", u, pose[:, :3]) + core + radius


def overlap(ta, sa, pa, tb, sb, pb, u):
    """h_A(u) + h_B(-u) for directions u (N, K, 3): a bound on the depth from above along each."""
    return support_value(ta, sa, pa, u) + support_value(tb, sb, pb, -u)


def sphere_points(k):
    """k near-uniform unit vectors (Fibonacci)."""
    i = np.arange(k) + 0.5
    z = 1 - 2 * i / k
    phi = np.pi * (3 - 5 ** 0.5) * i
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def dense_depth(ta, sa, pa, tb, sb, pb, k=2000, per_circle=360):
    """Least overlap over a dense set of directions: k over the sphere and per_circle on each
    great circle across a segment axis (where the overlap has its kinks): an upper bound on the depth."""
    n = len(sa)
    dirs = [np.broadcast_to(sphere_points(k), (n, k, 3))]
    th = np.linspace(0, 2 * np.pi, per_circle, endpoint=False)
    for t, pose in ((ta, pa), (tb, pb)):
        R = rotation(pose)
        axes = {SPHERE: [], CAPSULE: [2], BOX: [0, 1, 2], CYLINDER: [2]}[t]
        for j in axes:
            e1, e2 = R[:, :, (j + 1) % 3], R[:, :, (j + 2) % 3]
            dirs.append(np.cos(th)[None, :, None] * e1[:, None] + np.sin(th)[None, :, None] * e2[:, None])
    u = np.concatenate(dirs, axis=1)
    return overlap(ta, sa, pa, tb, sb, pb, u).min(axis=1)


def segment_distance(p1, q1, p2, q2):
    """Distance between segments p1q1 and p2q2 (N, 3) of non-zero length (Ericson 5.1.9)."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e = np.sum(d1 * d1, 1), np.sum(d2 * d2, 1)
    b, c, f = np.sum(d1 * d2, 1), np.sum(d1 * r, 1), np.sum(d2 * r, 1)
    denom = a * e - b * b
    with np.errstate(divide="ignore", invalid="ignore"):
        s = np.where(denom > 1e-14 * a * e, np.clip((b * f - c * e) / denom, 0, 1), 0.0)
        t = (b * s + f) / e
        s = np.where(t < 0, np.clip(-c / a, 0, 1), np.where(t > 1, np.clip((b - c) / a, 0, 1), s))
    t = np.clip(t, 0, 1)
    return np.linalg.norm(p1 + s[:, None] * d1 - p2 - t[:, None] * d2, axis=1)


def segment_ends(size, pose):
    """World end points of capsules' core segments."""
    axis = rotation(pose)[:, :, 2] * size[:, 1:2]
    return pose[:, :3] - axis, pose[:, :3] + axis


# ---------------------------------------------------------------- random cases

def random_quat(rng, n):
    """Random rotations as quaternions of random length (the kernel normalizes)."""
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True) * rng.uniform(0.5, 2.0, (n, 1))


def random_sizes(rng, t, n):
    s = rng.uniform(0.05, 0.4, (n, 3))
    if t == SPHERE:
        s[:, 1:] = 0
    elif t in (CAPSULE, CYLINDER):
        s[:, 2] = 0
    return s


def random_case(rng, ta, tb, n=N, spread=0.5):
    """n pairs of types (ta, tb) at random poses, about half of them in penetration."""
    pa = np.hstack([rng.uniform(-spread, spread, (n, 3)), random_quat(rng, n)])
    pb = np.hstack([rng.uniform(-spread, spread, (n, 3)), random_quat(rng, n)])
    return np.full(n, ta), random_sizes(rng, ta, n), pa, np.full(n, tb), random_sizes(rng, tb, n), pb


def run(case):
    return distances(*case)


def seed(ta, tb):
    return 1000 + 10 * ta + tb


@pytest.fixture(scope="module")
def cases():
    """Per ordered type pair: (case, result) of N random pairs."""
    out = {}
    for ta, tb in ORDERED:
        case = random_case(np.random.default_rng(seed(ta, tb)), ta, tb)
        out[ta, tb] = (case, run(case))
    return out


# ---------------------------------------------------------------- closed forms (no coal)

def test_sphere_sphere_closed_form(rng):
    case = random_case(rng, SPHERE, SPHERE)
    d, n, wa, wb = run(case)
    _, sa, pa, _, sb, pb = case
    c = pb[:, :3] - pa[:, :3]
    dist = np.linalg.norm(c, axis=1)
    np.testing.assert_allclose(d, dist - sa[:, 0] - sb[:, 0], atol=1e-12)
    np.testing.assert_allclose(n, c / dist[:, None], atol=1e-12)
    np.testing.assert_allclose(wa, pa[:, :3] + sa[:, :1] * n, atol=1e-12)
    np.testing.assert_allclose(wb, pb[:, :3] - sb[:, :1] * n, atol=1e-12)


@pytest.mark.parametrize("shape", [CAPSULE, BOX, CYLINDER])
def test_sphere_against_shape_closed_form(shape, rng):
    # A sphere's signed distance is the shape's exact signed distance at its centre, less its radius,
    # in penetration as well: exact for every shape.
    for ta, tb in ((SPHERE, shape), (shape, SPHERE)):
        case = random_case(rng, ta, tb)
        d, n, wa, wb = run(case)
        sphere = 0 if ta == SPHERE else 3
        other = 3 - sphere
        ts, ss, ps = case[sphere:sphere + 3]
        _, so, po = case[other:other + 3]
        expect = sdf(shape, so, po, ps[:, :3]) - ss[:, 0]
        assert (expect < 0).sum() > N // 5 and (expect > 0).sum() > N // 5
        np.testing.assert_allclose(d, expect, atol=1e-9)


def test_capsule_capsule_closed_form(rng):
    case = random_case(rng, CAPSULE, CAPSULE)
    d, n, wa, wb = run(case)
    _, sa, pa, _, sb, pb = case
    core = segment_distance(*segment_ends(sa, pa), *segment_ends(sb, pb))
    apart = core > 1e-6   # cores crossing exactly have measure zero here
    assert apart.all()
    expect = core - sa[:, 0] - sb[:, 0]
    assert (expect < 0).sum() > N // 5
    np.testing.assert_allclose(d, expect, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(wb - wa, axis=1), np.abs(d), atol=1e-9)


def test_crossing_capsules_depth_is_radii():
    # Core segments through one point: the depth is the sum of radii, along the axes' cross product.
    rng = np.random.default_rng(7)
    n = 50
    qa, qb = random_quat(rng, n), random_quat(rng, n)
    centre = rng.uniform(-1, 1, (n, 3))
    sa, sb = random_sizes(rng, CAPSULE, n), random_sizes(rng, CAPSULE, n)
    pa, pb = np.hstack([centre, qa]), np.hstack([centre, qb])
    d, n_, _, _ = distances(np.full(n, CAPSULE), sa, pa, np.full(n, CAPSULE), sb, pb)
    np.testing.assert_allclose(d, -(sa[:, 0] + sb[:, 0]), atol=1e-12)
    cross = np.cross(rotation(pa)[:, :, 2], rotation(pb)[:, :, 2])
    cross /= np.linalg.norm(cross, axis=1, keepdims=True)
    np.testing.assert_allclose(np.abs(np.sum(n_ * cross, 1)), 1, atol=1e-9)


def test_box_box_aligned_closed_form(rng):
    # Boxes sharing an orientation: per-axis gaps in that frame give the distance, or the depth.
    n = N
    q = random_quat(rng, n)
    sa, sb = random_sizes(rng, BOX, n), random_sizes(rng, BOX, n)
    pa = np.hstack([rng.uniform(-0.5, 0.5, (n, 3)), q])
    pb = np.hstack([rng.uniform(-0.5, 0.5, (n, 3)), q * rng.uniform(0.5, 2, (n, 1))])
    d, normal, wa, wb = distances(np.full(n, BOX), sa, pa, np.full(n, BOX), sb, pb)
    gap = np.abs(local(pa, pb[:, :3])) - sa - sb
    expect = np.where((gap > 0).any(axis=1), np.linalg.norm(np.maximum(gap, 0), axis=1), gap.max(axis=1))
    assert (expect < 0).sum() > n // 5 and (expect > 0).sum() > n // 5
    np.testing.assert_allclose(d, expect, atol=1e-9)
    # In penetration the normal is the face normal of least overlap.
    pen = expect < 0
    axis = np.argmax(gap, axis=1)
    R = rotation(pa)
    face = R[np.arange(n), :, axis]
    np.testing.assert_allclose(np.abs(np.sum(normal * face, 1))[pen], 1, atol=1e-9)


def test_witnesses_lie_on_the_surfaces(cases):
    for (ta, tb), (case, (d, n, wa, wb)) in cases.items():
        _, sa, pa, _, sb, pb = case
        assert np.isfinite(d).all() and np.isfinite(n).all() and np.isfinite(wa).all() and np.isfinite(wb).all()
        np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1, atol=1e-12)
        # Cylinder witnesses are convex combinations of rim points: inside by a chord's sagitta.
        tol = 1e-9 if CYLINDER in (ta, tb) else 1e-12
        assert np.abs(sdf(ta, sa, pa, wa)).max() < tol, (ta, tb)
        assert np.abs(sdf(tb, sb, pb, wb)).max() < tol, (ta, tb)
        apart = d > 0
        np.testing.assert_allclose((wb - wa)[apart], d[apart, None] * n[apart], atol=1e-9)
        np.testing.assert_allclose(np.sum((wb - wa) * n, 1), d, atol=1e-9)


def test_penetration_depth_is_certified(cases):
    # The overlap along the returned normal equals the depth: d is at most the true signed
    # distance in every case, and equal to it where the normal is the least-overlap direction.
    for (ta, tb), (case, (d, n, wa, wb)) in cases.items():
        pen = d < 0
        sub = [x[pen] for x in case]
        assert pen.sum() > N // 5, (ta, tb)
        f = overlap(sub[0][0], sub[1], sub[2], sub[3][0], sub[4], sub[5], n[pen][:, None, :])[:, 0]
        np.testing.assert_allclose(-d[pen], f, atol=1e-9, err_msg=f"{NAMES[ta]}-{NAMES[tb]}")


def test_penetration_depth_no_worse_than_dense_search(cases):
    # No direction of a dense set (sphere and kink circles) overlaps less than the returned one.
    for (ta, tb), (case, (d, n, wa, wb)) in cases.items():
        pen = np.flatnonzero(d < 0)[:40]
        sub = [x[pen] for x in case]
        dense = dense_depth(sub[0][0], sub[1], sub[2], sub[3][0], sub[4], sub[5])
        assert (-d[pen] <= dense + 1e-9).all(), (ta, tb, (-d[pen] - dense).max())


def test_symmetry(cases):
    for (ta, tb), (case, (d, n, wa, wb)) in cases.items():
        swapped = case[3:] + case[:3]
        d2, n2, wa2, wb2 = run(swapped)
        tol = 1e-9 if (ta, tb) in EXACT else 1e-7
        np.testing.assert_allclose(d2, d, atol=tol, err_msg=f"{NAMES[ta]}-{NAMES[tb]}")
        well = d > 1e-3   # apart: unique normals (closest points of random poses are unique)
        np.testing.assert_allclose(n2[well], -n[well], atol=1e-4)
        np.testing.assert_allclose(wa2[well], wb[well], atol=1e-4)


def test_finite_differences_of_translation(cases):
    # Moving B by +eps e raises d by eps (n . e); moving A lowers it: central differences.
    eps = 1e-5
    for (ta, tb), (case, (d, n, wa, wb)) in cases.items():
        rng = np.random.default_rng(seed(ta, tb) + 1)
        e = rng.normal(size=(N, 3))
        e /= np.linalg.norm(e, axis=1, keepdims=True)
        shifted = []
        for which, sign in ((5, 1), (5, -1), (2, 1), (2, -1)):
            c = list(case)
            c[which] = c[which].copy()
            c[which][:, :3] += sign * eps * e
            shifted.append(run(c)[0])
        slope_b = (shifted[0] - shifted[1]) / (2 * eps)
        slope_a = (shifted[2] - shifted[3]) / (2 * eps)
        ne = np.sum(n * e, 1)
        # Apart the distance is smooth wherever the closest points are unique; in penetration
        # the exact pairs' depth is locally linear in a translation.
        check = d > 1e-3
        if (ta, tb) in EXACT:
            check |= d < -1e-3
        # With a cylinder the distance is good to GJK_TOL (1e-10 m): 1e-5 in a difference over eps.
        tol = 1e-4 if CYLINDER in (ta, tb) else 1e-6
        assert np.abs(slope_b - ne)[check].max() < tol, (ta, tb)
        assert np.abs(slope_a + ne)[check].max() < tol, (ta, tb)


# ---------------------------------------------------------------- degenerate and touching cases

def pose(x=(0, 0, 0), q=(1, 0, 0, 0)):
    return np.array([[*x, *q]], dtype=float)


def one(ta, sa, pa, tb, sb, pb):
    d, n, wa, wb = distances([ta], np.array([sa], float), pa, [tb], np.array([sb], float), pb)
    assert np.isfinite(d).all() and np.isfinite(n).all() and np.isfinite(wa).all() and np.isfinite(wb).all()
    np.testing.assert_allclose(np.linalg.norm(n), 1, atol=1e-12)
    return d[0], n[0], wa[0], wb[0]


def test_parallel_capsules():
    s = (0.1, 0.5, 0)
    for gap in (0.5, 0.2, 0.15, 0.05, 0.0):   # side by side, from apart to coaxial
        d, n, wa, wb = one(CAPSULE, s, pose(), CAPSULE, s, pose((gap, 0, 0)))
        assert abs(d - (gap - 0.2)) < 1e-12
        if gap > 0:
            np.testing.assert_allclose(np.abs(n), [1, 0, 0], atol=1e-12)
    # Coaxial, end to end: apart by 0.3, and overlapping.
    d, n, *_ = one(CAPSULE, s, pose(), CAPSULE, s, pose((0, 0, 1.5)))
    assert abs(d - 0.3) < 1e-12 and abs(n[2] - 1) < 1e-12
    d, n, *_ = one(CAPSULE, s, pose(), CAPSULE, s, pose((0, 0, 0.9)))
    assert abs(d + 0.2) < 1e-12


def test_box_face_on_face():
    a, b = (0.2, 0.3, 0.1), (0.1, 0.1, 0.05)
    for z, expect in ((0.25, 0.1), (0.15, 0.0), (0.1, -0.05), (0.0, -0.15)):
        d, n, wa, wb = one(BOX, a, pose(), BOX, b, pose((0.05, -0.1, z)))
        assert abs(d - expect) < 1e-12, (z, d)
        if z > 0.15 or 0 < z < 0.15:
            np.testing.assert_allclose(n, [0, 0, 1], atol=1e-12)
    # A box resting on a cylinder's cap, and a cylinder on its side on a box.
    d, n, *_ = one(CYLINDER, (0.3, 0.2, 0), pose(), BOX, b, pose((0.1, 0, 0.25)))
    assert abs(d) < 1e-12
    half = np.sqrt(0.5)
    d, n, *_ = one(BOX, a, pose(), CYLINDER, (0.1, 0.2, 0), pose((0, 0, 0.2), (half, half, 0, 0)))
    assert abs(d) < 1e-12


@pytest.mark.parametrize("ta,tb", ORDERED)
def test_concentric(ta, tb):
    sizes = {SPHERE: (0.2, 0, 0), CAPSULE: (0.1, 0.3, 0), BOX: (0.2, 0.3, 0.4), CYLINDER: (0.25, 0.15, 0)}
    q = (0.9, 0.1, -0.3, 0.2)
    d, n, wa, wb = one(ta, sizes[ta], pose((0.1, 0.2, 0.3)), tb, sizes[tb], pose((0.1, 0.2, 0.3), q))
    assert d < 0
    # Same pose: the depth is the least over axes of the two extents (exact: the centres coincide).
    if ta == tb and ta != CYLINDER:
        d, *_ = one(ta, sizes[ta], pose((1, 2, 3), q), tb, sizes[tb], pose((1, 2, 3), q))
        extent = {SPHERE: 0.2, CAPSULE: 0.1, BOX: 0.2}[ta]
        assert abs(d + 2 * extent) < 1e-12


def test_degenerate_sizes():
    # Zero radius (a point), zero-length capsule and cylinder (a sphere, a disk), a flat box.
    for ta, sa in ((SPHERE, (0, 0, 0)), (CAPSULE, (0.1, 0, 0)), (CYLINDER, (0.2, 0, 0)), (BOX, (0.2, 0.2, 0))):
        for tb, sb in ((SPHERE, (0.1, 0, 0)), (BOX, (0.1, 0.2, 0.3)), (CYLINDER, (0.1, 0.2, 0))):
            for x in ((0.5, 0.1, 0.2), (0.05, 0.02, 0.01), (0, 0, 0)):
                one(ta, sa, pose(), tb, sb, pose(x, (0.8, 0.2, 0.3, 0.1)))
    d, *_ = one(SPHERE, (0, 0, 0), pose((0, 0, 1)), BOX, (0.1, 0.2, 0.3), pose())
    assert abs(d - 0.7) < 1e-12


def test_quaternion_scale_does_not_matter(rng):
    case = random_case(rng, BOX, CYLINDER, n=50)
    d, n, wa, wb = run(case)
    scaled = list(case)
    scaled[2] = case[2].copy()
    scaled[2][:, 3:] *= 7.5
    d2, n2, wa2, wb2 = run(scaled)
    np.testing.assert_allclose(d2, d, atol=1e-12)


def test_bad_input():
    z, p = np.zeros((2, 3)), np.tile(pose(), (2, 1))
    ok = ([0, 1], z, p, [2, 3], z, p)
    distances(*ok)
    with pytest.raises(ValueError, match="type_a"):
        distances([0, 4], z, p, [2, 3], z, p)
    with pytest.raises(ValueError, match="type_b"):
        distances([0, 1], z, p, [2, -1], z, p)
    with pytest.raises(ValueError, match="type_b"):
        distances([0, 1], z, p, [2], z, p)
    with pytest.raises(ValueError, match="type_a"):
        distances([0.5, 1], z, p, [2, 3], z, p)
    with pytest.raises(ValueError, match="size_a"):
        distances([0, 1], np.zeros((2, 2)), p, [2, 3], z, p)
    with pytest.raises(ValueError, match="size_b"):
        distances([0, 1], z, p, [2, 3], z - 0.1, p)
    with pytest.raises(ValueError, match="pose_a"):
        distances([0, 1], z, p[:, :6], [2, 3], z, p)
    with pytest.raises(ValueError, match="pose_b"):
        distances([0, 1], z, p, [2, 3], z, np.zeros((2, 7)))
    with pytest.raises(ValueError, match="pose_a"):
        distances([0, 1], z, p + np.nan, [2, 3], z, p)
    d, n, wa, wb = distances(np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 7)),
                             np.zeros(0, int), np.zeros((0, 3)), np.zeros((0, 7)))
    assert d.shape == (0,) and n.shape == wa.shape == wb.shape == (0, 3)


# ---------------------------------------------------------------- against coal

def coal_shape(coal, t, s):
    if t == SPHERE:
        return coal.Sphere(s[0])
    if t == CAPSULE:
        return coal.Capsule(s[0], 2 * s[1])
    if t == BOX:
        return coal.Box(2 * s[0], 2 * s[1], 2 * s[2])
    return coal.Cylinder(s[0], 2 * s[1])


def coal_distances(coal, case):
    """coal's (d, normal, p1, p2) per row. Its GJK is asked for 1e-10 (tighter fails on cylinders)."""
    ta, sa, pa, tb, sb, pb = case
    Ra, Rb = rotation(pa), rotation(pb)
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    req.gjk_tolerance = 1e-10
    req.gjk_max_iterations = 1000
    req.epa_tolerance = 1e-8
    req.epa_max_iterations = 1000
    out = np.empty((len(ta), 10))
    for i in range(len(ta)):
        res = coal.DistanceResult()
        coal.distance(coal_shape(coal, ta[i], sa[i]), coal.Transform3s(Ra[i], pa[i, :3]),
                      coal_shape(coal, tb[i], sb[i]), coal.Transform3s(Rb[i], pb[i, :3]), req, res)
        out[i] = [res.min_distance, *res.normal, *res.getNearestPoint1(), *res.getNearestPoint2()]
    return out[:, 0], out[:, 1:4], out[:, 4:7], out[:, 7:10]


@pytest.fixture(scope="module")
def coal_results(cases):
    coal = pytest.importorskip(
        "coal", reason="coal, the independent distance reference, is not installed: pip install -e .[test]")
    return {key: coal_distances(coal, case) for key, (case, _) in cases.items()}


@pytest.mark.parametrize("ta,tb", ORDERED, ids=[f"{NAMES[a]}-{NAMES[b]}" for a, b in ORDERED])
def test_separated_against_coal(ta, tb, cases, coal_results):
    case, (d, n, wa, wb) = cases[ta, tb]
    dc, nc, p1, p2 = coal_results[ta, tb]
    apart = dc > 1e-6
    assert apart.sum() > N // 5
    assert (d[apart] > 0).all()
    assert np.abs(d - dc)[apart].max() < 1e-6
    # Witnesses: unique for random poses, but on a cylinder's rim or cap the distance is flat
    # to second order along the contact, so a 1e-10 distance tolerance leaves ~1e-5 m in both.
    far = dc > 1e-3
    tol = 1e-4 if CYLINDER in (ta, tb) else 1e-6
    assert np.abs(wa - p1)[far].max() < tol
    assert np.abs(wb - p2)[far].max() < tol
    assert np.abs(n - nc)[far].max() < tol


@pytest.mark.parametrize("ta,tb", ORDERED, ids=[f"{NAMES[a]}-{NAMES[b]}" for a, b in ORDERED])
def test_penetration_against_coal(ta, tb, cases, coal_results):
    case, (d, n, wa, wb) = cases[ta, tb]
    dc, nc, p1, p2 = coal_results[ta, tb]
    valid = dc > -1e300   # coal answers -DBL_MAX where its EPA fails
    pen = (dc < -1e-6) & valid
    assert pen.sum() > N // 5
    assert (d[pen] < 0).all()
    if SPHERE in (ta, tb) and CYLINDER in (ta, tb):
        # coal (3.0.3) takes a sphere centre inside a cylinder to the side even where a cap is
        # nearer: up to 0.26 m too deep here. The closed form is checked in
        # test_sphere_against_shape_closed_form.
        return
    if (ta, tb) in EXACT:
        assert np.abs(d - dc)[pen].max() < 1e-6
        np.testing.assert_allclose(np.sum(n * nc, 1)[pen], 1, atol=1e-6)
    else:
        # coal's EPA depth is a lower bound where it converges, ours a certified upper bound:
        # ours is never deeper than coal's by more than coal's tolerance. Where coal is deeper
        # than our certified bound, coal is wrong (and it is, in a few cases per hundred).
        assert (d - dc)[pen].min() > -1e-7
