"""Signed distances between convex primitives, batched (Taichi).

Shape codes and the layout of a primitive's size, in its own frame:

- SPHERE:   size = (radius, 0, 0), centred at the origin.
- CAPSULE:  size = (radius, half_length, 0), the segment along local z.
- BOX:      size = (half_x, half_y, half_z).
- CYLINDER: size = (radius, half_length, 0), along local z.

:func:`signed_distance` (a ``ti.func``, for kernels that inline it) and
:func:`distances` (numpy in, numpy out) answer, per pair (A, B), the signed
distance ``d`` [m] (positive apart, negative in penetration), the unit normal
``n`` from A to B (moving B by ``+eps n`` raises ``d`` by ``eps`` to first
order) and witness points ``wa`` on A and ``wb`` on B in the world frame: the
closest points when apart (``wb - wa = d n``), the deepest points along ``n``
in penetration (``(wb - wa) . n = d``).

Method. Every shape is a *core* swept by a ball: a sphere is a point swept by
its radius, a capsule a segment swept by its radius, a box and a cylinder are
their own cores (radius 0). GJK finds the closest points of the two cores
(support functions only; the closest point of the simplex to the origin by
enumerating its sub-simplices), and the radii are subtracted afterwards, which
is exact for sphere-swept shapes, penetration included, while the cores stay
apart. When the cores touch or intersect, the depth is
``min_u h_A(u) + h_B(-u)`` over unit directions ``u`` (``h`` the support
function with the radius), evaluated over a set of candidate directions: the
axes of both shapes, their cross products, the centre difference and its parts
across each capsule's or cylinder's axis. That minimum is exact for
sphere-sphere, sphere-capsule, capsule-capsule, sphere-box, sphere-cylinder,
capsule-box and box-box (the candidates hold the facet normals of the
Minkowski difference of the cores, or of a point and the core, where the
deepest direction lies); with a cylinder and a capsule, box or cylinder the
deepest direction may lie on a curved patch, so a short descent over the
sphere of directions follows, and the answer is conservative: any direction's
overlap bounds the depth from above, so ``d`` is at most the true value.

Accuracy: apart, about 1e-10 m (GJK stops when the gap between its upper and
lower bounds on the distance falls below :data:`GJK_TOL`, or after
:data:`GJK_MAX_ITERS` steps); in penetration, exact cases to rounding.
"""

import numpy as np
import taichi as ti

from .runtime import ensure_init, launcher

SPHERE, CAPSULE, BOX, CYLINDER = 0, 1, 2, 3

# GJK stops once |v| - v.w/|v|, the gap between the distance it holds (|v|)
# and the lower bound the last support point proves (v.w/|v|), is below this [m].
GJK_TOL = 1e-10
# Polytopes converge in a handful of steps; curved cylinders converge linearly.
GJK_MAX_ITERS = 64
# Cores closer than this [m] count as touching: the penetration search takes over,
# since the direction of a shorter v is noise.
CORE_CONTACT = 1e-12
# Candidate directions of the penetration search (each tried with both signs)
# and the descent steps that follow them when a cylinder is involved.
N_CANDIDATES = 19
DESCENT_STEPS = 24


@ti.func
def _radius(t, s):
    """Radius swept around the core of shape ``t`` with size ``s`` [m]."""
    return ti.select((t == SPHERE) | (t == CAPSULE), s[0], s[0] * 0)


@ti.func
def _support(t, s, R, p, d):
    """The point of shape ``t``'s core (size ``s``, pose R, p) farthest along world direction ``d``."""
    zero = s[0] * 0
    l = R.transpose() @ d
    x = ti.Vector([zero, zero, zero])
    hz = ti.select(l[2] >= 0, s[1], -s[1])
    if t == BOX:
        x = ti.Vector([ti.select(l[j] >= 0, s[j], -s[j]) for j in ti.static(range(3))])
    elif t == CAPSULE:
        x[2] = hz
    elif t == CYLINDER:
        # Flat caps and a sharp rim: the rim point under the direction's radial part.
        rho = ti.sqrt(l[0] * l[0] + l[1] * l[1])
        if rho > 0:
            x[0] = s[0] * l[0] / rho
            x[1] = s[0] * l[1] / rho
        x[2] = hz
    return p + R @ x


@ti.func
def _row(M, i):
    """Row ``i`` (runtime index) of a 4x3 matrix as a 3-vector."""
    return ti.Vector([M[i, c] for c in ti.static(range(3))])


@ti.func
def _closest_on_simplex(W, n):
    """Barycentric weights (4,) of the point of the hull of ``W``'s first ``n`` rows nearest the origin.

    Every sub-simplex (15 subsets of up to 4 points) is projected on: the
    origin onto its affine hull by a 3x3 Gram system (unused dimensions padded
    with the identity), kept when its weights are all >= 0; the least norm of
    those is the hull's nearest point, whichever face holds it. Near-singular
    subsets are skipped: their lower-dimensional faces answer within rounding.
    Weights of points outside the chosen subset are 0.
    """
    zero = W[0, 0] * 0
    best = zero + ti.f64(1e300)
    lam = ti.Vector([zero, zero, zero, zero])
    for mask in range(1, 16):
        if mask < (1 << n):
            idx = ti.Vector([0, 0, 0, 0])
            k = 0
            for j in ti.static(range(4)):
                if (mask >> j) & 1:
                    idx[k] = j
                    k += 1
            w0 = _row(W, idx[0])
            E = ti.Matrix([[zero, zero, zero], [zero, zero, zero], [zero, zero, zero]])
            for a in ti.static(range(3)):
                if a < k - 1:
                    e = _row(W, idx[a + 1]) - w0
                    for c in ti.static(range(3)):
                        E[c, a] = e[c]
            G = E.transpose() @ E
            for a in ti.static(range(3)):
                if a >= k - 1:
                    G[a, a] = zero + 1
            det = G.determinant()
            # det / (G00 G11 G22) is the squared sine of the subset's angles: a
            # flat triangle or tetrahedron solves badly and its faces answer anyway.
            if det > ti.max(ti.f64(1e-14) * G[0, 0] * G[1, 1] * G[2, 2], ti.f64(1e-200)):
                mu = G.inverse() @ (-(E.transpose() @ w0))
                lam0 = 1 - mu[0] - mu[1] - mu[2]
                if lam0 >= 0 and mu[0] >= 0 and mu[1] >= 0 and mu[2] >= 0:
                    v = w0 + E @ mu
                    vv = v.dot(v)
                    if vv < best:
                        best = vv
                        lam = ti.Vector([zero, zero, zero, zero])
                        lam[idx[0]] = lam0
                        for a in ti.static(range(3)):
                            if a < k - 1:
                                lam[idx[a + 1]] = mu[a]
    return lam


@ti.func
def _gjk(ta, sa, Ra, pa, tb, sb, Rb, pb):
    """Closest points of the two cores: (v = xb - xa, xa, xb), v of length 0 if they intersect."""
    zero = sa[0] * 0
    c = pb - pa
    v = c
    if v.dot(v) == 0:
        v = ti.Vector([zero + 1, zero, zero])
    # Simplex of the Minkowski difference B - A: rows W = XB - XA, with the
    # support points of either shape kept for the witnesses.
    W = ti.Matrix([[zero, zero, zero] for _ in ti.static(range(4))])
    XA = W
    XB = W
    lam = ti.Vector([zero, zero, zero, zero])
    n = 0
    xa = pa
    xb = pb
    for it in range(GJK_MAX_ITERS):
        ya = _support(ta, sa, Ra, pa, v)
        yb = _support(tb, sb, Rb, pb, -v)
        w = yb - ya
        vv = v.dot(v)
        # The first v is the centre difference, not a point of B - A: no bound yet.
        if it > 0 and vv - v.dot(w) <= ti.f64(GJK_TOL) * ti.sqrt(vv):
            break
        for r in ti.static(range(3)):
            W[n, r] = w[r]
            XA[n, r] = ya[r]
            XB[n, r] = yb[r]
        lam = _closest_on_simplex(W, n + 1)
        # Keep the points with weight > 0 (at most 3 unless the origin is inside).
        W2, XA2, XB2 = W * 0, W * 0, W * 0
        lam2 = lam * 0
        m = 0
        for j in ti.static(range(4)):
            if lam[j] > 0:
                for r in ti.static(range(3)):
                    W2[m, r] = W[j, r]
                    XA2[m, r] = XA[j, r]
                    XB2[m, r] = XB[j, r]
                lam2[m] = lam[j]
                m += 1
        W, XA, XB, lam, n = W2, XA2, XB2, lam2, m
        v_new = W.transpose() @ lam
        vv_new = v_new.dot(v_new)
        stalled = it > 0 and vv_new >= vv
        v = v_new
        # Origin inside, on the hull, or rounding no longer lets v shrink.
        if vv_new <= ti.f64(CORE_CONTACT * CORE_CONTACT) or stalled or n == 4:
            break
    xa = XA.transpose() @ lam
    xb = XB.transpose() @ lam
    if v.dot(v) <= ti.f64(CORE_CONTACT * CORE_CONTACT) or n == 4:
        v = v * 0
    return v, xa, xb


@ti.func
def _candidate(k, ta, Ra, tb, Rb, c):
    """Candidate direction ``k`` of the penetration search (unit) and whether it exists."""
    zero = c[0] * 0
    u = ti.Vector([zero, zero, zero])
    a_axes = ta != SPHERE
    b_axes = tb != SPHERE
    if k == 0:
        u[2] = zero + 1   # fallback, e.g. for concentric spheres
    elif k <= 3:
        if a_axes:
            u = ti.Vector([Ra[r, k - 1] for r in ti.static(range(3))])
    elif k <= 6:
        if b_axes:
            u = ti.Vector([Rb[r, k - 4] for r in ti.static(range(3))])
    elif k <= 15:
        if a_axes and b_axes:
            i, j = (k - 7) // 3, (k - 7) % 3
            u = ti.Vector([Ra[r, i] for r in ti.static(range(3))]).cross(
                ti.Vector([Rb[r, j] for r in ti.static(range(3))]))
    elif k == 16:
        u = c
    elif k == 17:
        if ta == CAPSULE or ta == CYLINDER:
            a = ti.Vector([Ra[r, 2] for r in ti.static(range(3))])
            u = c - c.dot(a) * a
    else:
        if tb == CAPSULE or tb == CYLINDER:
            b = ti.Vector([Rb[r, 2] for r in ti.static(range(3))])
            u = c - c.dot(b) * b
    norm = u.norm()
    ok = 0
    if norm > ti.f64(1e-150):
        u = u / norm
        ok = 1
    return u, ok


@ti.func
def _penetration(ta, sa, Ra, pa, tb, sb, Rb, pb):
    """Least overlap over the candidate directions, and descent: (depth, u, ya, yb), ya, yb core supports."""
    zero = sa[0] * 0
    ra = _radius(ta, sa)
    rb = _radius(tb, sb)
    c = pb - pa
    descend = ta == CYLINDER or tb == CYLINDER
    best = zero + ti.f64(1e300)
    best_u = ti.Vector([zero, zero, zero])
    best_ya = pa
    best_yb = pb
    step = zero
    # One loop, one call site of the supports: candidates first, then descent steps.
    for k in range(2 * N_CANDIDATES + DESCENT_STEPS):
        u = ti.Vector([zero, zero, zero])
        ok = 0
        if k < 2 * N_CANDIDATES:
            u, ok = _candidate(k // 2, ta, Ra, tb, Rb, c)
            if k % 2 == 1:
                u = -u
        elif descend:
            # Tangent part of the support function's gradient (the support
            # point of A - B) at the best direction so far.
            m = best_ya - best_yb
            g = m - m.dot(best_u) * best_u
            if k == 2 * N_CANDIDATES:
                step = 1 / (m.norm() + ra + rb + ti.f64(1e-300))
            trial = best_u - step * g
            norm = trial.norm()
            if norm > 0 and g.dot(g) > 0:
                u = trial / norm
                ok = 1
        if ok:
            ya = _support(ta, sa, Ra, pa, u)
            yb = _support(tb, sb, Rb, pb, -u)
            f = u.dot(ya - yb) + ra + rb
            if f < best:
                best, best_u, best_ya, best_yb = f, u, ya, yb
                step *= 2
            else:
                step *= 0.5
    return best, best_u, best_ya, best_yb


@ti.func
def signed_distance(ta, sa, Ra, pa, tb, sb, Rb, pb):
    """Signed distance between shape A (code ``ta``, size ``sa``, rotation ``Ra``, position ``pa``) and B.

    ``ta``/``tb`` are runtime shape codes, ``sa``/``sb`` 3-vectors (see the
    module docstring), ``Ra``/``Rb`` 3x3 rotations and ``pa``/``pb``
    positions in the world frame, all float64 [m].

    Returns (d, n, wa, wb): the signed distance [m], positive apart and
    negative in penetration; the unit normal from A to B; witness points on A
    and on B in the world frame (closest points apart, deepest points along
    ``n`` in penetration).
    """
    ra = _radius(ta, sa)
    rb = _radius(tb, sb)
    v, xa, xb = _gjk(ta, sa, Ra, pa, tb, sb, Rb, pb)
    dist = v.norm()
    d = dist - ra - rb
    n = v / ti.max(dist, ti.f64(1e-300))
    if dist == 0:
        depth, n2, ya, yb = _penetration(ta, sa, Ra, pa, tb, sb, Rb, pb)
        d, n, xa, xb = -depth, n2, ya, yb
    wa = xa + ra * n
    wb = xb - rb * n
    return d, n, wa, wb


@ti.func
def _load_pose(pose: ti.template(), i):
    """Rotation and position of row ``i`` of a (N, 7) x, y, z, qw, qx, qy, qz array (q normalized)."""
    p = ti.Vector([pose[i, 0], pose[i, 1], pose[i, 2]])
    q = ti.Vector([pose[i, 3], pose[i, 4], pose[i, 5], pose[i, 6]])
    q = q / q.norm()
    w, x, y, z = q[0], q[1], q[2], q[3]
    R = ti.Matrix([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                   [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                   [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
    return R, p


@launcher
@ti.kernel
def _distance_kernel(type_a: ti.types.ndarray(ndim=1), size_a: ti.types.ndarray(ndim=2),
                     pose_a: ti.types.ndarray(ndim=2), type_b: ti.types.ndarray(ndim=1),
                     size_b: ti.types.ndarray(ndim=2), pose_b: ti.types.ndarray(ndim=2),
                     d_out: ti.types.ndarray(ndim=1), n_out: ti.types.ndarray(ndim=2),
                     wa_out: ti.types.ndarray(ndim=2), wb_out: ti.types.ndarray(ndim=2)):
    for i in range(type_a.shape[0]):
        Ra, pa = _load_pose(pose_a, i)
        Rb, pb = _load_pose(pose_b, i)
        sa = ti.Vector([size_a[i, 0], size_a[i, 1], size_a[i, 2]])
        sb = ti.Vector([size_b[i, 0], size_b[i, 1], size_b[i, 2]])
        d, n, wa, wb = signed_distance(type_a[i], sa, Ra, pa, type_b[i], sb, Rb, pb)
        d_out[i] = d
        for r in ti.static(range(3)):
            n_out[i, r] = n[r]
            wa_out[i, r] = wa[r]
            wb_out[i, r] = wb[r]


def _types(x, name: str, n: int | None) -> np.ndarray:
    arr = np.asarray(x)
    if arr.ndim != 1 or (n is not None and arr.shape[0] != n):
        want = "(N,)" if n is None else f"({n},)"
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        if not np.issubdtype(arr.dtype, np.floating) or not np.all(arr == np.round(arr)):
            raise ValueError(f"{name} must hold integer shape codes, got dtype {arr.dtype}")
    arr = arr.astype(np.int64, copy=False)
    bad = (arr < SPHERE) | (arr > CYLINDER)
    if bad.any():
        raise ValueError(f"{name}: unknown shape code {arr[bad][0]} at row {int(np.argmax(bad))}; "
                         f"use SPHERE={SPHERE}, CAPSULE={CAPSULE}, BOX={BOX}, CYLINDER={CYLINDER}")
    return np.ascontiguousarray(arr, dtype=np.int32)


def _rows(x, name: str, n: int, cols: int) -> np.ndarray:
    arr = np.ascontiguousarray(x, dtype=np.float64)
    if arr.shape != (n, cols):
        raise ValueError(f"{name} must have shape ({n}, {cols}), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} must be finite")
    return arr


def distances(type_a, size_a, pose_a, type_b, size_b, pose_b):
    """Signed distances of N pairs of primitives (see the module docstring for the method).

    Args:
        type_a, type_b: (N,) integer shape codes (SPHERE, CAPSULE, BOX, CYLINDER).
        size_a, size_b: (N, 3) sizes [m], >= 0, laid out per shape as the module docstring says.
        pose_a, pose_b: (N, 7) poses in the world frame: x, y, z [m], qw, qx, qy, qz
            (w first; normalized here, so any non-zero quaternion will do).
    Returns:
        d (N,) signed distances [m], positive apart, negative in penetration;
        n (N, 3) unit normals from A to B; wa, wb (N, 3) witness points on A and
        on B [m] (closest points apart, deepest points along n in penetration);
        all float64.
    Raises:
        ValueError: wrong shapes, unknown shape codes, negative or non-finite
            sizes, non-finite poses or zero quaternions.
    """
    ta = _types(type_a, "type_a", None)
    n = ta.shape[0]
    tb = _types(type_b, "type_b", n)
    sa, sb = _rows(size_a, "size_a", n, 3), _rows(size_b, "size_b", n, 3)
    pa, pb = _rows(pose_a, "pose_a", n, 7), _rows(pose_b, "pose_b", n, 7)
    for name, s in (("size_a", sa), ("size_b", sb)):
        if (s < 0).any():
            raise ValueError(f"{name} must be >= 0 (row {int(np.argmax((s < 0).any(axis=1)))})")
    for name, p in (("pose_a", pa), ("pose_b", pb)):
        qn = np.linalg.norm(p[:, 3:], axis=1)
        if (qn == 0).any():
            raise ValueError(f"{name}: zero quaternion at row {int(np.argmax(qn == 0))}")
    d = np.empty(n)
    normal, wa, wb = np.empty((n, 3)), np.empty((n, 3)), np.empty((n, 3))
    if n:
        ensure_init()
        _distance_kernel(ta, sa, pa, tb, sb, pb, d, normal, wa, wb)
    return d, normal, wa, wb
