"""CNF sampling (latents -> joints): torch against the two Taichi integrators, side by side.

Grid: batch 1, 100, 1k, 10k x hidden width 256, 512, 1024 (depth 4, dof 7,
condition 9, silu, RK4 with 4 steps), plus a row of each other method of
tinode.integrators (Euler and midpoint) and a
shared-target row (100 targets x 100 latents through ``repeats``), for the
backends ``torch`` (tinode.flow.sample), ``taichi-fused`` (its tile chosen
per batch, and again with the tile "auto" runs it with, ``AUTO_TILE``) and
``taichi-split`` (tinode.sampler.Sampler, float32 products), and on CPUs with AMX bfloat16
tiles ``taichi-split-bf16`` (the split backend with bfloat16 hidden-layer
products, what ``matmul="auto"`` picks there). Each cell: one warm-up call per
backend, then rounds in which every backend runs once in turn (so a load
spike from other jobs hits all of them alike); median and best ms per call,
samples/s. Every backend's result is checked against torch's (max
|difference| <= 1e-4; 5e-2 for bfloat16) and the run fails otherwise.

Taichi compiles a kernel variant (one per fused tile size and activation) on
its first call; that cost is measured apart, in fresh processes against a new,
empty offline cache (cold) and then against the cache the first filled.

``--tiles`` adds the fused kernel's per-sample cost per tile size
(tinode.kernels.concatsquash.TILE_COST comes from it).

    python bench/sample.py [--quick] [--tiles] [--threads N] [--json PATH] [--widths 256,512] [--batches 1,100]
                           [--method euler|midpoint|rk4] [--steps K]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402
from tinode.integrators import METHODS  # noqa: E402

WIDTHS = (256, 512, 1024)
BATCHES = (1, 100, 1_000, 10_000)
QUICK_WIDTHS = (256,)
QUICK_BATCHES = (1, 100)
FUSED = "taichi-fused"
BACKENDS = ("torch", FUSED, "taichi-split")
# The split backend with bfloat16 hidden products, where the CPU has AMX for them.
SPLIT_BF16 = "taichi-split-bf16"
DOF, COND, DEPTH = 7, 9, 4
AGREE = 1e-4
# bfloat16 keeps 8 bits of mantissa: its products differ from float32's by ~0.5 %.
AGREE_BF16 = 5e-2
# Enough rounds for a median, fewer for cells where one call takes seconds.
ROUND_BUDGET_S = 3.0
MIN_ROUNDS, MAX_ROUNDS = 3, 15


def make_net(width: int, activation: str = "silu", seed: int = 0):
    """A random dynamics network whose field is O(1) (see tests/test_sampler.py)."""
    import torch

    from tinode.network import Dynamics, NetworkConfig

    torch.manual_seed(seed)
    net = Dynamics(NetworkConfig(DOF, COND, width, DEPTH, activation))
    with torch.no_grad():
        for layer in net.layers:
            layer.linear.weight.normal_(0.0, 1.5 / layer.linear.in_features ** 0.5)
    return net


def _inputs(n: int, targets: int | None = None, seed: int = 1):
    import torch

    g = torch.Generator().manual_seed(seed)
    return torch.randn(targets or n, COND, generator=g), torch.randn(n, DOF, generator=g)


def variants_here() -> dict:
    """Row label -> (Sampler backend, matmul, fused tile): every backend in float32, the fused kernel
    also with auto's tile, plus split in bfloat16 with AMX."""
    from tinode.sampler import AUTO_TILE, cpu_has_amx_bf16

    variants = {b: (b, "float32", None) for b in BACKENDS}
    variants[f"{FUSED} tile {AUTO_TILE}"] = (FUSED, "float32", AUTO_TILE)
    if cpu_has_amx_bf16():
        variants[SPLIT_BF16] = ("taichi-split", "bfloat16", None)
    return variants


def measure_cell(width: int, batch: int, steps: int, method: str, repeats: int | None = None) -> list[dict]:
    """One grid cell: every backend on the same network and inputs, interleaved rounds."""
    from tinode.kernels.runtime import gpu_layout
    from tinode.sampler import AUTO_TILE, Sampler

    net = make_net(width)
    targets = batch // repeats if repeats else None
    cond, z0 = _inputs(batch, targets)
    variants = variants_here()
    samplers = {label: Sampler(net, b, matmul=mm) for label, (b, mm, _) in variants.items()}
    auto = Sampler(net)
    calls = {label: (lambda s=s, t=variants[label][2]: s.sample(cond, z0, steps, method, repeats=repeats, tile=t))
             for label, s in samplers.items()}
    first, results = {}, {}
    for b, fn in calls.items():
        start = time.perf_counter()
        results[b] = fn()
        first[b] = time.perf_counter() - start
    for b in variants:
        err = float((results[b] - results["torch"]).abs().max())
        if not err <= (AGREE_BF16 if samplers[b].matmul == "bfloat16" else AGREE):
            raise SystemExit(f"{b} differs from torch by {err:g} at width {width}, batch {batch}, {method}")
    est = max(first.values())
    rounds = max(MIN_ROUNDS, min(MAX_ROUNDS, int(ROUND_BUDGET_S / max(est, 1e-6) / len(variants))))
    times = {b: [] for b in variants}
    for _ in range(rounds):
        for b, fn in calls.items():
            start = time.perf_counter()
            fn()
            times[b].append(time.perf_counter() - start)
    rows = []
    # The row auto runs: its backend, and for the fused kernel its tile rule (AUTO_TILE on a CPU, else per batch).
    auto_backend = auto.choose(batch)
    auto_tile = AUTO_TILE if auto_backend == FUSED and not gpu_layout() else None
    for b, (backend, matmul, tile) in variants.items():
        median = statistics.median(times[b])
        rows.append({"backend": b, "width": width, "batch": batch, "method": method, "steps": steps,
                     "repeats": repeats, "median_ms": median * 1e3, "best_ms": min(times[b]) * 1e3,
                     "samples_per_s": batch / median, "first_call_ms": first[b] * 1e3,
                     "rounds": rounds, "max_diff_vs_torch": float((results[b] - results["torch"]).abs().max()),
                     # matmul applies to the split backend only.
                     "chosen_by_auto": backend == auto_backend and tile == auto_tile and (
                         backend != "taichi-split" or samplers[b].matmul == auto.matmul),
                     "fused_tile": samplers[b].plan(batch, tile)[1]})
    return rows


def measure_tiles(width: int = 512, per_thread: int = 64) -> list[dict]:
    """Per-sample cost of every fused tile size, every tile full (batch = per_thread x threads)."""
    from tinode.kernels import concatsquash as kode
    from tinode.sampler import Sampler

    threads = kode._cpu_threads()
    batch = per_thread * threads
    sampler = Sampler(make_net(width), "taichi-fused")
    cond, z0 = _inputs(batch)
    times = {t: [] for t in kode.TILE_COST}
    for t in times:
        sampler.sample(cond, z0, 4, "rk4", tile=t)
    for _ in range(5):
        for t in times:
            start = time.perf_counter()
            sampler.sample(cond, z0, 4, "rk4", tile=t)
            times[t].append(time.perf_counter() - start)
    base = min(times[16])
    return [{"tile": t, "width": width, "batch": batch, "best_ms": min(v) * 1e3,
             "us_per_sample": min(v) / batch * 1e6, "relative_cost": min(v) / base,
             "table_cost": kode.TILE_COST[t]} for t, v in times.items()]


def _probe(tiles) -> None:
    """Fresh-process first calls: the given fused tile sizes and the split kernels, tiny network."""
    from tinode.sampler import Sampler

    net = make_net(32)
    out = {}
    for t in tiles:
        cond, z0 = _inputs(t)
        start = time.perf_counter()
        Sampler(net, "taichi-fused").sample(cond, z0, 1, "rk4", tile=t)
        out[f"taichi-fused tile {t}"] = time.perf_counter() - start
    cond, z0 = _inputs(4)
    start = time.perf_counter()
    Sampler(net, "taichi-split").sample(cond, z0, 1, "rk4")
    out["taichi-split"] = time.perf_counter() - start
    print(json.dumps(out))


def measure_first_calls(tiles) -> list[dict]:
    """Compile cost: two fresh processes against one new offline cache, cold then cached."""
    rows = {}
    for state, run in common.cold_and_cached(__file__, ",".join(map(str, tiles))).items():
        for kernel, seconds in run.items():
            rows.setdefault(kernel, {"kernel": kernel})[f"{state}_ms"] = seconds * 1e3
    return list(rows.values())


def _ints(text: str) -> tuple[int, ...]:
    return tuple(int(x) for x in text.split(","))


def main(argv=None) -> int:
    ap = common.parser("CNF sampling: torch vs Taichi fused vs Taichi split")
    ap.add_argument("--tiles", action="store_true", help="also measure the fused kernel's cost per tile size")
    ap.add_argument("--widths", type=_ints, default=None, help="comma-separated hidden widths")
    ap.add_argument("--batches", type=_ints, default=None, help="comma-separated batch sizes")
    ap.add_argument("--method", choices=tuple(METHODS), default="rk4",
                    help="the grid's integrator (default rk4; a row of each other method stays)")
    ap.add_argument("--steps", type=int, default=4, help="the grid's integration steps (default 4)")
    ap.add_argument("--threads", type=int, default=None,
                    help="CPU threads for torch and Taichi (default: Taichi's and torch's own, all cores)")
    ap.add_argument("--probe", type=_ints, default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.threads:
        # Read by Taichi's init, which has not run yet in this process.
        os.environ["TI_CPU_MAX_NUM_THREADS"] = str(args.threads)
    if args.probe:
        _probe(args.probe)
        return 0
    import torch

    if args.threads:
        torch.set_num_threads(args.threads)

    from tinode.kernels import concatsquash as kode

    widths = args.widths or (QUICK_WIDTHS if args.quick else WIDTHS)
    batches = args.batches or (QUICK_BATCHES if args.quick else BATCHES)
    first_calls = measure_first_calls((1,) if args.quick else tuple(kode.TILE_COST))
    load_start = os.getloadavg()[0]
    rows = []
    for width in widths:
        for batch in batches:
            rows += measure_cell(width, batch, args.steps, args.method)
    other_width = 256 if args.quick else 512
    other_batch = 100 if args.quick else 1000
    for method in METHODS:
        if method != args.method:
            rows += measure_cell(other_width, other_batch, 4, method)
    if not args.quick:
        rows += measure_cell(512, 10_000, 4, "rk4", repeats=100)
    tiles = measure_tiles() if args.tiles else []
    threads = {"torch": torch.get_num_threads(), "taichi_cpu": kode._cpu_threads()}
    columns = ["width", "batch", "method", "repeats", "backend", "median_ms", "best_ms", "samples_per_s",
               "first_call_ms", "chosen_by_auto", "fused_tile"]
    title = f"CNF sampling: ms per call ({args.method} {args.steps} steps unless said)"
    common.report("sample", args, rows, columns, title=title,
                  first_calls=first_calls, tiles=tiles, threads=threads, load_avg_start_of_grid=load_start,
                  load_avg_end=os.getloadavg()[0], network={"dof": DOF, "cond_dim": COND, "depth": DEPTH,
                                                            "activation": "silu"})
    print("\n## First call (compile), fresh processes, width-32 network\n")
    print(common.markdown_table(first_calls, ["kernel", "cold_ms", "cached_ms"]))
    if tiles:
        print("\n## Fused kernel: cost per tile size\n")
        print(common.markdown_table(tiles, ["tile", "width", "batch", "best_ms", "us_per_sample",
                                            "relative_cost", "table_cost"]))
    print(f"\nthreads: {threads}; load average {load_start:.2f} before the grid, {os.getloadavg()[0]:.2f} after")
    return 0


if __name__ == "__main__":
    sys.exit(main())
