"""Batched IK refinement: damped least squares with adaptive damping, one launch in all.

Every sample runs its own Levenberg–Marquardt loop on the geometric Jacobian in
float64 until its pose meets the success thresholds or it runs out of
iterations, so converged samples stop changing. Per iteration:

- residual ``r``: per end effector, the position error ``p_target - p`` [m] and
  the rotation vector of ``R_target R^T`` [rad] (base frame, matching the
  Jacobian's angular rows), rotation rows weighted by ``rot_weight`` [m/rad];
- step: ``(W J J^T W + mu I) y = W r, dq = J^T W y`` when there are no more
  residuals than joints, else ``(J^T W^2 J + mu I) dq = J^T W^2 r`` — the
  smaller of the two systems, solved by Cholesky — with damping
  ``mu = lam + lam_cost * |W r|^2``;
- joints the step would push past a limit are put on the limit and held
  there while the others are solved again for the rest of the residual;
- trial ``q + dq`` clamped to the joint limits; accepted when the weighted
  cost ``|W r|^2`` falls (``lam /= lam_down``), else rejected
  (``lam *= lam_up``), lam kept within ``[lam_min, lam_max]``.

With ``bounds`` (TRAC-IK's convention, a partial pose), the residual is the
deviation seen from the target's frame: ``R_t^T (p_t - p)`` and the rotation
vector ``log(R^T R_t)``, and every component counts only by how far it lies
beyond its bound (a dead zone; ``inf`` frees the axis). A component inside its
zone leaves the residual and the Jacobian, so the step spends nothing on it.
The rotation rows then carry the inverse right Jacobian of SO(3): the base
frame residual may ignore it (the full rotation vector is its eigenvector),
but a part of a large rotation vector, such as its x and y with z free, moves
otherwise than the plain angular Jacobian says.

Work buffers are per *worker*, not per sample: worker ``w`` refines samples
``w*chunk .. (w+1)*chunk-1`` one after the other, so on a CPU a few thousand
workers keep every buffer in cache whatever the batch, while on a GPU up to
a hundred thousand workers give one thread each to most batches. Worker ``w`` keeps its current
state in buffer row ``w`` or ``W + w`` and its trial in the other, swapping the
two on acceptance instead of copying.
"""

import math
from typing import NamedTuple

import numpy as np
import taichi as ti

from . import collision as _kc
from . import fk as _fk
from .runtime import (beside, empty, ensure_init, gpu_layout, is_tensor, kept, launchable, serial, ti_func,
                      ti_kernel, torch_module)

# Workers per CPU launch: enough to balance two threads over samples that
# converge at different speeds, few enough that the buffers stay in cache.
CPU_WORKERS = 2048
# At most this many on a GPU (one thread each): more than the resident threads
# of a large GPU, while the buffers (about 8 KB a worker for TOCABI) stay near 1 GB.
GPU_WORKERS = 1 << 17
# The collision hinge pulls a pair this far past the margin [m]: a step then clears the
# margin with room to spare instead of creeping up to it.
COLLISION_REACH = 0.002
# The clearance [m] the kernels report where no pair lies within the hinge's reach (nor is checked).
FAR = 1e30
# With a collision set, per-worker buffers (placed primitives, the hinge's normal
# equations) are kept under this many bytes in all.
COLLISION_BUFFER_BYTES = 64 << 20


class RefineResult(NamedTuple):
    """What :func:`refine` returns, one row per sample.

    q: (N, dof) float64 refined joints [rad, m], within the limits.
    pos_err: (N,) float64 worst position error over end effectors [m].
    rot_err: (N,) float64 worst full geodesic rotation error [rad].
    iters: (N,) int32 iterations run (accepted and rejected steps alike).
    converged: (N,) bool, pos_err <= tol_pos and rot_err <= tol_rot (and, with a
        collision set, clearance > margin).
    clearance: (N,) float64 smallest signed distance over the collision pairs [m]
        (exact below the hinge's reach, a lower bound above it; 1e30 without a collision set).
    """

    q: np.ndarray
    pos_err: np.ndarray
    rot_err: np.ndarray
    iters: np.ndarray
    converged: np.ndarray
    clearance: np.ndarray


@ti_func
def _residual(s, i, pose: ti.template(), targets: ti.template(), res: ti.template(), rot_weight):
    """Residual of buffer row ``s`` against target ``i`` into ``res[s]``; (cost, pos_err, rot_err)."""
    zero = pose[s, 0, 0] * 0
    cost = zero
    pos_err = zero
    rot_err = zero
    for e in range(pose.shape[1]):
        d2 = zero
        for r in ti.static(range(3)):
            d = targets[i, e, r] - pose[s, e, r]
            res[s, 6 * e + r] = d
            d2 += d * d
        # q_t ⊗ q^-1: the rotation still to go, in the base frame.
        tw, tx, ty, tz = targets[i, e, 3], targets[i, e, 4], targets[i, e, 5], targets[i, e, 6]
        cw, cx, cy, cz = pose[s, e, 3], -pose[s, e, 4], -pose[s, e, 5], -pose[s, e, 6]
        w = tw * cw - tx * cx - ty * cy - tz * cz
        v = ti.Vector([tw * cx + tx * cw + ty * cz - tz * cy,
                       tw * cy - tx * cz + ty * cw + tz * cx,
                       tw * cz + tx * cy - ty * cx + tz * cw])
        if w < 0:
            w, v = -w, -v
        vn = v.norm()
        angle = 2 * ti.atan2(vn, w)
        scale = zero
        if vn > 0:
            scale = angle / vn
        for r in ti.static(range(3)):
            res[s, 6 * e + 3 + r] = scale * v[r]
        cost += d2 + rot_weight * rot_weight * angle * angle
        pos_err = ti.max(pos_err, ti.sqrt(d2))
        rot_err = ti.max(rot_err, angle)
    return cost, pos_err, rot_err


@ti_func
def _bound(s, i, targets: ti.template(), res: ti.template(), jac: ti.template(), bounds: ti.template(),
           rot_weight):
    """Turn row ``s``'s base-frame residual and Jacobian into the target-frame, dead-zoned ones.

    Returns (cost, pos_err, rot_err) of what lies beyond the bounds: the
    weighted cost and the worst norms of the position and rotation parts.
    """
    zero = res[s, 0] * 0
    cost = zero
    pos_err = zero
    rot_err = zero
    n = jac.shape[3]
    for e in range(jac.shape[1]):
        w, x, y, z = targets[i, e, 3], targets[i, e, 4], targets[i, e, 5], targets[i, e, 6]
        # R_t^T, the target's axes as rows.
        Rt_T = ti.Matrix([[1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)],
                          [2 * (x * y - w * z), 1 - 2 * (x * x + z * z), 2 * (y * z + w * x)],
                          [2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)]])
        d = Rt_T @ ti.Vector([res[s, 6 * e], res[s, 6 * e + 1], res[s, 6 * e + 2]])
        phi = Rt_T @ ti.Vector([res[s, 6 * e + 3], res[s, 6 * e + 4], res[s, 6 * e + 5]])
        theta = phi.norm()
        # J_r^-1(phi) = I + [phi]/2 + c [phi]^2, c = 1/theta^2 - cot(theta/2)/(2 theta): 1/12 at 0, 1/pi^2 at pi.
        c = zero + 1.0 / 12.0
        if theta > 1e-4:
            c = 1 / (theta * theta) - 1 / (2 * theta * ti.tan(theta / 2))
        K = ti.Matrix([[zero, -phi[2], phi[1]], [phi[2], zero, -phi[0]], [-phi[1], phi[0], zero]])
        M_rot = (ti.Matrix.identity(ti.f64, 3) + 0.5 * K + c * (K @ K)) @ Rt_T
        deviation = ti.Vector([d[0], d[1], d[2], phi[0], phi[1], phi[2]])
        keep = ti.Vector([zero, zero, zero, zero, zero, zero])
        d2 = ti.Vector([zero, zero])
        for r in ti.static(range(6)):
            u = deviation[r]
            beyond = ti.abs(u) - bounds[e, r]
            v = zero
            if beyond > 0:
                keep[r] = zero + 1
                v = ti.select(u > 0, beyond, -beyond)
            res[s, 6 * e + r] = v
            d2[r // 3] += v * v
        for j in range(n):
            lin = Rt_T @ ti.Vector([jac[s, e, 0, j], jac[s, e, 1, j], jac[s, e, 2, j]])
            ang = M_rot @ ti.Vector([jac[s, e, 3, j], jac[s, e, 4, j], jac[s, e, 5, j]])
            for r in ti.static(range(3)):
                jac[s, e, r, j] = keep[r] * lin[r]
                jac[s, e, 3 + r, j] = keep[3 + r] * ang[r]
        cost += d2[0] + rot_weight * rot_weight * d2[1]
        pos_err = ti.max(pos_err, ti.sqrt(d2[0]))
        rot_err = ti.max(rot_err, ti.sqrt(d2[1]))
    return cost, pos_err, rot_err


@ti_func
def _cholesky_solve(w, k, A: ti.template(), b: ti.template()) -> ti.i32:
    """Solve A[w] x = b[w] in place (x into b[w]) for the lower triangle of SPD A; 0 if not SPD."""
    ok = 1
    for j in range(k):
        if ok:
            d = A[w, j, j]
            for p in range(j):
                d -= A[w, j, p] * A[w, j, p]
            if d > 0:
                ljj = ti.sqrt(d)
                A[w, j, j] = ljj
                for r in range(j + 1, k):
                    x = A[w, r, j]
                    for p in range(j):
                        x -= A[w, r, p] * A[w, j, p]
                    A[w, r, j] = x / ljj
            else:
                ok = 0
    if ok:
        for r in range(k):
            x = b[w, r]
            for p in range(r):
                x -= A[w, r, p] * b[w, p]
            b[w, r] = x / A[w, r, r]
        for rr in range(k):
            r = k - 1 - rr
            x = b[w, r]
            for p in range(r + 1, k):
                x -= A[w, p, r] * b[w, p]
            b[w, r] = x / A[w, r, r]
    return ok


@ti_func
def _gram(w, k, length, G: ti.template(), A: ti.template()):
    """Lower triangle of A[w] = G[w] G[w]^T over the first ``k`` rows and ``length`` columns.

    Four dot products run side by side: one alone is a chain of dependent
    additions that waits on every multiply-add.
    """
    zero = G[w, 0, 0] * 0
    for a in range(k):
        for block in range((a + 4) // 4):
            c0 = 4 * block
            acc = ti.Vector([zero, zero, zero, zero])
            for t in range(length):
                x = G[w, a, t]
                for u in ti.static(range(4)):
                    acc[u] += x * G[w, ti.min(c0 + u, a), t]
            for u in ti.static(range(4)):
                if c0 + u <= a:
                    A[w, a, c0 + u] = acc[u]


@ti_func
def _solve_free(w, cur, mu, rot_weight, jac: ti.template(), rvec: ti.template(),
                fix: ti.template(), G: ti.template(), A: ti.template(), b: ti.template(),
                dq: ti.template(), c_hess: ti.template(), c_rhs: ti.template(), dual: ti.template(),
                collide: ti.template()) -> ti.i32:
    """Damped step of the joints not fixed (``fix[w, j] == 0``) for residual ``rvec[w]``.

    Writes ``dq[w, j]`` of the free joints only; returns 0 if the solve failed.
    ``G[w]`` gets the weighted Jacobian W J, fixed joints' columns zeroed, laid
    out as the rows of the Gram matrix to form: (m, n) in the dual form,
    transposed (n, m) in the primal one. With ``collide`` (primal only) the
    collision hinge's normal equations ``c_hess[cur]``, ``c_rhs[cur]`` join them,
    the fixed joints' share of the step moved to the right-hand side.
    """
    n_ee = jac.shape[1]
    m = n_ee * 6
    n = jac.shape[3]
    zero = mu * 0
    for e in range(n_ee):
        for r in range(6):
            a = 6 * e + r
            wa = zero + 1
            if r >= 3:
                wa = rot_weight
            b[w, a] = wa * rvec[w, a]
            for j in range(n):
                x = zero
                if fix[w, j] == 0:
                    x = wa * jac[cur, e, r, j]
                if ti.static(dual):
                    G[w, a, j] = x
                else:
                    G[w, j, a] = x
    ok = 0
    if ti.static(dual):
        _gram(w, m, n, G, A)
        for a in range(m):
            A[w, a, a] += mu
        ok = _cholesky_solve(w, m, A, b)
        if ok:
            for j in range(n):
                if fix[w, j] == 0:
                    step = zero
                    for a in range(m):
                        step += G[w, a, j] * b[w, a]
                    dq[w, j] = step
    else:
        _gram(w, n, m, G, A)
        # b holds W r and the normal equations need (W J)^T W r: staged in
        # rvec, spent by now and longer than n here. Fixed joints get an
        # identity row and column, which decouples them.
        for j in range(n):
            rhs = zero
            for a in range(m):
                rhs += G[w, j, a] * b[w, a]
            rvec[w, j] = rhs
        if ti.static(collide):
            for j in range(n):
                if fix[w, j] == 0:
                    extra = c_rhs[cur, j]
                    for x in range(n):
                        if fix[w, x] != 0:
                            extra -= c_hess[cur, ti.max(j, x), ti.min(j, x)] * dq[w, x]
                    rvec[w, j] += extra
                    for x in range(j + 1):
                        if fix[w, x] == 0:
                            A[w, j, x] += c_hess[cur, j, x]
        for j in range(n):
            b[w, j] = rvec[w, j]
            if fix[w, j] == 0:
                A[w, j, j] += mu
            else:
                A[w, j, j] = zero + 1
        ok = _cholesky_solve(w, n, A, b)
        if ok:
            for j in range(n):
                if fix[w, j] == 0:
                    dq[w, j] = b[w, j]
    return ok


@ti_func
def _trial_step(w, cur, trial, mu, rot_weight, jac: ti.template(), res: ti.template(),
                qbuf: ti.template(), rvec: ti.template(), fix: ti.template(), G: ti.template(),
                A: ti.template(), b: ti.template(), dq: ti.template(), lower: ti.template(),
                upper: ti.template(), c_hess: ti.template(), c_rhs: ti.template(), dual: ti.template(),
                collide: ti.template()) -> ti.i32:
    """Damped step from row ``cur`` into row ``trial`` of ``qbuf``; 0 if a solve failed.

    Joints the full step would push past a limit are moved to the limit and
    held there while the other joints are solved again for what remains of
    the residual, so a joint resting on its limit does not stall the rest.
    The two solves are two passes of one loop rather than two calls: every
    call site of a ``ti.func`` is inlined, and the size of the inlined code
    is what a process pays again on its first call even with Taichi's
    offline cache (docs/refinement.md, "First call").
    """
    m = jac.shape[1] * 6
    n = jac.shape[3]
    for a in range(m):
        rvec[w, a] = res[cur, a]
    for j in range(n):
        fix[w, j] = 0
    ok = 1
    n_fixed = 0
    for solve in range(2):
        if solve == 0 or (ok and n_fixed > 0):
            ok = _solve_free(w, cur, mu, rot_weight, jac, rvec, fix, G, A, b, dq, c_hess, c_rhs, dual, collide)
            if ok and solve == 0:
                for j in range(n):
                    x = qbuf[cur, j] + dq[w, j]
                    if x < lower[j] or x > upper[j]:
                        fix[w, j] = 1
                        n_fixed += 1
                        dq[w, j] = ti.min(ti.max(x, lower[j]), upper[j]) - qbuf[cur, j]
                if n_fixed > 0:
                    for a in range(m):
                        r = res[cur, a]
                        for j in range(n):
                            if fix[w, j] != 0:
                                r -= jac[cur, a // 6, a % 6, j] * dq[w, j]
                        rvec[w, a] = r
    if ok:
        for j in range(n):
            qbuf[trial, j] = ti.min(ti.max(qbuf[cur, j] + dq[w, j], lower[j]), upper[j])
    return ok


# The kernels' scalar settings, in one float64 array: each launch argument costs Taichi's
# launcher about a microsecond, a scalar as much as an array's element.
P_MAX_ITERS, P_GIVE_UP_AFTER, P_GIVE_UP_POS, P_TOL_POS, P_TOL_ROT, P_ROT_WEIGHT, P_LAM0, P_LAM_DOWN, P_LAM_UP, \
    P_LAM_COST, P_LAM_MIN, P_LAM_MAX, P_MARGIN, P_REACH, P_MAX_STEP = range(15)


@ti_func
def _refine_worker(w, workers, q0: ti.template(), targets: ti.template(), lower: ti.template(),
                   upper: ti.template(), node_int: ti.template(), node_float: ti.template(),
                   ee_node: ti.template(), ee_tip: ti.template(), qbuf: ti.template(), pose: ti.template(),
                   jac: ti.template(), fk_scratch: ti.template(), res: ti.template(), A: ti.template(),
                   b: ti.template(), rvec: ti.template(), fix: ti.template(), G: ti.template(), dq: ti.template(),
                   q_out: ti.template(), pos_out: ti.template(), rot_out: ti.template(), iters_out: ti.template(),
                   conv_out: ti.template(), params: ti.template(), bounds: ti.template(), f_int: ti.template(),
                   f_float: ti.template(), f_ee: ti.template(), f_tip: ti.template(), frames: ti.template(),
                   f_jac: ti.template(), node_parent: ti.template(), geom_int: ti.template(),
                   geom_float: ti.template(), pairs: ti.template(), placed: ti.template(), grad: ti.template(),
                   c_hess: ti.template(), c_rhs: ti.template(), clear_out: ti.template(), dual: ti.template(),
                   bounded: ti.template(), collide: ti.template()):
    """Worker ``w``'s share of the samples, refined one after the other (the collision arrays are
    read only with ``collide``)."""
    n_samples = q0.shape[0]
    n = q0.shape[1]
    chunk = (n_samples + workers - 1) // workers
    max_iters = ti.cast(params[P_MAX_ITERS], ti.i32)
    give_up_after = ti.cast(params[P_GIVE_UP_AFTER], ti.i32)
    give_up_pos, tol_pos, tol_rot = params[P_GIVE_UP_POS], params[P_TOL_POS], params[P_TOL_ROT]
    rot_weight, lam0, lam_down, lam_up = params[P_ROT_WEIGHT], params[P_LAM0], params[P_LAM_DOWN], params[P_LAM_UP]
    lam_cost, lam_min, lam_max = params[P_LAM_COST], params[P_LAM_MIN], params[P_LAM_MAX]
    margin, reach, max_step = params[P_MARGIN], params[P_REACH], params[P_MAX_STEP]
    for i in range(w * chunk, ti.min(n_samples, (w + 1) * chunk)):
        # The start is evaluated as the first trial, so FK and the residual
        # have one call site each (see _trial_step on why that matters).
        cur = w
        trial = workers + w
        for j in range(n):
            qbuf[trial, j] = ti.min(ti.max(q0[i, j], lower[j]), upper[j])
        cost = lam0 * 0
        pos_err = cost
        rot_err = cost
        clear = cost + FAR
        lam = lam0
        it = 0
        step_ok = 1
        while True:
            accepted = 0
            if step_ok:
                _fk.sample_fk(trial, qbuf, node_int, node_float, ee_node, ee_tip, fk_scratch,
                              pose, jac, True)
                c_t, p_t, r_t = _residual(trial, i, pose, targets, res, rot_weight)
                if ti.static(bounded):
                    c_t, p_t, r_t = _bound(trial, i, targets, res, jac, bounds, rot_weight)
                d_t = clear
                if ti.static(collide):
                    # The hinge reaches ``reach`` past the margin, so a step that clears the
                    # margin clears it by a little, not by a rounding error.
                    _fk.sample_fk(trial, qbuf, f_int, f_float, f_ee, f_tip, fk_scratch, frames, f_jac, False)
                    d_t, h_t = _kc.clearance(trial, w, frames, f_int, f_float, node_parent, geom_int,
                                             geom_float, pairs, placed, margin + reach, grad, c_hess, c_rhs,
                                             0, True)
                    c_t += h_t
                if it == 0 or c_t < cost:
                    accepted = 1
                    cost, pos_err, rot_err, clear = c_t, p_t, r_t, d_t
                    cur, trial = trial, cur
            if it > 0:
                if accepted:
                    lam = ti.max(lam / lam_down, lam_min)
                else:
                    lam = ti.min(lam * lam_up, lam_max)
            if it >= max_iters or (pos_err <= tol_pos and rot_err <= tol_rot and clear > margin):
                break
            if give_up_after > 0 and it == give_up_after:
                if pos_err > give_up_pos:
                    break
            it += 1
            step_ok = _trial_step(w, cur, trial, lam + lam_cost * cost, rot_weight, jac, res, qbuf,
                                  rvec, fix, G, A, b, dq, lower, upper, c_hess, c_rhs, dual, collide)
        moved = cost * 0
        for j in range(n):
            q_out[i, j] = qbuf[cur, j]
            moved = ti.max(moved, ti.abs(qbuf[cur, j] - q0[i, j]))
        pos_out[i] = pos_err
        rot_out[i] = rot_err
        iters_out[i] = it
        if ti.static(collide):
            clear_out[i] = clear
        conv_out[i] = 1 if (pos_err <= tol_pos and rot_err <= tol_rot and clear > margin and moved <= max_step) else 0


@ti_kernel
def _refine_kernel(q0: ti.types.ndarray(ndim=2), targets: ti.types.ndarray(ndim=3),
                   lower: ti.types.ndarray(ndim=1), upper: ti.types.ndarray(ndim=1),
                   node_int: ti.types.ndarray(ndim=2), node_float: ti.types.ndarray(ndim=2),
                   ee_node: ti.types.ndarray(ndim=1), ee_tip: ti.types.ndarray(ndim=2),
                   qbuf: ti.types.ndarray(ndim=2), pose: ti.types.ndarray(ndim=3),
                   jac: ti.types.ndarray(ndim=4), fk_scratch: ti.types.ndarray(ndim=3),
                   res: ti.types.ndarray(ndim=2), A: ti.types.ndarray(ndim=3),
                   b: ti.types.ndarray(ndim=2), rvec: ti.types.ndarray(ndim=2),
                   fix: ti.types.ndarray(ndim=2), G: ti.types.ndarray(ndim=3),
                   dq: ti.types.ndarray(ndim=2),
                   q_out: ti.types.ndarray(ndim=2), pos_out: ti.types.ndarray(ndim=1),
                   rot_out: ti.types.ndarray(ndim=1), iters_out: ti.types.ndarray(ndim=1),
                   conv_out: ti.types.ndarray(ndim=1), params: ti.types.ndarray(ndim=1),
                   bounds: ti.types.ndarray(ndim=2), dual: ti.template(), bounded: ti.template(),
                   serial: ti.template()):
    # Without collisions: the collision set's arrays are not arguments at all (see P_MAX_ITERS).
    # One worker runs serially: a parallel loop's hand-off to the thread pool costs more than it.
    workers = A.shape[0]
    ti.loop_config(serialize=serial)
    for w in range(workers):
        _refine_worker(w, workers, q0, targets, lower, upper, node_int, node_float, ee_node, ee_tip, qbuf, pose,
                       jac, fk_scratch, res, A, b, rvec, fix, G, dq, q_out, pos_out, rot_out, iters_out,
                       conv_out, params, bounds, node_int, node_float, ee_node, ee_tip, pose, jac, ee_node,
                       node_int, node_float, node_int, pose, dq, A, b, pos_out, dual, bounded, False)


@ti_kernel
def _refine_collide_kernel(q0: ti.types.ndarray(ndim=2), targets: ti.types.ndarray(ndim=3),
                           lower: ti.types.ndarray(ndim=1), upper: ti.types.ndarray(ndim=1),
                           node_int: ti.types.ndarray(ndim=2), node_float: ti.types.ndarray(ndim=2),
                           ee_node: ti.types.ndarray(ndim=1), ee_tip: ti.types.ndarray(ndim=2),
                           qbuf: ti.types.ndarray(ndim=2), pose: ti.types.ndarray(ndim=3),
                           jac: ti.types.ndarray(ndim=4), fk_scratch: ti.types.ndarray(ndim=3),
                           res: ti.types.ndarray(ndim=2), A: ti.types.ndarray(ndim=3),
                           b: ti.types.ndarray(ndim=2), rvec: ti.types.ndarray(ndim=2),
                           fix: ti.types.ndarray(ndim=2), G: ti.types.ndarray(ndim=3),
                           dq: ti.types.ndarray(ndim=2),
                           q_out: ti.types.ndarray(ndim=2), pos_out: ti.types.ndarray(ndim=1),
                           rot_out: ti.types.ndarray(ndim=1), iters_out: ti.types.ndarray(ndim=1),
                           conv_out: ti.types.ndarray(ndim=1), params: ti.types.ndarray(ndim=1),
                           bounds: ti.types.ndarray(ndim=2),
                           f_int: ti.types.ndarray(ndim=2), f_float: ti.types.ndarray(ndim=2),
                           f_ee: ti.types.ndarray(ndim=1), f_tip: ti.types.ndarray(ndim=2),
                           frames: ti.types.ndarray(ndim=3), f_jac: ti.types.ndarray(ndim=4),
                           node_parent: ti.types.ndarray(ndim=1), geom_int: ti.types.ndarray(ndim=2),
                           geom_float: ti.types.ndarray(ndim=2), pairs: ti.types.ndarray(ndim=2),
                           placed: ti.types.ndarray(ndim=3), grad: ti.types.ndarray(ndim=2),
                           c_hess: ti.types.ndarray(ndim=3), c_rhs: ti.types.ndarray(ndim=2),
                           clear_out: ti.types.ndarray(ndim=1), dual: ti.template(), bounded: ti.template(),
                           serial: ti.template()):
    workers = A.shape[0]
    ti.loop_config(serialize=serial)
    for w in range(workers):
        _refine_worker(w, workers, q0, targets, lower, upper, node_int, node_float, ee_node, ee_tip, qbuf, pose,
                       jac, fk_scratch, res, A, b, rvec, fix, G, dq, q_out, pos_out, rot_out, iters_out,
                       conv_out, params, bounds, f_int, f_float, f_ee, f_tip, frames, f_jac, node_parent,
                       geom_int, geom_float, pairs, placed, grad, c_hess, c_rhs, clear_out, dual, bounded, True)


def refine(chain: _fk.Chain, q0, targets, lower, upper, tol_pos: float = 1e-4,
           tol_rot: float = math.radians(0.1), max_iters: int = 30, rot_weight: float = 0.3,
           lam0: float = 1e-4, lam_down: float = 3.0, lam_up: float = 4.0,
           lam_cost: float = 0.1, lam_min: float = 1e-9, lam_max: float = 1e9,
           workers: int | None = None, bounds=None, give_up_after: int = 0,
           give_up_pos: float = math.inf, collision: "_kc.CollisionSet | None" = None,
           margin: float = 0.0, reach: float = COLLISION_REACH) -> RefineResult:
    """Refine joint configurations towards target poses.

    Args:
        chain: the compiled kinematic tree (kernels.fk.Chain).
        q0: (N, dof) starts [rad, m]; clamped to the limits first.
        targets: (N, n_ee, 7) target poses x, y, z [m], qw, qx, qy, qz in the
            chain's base frame; quaternions need not be unit, their sign is irrelevant.
        lower, upper: (dof,) joint limits [rad, m].
        tol_pos: success threshold on the position error [m] (Euclidean).
        tol_rot: success threshold on the rotation error [rad] (full geodesic
            angle). A negative tolerance is never met, so every sample runs
            ``max_iters`` iterations (benchmarks, tests).
        max_iters: iterations per sample at most.
        rot_weight: weight of the rotation residual in the cost [m/rad].
        lam0, lam_down, lam_up, lam_min, lam_max: the adaptive damping (start;
            divisor on accepted steps; factor on rejected ones; bounds).
        lam_cost: damping per unit of the weighted cost ``|W r|^2`` [m^2]: the
            system is damped by ``lam + lam_cost * cost``, heavily far from the
            target, hardly near it. docs/refinement.md has the measurements
            behind the defaults.
        workers: parallel work units, each refining its share of the samples
            one after the other (default ``GPU_WORKERS`` on a GPU, ``CPU_WORKERS``
            on the CPU, never more than N; one for at most ``runtime.SERIAL_BELOW`` samples
            on a CPU); results do not depend on it (one worker runs the kernel's serial
            variant: the same up to rounding).
        bounds: None, or (6,) or (n_ee, 6) non-negative dead zones of the deviation
            seen from the target's frame, x, y, z [m] and rotation vector x, y, z
            [rad]; ``inf`` frees an axis (position only: 0, 0, 0, inf, inf, inf).
            See the module docstring.
        give_up_after, give_up_pos: a sample still farther than ``give_up_pos`` [m]
            from its target after ``give_up_after`` iterations stops there,
            unconverged (0: never). A solve's rounds use it: such a start rarely
            converges later, and a fresh one costs less than its remaining iterations.
        collision: a kernels.collision.CollisionSet of the same chain, or None. Each pair
            closer than ``margin + reach`` [m] adds a hinge residual ``margin + reach - d``
            (weight 1, metres like the position rows) and a sample converges only once
            every pair is farther apart than ``margin`` as well.
    Returns:
        RefineResult; errors are worst over end effectors, and with bounds the
        norms of what lies beyond them.
    """
    ensure_init()
    budget = (max_iters, give_up_after, give_up_pos)
    params = (tol_pos, tol_rot, rot_weight, lam0, lam_down, lam_up, lam_cost, lam_min, lam_max)
    collide = None if collision is None or collision.n_pairs == 0 else (collision, float(margin), float(reach))
    if is_tensor(q0):
        return _refine_tensor(chain, q0, targets, lower, upper, workers, bounds, budget, params, collide)
    q0 = np.ascontiguousarray(q0, dtype=np.float64)
    targets = np.array(targets, dtype=np.float64, copy=True)
    n_ee, dof = chain.n_ee, chain.dof
    if q0.ndim != 2 or q0.shape[1] != dof:
        raise ValueError(f"q0 must have shape (N, {dof}), got {q0.shape}")
    n = q0.shape[0]
    if targets.shape != (n, n_ee, 7):
        raise ValueError(f"targets must have shape ({n}, {n_ee}, 7), got {targets.shape}")
    if not (np.all(np.isfinite(q0)) and np.all(np.isfinite(targets))):
        raise ValueError("q0 and targets must be finite")
    norms = np.linalg.norm(targets[..., 3:], axis=-1, keepdims=True)
    if not np.all(norms > 0):
        raise ValueError("targets contain a zero quaternion")
    targets[..., 3:] /= norms
    lower = np.ascontiguousarray(lower, dtype=np.float64)
    upper = np.ascontiguousarray(upper, dtype=np.float64)
    if lower.shape != (dof,) or upper.shape != (dof,):
        raise ValueError(f"lower and upper must have shape ({dof},)")
    return _launch(chain, q0, targets, lower, upper, workers, _bounds(bounds, n_ee), budget, params, collide)


_NO_BOUNDS: dict = {}


def _bounds(bounds, n_ee: int) -> np.ndarray:
    if bounds is None:
        # One array per shape, so that its device copy is made once (runtime.beside).
        return _NO_BOUNDS.setdefault(n_ee, np.zeros((n_ee, 6)))
    bounds = np.array(
        np.broadcast_to(np.asarray(bounds, dtype=np.float64), (n_ee, 6)))
    if np.isnan(bounds).any() or (bounds < 0).any():
        raise ValueError("bounds must be non-negative (inf frees an axis)")
    return bounds


def _refine_tensor(chain, q0, targets, lower, upper, workers, bounds, budget, params, collide) -> RefineResult:
    """:func:`refine` of torch tensors: checked and launched where they are, results beside them.

    The checks that would need the values on the host (finite, non-zero
    quaternions) are left to the caller, which made the tensors.
    """
    torch = torch_module()
    n_ee, dof = chain.n_ee, chain.dof
    if q0.dim() != 2 or q0.shape[1] != dof:
        raise ValueError(f"q0 must have shape (N, {dof}), got {tuple(q0.shape)}")
    n = q0.shape[0]
    if tuple(targets.shape) != (n, n_ee, 7):
        raise ValueError(f"targets must have shape ({n}, {n_ee}, 7), got {tuple(targets.shape)}")
    q0 = q0.to(torch.float64).contiguous()
    targets = targets.to(torch.float64)
    targets = torch.cat([targets[..., :3], targets[..., 3:] / torch.linalg.norm(targets[..., 3:], dim=-1,
                                                                                 keepdim=True)], -1).contiguous()
    lower, upper = (torch.as_tensor(v, dtype=torch.float64).to(q0.device).contiguous() for v in (lower, upper))
    if tuple(lower.shape) != (dof,) or tuple(upper.shape) != (dof,):
        raise ValueError(f"lower and upper must have shape ({dof},)")
    return _launch(chain, q0, targets, lower, upper, workers, _bounds(bounds, n_ee), budget, params, collide)


_PARAMS: dict = {}


def _params(budget, params, margin: float, reach: float, max_step: float) -> np.ndarray:
    """The kernels' settings array (P_MAX_ITERS ...), one per set of values, so that its device
    copy is made once (runtime.beside)."""
    values = (*(float(v) for v in budget), *(float(p) for p in params), float(margin), float(reach), float(max_step))
    return kept(_PARAMS, values, lambda: np.array(values))


def _collision_arrays(chain: _fk.Chain, collide, workers: int, rows: int, new, like) -> tuple:
    """The collision kernel's extra arguments: the set's arrays and its scratch."""
    cset = collide[0]
    nodes, dof, G = cset.frames.ee_node.shape[0], chain.dof, len(cset.geom_int)
    arrays = (*_fk.chain_arrays(cset.frames, np.float64, like), new((rows, nodes, 7)), new((1, 1, 6, 1)),
              *(beside(a, like) for a in (cset.node_parent, cset.geom_int, cset.geom_float, cset.pairs)),
              new((workers, G, 12)), new((workers, dof)), new((rows, dof, dof)), new((rows, dof)))
    return tuple(launchable(a) for a in arrays)


def _launch(chain, q0, targets, lower, upper, workers, bounds, budget, params, collide=None) -> RefineResult:
    """One launch of the kernel: scratch and outputs allocated beside ``q0`` (numpy or a tensor).

    ``budget``: (max_iters, give_up_after, give_up_pos) as :func:`refine` takes them;
    ``collide``: None or (CollisionSet, margin, reach).
    """
    kernel, args, result = _arguments(chain, q0, targets, lower, upper, workers, bounds, budget, params, collide)
    if args is not None:
        kernel(*args)
    if collide is None:
        result.clearance[:] = FAR
    return result._replace(converged=result.converged != 0)


def _arguments(chain, q0, targets, lower, upper, workers, bounds, budget, params, collide, max_step=math.inf):
    """(the kernel to launch, its arguments or None for no samples, the RefineResult its outputs will hold).

    ``max_step`` [rad, m]: a sample that ends farther than this from its start in some joint is
    not converged (Refiner's; refine() has no such bound).
    """
    n_ee, dof, n = chain.n_ee, chain.dof, int(q0.shape[0])
    max_iters, give_up_after, give_up_pos = budget
    if max_iters < 0 or give_up_after < 0:
        raise ValueError("max_iters and give_up_after must be >= 0")
    if workers is None:
        workers = GPU_WORKERS if gpu_layout() else CPU_WORKERS
    # Kernel indices are 32-bit: the Jacobian buffer must stay below 2**31 entries.
    workers = max(1, min(int(workers), n, (2**31 - 1) // (2 * 6 * n_ee * dof)))
    if serial(n):
        workers = 1
    if collide is not None:
        per_worker = 8 * (12 * len(collide[0].geom_int) + 2 * (dof * dof + dof + 7 * collide[0].frames.ee_node.shape[0]))
        workers = max(1, min(workers, COLLISION_BUFFER_BYTES // per_worker))

    def new(shape, dtype=np.float64):
        return empty(q0, shape, dtype)

    q_out, pos_out, rot_out, clear_out = new((n, dof)), new(n), new(n), new(n)
    iters_out, conv_out = new(n, np.int32), new(n, np.int32)
    result = RefineResult(q_out, pos_out, rot_out, iters_out, conv_out, clear_out)
    kernel = _refine_kernel if collide is None else _refine_collide_kernel
    if n == 0:
        return kernel, None, result
    m = 6 * n_ee
    # The collision hinge adds to the joint-space normal equations: the primal form.
    dual = m <= dof and collide is None
    k = m if dual else dof
    rows = 2 * workers
    margin, reach = (0.0, 0.0) if collide is None else collide[1:]
    arrays = (q0, targets, lower, upper, *_fk.chain_arrays(chain, np.float64, q0),
              new((rows, dof)), new((rows, n_ee, 7)), new((rows, n_ee, 6, dof)),
              _fk.scratch_for(chain, rows, np.float64, q0), new((rows, m)),
              new((workers, k, k)), new((workers, max(m, dof))), new((workers, max(m, dof))),
              new((workers, dof), np.int32), new((workers, k, m + dof - k)), new((workers, dof)),
              q_out, pos_out, rot_out, iters_out, conv_out, beside(_params(budget, params, margin, reach, max_step), q0),
              beside(bounds, q0))
    args = tuple(launchable(a) for a in arrays)
    if collide is not None:
        args += (*_collision_arrays(chain, collide, workers, rows, new, q0), launchable(clear_out))
    # On a CPU one worker runs serially (see _refine_kernel); a GPU's one worker is a thread anyway.
    args += (dual, bool(bounds.any()), workers == 1 and not gpu_layout())
    # converged is read as bool from the int32 output after each launch (RefineResult.converged).
    return kernel, args, result


class Refiner:
    """:func:`refine` of ``k`` samples on arrays held between calls, its launch prepared once.

    For a loop that refines the same number of samples again and again (a controller
    tracking targets): a call copies the starts and targets in, launches, and returns
    views of the held outputs, which the next call overwrites. Numpy on the CPU only.

    Args:
        chain, lower, upper: as for :func:`refine` (the limits are copied once).
        k: samples per call.
        collision, margin, reach, bounds, tolerances and damping: as for :func:`refine`.
        max_step: a sample that ends farther than this from its start in some joint [rad, m]
            is not converged (a tracked answer that jumps).

    Attributes:
        q0, targets: the held inputs, (k, dof) and (k, n_ee, 7): :meth:`launch` refines what they hold.
        out: the held outputs, a RefineResult whose ``converged`` is int32 (0 or 1).
    """

    def __init__(self, chain: _fk.Chain, k: int, lower, upper, tol_pos: float = 1e-4,
                 tol_rot: float = math.radians(0.1), max_iters: int = 30, rot_weight: float = 0.3,
                 lam0: float = 1e-4, lam_down: float = 3.0, lam_up: float = 4.0, lam_cost: float = 0.1,
                 lam_min: float = 1e-9, lam_max: float = 1e9, bounds=None, collision=None,
                 margin: float = 0.0, reach: float = COLLISION_REACH, max_step: float = math.inf):
        ensure_init()
        dof, n_ee = chain.dof, chain.n_ee
        self.k = int(k)
        self.q0 = np.zeros((self.k, dof))
        self.targets = np.zeros((self.k, n_ee, 7))
        self.targets[..., 3] = 1.0
        self.lower = np.array(lower, dtype=np.float64).reshape(dof)
        self.upper = np.array(upper, dtype=np.float64).reshape(dof)
        collide = None if collision is None or collision.n_pairs == 0 else (collision, float(margin), float(reach))
        self.collide = collide is not None
        params = (tol_pos, tol_rot, rot_weight, lam0, lam_down, lam_up, lam_cost, lam_min, lam_max)
        kernel, args, self.out = _arguments(chain, self.q0, self.targets, self.lower, self.upper, None,
                                            _bounds(bounds, n_ee), (max_iters, 0, math.inf), params, collide,
                                            max_step)
        self._launch = kernel.bind(*args) if args is not None else None
        if not self.collide:
            self.out.clearance[:] = FAR

    def launch(self) -> None:
        """Refine what :attr:`q0` and :attr:`targets` hold into :attr:`out`. The targets' quaternions
        may be scaled where there are no bounds: the plain residual reads only their direction."""
        if self._launch is not None:
            self._launch()

    def __call__(self, q0, targets) -> RefineResult:
        """Refine (k, dof) starts towards (k, n_ee, 7) targets; views of the held outputs."""
        self.q0[...] = q0
        self.targets[...] = targets
        self.launch()
        return self.out._replace(converged=self.out.converged != 0)
