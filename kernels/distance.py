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
function with the radius), evaluated first over candidate directions: the
axes of both shapes, their cross products, the centre difference and its parts
across each capsule's or cylinder's axis. That is exact for sphere-sphere,
sphere-capsule, capsule-capsule, sphere-box, sphere-cylinder, capsule-box and
box-box: the minimizer is a facet normal of the Minkowski difference of the
cores (box faces, edge-edge cross products), or a point's axial or radial
direction in a cylinder, and those are candidates.

With a cylinder beside a capsule, box or cylinder the minimizer may also lie
on a kink circle of the overlap (the directions across a segment axis, where
``|u . axis|`` turns: searched by a grid, the points nearest each cylinder
axis and golden section) or on a curved patch (Newton's method on the sphere,
from the best so far and from the best of a grid over it). That search is
local, and the answer *conservative*: every direction's overlap bounds the
depth from above and ``n`` is such a direction, so ``d`` is at most the true
value. In tests on random penetrations it agreed with coal's EPA (a lower
bound where that converges) to 1e-7 m in 98-99% of cases; the rest were coal's
failures, but for about 1 in 500 cylinder-cylinder pairs, where the search
ends in a local minimum and ``d`` is up to 1e-3 m too deep.

Accuracy apart: the distance to 1e-10 m (GJK stops when its upper and lower
bounds, ``|v|`` and ``v.w / |v|``, are :data:`GJK_TOL` apart, or after
:data:`GJK_MAX_ITERS` steps, which cylinders in large scenes reach first:
about 1e-10 of the scale); normals and witness points to about
sqrt(1e-10 m x the contact's radius of curvature), 1e-5 m on a cylinder's rim.
"""

import math

import numpy as np
import taichi as ti

from .runtime import ensure_init, ti_func, ti_kernel

SPHERE, CAPSULE, BOX, CYLINDER = 0, 1, 2, 3

# GJK stops once |v| - v.w/|v|, the gap between the distance it holds (|v|)
# and the lower bound the last support point proves (v.w/|v|), is below this [m].
GJK_TOL = 1e-10
# Polytopes converge in a handful of steps; curved cylinders converge linearly.
GJK_MAX_ITERS = 64
# Cores closer than this [m] count as touching: the penetration search takes over,
# since the direction of a shorter v is noise.
CORE_CONTACT = 1e-12
# Candidate directions of the penetration search, each tried with both signs.
N_CANDIDATES = 19
# With a cylinder beside a capsule, box or cylinder, then: each kink circle (up
# to N_CIRCLES of them) on a grid of CIRCLE_GRID angles plus its points nearest
# the cylinders' axes, CIRCLE_GOLDEN golden-section steps around the best
# (bracket 2 * 2 pi / CIRCLE_GRID wide: 5e-6 rad at the end), SPHERE_GRID
# directions over the sphere, and NEWTON_EVALS evaluations of Newton's method
# from each of two starts: up to some 360 overlap evaluations in all.
N_CIRCLES = 4
CIRCLE_GRID = 24
CIRCLE_GOLDEN = 24
SPHERE_GRID = 64
NEWTON_EVALS = 20


@ti_func
def _radius(t, s):
    """Radius swept around the core of shape ``t`` with size ``s`` [m]."""
    return ti.select((t == SPHERE) | (t == CAPSULE), s[0], s[0] * 0)


@ti_func
def _support(t, s, R, p, d):
    """The point of shape ``t``'s core (size ``s``, pose R, p) farthest along world direction ``d``."""
    # Selects rather than branches, here and below: GPU threads of different
    # shapes do not diverge, and Taichi's CFG passes (most of the compile
    # time) see fewer blocks.
    zero = s[0] * 0
    l = R.transpose() @ d
    box = ti.Vector([ti.select(l[j] >= 0, s[j], -s[j]) for j in ti.static(range(3))])
    # Cylinder: flat caps and a sharp rim, the rim point under the direction's radial part.
    rho = ti.sqrt(l[0] * l[0] + l[1] * l[1])
    radial = ti.select(rho > 0, s[0] / ti.max(rho, ti.f64(1e-300)), zero)
    round_ = ti.select(t == CYLINDER, radial, zero)
    hz = ti.select(t == SPHERE, zero, ti.select(l[2] >= 0, s[1], -s[1]))
    x = ti.Vector([round_ * l[0], round_ * l[1], hz])
    if t == BOX:
        x = box
    return p + R @ x


@ti_func
def _supports(ta, sa, Ra, pa, tb, sb, Rb, pb, u):
    """Core support points of A along ``u`` and of B along ``-u``.

    One inlined :func:`_support` in a loop over the two shapes, where two
    calls would inline it twice.
    """
    ya = pa
    yb = pb
    for side in range(2):
        first = side == 0
        y = _support(ti.select(first, ta, tb), ti.select(first, sa, sb), ti.select(first, Ra, Rb),
                     ti.select(first, pa, pb), ti.select(first, u, -u))
        ya = ti.select(first, y, ya)
        yb = ti.select(first, yb, y)
    return ya, yb


@ti_func
def _closest_on_simplex(W, allowed):
    """Barycentric weights (4,) of the point nearest the origin in the hull of the rows of ``W`` in ``allowed``.

    ``allowed`` is a bit mask of the 4 rows. Every sub-simplex (up to 15
    subsets) is projected on: the origin onto its affine hull, through an
    orthonormal basis of its edges, kept when its weights are all >= 0; the
    least norm of those is the hull's nearest point, whichever face holds it
    (any such point is a point of the hull, whatever the rounding). Rows are
    indexed by compile-time constants only, gathered by selects.
    """
    zero = W[0, 0] * 0
    best = zero + ti.f64(1e300)
    best_mask = 0
    sol = ti.Vector([zero, zero, zero, zero])
    for mask in range(1, 16):
        if (mask & allowed) == mask:
            # The subset's points in order: Q[0] the base, Q[1:k] the others.
            k = 0
            Q = W * 0
            for j in ti.static(range(4)):
                bit = (mask >> j) & 1
                for slot in ti.static(range(j + 1)):
                    take = (bit == 1) & (k == slot)
                    for c in ti.static(range(3)):
                        Q[slot, c] = ti.select(take, W[j, c], Q[slot, c])
                k += bit
            q0 = ti.Vector([Q[0, c] for c in ti.static(range(3))])
            # Gram-Schmidt, twice (orthogonal to rounding), of the edges from
            # q0: the projection stays accurate on slivers (a far point and
            # two near ones, which a curved surface yields near convergence),
            # where Cramer's rule on the Gram matrix loses the digits that turn
            # v its last bit. An edge whose part across the earlier ones is
            # below a sine of 1e-13 (a tetrahedron: 1e-6, lest a flat one
            # report the origin inside) makes the subset degenerate: its faces
            # answer instead. Unused edges are 0 and leave 0 behind.
            U = ti.Matrix([[zero, zero, zero], [zero, zero, zero], [zero, zero, zero]])
            Rt = U
            ok = 1
            sine = ti.select(mask == 15, ti.f64(1e-6), ti.f64(1e-13))
            for a in ti.static(range(3)):
                used = a < k - 1
                e = ti.select(used, ti.Vector([Q[a + 1, c] for c in ti.static(range(3))]) - q0, q0 * 0)
                x = e
                for _ in ti.static(range(2)):
                    for b in ti.static(range(a)):
                        ub = ti.Vector([U[b, c] for c in ti.static(range(3))])
                        coef = ub.dot(x)
                        x -= coef * ub
                        Rt[b, a] += coef
                norm = x.norm()
                good = norm > ti.max(sine * e.norm(), ti.f64(1e-150))
                Rt[a, a] = ti.select(used, norm, zero + 1)
                scale = ti.select(used & good, 1 / ti.max(norm, ti.f64(1e-150)), zero)
                for c in ti.static(range(3)):
                    U[a, c] = x[c] * scale
                ok &= good | (a >= k - 1)
            if ok:
                # Rt mu = -U q0 by back substitution (unused rows are 0 = 0).
                y = U @ q0
                mu = ti.Vector([zero, zero, zero])
                for a in ti.static(range(2, -1, -1)):
                    acc = -y[a]
                    for b in ti.static(range(a + 1, 3)):
                        acc -= Rt[a, b] * mu[b]
                    mu[a] = acc / Rt[a, a]
                lam0 = 1 - mu[0] - mu[1] - mu[2]
                if ti.min(lam0, mu[0], mu[1], mu[2]) >= 0:
                    v = q0
                    for a in ti.static(range(3)):
                        v += mu[a] * (ti.Vector([Q[a + 1, c] for c in ti.static(range(3))]) - q0)
                    vv = v.dot(v)
                    better = vv < best
                    best = ti.select(better, vv, best)
                    best_mask = ti.select(better, mask, best_mask)
                    sol = ti.select(better, ti.Vector([lam0, mu[0], mu[1], mu[2]]), sol)
    lam = ti.Vector([zero, zero, zero, zero])
    k = 0
    for j in ti.static(range(4)):
        bit = (best_mask >> j) & 1
        pick = ti.select(k == 0, sol[0], ti.select(k == 1, sol[1], ti.select(k == 2, sol[2], sol[3])))
        lam[j] = ti.select(bit == 1, pick, zero)
        k += bit
    return lam


@ti_func
def _gjk(ta, sa, Ra, pa, tb, sb, Rb, pb):
    """Closest points of the two cores: (v = xb - xa, xa, xb), v of length 0 if they intersect."""
    zero = sa[0] * 0
    c = pb - pa
    v = c
    if v.dot(v) == 0:
        v = ti.Vector([zero + 1, zero, zero])
    # Simplex of the Minkowski difference B - A: rows W = XB - XA, with B's
    # support points kept for the witnesses (A's follow: XA = XB - W);
    # ``active`` the bit mask of the rows in use (those of weight > 0).
    W = ti.Matrix([[zero, zero, zero] for _ in ti.static(range(4))])
    XB = W
    lam = ti.Vector([zero, zero, zero, zero])
    active = 0
    for it in range(GJK_MAX_ITERS):
        ya, yb = _supports(ta, sa, Ra, pa, tb, sb, Rb, pb, v)
        w = yb - ya
        vv = v.dot(v)
        # The first v is the centre difference, not a point of B - A: no bound yet.
        if (it > 0) & (vv - v.dot(w) <= ti.f64(GJK_TOL) * ti.sqrt(vv)):
            break
        # The new point takes the first free row (there is one: at most 3 are active).
        free = ti.select((active & 1) == 0, 0, ti.select((active & 2) == 0, 1, ti.select((active & 4) == 0, 2, 3)))
        for j in ti.static(range(4)):
            here = free == j
            for r in ti.static(range(3)):
                W[j, r] = ti.select(here, w[r], W[j, r])
                XB[j, r] = ti.select(here, yb[r], XB[j, r])
        lam = _closest_on_simplex(W, active | (1 << free))
        active = 0
        for j in ti.static(range(4)):
            active |= ti.select(lam[j] > 0, 1 << j, 0)
        v_new = W.transpose() @ lam
        vv_new = v_new.dot(v_new)
        # An unchanged v would bring back the same support point: no progress left.
        stalled = (v_new == v).all()
        v = v_new
        # Origin inside, on the hull, or rounding no longer lets v move.
        if (vv_new <= ti.f64(CORE_CONTACT * CORE_CONTACT)) | stalled | (active == 15):
            break
    xb = XB.transpose() @ lam
    xa = xb - v
    if (v.dot(v) <= ti.f64(CORE_CONTACT * CORE_CONTACT)) | (active == 15):
        v = v * 0
    return v, xa, xb


@ti_func
def _column(R, j):
    """Column ``j`` (a runtime index) of R, by selects: no runtime index into R."""
    return ti.Vector([ti.select(j == 0, R[r, 0], ti.select(j == 1, R[r, 1], R[r, 2])) for r in ti.static(range(3))])


@ti_func
def _candidate(k, ta, Ra, tb, Rb, c):
    """Candidate direction ``k`` of the penetration search (unit) and whether it exists.

    0: z (for concentric spheres); 1-3: A's axes; 4-6: B's axes; 7-15: their
    cross products; 16: the centre difference c; 17, 18: c across A's and
    B's segment axis (capsule, cylinder).
    """
    zero = c[0] * 0
    u = ti.Vector([zero, zero, zero + 1])
    i = ti.select(k <= 3, k - 1, ti.select(k <= 6, k - 4, (k - 7) // 3))
    ax = _column(Ra, i)
    bx = _column(Rb, ti.select(k <= 6, i, (k - 7) % 3))
    az = ti.Vector([Ra[0, 2], Ra[1, 2], Ra[2, 2]])
    bz = ti.Vector([Rb[0, 2], Rb[1, 2], Rb[2, 2]])
    a_axes = ta != SPHERE
    b_axes = tb != SPHERE
    if k == 0:
        pass
    elif k <= 3:
        u = ti.select(a_axes, ax, u * 0)
    elif k <= 6:
        u = ti.select(b_axes, bx, u * 0)
    elif k <= 15:
        u = ti.select(a_axes & b_axes, ax.cross(bx), u * 0)
    elif k == 16:
        u = c
    elif k == 17:
        u = ti.select((ta == CAPSULE) | (ta == CYLINDER), c - c.dot(az) * az, u * 0)
    else:
        u = ti.select((tb == CAPSULE) | (tb == CYLINDER), c - c.dot(bz) * bz, u * 0)
    norm = u.norm()
    ok = 0
    if norm > ti.f64(1e-150):
        u = u / norm
        ok = 1
    return u, ok


@ti_func
def _axis_count(t):
    """How many of shape ``t``'s axes carry a segment of its core (box 3, capsule and cylinder 1)."""
    return ti.select(t == BOX, 3, ti.select(t == SPHERE, 0, 1))


@ti_func
def _kink_normal(ci, ta, Ra, tb, Rb):
    """Axis ``ci`` of the list of A's segment axes, then B's, and whether it exists.

    The overlap ``h_A(u) + h_B(-u)`` has a term ``half_length |u . axis|`` per
    such axis: a kink along the great circle of directions across it.
    """
    zero = Ra[0, 0] * 0
    g = ti.Vector([zero, zero, zero])
    ok = 0
    na = _axis_count(ta)
    on_a = ci < na
    if on_a | (ci - na < _axis_count(tb)):
        t = ti.select(on_a, ta, tb)
        g = _column(ti.select(on_a, Ra, Rb), ti.select(t == BOX, ti.select(on_a, ci, ci - na), 2))
        ok = 1
    return g, ok


@ti_func
def _tangent_basis(g):
    """Two unit vectors completing unit ``g`` to a right-handed orthonormal frame."""
    zero = g[0] * 0
    helper = ti.Vector([zero, zero + 1, zero])
    if ti.abs(g[0]) < 0.5:
        helper = ti.Vector([zero + 1, zero, zero])
    e1 = g.cross(helper).normalized()
    return e1, g.cross(e1)


@ti_func
def _newton_direction(u, f, ya, yb, ra, rb, ta, sa, Ra, tb, sb, Rb):
    """Newton step on the sphere for the overlap f at unit ``u`` (core supports ``ya``, ``yb``).

    The overlap is 1-homogeneous: its gradient is the support point
    m = ya - yb + (ra + rb) u, its Hessian the rims' rho (P - q q^T) / |P u|
    (P the projection onto a cylinder's disk, q = P u / |P u|) plus the balls'
    (ra + rb)(I - u u^T); on the sphere the Hessian loses f (I - u u^T).
    Solved in the tangent plane (2x2); a gradient step stands in where the
    Hessian is not positive definite.
    """
    m = ya - yb
    e1, e2 = _tangent_basis(u)
    g1 = m.dot(e1)
    g2 = m.dot(e2)
    h11 = ra + rb - f
    h22 = h11
    h12 = h11 * 0
    for side in range(2):
        first = side == 0
        if ti.select(first, ta, tb) == CYLINDER:
            R = ti.select(first, Ra, Rb)
            a = ti.Vector([R[0, 2], R[1, 2], R[2, 2]])
            Pu = u - a.dot(u) * a
            norm = Pu.norm()
            if norm > ti.f64(1e-12):
                q = Pu / norm
                w = ti.select(first, sa[0], sb[0]) / norm
                a1, a2, q1, q2 = a.dot(e1), a.dot(e2), q.dot(e1), q.dot(e2)
                h11 += w * (1 - a1 * a1 - q1 * q1)
                h22 += w * (1 - a2 * a2 - q2 * q2)
                h12 -= w * (a1 * a2 + q1 * q2)
    det = h11 * h22 - h12 * h12
    delta = -(g1 * e1 + g2 * e2) / (m.norm() + ra + rb + ti.f64(1e-300))
    if (h11 > 0) & (det > 0):
        delta = ((h12 * g2 - h22 * g1) * e1 + (h12 * g1 - h11 * g2) * e2) / det
    norm = delta.norm()
    if norm > 1:
        delta = delta / norm
    return delta


# Phases of the penetration search, by evaluation index: candidates (both
# signs), the kink circles (a grid, then golden section around its best), a
# grid over the sphere, Newton from the best so far and from the grid's best.
_CIRCLE_LEN = CIRCLE_GRID + 4 + 2 + CIRCLE_GOLDEN
_P_CIRCLES = 2 * N_CANDIDATES
_P_SPHERE = _P_CIRCLES + N_CIRCLES * _CIRCLE_LEN
_P_NEWTON = _P_SPHERE + SPHERE_GRID
_P_END = _P_NEWTON + 2 * NEWTON_EVALS
_GOLDEN = (5 ** 0.5 - 1) / 2


@ti_func
def _penetration(ta, sa, Ra, pa, tb, sb, Rb, pb):
    """Least overlap ``h_A(u) + h_B(-u)`` over unit u: (depth, u, ya, yb), ya, yb the core supports.

    Every direction's overlap bounds the depth from above. Without a cylinder
    the candidates hold the minimizer; with one the minimum may also lie on a
    kink circle (searched in 1-D) or on a smooth patch (Newton), and the
    search is local there: see the module docstring.
    """
    zero = sa[0] * 0
    big = zero + ti.f64(1e300)
    ra = _radius(ta, sa)
    rb = _radius(tb, sb)
    c = pb - pa
    # A sphere's depth is the candidates' (exact); a cylinder beside a capsule, box or cylinder searches.
    search = ((ta == CYLINDER) | (tb == CYLINDER)) & (ta != SPHERE) & (tb != SPHERE)
    o3 = ti.Vector([zero, zero, zero])
    best, best_u, best_ya, best_yb = big, o3, pa, pb
    # Kink circle: best grid angle, golden-section bracket and inner points.
    circ_f, circ_t, lo, hi, x1, x2, f1, f2 = big, zero, zero, zero, zero, zero, zero, zero
    grid_f, grid_u, grid_ya, grid_yb = big, o3, pa, pb
    # Newton: current point, step, step length, state.
    cur_f, cur_u, cur_ya, cur_yb = big, o3, pa, pb
    delta = o3
    t = zero
    need_dir = 0
    live = 0
    # One loop and one evaluation site: every call site of a ti.func is inlined.
    for k in range(_P_END):
        u = o3
        ok = 0
        slot = 0   # what the evaluation feeds: 1 circle grid, 2/3 golden x1/x2, 4 sphere grid, 5 Newton
        theta = zero
        if k < _P_CIRCLES:
            u, ok = _candidate(k // 2, ta, Ra, tb, Rb, c)
            if k % 2 == 1:
                u = -u
        elif search:
            if k < _P_SPHERE:
                j = (k - _P_CIRCLES) % _CIRCLE_LEN
                g, has = _kink_normal((k - _P_CIRCLES) // _CIRCLE_LEN, ta, Ra, tb, Rb)
                if has:
                    e1, e2 = _tangent_basis(g)
                    ok = 1
                    if j < CIRCLE_GRID:
                        if j == 0:
                            circ_f = big
                        theta = j * ti.f64(2 * math.pi / CIRCLE_GRID)
                        slot = 1
                    elif j < CIRCLE_GRID + 4:
                        # The circle's points nearest a cylinder's axis (either
                        # sign): the disk's cone kink makes a dip there that may
                        # be narrower than the grid's step.
                        side = (j - CIRCLE_GRID) // 2
                        R = ti.select(side == 0, Ra, Rb)
                        a = ti.Vector([R[0, 2], R[1, 2], R[2, 2]])
                        x, y = a.dot(e1), a.dot(e2)
                        ok = (ti.select(side == 0, ta, tb) == CYLINDER) & (x * x + y * y > ti.f64(1e-24))
                        theta = ti.atan2(y, x) + ti.select((j - CIRCLE_GRID) % 2 == 1, ti.f64(math.pi), zero)
                        slot = 1
                    elif j == CIRCLE_GRID + 4:
                        lo = circ_t - ti.f64(2 * math.pi / CIRCLE_GRID)
                        hi = circ_t + ti.f64(2 * math.pi / CIRCLE_GRID)
                        x1 = hi - ti.f64(_GOLDEN) * (hi - lo)
                        theta, slot = x1, 2
                    elif j == CIRCLE_GRID + 5:
                        x2 = lo + ti.f64(_GOLDEN) * (hi - lo)
                        theta, slot = x2, 3
                    elif f1 < f2:
                        hi, x2, f2 = x2, x1, f1
                        x1 = hi - ti.f64(_GOLDEN) * (hi - lo)
                        theta, slot = x1, 2
                    else:
                        lo, x1, f1 = x1, x2, f2
                        x2 = lo + ti.f64(_GOLDEN) * (hi - lo)
                        theta, slot = x2, 3
                    u = ti.cos(theta) * e1 + ti.sin(theta) * e2
            elif k < _P_NEWTON:
                # Fibonacci points: near-uniform over the sphere.
                i = k - _P_SPHERE
                z = 1 - (2 * i + 1) * ti.f64(1 / SPHERE_GRID)
                phi = i * ti.f64(math.pi * (3 - 5 ** 0.5))
                rxy = ti.sqrt(ti.max(1 - z * z, zero))
                u = ti.Vector([rxy * ti.cos(phi), rxy * ti.sin(phi), z])
                ok, slot = 1, 4
            else:
                if (k - _P_NEWTON) % NEWTON_EVALS == 0:
                    if k == _P_NEWTON:
                        cur_f, cur_u, cur_ya, cur_yb = best, best_u, best_ya, best_yb
                    else:
                        cur_f, cur_u, cur_ya, cur_yb = grid_f, grid_u, grid_ya, grid_yb
                    need_dir, live = 1, 1
                if live:
                    if need_dir:
                        delta = _newton_direction(cur_u, cur_f, cur_ya, cur_yb, ra, rb, ta, sa, Ra, tb, sb, Rb)
                        t = zero + 1
                        need_dir = 0
                    trial = cur_u + t * delta
                    if t * delta.norm() > ti.f64(1e-13):
                        u = trial.normalized()
                        ok, slot = 1, 5
                    else:
                        live = 0
        if ok:
            ya, yb = _supports(ta, sa, Ra, pa, tb, sb, Rb, pb, u)
            f = u.dot(ya - yb) + ra + rb
            if f < best:
                best, best_u, best_ya, best_yb = f, u, ya, yb
            if slot == 1:
                if f < circ_f:
                    circ_f, circ_t = f, theta
            elif slot == 2:
                f1 = f
            elif slot == 3:
                f2 = f
            elif slot == 4:
                if f < grid_f:
                    grid_f, grid_u, grid_ya, grid_yb = f, u, ya, yb
            elif slot == 5:
                if f < cur_f:
                    cur_f, cur_u, cur_ya, cur_yb = f, u, ya, yb
                    need_dir = 1
                else:
                    t *= 0.5
    return best, best_u, best_ya, best_yb


@ti_func
def signed_distance(ta, sa, Ra, pa, tb, sb, Rb, pb):
    """Signed distance between shape A (code ``ta``, size ``sa``, rotation ``Ra``, position ``pa``) and B.

    ``ta``/``tb`` are runtime shape codes, ``sa``/``sb`` 3-vectors (see the
    module docstring), ``Ra``/``Rb`` 3x3 rotations and ``pa``/``pb``
    positions in the world frame, all float64 [m].

    Returns (d, n, wa, wb): the signed distance [m], positive apart and
    negative in penetration; the unit normal from A to B; witness points on A
    and on B in the world frame (closest points apart, deepest points along
    ``n`` in penetration).

    Inlined, it is some 10,000 statements of Taichi IR, and Taichi's
    store-to-load forwarding (``cfg_optimization``) grows with the square of
    a kernel's size: call it from one site, in a loop over pairs.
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


@ti_func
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


@ti_kernel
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
