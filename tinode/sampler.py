"""Sampling the CNF (latents -> normalized joints) with a choice of integrator backend.

    sampler = Sampler(net)                       # backend="auto"
    x = sampler.sample(cond, z0, steps=4)        # (N, dof) normalized joints

Backends:

- ``torch``: :func:`tinode.flow.sample`, the reference, under inference mode.
- ``taichi-fused``: one Taichi kernel integrates everything (kernels/concatsquash.py).
- ``taichi-split``: torch does the matrix products, Taichi kernels the rest.
- ``auto``: the fastest for the arch and batch by this project's benchmark
  (docs/sampling.md, bench/sample.py). On a CPU, by width, :data:`AUTO_CPU`:
  the fused kernel for the few samples where its one launch beats hundreds of
  torch operations, always with 1-sample tiles (each larger tile is another
  kernel to load in every process), torch from there on (MKL's matrix products
  use both cores with fused multiply-adds, which Taichi compiles without),
  and the split kernel for the largest batches of the widest networks
  (torch's products without its elementwise passes). A batch larger than
  :data:`CPU_PIECE` runs in pieces of that size, each as the table says for
  it, so that its activations stay in cache. On a GPU: the fused kernel (not
  measured here: one launch instead of hundreds), whole batches.

The split backend's products between hidden layers run in bfloat16 where
``matmul`` says so: "auto" picks it on CPUs with AMX bfloat16 tiles, where
oneDNN's products ran 2.7x faster than float32 (width 512, batch 117k) and a
100-solution job on 1000 Panda targets took 0.6x the time with the same exact
rate after refinement (docs/sampling.md). The first and last layers,
the activations and the integrator state stay float32. Elsewhere "auto" is
float32: without the tiles bfloat16 products are converted or emulated, and
they were not measured on such a CPU.

The Taichi backends read a snapshot of the weights taken when the sampler is
made; make a new sampler after changing the network.
"""

from __future__ import annotations

import functools

import numpy as np
import torch

from . import flow
from .choices import BACKENDS, MATMULS
from .integrators import METHODS, lookup
from .kernels import concatsquash as kode
from .kernels import runtime
from .kernels.runtime import gpu_layout
from .network import Dynamics


@functools.lru_cache(maxsize=None)
def cpu_has_amx_bf16() -> bool:
    """Whether this CPU has AMX bfloat16 tiles (the amx_bf16 flag of Linux's /proc/cpuinfo)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            return any(line.startswith("flags") and "amx_bf16" in line.split() for line in f)
    except OSError:
        return False


def resolve_matmul(matmul: str, device=None) -> str:
    """'float32' or 'bfloat16' for a :data:`MATMULS` choice on the torch ``device`` that runs the
    products (default the CPU). 'auto': bfloat16 on a CPU with AMX tiles, float32 elsewhere
    (a GPU's bfloat16 products were never measured here)."""
    if matmul not in MATMULS:
        raise ValueError(f"matmul must be one of {', '.join(MATMULS)}, got {matmul!r}")
    if matmul == "auto":
        on_cpu = device is None or torch.device(device).type == "cpu"
        return "bfloat16" if on_cpu and cpu_has_amx_bf16() else "float32"
    return matmul

# Samples per Taichi call at most: Taichi indexes arrays with 32-bit integers,
# and the constants alone hold (4 + 2 k) x P floats for k conditions.
CHUNK = 1 << 16
# "auto" on a CPU integrates a larger batch in pieces of this many samples, each
# with the backend of its size: a piece's activations stay in cache, where a whole
# batch's stream through memory on every operation (bench/sample.py; docs/sampling.md, "Pieces").
CPU_PIECE = 4096

# "auto" on a CPU, by hidden width (a network uses the first entry at least as
# wide, else the last): (largest batch, backend) pairs in order, the split
# kernel beyond the last. A batch is at most CPU_PIECE here (larger ones run in
# pieces), so the 10,000 entries, measured on whole batches, mean "always".
# From bench/sample.py's grids on 2 threads of a quiet machine: the backend with
# the best median at each batch (docs/sampling.md; the 64 entry from
# bench/results/sample-tile1-w64-*.json), the fused kernel measured with AUTO_TILE.
# Larger tiles are faster per sample, but each is a kernel of its own whose first
# call costs every process a compile-cache load, so auto's fused batches all run the
# one variant a batch of one needs.
AUTO_TILE = 1
AUTO_CPU = {
    64: ((32, "taichi-fused"), (10_000, "torch")),
    128: ((16, "taichi-fused"), (10_000, "torch")),
    256: ((8, "taichi-fused"), (10_000, "torch")),
    512: ((4, "taichi-fused"), (1_000, "torch")),
    1024: ((1_000, "torch"),),
}
# The same with bfloat16 products (AMX): the split kernel wins from batch 1000
# on at widths 512 (1.4x torch's median) and 1024 (1.6x), ties at 100 for 1024,
# and loses at 256 (bench/results/sample-bf16-*.json, docs/sampling.md); the
# fused kernel's float32 batches as above.
AUTO_CPU_BF16 = {
    64: ((32, "taichi-fused"), (10_000, "torch")),
    128: ((16, "taichi-fused"), (10_000, "torch")),
    256: ((8, "taichi-fused"), (10_000, "torch")),
    512: ((4, "taichi-fused"), (100, "torch")),
    1024: ((100, "torch"),),
}


class Sampler:
    """Integrates latents to normalized joints with one network.

    Args:
        net: the dynamics network (its weights are copied for the Taichi backends).
        backend: one of :data:`BACKENDS`.
        matmul: one of :data:`MATMULS`, the dtype of the split backend's
            hidden-layer products (see the module docstring).
        device: the torch device of the tensors :meth:`sample` takes and returns
            (default: where ``net`` is); the Taichi backends' weights are copied there.
    """

    def __init__(self, net: Dynamics, backend: str = "auto", matmul: str = "auto", device=None):
        if backend not in BACKENDS:
            raise ValueError(f"backend must be one of {', '.join(BACKENDS)}, got {backend!r}")
        self.device = torch.device(device) if device is not None else next(net.parameters()).device
        self.net = net.to(self.device)
        self.backend = backend
        self.matmul = resolve_matmul(matmul, self.device)
        self.config = net.config
        with torch.no_grad():
            layers = [layer.arrays() for layer in net.cpu().layers]
            self.net.to(self.device)
            self.flat = kode.flatten([(a.weight.numpy(), a.bias.numpy(), a.gate_t.numpy(), a.shift_t.numpy())
                                      for a in layers], self.config.activation)
            # The split backend's matrices, zero-padded like the kernels' columns:
            # (padded d_out, padded d_in), layer 0 taking the dof latents as they are.
            self._weights = []
            d_in = self.config.dof
            for a, d_pad in zip(layers, self.flat.meta[:, kode.M_DPAD]):
                w = torch.zeros(int(d_pad), d_in)
                w[:a.weight.shape[0], :a.weight.shape[1]] = a.weight
                self._weights.append(w)
                d_in = int(d_pad)
            hidden = range(1, len(layers) - 1) if self.matmul == "bfloat16" else ()
            self._weights_bf16 = {k: self._weights[k].to(torch.bfloat16) for k in hidden}
            # The per-condition constants of every layer in one product each:
            # (P, cond_dim) stacks of the gate and shift weights, zero where padded.
            cols = self.flat.meta[:, kode.M_COL]
            n_cols, n_cond = self.flat.n_cols, self.config.cond_dim
            self._gate_w = torch.zeros(n_cols, n_cond)
            self._gate_b = torch.zeros(n_cols)
            self._shift_w = torch.zeros(n_cols, n_cond)
            for c, a in zip(cols, layers):
                d = a.weight.shape[0]
                self._gate_w[c:c + d] = a.gate_c
                self._gate_b[c:c + d] = a.gate_b
                self._shift_w[c:c + d] = a.shift_c
            # Everything a launch reads, on the device once: a host array would cross the bus on every call.
            dev = self.device
            self._weights = [w.to(dev) for w in self._weights]
            self._weights_bf16 = {k: w.to(dev) for k, w in self._weights_bf16.items()}
            self._gate_w, self._gate_b, self._shift_w = (t.to(dev) for t in (self._gate_w, self._gate_b, self._shift_w))
            self._ints_prefix = torch.from_numpy(kode.fused_ints(self.flat, np.zeros(0, np.int32))).to(dev)
            self._static = {name: torch.from_numpy(kode.static_rows(self.flat, rk.rows)).to(dev)
                            for name, rk in METHODS.items()}
            # The products' weights for numpy batches on the CPU (sample_numpy), transposed once, and
            # the arrays and prepared launch of each batch shape it has seen.
            self._numpy = None if dev.type != "cpu" else (
                self._gate_w.t().contiguous().numpy(), self._gate_b.numpy(), self._shift_w.t().contiguous().numpy())
            self._held: dict = {}

    def choose(self, n: int) -> str:
        """The backend "auto" uses for a batch of ``n`` samples on this arch."""
        return self.plan(n)[0]

    def plan(self, n: int, tile: int | None = None) -> tuple[str, int | None]:
        """(backend, fused tile) a batch of ``n`` samples runs with; the tile is None unless fused.

        ``tile`` overrides the tile; otherwise an "auto" choice of the fused
        kernel on a CPU runs :data:`AUTO_TILE`, and an explicit one the tile of
        least estimated time (:func:`tinode.kernels.concatsquash.choose_tile`).
        """
        backend = self.backend
        if backend == "auto":
            if gpu_layout():
                backend = "taichi-fused"
            else:
                n = min(n, CPU_PIECE)
                table = AUTO_CPU_BF16 if self.matmul == "bfloat16" else AUTO_CPU
                widths = sorted(table)
                width = next((w for w in widths if self.config.width <= w), widths[-1])
                backend = next((b for largest, b in table[width] if n <= largest), "taichi-split")
                tile = tile or (AUTO_TILE if backend == "taichi-fused" else None)
        if backend != "taichi-fused":
            return backend, None
        return backend, tile or kode.choose_tile(max(n, 1))

    def constants(self, cond: torch.Tensor, method: str) -> torch.Tensor:
        """The kernels' (4 + 2k, P) constants of (k, cond_dim) conditions (kernels/concatsquash.py)."""
        k, top = len(cond), kode.STATIC_ROWS
        consts = torch.empty(top + 2 * k, self.flat.n_cols, device=self.device)
        consts[:top] = self._static[method]
        torch.addmm(self._gate_b, cond, self._gate_w.t(), out=consts[top:top + k])
        torch.mm(cond, self._shift_w.t(), out=consts[top + k:])
        return consts

    def numpy_ready(self, n: int) -> bool:
        """Whether a batch of ``n`` can run on numpy arrays (:meth:`sample_numpy`): a CPU sampler whose
        plan for it is the fused kernel."""
        return (self._numpy is not None and not gpu_layout() and not runtime.PASS_TENSORS_ON_CPU
                and n <= CPU_PIECE and self.plan(n)[0] == "taichi-fused")

    def sample_numpy(self, cond: np.ndarray, z0: np.ndarray, steps: int, method: str, rows: np.ndarray) -> np.ndarray:
        """:meth:`sample` of a small CPU batch on numpy arrays, without torch (:meth:`numpy_ready` says
        when it applies): the constants by numpy's products into arrays held per batch shape, then
        one launch prepared once per shape, so a loop of small solves fills its launch context once.

        Args:
            cond: (k, cond_dim) float32 conditions; z0: (N, dof) float32 latents.
            rows: (N,) int32 condition row of each sample.
        Returns:
            (N, dof) float32 normalized joints (not clamped), a fresh array.
        """
        key = (len(cond), len(z0), method, int(steps))
        consts, ints, state, launch = runtime.kept(self._held, key, lambda: self._hold(*key))
        gate_w, gate_b, shift_w = self._numpy
        k, top = len(cond), kode.STATIC_ROWS
        np.matmul(cond, gate_w, out=consts[top:top + k])
        consts[top:top + k] += gate_b
        np.matmul(cond, shift_w, out=consts[top + k:])
        ints[len(ints) - len(rows):] = rows
        state[...] = z0
        launch()
        return state.copy()

    def _hold(self, k: int, n: int, method: str, steps: int) -> tuple:
        """(consts, ints, state, launch) of :meth:`sample_numpy` for k conditions and n samples."""
        consts = np.empty((kode.STATIC_ROWS + 2 * k, self.flat.n_cols), dtype=np.float32)
        consts[:kode.STATIC_ROWS] = self._static[method].numpy()
        ints = kode.fused_ints(self.flat, np.zeros(n, np.int32))
        state = np.zeros((n, self.config.dof), dtype=np.float32)
        launch = kode.bind_fused(self.flat, consts, ints, state, steps, METHODS[method].rows, self.plan(n)[1])
        return consts, ints, state, launch

    def sample(self, cond: torch.Tensor, z0: torch.Tensor, steps: int = 4, method: str = "rk4",
               repeats=None, tile: int | None = None) -> torch.Tensor:
        """Integrate latents from t = 0 to 1.

        Args:
            cond: (N, cond_dim) float32 condition features, or (k, cond_dim)
                with ``repeats``.
            z0: (N, dof) float32 latents, target-major when ``repeats`` is given.
            steps: fixed integration steps (>= 1); method: a name in :data:`tinode.integrators.METHODS`.
            repeats: None (one condition row per sample), an int n (each of the
                k rows serves n consecutive samples, N = k n), or a (k,) integer
                tensor of counts (N = its sum). The Taichi backends compute the
                constants of a shared row once.
            tile: the fused kernel's tile (default: chosen per batch).
        Returns:
            (N, dof) float32 normalized joints (not clamped).
        """
        cond, z0, rows = self._check(cond, z0, repeats)
        lookup(method)  # an unknown method is refused before any work
        size = CPU_PIECE if self.backend == "auto" and not gpu_layout() else CHUNK
        with torch.inference_mode():
            if len(z0) <= size:
                return self._piece(cond, z0, rows, repeats is None, steps, method, tile)
            # Rows never decrease, so a piece of samples uses one range of conditions.
            parts = []
            for a in range(0, len(z0), size):
                r = rows[a:a + size]
                lo, hi = int(r[0]), int(r[-1]) + 1
                parts.append(self._piece(cond[lo:hi], z0[a:a + size], r - lo, repeats is None, steps, method, tile))
            return torch.cat(parts)

    def _piece(self, cond, z0, rows, one_each: bool, steps, method, tile) -> torch.Tensor:
        """One call's worth of samples with the backend its size gets; ``one_each``: row i is sample i's."""
        backend, tile = self.plan(len(z0), tile)
        if backend == "torch":
            return flow.sample(self.net, cond if one_each else cond.index_select(0, rows.long()), z0, steps, method)
        return self._taichi(backend, cond, z0, rows, steps, method, tile)

    def _taichi(self, backend, cond, z0, rows, steps, method, tile) -> torch.Tensor:
        consts = self.constants(cond, method)
        tableau = METHODS[method].rows
        if backend == "taichi-fused":
            state = z0.clone()
            kode.integrate_fused(self.flat, consts, torch.cat([self._ints_prefix, rows]), state, steps, tableau, tile)
            return state
        return self._split(consts, rows, z0, steps, tableau)

    def _split(self, consts, rows, z0, steps, tableau) -> torch.Tensor:
        state = torch.empty(3, *z0.shape, device=self.device)
        state[0] = z0
        state[1] = 0
        state[2] = z0
        n = len(z0)
        buffers = {}

        def buffer(key, cols, dtype=torch.float32):
            if key not in buffers:
                buffers[key] = torch.empty(n, cols, dtype=dtype, device=self.device)
            return buffers[key]

        def matmul(l, h):
            # Layers alternate between two buffers so a product never overwrites its input.
            w = self._weights[l]
            out = buffer((l % 2, w.shape[0]), w.shape[0])
            if l in self._weights_bf16:
                h16 = buffer(("in", h.shape[1]), h.shape[1], torch.bfloat16)
                out16 = buffer(("out", w.shape[0]), w.shape[0], torch.bfloat16)
                h16.copy_(h)
                torch.mm(h16, self._weights_bf16[l].t(), out=out16)
                out.copy_(out16)
            else:
                torch.mm(h, w.t(), out=out)
            return out

        kode.integrate_split(self.flat, consts, rows, state, steps, tableau, matmul)
        return state[0]

    def _check(self, cond, z0, repeats):
        dof, n_cond = self.config.dof, self.config.cond_dim
        for name, x, width in (("cond", cond, n_cond), ("z0", z0, dof)):
            if not isinstance(x, torch.Tensor) or x.dtype != torch.float32 or x.dim() != 2 or x.shape[1] != width:
                got = tuple(x.shape) if isinstance(x, torch.Tensor) else type(x).__name__
                raise ValueError(f"{name} must be a (N, {width}) float32 tensor, got {got}")
        for name, x in (("cond", cond), ("z0", z0)):
            if x.device != self.device:
                raise ValueError(f"{name} is on {x.device}, the sampler on {self.device}")
        k, n, dev = len(cond), len(z0), self.device
        if repeats is None:
            if k != n:
                raise ValueError(f"cond has {k} rows but z0 has {n}")
            rows = torch.arange(n, dtype=torch.int32, device=dev)
        elif isinstance(repeats, (int, np.integer)):
            if repeats < 1 or k * repeats != n:
                raise ValueError(f"{k} conditions x {repeats} repeats != {n} latents")
            rows = torch.arange(k, dtype=torch.int32, device=dev).repeat_interleave(int(repeats))
        else:
            counts = torch.as_tensor(repeats, device=dev)
            # Counts already on a GPU are not read back to be checked: the caller made them from n.
            checked = counts.device.type != "cpu" or (int(counts.sum()) == n and not bool((counts < 0).any()))
            if counts.shape != (k,) or not checked:
                raise ValueError(f"repeats must be {k} non-negative counts summing to {n}")
            rows = torch.repeat_interleave(torch.arange(k, dtype=torch.int32, device=dev), counts.long(),
                                           output_size=n)
        return cond.contiguous(), z0.contiguous(), rows.contiguous()
