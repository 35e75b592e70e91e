"""A plain batched torch float64 version of kernels/refine.py: its reference and its baseline.

Written from the algorithm's description, not from the kernel: its own FK and
geometric Jacobian from the chain arrays (whole-batch tensor ops, node by
node), the rotation residual from a quaternion of R_target R^T, the damped
system solved by torch.linalg. tests/test_refine.py checks the Taichi kernel
against it; bench/refine.py times it as the straightforward alternative.
It lives here, beside the benchmark, and the tests import it from here.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from tinode.kernels import fk as kfk
from tinode.kernels.refine import RefineResult



def _axis_rotation(axis: torch.Tensor, angle: torch.Tensor) -> torch.Tensor:
    """(N, 3, 3) rotations by (N,) angles about one unit axis (3,)."""
    K = torch.zeros(3, 3, dtype=angle.dtype)
    K[0, 1], K[0, 2], K[1, 2] = -axis[2], axis[1], -axis[0]
    K = K - K.T
    s, c = torch.sin(angle)[:, None, None], torch.cos(angle)[:, None, None]
    return torch.eye(3, dtype=angle.dtype) + s * K + (1 - c) * (K @ K)


def fk_jacobian(chain: kfk.Chain, q: torch.Tensor):
    """Positions (N, n_ee, 3), rotations (N, n_ee, 3, 3), Jacobians (N, n_ee, 6, dof) of (N, dof) q."""
    n, dt = q.shape[0], q.dtype
    nf = torch.as_tensor(chain.node_float, dtype=dt)
    tips = torch.as_tensor(chain.ee_tip, dtype=dt)
    n_ee = chain.n_ee
    eye = torch.eye(3, dtype=dt).expand(n, 3, 3)
    zero = torch.zeros(n, 3, dtype=dt)
    J = torch.zeros(n, n_ee, 6, chain.dof, dtype=dt)
    pos = torch.empty(n, n_ee, 3, dtype=dt)
    rot = torch.empty(n, n_ee, 3, 3, dtype=dt)
    joints = []  # (node, axis in base, joint position)
    R, p, slots = eye, zero, {}

    def place_ee(e, R, p):
        Rt, pt = tips[e, :9].reshape(3, 3), tips[e, 9:]
        pos[:, e] = p + R @ pt
        rot[:, e] = R @ Rt

    for e in range(n_ee):
        if chain.ee_node[e] == -1:
            place_ee(e, eye, zero)
    for k, (jtype, qidx, slot_in, slot_out) in enumerate(chain.node_int[:, :4].tolist()):
        if slot_in == kfk.SLOT_BASE:
            R, p = eye, zero
        elif slot_in >= 0:
            R, p = slots[slot_in]
        p = p + R @ nf[k, kfk.F_POS:kfk.F_POS + 3]
        R = R @ nf[k, kfk.F_ROT:kfk.F_ROT + 9].reshape(3, 3)
        axis = nf[k, kfk.F_AXIS:kfk.F_AXIS + 3]
        value = nf[k, kfk.F_OFFSET] + (nf[k, kfk.F_MULT] * q[:, qidx] if qidx >= 0 else 0.0)
        if not torch.is_tensor(value):
            value = torch.full((n,), float(value), dtype=dt)
        w = R @ axis
        joints.append((k, w, p))
        if jtype == kfk.REVOLUTE:
            R = R @ _axis_rotation(axis, value)
        else:
            p = p + w * value[:, None]
        if slot_out >= 0:
            slots[slot_out] = (R, p)
        for e in range(n_ee):
            if chain.ee_node[e] == k:
                place_ee(e, R, p)
    for k, w, pj in joints:
        qidx, mult = int(chain.node_int[k, kfk.I_QIDX]), float(chain.node_float[k, kfk.F_MULT])
        if qidx < 0:
            continue
        for e in range(n_ee):
            if chain.node_int[k, kfk.I_ANC + e]:
                if chain.node_int[k, kfk.I_TYPE] == kfk.REVOLUTE:
                    J[:, e, :3, qidx] += mult * torch.linalg.cross(w, pos[:, e] - pj, dim=-1)
                    J[:, e, 3:, qidx] += mult * w
                else:
                    J[:, e, :3, qidx] += mult * w
    return pos, rot, J


def _matrix_quat(R: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternions (w >= 0) of (..., 3, 3) rotations, largest pivot."""
    m00, m11, m22 = R[..., 0, 0], R[..., 1, 1], R[..., 2, 2]
    piv = torch.stack([m00 + m11 + m22, m00 - m11 - m22, m11 - m00 - m22, m22 - m00 - m11], -1)
    k = piv.argmax(-1, keepdim=True)
    s = 2 * torch.sqrt(torch.clamp(1 + piv.gather(-1, k)[..., 0], min=1e-300))
    d21, d02, d10 = R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]
    s01, s02, s12 = R[..., 0, 1] + R[..., 1, 0], R[..., 0, 2] + R[..., 2, 0], R[..., 1, 2] + R[..., 2, 1]
    cand = torch.stack([
        torch.stack([s / 4, d21 / s, d02 / s, d10 / s], -1),
        torch.stack([d21 / s, s / 4, s01 / s, s02 / s], -1),
        torch.stack([d02 / s, s01 / s, s / 4, s12 / s], -1),
        torch.stack([d10 / s, s02 / s, s12 / s, s / 4], -1),
    ], -2)
    quat = cand.gather(-2, k[..., None].expand(*k.shape[:-1], 1, 4))[..., 0, :]
    return torch.where(quat[..., :1] < 0, -quat, quat)


def _quat_matrix(quat: torch.Tensor) -> torch.Tensor:
    w, x, y, z = (quat / quat.norm(dim=-1, keepdim=True)).unbind(-1)
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
        torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
    ], -2)


def residual(pos, rot, t_pos, t_rot, rot_weight):
    """Residual (N, 6 n_ee), weighted cost (N,), worst position [m] and geodesic angle [rad]."""
    dp = t_pos - pos
    quat = _matrix_quat(t_rot @ rot.transpose(-1, -2))
    vn = quat[..., 1:].norm(dim=-1)
    angle = 2 * torch.atan2(vn, quat[..., 0])
    scale = torch.where(vn > 0, angle / torch.where(vn > 0, vn, 1.0), 0.0)
    rvec = scale[..., None] * quat[..., 1:]
    r = torch.cat([dp, rvec], -1).reshape(pos.shape[0], -1)
    cost = (dp ** 2).sum((-1, -2)) + rot_weight ** 2 * (angle ** 2).sum(-1)
    return r, cost, dp.norm(dim=-1).amax(-1), angle.amax(-1)


def bounded_residual(pos, rot, J, t_pos, t_rot, bounds, rot_weight):
    """Target-frame, dead-zoned residual (N, 6 n_ee) and Jacobian (N, n_ee, 6, dof), cost, worst norms.

    The deviation ``R_t^T (p_t - p)``, ``log(R^T R_t)`` and the Jacobian of its
    negative, ``R_t^T J_v`` and ``J_r^-1(phi) R_t^T J_w`` (the right Jacobian
    of SO(3) written with (1 + cos)/sin, not the kernel's cot); components
    inside their bound leave both.
    """
    R_tT = t_rot.transpose(-1, -2)
    d = (R_tT @ (t_pos - pos)[..., None])[..., 0]
    quat = _matrix_quat(rot.transpose(-1, -2) @ t_rot)
    vn = quat[..., 1:].norm(dim=-1)
    theta = 2 * torch.atan2(vn, quat[..., 0])
    phi = torch.where(vn > 0, theta / torch.where(vn > 0, vn, 1.0), 0.0)[..., None] * quat[..., 1:]
    K = torch.zeros(*phi.shape, 3, dtype=phi.dtype)
    K[..., 0, 1], K[..., 0, 2], K[..., 1, 2] = -phi[..., 2], phi[..., 1], -phi[..., 0]
    K = K - K.transpose(-1, -2)
    safe = torch.where(theta > 1e-4, theta, 1.0)
    c = torch.where(theta > 1e-4, 1 / safe ** 2 - (1 + torch.cos(safe)) / (2 * safe * torch.sin(safe)), 1 / 12)
    Jr_inv = torch.eye(3, dtype=phi.dtype) + K / 2 + c[..., None, None] * (K @ K)
    dev = torch.cat([d, phi], -1)
    b = torch.as_tensor(np.broadcast_to(bounds, dev.shape[-2:]).copy(), dtype=dev.dtype)
    keep = dev.abs() > b
    r = torch.where(keep, dev - torch.sign(dev) * b, 0.0)
    Jb = torch.cat([R_tT @ J[..., :3, :], Jr_inv @ R_tT @ J[..., 3:, :]], -2) * keep[..., None]
    pe, re = r[..., :3].norm(dim=-1), r[..., 3:].norm(dim=-1)
    cost = (pe ** 2).sum(-1) + rot_weight ** 2 * (re ** 2).sum(-1)
    return r.reshape(len(r), -1), Jb, cost, pe.amax(-1), re.amax(-1)


def _solve_free(J, r, free, mu, wvec):
    """Damped step (N, n) of the free joints (N, n bool) for residual r (N, m); ok flags (N,)."""
    Jw = wvec[:, None] * J * free[:, None, :]
    rw = wvec * r
    m, n = J.shape[-2:]
    if m <= n:
        A = Jw @ Jw.transpose(-1, -2) + mu[:, None, None] * torch.eye(m, dtype=J.dtype)
        L, info = torch.linalg.cholesky_ex(A)
        y = torch.cholesky_solve(rw[..., None], L)[..., 0]
        dq = (Jw.transpose(-1, -2) @ y[..., None])[..., 0]
    else:
        A = Jw.transpose(-1, -2) @ Jw + torch.diag_embed(torch.where(free, mu[:, None], 1.0))
        L, info = torch.linalg.cholesky_ex(A)
        dq = torch.cholesky_solve((Jw.transpose(-1, -2) @ rw[..., None]), L)[..., 0]
    return dq, info == 0


def refine(chain: kfk.Chain, q0, targets, lower, upper, tol_pos=1e-4, tol_rot=math.radians(0.1),
           max_iters=30, rot_weight=0.3, lam0=1e-4, lam_down=3.0, lam_up=4.0, lam_cost=0.1,
           lam_min=1e-9, lam_max=1e9, bounds=None):
    """Same contract and result as tinode.kernels.refine.refine (numpy in, numpy out)."""
    dt = torch.float64
    lo, hi = torch.as_tensor(lower, dtype=dt), torch.as_tensor(upper, dtype=dt)
    t = torch.as_tensor(np.asarray(targets), dtype=dt)
    t_pos, t_rot = t[..., :3], _quat_matrix(t[..., 3:])
    n_ee = chain.n_ee
    wvec = torch.tensor([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight] * n_ee, dtype=dt)

    def evaluate(q, idx):
        pos, rot, J = fk_jacobian(chain, q)
        if bounds is not None:
            r, J, cost, pe, re = bounded_residual(pos, rot, J, t_pos[idx], t_rot[idx], bounds, rot_weight)
            return J.reshape(len(q), 6 * n_ee, -1), r, cost, pe, re
        r, cost, pe, re = residual(pos, rot, t_pos[idx], t_rot[idx], rot_weight)
        return J.reshape(len(q), 6 * n_ee, -1), r, cost, pe, re

    q = torch.clamp(torch.as_tensor(np.asarray(q0), dtype=dt), lo, hi)
    n = q.shape[0]
    J, r, cost, pe, re = evaluate(q, torch.arange(n))
    lam = torch.full((n,), lam0, dtype=dt)
    iters = torch.zeros(n, dtype=torch.int32)
    for _ in range(max_iters):
        act = torch.nonzero(~((pe <= tol_pos) & (re <= tol_rot))).flatten()
        if len(act) == 0:
            break
        qa, Ja, ra, la = q[act], J[act], r[act], lam[act]
        mu = la + lam_cost * cost[act]
        free = torch.ones_like(qa, dtype=torch.bool)
        dq, ok = _solve_free(Ja, ra, free, mu, wvec)
        out = ok[:, None] & ((qa + dq < lo) | (qa + dq > hi))
        fixed_step = torch.clamp(qa + dq, lo, hi) - qa
        again = out.any(-1)
        if again.any():
            g = torch.nonzero(again).flatten()
            held = torch.where(out[g], fixed_step[g], 0.0)
            r2 = ra[g] - (Ja[g] @ held[..., None])[..., 0]
            dq2, ok2 = _solve_free(Ja[g], r2, ~out[g], mu[g], wvec)
            dq[g] = torch.where(out[g], held, dq2)
            ok[g] = ok2
        trial = torch.clamp(qa + dq, lo, hi)
        Jt, rt, ct, pt, rtt = evaluate(trial, act)
        acc = ok & (ct < cost[act])
        a = act[acc]
        q[a], J[a], r[a] = trial[acc], Jt[acc], rt[acc]
        cost[a], pe[a], re[a] = ct[acc], pt[acc], rtt[acc]
        lam[act] = torch.where(acc, torch.clamp(la / lam_down, min=lam_min),
                               torch.clamp(la * lam_up, max=lam_max))
        iters[act] += 1
    return RefineResult(q.numpy(), pe.numpy(), re.numpy(), iters.numpy(),
                        ((pe <= tol_pos) & (re <= tol_rot)).numpy(), np.full(len(q), 1e30))


def problems(robot, n: int, rng: np.random.Generator, noise_deg: float | None):
    """(q_true, targets, q0) for n reachable targets: FK of uniform joints, starts near them.

    Starts are q_true plus normal noise of ``noise_deg`` degrees per joint (metres
    scaled alike for prismatic joints), clipped to the limits; ``None`` draws
    the starts uniformly within the limits instead.
    """
    q_true = robot.uniform(n, rng)
    targets = robot.fk(q_true)
    if noise_deg is None:
        q0 = robot.uniform(n, rng)
    else:
        q0 = np.clip(q_true + math.radians(noise_deg) * rng.standard_normal(q_true.shape),
                     robot.lower, robot.upper)
    return q_true, targets, q0
