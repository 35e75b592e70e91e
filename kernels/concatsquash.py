"""Fixed-step integration of the CNF's ConcatSquash dynamics (the sampling pass z -> q) in Taichi.

The network is a stack of L layers with dims ``[dof, width x depth, dof]``;
layer l maps h (d_in) to

    y = (W_l h + b_l) * sigmoid(gc_l + t * gt_l) + sc_l + t * st_l

with an activation (silu or tanh) after every layer but the last. gc_l and
sc_l are per-condition constants, gt_l and st_l the t-columns of the gate and
shift weights. Integration runs from t = 0 to 1 in ``steps`` steps of an
explicit Runge-Kutta method whose stage j evaluates the field at
``z + c_j dt k_{j-1}`` and time ``t + c_j dt``, and whose step is
``z + dt sum_j b_j k_j``. The kernels take the method as data, its
``tableau``: the (c_j, b_j) pair of each stage (tinode/integrators.py holds
the methods, each of this form, and hands them down; nothing here knows one
by name).

Array layouts (float32 unless said). Every layer's outputs are padded to a
multiple of 16 units (zero weights, zero constants: padded units stay 0);
P is the sum of the padded output widths.

- ``meta`` (L, 5) int32 per layer: d_in, d_out, d_out padded to 16, the
  layer's first row in ``weights`` and its first column in the constants.
- ``weights`` (rows, 16): W_l in blocks of 16 output units, row
  ``first + blk * d_in + i`` holding W_l[16 blk : 16 blk + 16, i], so the 16
  weights that one input feeds are one contiguous vector.
- ``consts`` (4 + 2k, P) for k conditions: rows 0-2 b, gt, st of every layer
  side by side; row 3 the tableau's (c_j, b_j) pairs; rows 4 .. 4+k the gate
  constants gc of each condition; rows 4+k .. 4+2k the shift constants sc.
  :func:`static_rows` gives rows 0-3; the caller computes the rest.
- ``rows`` (N,) int32: each sample's condition, so the samples of one target
  share one row of constants (computed once, not once per sample).

Taichi spends several microseconds per array argument on every launch, so the
kernels take few, packed arrays.

Two shapes of the integrator, both tested against the torch reference:

- **fused** (:func:`integrate_fused`): one launch integrates everything. Each
  worker (one per CPU thread) takes tiles of ``tile`` samples in turn and
  keeps a tile's state, constants and activations in its own scratch block,
  stored tile-major, (rows, tile): one unit of a tile is one contiguous
  vector. A layer runs output block outer, input inner, samples innermost on
  a register block of 16 units x min(tile, 16) samples: each weight is
  loaded once per tile and feeds that many multiply-adds. Everything
  elementwise (gates, biases, t terms, activation, the Runge-Kutta update)
  runs on scratch rows while they are in cache.
- **split** (:func:`integrate_split`): the caller supplies the W h products
  (a BLAS matrix product, e.g. torch); one kernel per layer and stage fuses
  the rest (bias, gate, shift, activation) in one pass, and the last layer's
  kernel does the Runge-Kutta combination too: 2 launches per layer and stage
  in all, counting the product.

The tile size is a compile-time size (one compilation per tile size,
activation and arch); widths, batch sizes, step counts and methods are
runtime values. :func:`choose_tile` picks the tile for a batch from measured
per-sample costs (docs/sampling.md).
"""

import functools
import math
from typing import Callable, NamedTuple

import numpy as np
import taichi as ti

from .runtime import beside, empty, ensure_init, gpu_layout, is_tensor, launchable, serial, ti_func, ti_kernel

ACTIVATIONS = {"silu": 0, "tanh": 1}

M_DIN, M_DOUT, M_DPAD, M_WROW, M_COL = range(5)
# Rows of ``consts``: the per-unit vectors, the tableau, then gc and sc.
C_BIAS, C_GT, C_ST, C_TAB, C_GC = range(5)
STATIC_ROWS = C_GC

# Output units per weight vector and register block; the unit of padding.
OB = 16
# Elementwise work and the register block run on vectors of at most this
# many samples, so unrolled code (and compile time) stays bounded.
LANES = 16
# Time per sample of a tile size relative to tile 16 (fused kernel, width 512,
# RK4, every tile full; bench/sample.py --tiles, docs/sampling.md): small tiles
# waste no work on padding but reuse each weight less.
TILE_COST = {1: 4.6, 2: 2.8, 4: 1.75, 8: 1.43, 16: 1.0}


class FlatNet(NamedTuple):
    """A dynamics network as kernel arrays (see the module docstring)."""

    meta: np.ndarray
    weights: np.ndarray
    vecs: np.ndarray
    dof: int
    activation: str

    @property
    def n_layers(self) -> int:
        return int(self.meta.shape[0])

    @property
    def width(self) -> int:
        """The widest padded layer output: the rows one hidden buffer needs."""
        return int(self.meta[:, M_DPAD].max())

    @property
    def n_cols(self) -> int:
        """P, the columns of the constants."""
        return int(self.vecs.shape[1])


def padded(n: int) -> int:
    return -(-n // OB) * OB


def flatten(layers: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]], activation: str) -> FlatNet:
    """Lay a network out for the kernels.

    Args:
        layers: per layer (W (d_out, d_in), b (d_out,), gt (d_out,), st (d_out,)).
        activation: 'silu' or 'tanh' (between layers, none after the last).
    """
    if activation not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {', '.join(ACTIVATIONS)}, got {activation!r}")
    meta = np.zeros((len(layers), 5), dtype=np.int32)
    blocks, row, col = [], 0, 0
    for l, (w, _, _, _) in enumerate(layers):
        d_out, d_in = w.shape
        d_pad = padded(d_out)
        wp = np.zeros((d_pad, d_in), dtype=np.float32)
        wp[:d_out] = w
        # (blocks, OB, d_in) -> (blocks, d_in, OB): the OB weights of one input side by side.
        blocks.append(wp.reshape(d_pad // OB, OB, d_in).transpose(0, 2, 1).reshape(-1, OB))
        meta[l] = (d_in, d_out, d_pad, row, col)
        row += d_pad // OB * d_in
        col += d_pad
    vecs = np.zeros((3, col), dtype=np.float32)
    for (w, b, gt, st), m in zip(layers, meta):
        for k, v in ((C_BIAS, b), (C_GT, gt), (C_ST, st)):
            vecs[k, m[M_COL]:m[M_COL] + w.shape[0]] = v
    return FlatNet(meta, np.ascontiguousarray(np.concatenate(blocks)), vecs, int(layers[0][0].shape[1]),
                   activation)


def static_rows(net: FlatNet, tableau) -> np.ndarray:
    """Rows 0-3 of ``consts``, (4, P) float32: b, gt, st and ``tableau``, the (c_j, b_j) pair of each stage."""
    tab = np.asarray(tableau, dtype=np.float32).ravel()
    out = np.zeros((STATIC_ROWS, net.n_cols), dtype=np.float32)
    out[:3] = net.vecs
    out[C_TAB, :tab.size] = tab
    return out


@ti_func
def fast_exp(x):
    """exp(x) as 2^n e^r with |r| <= ln(2)/2 and a degree-6 polynomial for e^r.

    Relative error about 2e-7 + 5e-8 |x|: Taichi's fast math may merge the
    two-part (Cody-Waite) reduction into one product, which costs the |x| term.
    The argument is clamped to +-87 (2^+-125.5), enough for sigmoid and tanh.
    Plain arithmetic, so the compiler vectorizes it; the library exp is one
    scalar call per element and cost more than the matrix products.
    """
    # select, not min/max: those carry NaN rules that cost extra instructions.
    xc = ti.select(x < -87.0, -87.0, ti.select(x > 87.0, 87.0, x))
    n = ti.floor(xc * 1.4426950408889634 + 0.5)
    # ln 2 in two parts; the first has 16 significant bits, so n * it is exact.
    r = xc - n * 0.693145751953125 - n * 1.428606765330187e-06
    p = 1.3888889e-3
    p = p * r + 8.3333333e-3
    p = p * r + 4.1666667e-2
    p = p * r + 1.6666667e-1
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    return p * ti.bit_cast((ti.cast(n, ti.i32) + 127) << 23, ti.f32)


@ti_func
def sigmoid(x):
    return 1.0 / (1.0 + fast_exp(-x))


@ti_func
def activate(y, act: ti.template()):
    r = y
    if ti.static(act == ACTIVATIONS["silu"]):
        r = y * sigmoid(y)
    else:
        r = 1.0 - 2.0 / (1.0 + fast_exp(2.0 * y))
    return r


@ti_func
def squash(y, gate, shift):
    """y * sigmoid(gate) + shift, elementwise on lane vectors.

    Written per element: Taichi's vector forms of these ops trip its compiler,
    and per element the CPU compiler packs the lanes back into vector
    registers (which a branch between the elements would prevent).
    """
    r = y
    for s in ti.static(range(y.n)):
        r[s] = y[s] * sigmoid(gate[s]) + shift[s]
    return r


@ti_func
def activated(y, act: ti.template()):
    r = y
    for s in ti.static(range(y.n)):
        r[s] = activate(y[s], act)
    return r


_fused_kernels = {}


def _fused_kernel(tile: int, act: int, block_dim: int, serialize: bool):
    """The fused integrator for one tile size, activation and loop (serial or not); compiled once each."""
    key = (tile, act, block_dim, serialize)
    if key in _fused_kernels:
        return _fused_kernels[key]
    lanes = min(tile, LANES)
    per_row = tile // lanes
    vlanes = ti.types.vector(lanes, ti.f32)
    vblock = ti.types.vector(OB, ti.f32)

    @ti_kernel
    def fused(state: ti.types.ndarray(ndim=2), ints: ti.types.ndarray(ndim=1), consts: ti.types.ndarray(ndim=2),
              weights: ti.types.ndarray(dtype=vblock, ndim=1), scratch: ti.types.ndarray(dtype=vlanes, ndim=2),
              n_layers: ti.i32, stages: ti.i32, steps: ti.i32, width: ti.i32, iota_at: ti.i32, rows_at: ti.i32):
        n = state.shape[0]
        dof = state.shape[1]
        n_cols = consts.shape[1]
        k_rows = (consts.shape[0] - STATIC_ROWS) // 2
        n_tiles = (n + tile - 1) // tile
        n_workers = scratch.shape[0]
        dt = 1.0 / steps
        # Rows of a worker's scratch block, each ``per_row`` lane vectors:
        # state z, the running sum of b_j k_j, the stage input, the tile's
        # gate and shift constants, then two hidden buffers.
        r_z, r_acc, r_u = 0, dof, 2 * dof
        r_gc = 3 * dof
        r_sc = r_gc + n_cols
        r_h = r_sc + n_cols
        ti.loop_config(block_dim=block_dim, serialize=serialize)
        for wk in range(n_workers):
            t_idx = wk
            while t_idx < n_tiles:
                base = t_idx * tile
                for m in range(per_row):
                    # Samples past n (the last tile's padding) repeat sample n - 1.
                    first = base + m * lanes
                    sample = ti.Vector([ti.min(first + s, n - 1) for s in ti.static(range(lanes))])
                    row = ti.Vector([ints[rows_at + sample[s]] for s in ti.static(range(lanes))])
                    for d in range(dof):
                        v = ti.Vector([state[sample[s], d] for s in ti.static(range(lanes))])
                        scratch[wk, (r_z + d) * per_row + m] = v
                        scratch[wk, (r_u + d) * per_row + m] = v
                        scratch[wk, (r_acc + d) * per_row + m] = ti.Vector.zero(ti.f32, lanes)
                    for c in range(n_cols):
                        scratch[wk, (r_gc + c) * per_row + m] = ti.Vector(
                            [consts[C_GC + row[s], c] for s in ti.static(range(lanes))])
                        scratch[wk, (r_sc + c) * per_row + m] = ti.Vector(
                            [consts[C_GC + k_rows + row[s], c] for s in ti.static(range(lanes))])
                for step in range(steps):
                    for j in range(stages):
                        t = (step + consts[C_TAB, 2 * j]) * dt
                        src = r_u
                        dst = r_h
                        for l in range(n_layers):
                            d_in = ints[5 * l + M_DIN]
                            col = ints[5 * l + M_COL]
                            hidden = l < n_layers - 1
                            for blk in range(ints[5 * l + M_DPAD] // OB):
                                w_first = ints[5 * l + M_WROW] + blk * d_in
                                # One block of OB x d_in weights (64 KB at d_in 1024)
                                # stays in cache while every lane group uses it.
                                for m in range(per_row):
                                    # Shaped for the CPU compiler: rows are indexed
                                    # through the iota part of ``ints`` so it sees
                                    # plain vector loads, not an i32 induction it
                                    # cannot prove contiguous; the never-taken second
                                    # exit keeps the loop vectorizer from vectorizing
                                    # the sum over i with gathers (the lanes are the
                                    # vector axis); testing at the bottom (d_in >= 1)
                                    # lets it hoist the array bases out of the loop.
                                    acc = ti.Matrix.zero(ti.f32, OB, lanes)
                                    i = 0
                                    while True:
                                        ii = ints[iota_at + i]
                                        acc += weights[w_first + ii].outer_product(
                                            scratch[wk, (src + ii) * per_row + m])
                                        i += 1
                                        if i >= d_in or ii < 0:
                                            break
                                    for b in ti.static(range(OB)):
                                        scratch[wk, (dst + blk * OB + b) * per_row + m] = ti.Vector(
                                            [acc[b, s] for s in ti.static(range(lanes))])
                                for b in range(OB):
                                    o = col + blk * OB + b
                                    gt = t * consts[C_GT, o]
                                    st = t * consts[C_ST, o]
                                    bias = consts[C_BIAS, o]
                                    r = (dst + blk * OB + b) * per_row
                                    for m in range(per_row):
                                        y = squash(scratch[wk, r + m] + bias,
                                                   scratch[wk, (r_gc + o) * per_row + m] + gt,
                                                   scratch[wk, (r_sc + o) * per_row + m] + st)
                                        if hidden:
                                            y = activated(y, act)
                                        scratch[wk, r + m] = y
                            src = dst
                            if dst == r_h:
                                dst = r_h + width
                            else:
                                dst = r_h
                        # src holds k_j now (dof rows): fold it into the step.
                        c_next = consts[C_TAB, 2 * ((j + 1) % stages)] * dt
                        b_j = consts[C_TAB, 2 * j + 1]
                        for d in range(dof):
                            for m in range(per_row):
                                k = scratch[wk, (src + d) * per_row + m]
                                a = scratch[wk, (r_acc + d) * per_row + m] + b_j * k
                                z = scratch[wk, (r_z + d) * per_row + m]
                                if j == stages - 1:
                                    z += dt * a
                                    scratch[wk, (r_z + d) * per_row + m] = z
                                    scratch[wk, (r_u + d) * per_row + m] = z
                                    scratch[wk, (r_acc + d) * per_row + m] = ti.Vector.zero(ti.f32, lanes)
                                else:
                                    scratch[wk, (r_acc + d) * per_row + m] = a
                                    scratch[wk, (r_u + d) * per_row + m] = z + c_next * k
                for m in range(per_row):
                    first = base + m * lanes
                    for d in range(dof):
                        v = scratch[wk, (r_z + d) * per_row + m]
                        for s in ti.static(range(lanes)):
                            if first + s < n:
                                state[first + s, d] = v[s]
                t_idx += n_workers

    _fused_kernels[key] = fused
    return fused


@functools.cache
def _cpu_threads() -> int:
    # Fixed once Taichi runs (it starts once per process); reading its config costs ~10 us a call.
    return int(ti.lang.impl.current_cfg().cpu_max_num_threads)


def choose_tile(n: int) -> int:
    """The fused kernel's tile for a batch of ``n``: least estimated time per worker.

    On a CPU each thread runs ceil(tiles / threads) tiles; the estimate is
    that many tiles times the tile's measured cost (:data:`TILE_COST`). On a
    GPU, where a thread is a tile and threads are plentiful, this picks 1.
    """
    threads = 1 << 30 if gpu_layout() else _cpu_threads()

    def cost(tile):
        return math.ceil(math.ceil(n / tile) / threads) * tile * TILE_COST[tile]

    return min(sorted(TILE_COST), key=cost)


def scratch_shape(net: FlatNet, n: int, tile: int) -> tuple[int, int, int]:
    """(workers, rows, tile) of the fused kernel's float32 scratch for ``n`` samples.

    One block per CPU thread (at most one per tile); one per tile on a GPU.
    Rows: state, sum, stage input (dof each), constants (P each), two hidden buffers.
    """
    n_tiles = -(-n // tile)
    workers = n_tiles if gpu_layout() else 1 if serial(n) else max(1, min(n_tiles, _cpu_threads()))
    return workers, 3 * net.dof + 2 * net.n_cols + 2 * net.width, tile


def fused_ints(net: FlatNet, rows: np.ndarray) -> np.ndarray:
    """The fused kernel's int32 array: meta, then 0 .. max d_in - 1, then ``rows``."""
    iota = np.arange(int(net.meta[:, M_DIN].max()), dtype=np.int32)
    return np.concatenate([net.meta.ravel(), iota, np.asarray(rows, dtype=np.int32)])


def integrate_fused(net: FlatNet, consts, ints, state, steps: int, tableau, tile: int | None = None,
                    scratch=None) -> None:
    """Integrate ``state`` in place from t = 0 to 1 in one kernel launch.

    Args:
        net: :func:`flatten`'s arrays.
        consts: (4 + 2k, P) float32 constants (module docstring), rows 0-3 from
            :func:`static_rows` with the same ``tableau``.
        ints: :func:`fused_ints` of the samples' condition rows.
        state: (N, dof) float32: latents on entry, the result on return.
        steps: fixed steps (>= 1); tableau: the method's (c_j, b_j) pair of each stage.
        tile: samples per tile, one of :data:`TILE_COST` or a multiple of 16
            (default :func:`choose_tile`).
        scratch: float32 array of :func:`scratch_shape` (or more rows), or None to allocate one.
    All arrays contiguous: numpy arrays, or torch tensors on the arch's device (on a
    CPU tensors are launched as numpy views, the cheapest to pass).
    """
    kernel, args = _fused_launch(net, consts, ints, state, steps, tableau, tile, scratch)
    if kernel is not None:
        kernel(*args)


def bind_fused(net: FlatNet, consts, ints, state, steps: int, tableau, tile: int | None = None):
    """:func:`integrate_fused` prepared once on these numpy arrays (CPU only): the returned
    ``launch()`` integrates whatever ``state`` holds then, in place, with what ``consts`` and
    ``ints`` hold, its launch context filled once (the arrays must stay alive)."""
    kernel, args = _fused_launch(net, consts, ints, state, steps, tableau, tile, None)
    return (lambda: None) if kernel is None else kernel.bind(*args)


def _fused_launch(net: FlatNet, consts, ints, state, steps: int, tableau, tile, scratch) -> tuple:
    """(the fused kernel, its arguments) of :func:`integrate_fused`, or (None, None) for no samples."""
    ensure_init()
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    stages = len(tableau)
    n = int(state.shape[0])
    tile = choose_tile(max(n, 1)) if tile is None else int(tile)
    if tile < 1 or (tile > LANES and tile % LANES) or (tile < LANES and LANES % tile):
        raise ValueError(f"tile must divide {LANES} or be a multiple of it, got {tile}")
    if n == 0:
        return None, None
    on_cpu = not gpu_layout()
    lanes = min(tile, LANES)
    shape = scratch_shape(net, n, tile)
    if scratch is None and not on_cpu and not is_tensor(state):
        # Host arrays on a GPU: the scratch at least stays in device memory, not crossing the bus twice a call.
        view = ti.Vector.ndarray(lanes, ti.f32, (shape[0], shape[1] * (tile // lanes)))
    else:
        if scratch is None:
            scratch = empty(state, shape, np.float32)
        view = scratch.reshape(scratch.shape[0], -1, lanes)
    kernel = _fused_kernel(tile, ACTIVATIONS[net.activation], 1 if on_cpu else 32, shape[0] == 1 and serial(n))
    iota_at = net.meta.size
    return kernel, (*(launchable(a) for a in (state, ints, consts, beside(net.weights, state), view)),
                    net.n_layers, stages, int(steps), net.width, iota_at, iota_at + int(net.meta[:, M_DIN].max()))


_vec_lanes = ti.types.vector(LANES, ti.f32)


@ti_kernel
def _split_layer(y: ti.types.ndarray(dtype=_vec_lanes, ndim=2), rows: ti.types.ndarray(ndim=1),
                 consts: ti.types.ndarray(dtype=_vec_lanes, ndim=2), col: ti.i32, t: ti.f32, act: ti.template()):
    # 16 units at a time, vectorized within (see ``squash``); a flat ndrange
    # here compiles to scalar code.
    k_rows = (consts.shape[0] - STATIC_ROWS) // 2
    for i in range(y.shape[0]):
        r = rows[i]
        for b in range(y.shape[1]):
            c = col + b
            v = squash(y[i, b] + consts[C_BIAS, c], consts[C_GC + r, c] + t * consts[C_GT, c],
                       consts[C_GC + k_rows + r, c] + t * consts[C_ST, c])
            y[i, b] = activated(v, act)


@ti_kernel
def _split_last(k: ti.types.ndarray(ndim=2), rows: ti.types.ndarray(ndim=1), consts: ti.types.ndarray(ndim=2),
                state: ti.types.ndarray(ndim=3), col: ti.i32, t: ti.f32, b_j: ti.f32, c_next_dt: ti.f32,
                dt: ti.f32, last: ti.i32):
    # state: z, the running sum of b_j k_j, the stage input.
    k_rows = (consts.shape[0] - STATIC_ROWS) // 2
    for i in range(k.shape[0]):
        r = rows[i]
        for d in range(state.shape[2]):
            c = col + d
            kd = ((k[i, d] + consts[C_BIAS, c]) * sigmoid(consts[C_GC + r, c] + t * consts[C_GT, c])
                  + consts[C_GC + k_rows + r, c] + t * consts[C_ST, c])
            a = state[1, i, d] + b_j * kd
            if last:
                z = state[0, i, d] + dt * a
                state[0, i, d] = z
                state[2, i, d] = z
                state[1, i, d] = 0.0
            else:
                state[1, i, d] = a
                state[2, i, d] = state[0, i, d] + c_next_dt * kd


def integrate_split(net: FlatNet, consts, rows, state, steps: int, tableau, matmul: Callable) -> None:
    """Integrate in place from t = 0 to 1, the W h products done by ``matmul``.

    Args:
        net: :func:`flatten`'s arrays.
        consts, steps, tableau: as for :func:`integrate_fused`; rows: (N,) int32 condition rows.
        state: (3, N, dof) float32: z, the running sum of b_j k_j and the stage
            input; on entry the latents, zeros and the latents again; on return
            state[0] is the result.
        matmul: ``matmul(l, h) -> y``: y (N, padded d_out of layer l) = h W_l^T
            with W_l zero-padded to (padded d_out, width of h), a contiguous
            array the kernels overwrite (valid until the call for layer l + 2).
    """
    ensure_init()
    if steps < 1:
        raise ValueError(f"steps must be at least 1, got {steps}")
    if int(state.shape[1]) == 0:
        return
    act = ACTIVATIONS[net.activation]
    cols = [int(c) for c in net.meta[:, M_COL]]
    consts16 = launchable(consts.reshape(consts.shape[0], -1, LANES))
    consts, rows = launchable(consts), launchable(rows)
    last_layer = net.n_layers - 1
    dt = 1.0 / steps
    for step in range(steps):
        for j, (c_j, b_j) in enumerate(tableau):
            t = (step + c_j) * dt
            h = state[2]
            for l in range(last_layer):
                h = matmul(l, h)
                _split_layer(launchable(h.reshape(h.shape[0], -1, LANES)), rows, consts16, cols[l] // LANES, t, act)
            c_next = tableau[(j + 1) % len(tableau)][0]
            _split_last(launchable(matmul(last_layer, h)), rows, consts, launchable(state), cols[last_layer], t, b_j,
                        c_next * dt, dt, int(j == len(tableau) - 1))
