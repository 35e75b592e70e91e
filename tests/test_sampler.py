"""The Taichi CNF integrators (fused and split) against the torch reference integrator.

Every comparison is against tinode.flow.sample on the same randomly initialized
network, to 1e-4 in float32, with weights scaled so the field is O(1) and the
integration moves the latents by O(1) (checked, so a vanishing network cannot
pass by accident). Widths include ones that are not multiples of the kernels'
16-wide blocks; batches include 1 and sizes that are not multiples of a tile.
Compilation is per fused tile size and activation, so the cases share a few
tile sizes. (No ``from __future__ import annotations``: Taichi reads the
kernel's annotations.)
"""

import numpy as np
import pytest
import taichi as ti
import torch

from tinode.flow import sample as torch_sample
from tinode.integrators import METHODS
from tinode.kernels import concatsquash as kode
from tinode.kernels.runtime import ensure_init
from tinode.network import Dynamics, NetworkConfig
from tinode import flow as flow_module
from tinode import sampler as sampler_module
from tinode.sampler import Sampler

TAICHI = ("taichi-fused", "taichi-split")
TOL = 1e-4


def make_net(width: int, depth: int = 4, activation: str = "silu", dof: int = 7, cond: int = 9,
             seed: int = 0) -> Dynamics:
    """A random network whose hidden layers neither vanish nor saturate: W ~ N(0, 1.5^2 / d_in)."""
    torch.manual_seed(seed)
    net = Dynamics(NetworkConfig(dof, cond, width, depth, activation))
    with torch.no_grad():
        for layer in net.layers:
            layer.linear.weight.normal_(0.0, 1.5 / layer.linear.in_features ** 0.5)
            layer.linear.bias.normal_(0.0, 0.3)
            layer.gate.weight.normal_(0.0, 1.0 / (1 + cond) ** 0.5)
            layer.shift.weight.normal_(0.0, 0.5 / (1 + cond) ** 0.5)
    return net


def inputs(net: Dynamics, n: int, seed: int = 1, rows: int | None = None):
    g = torch.Generator().manual_seed(seed)
    cfg = net.config
    return torch.randn(rows or n, cfg.cond_dim, generator=g), torch.randn(n, cfg.dof, generator=g)


def reference(net, cond, z0, steps, method):
    with torch.no_grad():
        ref = torch_sample(net, cond, z0, steps, method)
    # The comparison means something only when the flow moves the latents by O(1).
    moved = (ref - z0).abs().mean()
    assert 0.1 < moved < 10 and ref.abs().max() < 50, f"degenerate test network: moved {moved:.3g}"
    return ref


def assert_matches(net, backend, n, steps, method, seed=1, tile=None):
    cond, z0 = inputs(net, n, seed)
    ref = reference(net, cond, z0, steps, method)
    out = Sampler(net, backend).sample(cond, z0, steps, method, tile=tile)
    assert out.shape == ref.shape and out.dtype == torch.float32
    err = float((out - ref).abs().max())
    assert err < TOL, f"{backend}: max |difference| {err:.3g}"


@pytest.mark.parametrize("backend", TAICHI)
@pytest.mark.parametrize("method", METHODS)
def test_every_method_matches_torch(backend, method):
    # Every registered method: the kernels run the tableau the torch reference runs.
    # Width 40 and batch 37 fit no 16-wide block or tile evenly.
    assert_matches(make_net(40), backend, 37, 3, method)


@pytest.mark.parametrize("backend", TAICHI)
@pytest.mark.parametrize("width,depth,activation", [(16, 1, "tanh"), (100, 4, "tanh"), (256, 1, "silu"),
                                                    (130, 4, "silu")])
def test_widths_depths_activations_match_torch(backend, width, depth, activation):
    net = make_net(width, depth, activation)
    assert_matches(net, backend, 33, 2, "rk4", tile=16)
    assert_matches(net, backend, 1, 2, "rk4", tile=1)


@pytest.mark.parametrize("backend", TAICHI)
@pytest.mark.parametrize("steps,method", [(1, "rk4"), (5, "rk4"), (1, "euler"), (8, "euler"), (2, "midpoint")])
def test_step_counts_match_torch(backend, steps, method):
    assert_matches(make_net(48, activation="tanh"), backend, 20, steps, method, tile=16)


@pytest.mark.parametrize("backend", TAICHI)
@pytest.mark.parametrize("n", [1, 2, 17, 64, 301])
def test_batch_sizes_match_torch(backend, n):
    # 301 samples are 19 tiles of 16: every worker runs several tiles, the last one padded.
    assert_matches(make_net(64), backend, n, 2, "rk4")


@pytest.mark.parametrize("tile", [1, 2, 4, 8, 16, 32])
def test_every_tile_size_matches_torch(tile):
    # 45 samples: partial last tiles for every size; tile 32 runs two lane groups per row.
    assert_matches(make_net(40), "taichi-fused", 45, 2, "rk4", tile=tile)


@pytest.mark.parametrize("backend", TAICHI)
def test_dual_arm_sizes_match_torch(backend):
    # tocabi: 19 joints, two end effectors (18 condition features).
    assert_matches(make_net(72, dof=19, cond=18), backend, 21, 2, "rk4")


@pytest.mark.parametrize("backend", ("torch",) + TAICHI)
def test_repeats_share_condition_rows(backend):
    net = make_net(40)
    cond, z0 = inputs(net, 12, rows=4)
    ref = reference(net, cond.repeat_interleave(3, 0), z0, 2, "rk4")
    sampler = Sampler(net, backend)
    assert float((sampler.sample(cond, z0, 2, "rk4", repeats=3) - ref).abs().max()) < TOL
    counts = torch.tensor([5, 0, 4, 3])
    ref = reference(net, cond.repeat_interleave(counts, 0), z0, 2, "rk4")
    assert float((sampler.sample(cond, z0, 2, "rk4", repeats=counts) - ref).abs().max()) < TOL


def test_auto_runs_a_large_batch_in_pieces_of_the_backend_their_size_gets(monkeypatch):
    """Pieces of 5 samples, boundaries inside the targets' runs: each piece through torch, the
    result the whole batch's; on a GPU, one whole call."""
    monkeypatch.setattr(sampler_module, "CPU_PIECE", 5)
    net = make_net(40)
    cond, z0 = inputs(net, 30, rows=6)
    counts = torch.tensor([4, 9, 1, 0, 11, 5])
    ref = reference(net, cond.repeat_interleave(counts, 0), z0, 2, "rk4")
    calls = []
    real = flow_module.sample
    monkeypatch.setattr(flow_module, "sample", lambda net, c, z, *a: calls.append(len(z)) or real(net, c, z, *a))
    monkeypatch.setitem(sampler_module.AUTO_CPU, 64, ((0, "taichi-fused"), (10_000, "torch")))  # no fused pieces
    out = Sampler(net).sample(cond, z0, 2, "rk4", repeats=counts)
    assert float((out - ref).abs().max()) < TOL
    if ensure_init() == "cpu":
        assert calls == [5] * 6


@pytest.mark.parametrize("backend", TAICHI)
def test_large_batches_run_in_chunks(backend, monkeypatch):
    # Chunks of 7 samples: boundaries inside and between the targets' runs of samples.
    monkeypatch.setattr(sampler_module, "CHUNK", 7)
    net = make_net(40)
    cond, z0 = inputs(net, 30, rows=6)
    counts = torch.tensor([4, 9, 1, 0, 11, 5])
    ref = reference(net, cond.repeat_interleave(counts, 0), z0, 2, "rk4")
    out = Sampler(net, backend).sample(cond, z0, 2, "rk4", repeats=counts)
    assert float((out - ref).abs().max()) < TOL
    full = cond.repeat_interleave(counts, 0)
    assert float((Sampler(net, backend).sample(full, z0, 2, "rk4") - ref).abs().max()) < TOL


def test_auto_follows_the_rule_and_matches_torch(monkeypatch):
    on_cpu = ensure_init() == "cpu"
    # Width 40 follows the 64 entry of AUTO_CPU, 100 the 128 one, 200 the 256 one, 600 the 1024 one.
    for width, largest_fused, largest_torch in ((40, 32, 10_000), (100, 16, 10_000), (200, 8, 10_000),
                                                (512, 4, 1_000), (600, 0, 1_000)):
        sampler = Sampler(make_net(width, depth=1))
        for n in (1, 2, 3, 4, 5, 8, 9, 16, 17, 32, 33, 100, 101, 1000, 1001, 10_000, 10_001):
            # A batch beyond CPU_PIECE runs in pieces of that size, each as the rule says.
            m = min(n, sampler_module.CPU_PIECE) if on_cpu else n
            expected = ("taichi-fused" if m <= largest_fused else "torch" if m <= largest_torch
                        else "taichi-split")
            assert sampler.choose(n) == (expected if on_cpu else "taichi-fused"), (width, n)
            # Every batch auto gives the fused kernel on a CPU runs tile 1: no second variant to load.
            assert sampler.plan(n)[1] == (1 if on_cpu and expected == "taichi-fused" else
                                          kode.choose_tile(n) if not on_cpu else None), (width, n)
    explicit = Sampler(make_net(40), "taichi-fused")
    assert explicit.plan(16) == ("taichi-fused", kode.choose_tile(16)) and kode.choose_tile(16) > 1
    assert explicit.plan(16, tile=2) == ("taichi-fused", 2)
    assert Sampler(make_net(40), "taichi-split").plan(1) == ("taichi-split", None)
    net = make_net(40)
    cond, z0 = inputs(net, 10)
    ref = reference(net, cond, z0, 2, "rk4")
    launched = []
    real = kode.integrate_fused
    monkeypatch.setattr(kode, "integrate_fused", lambda *a, **kw: launched.append(a[6]) or real(*a, **kw))
    assert float((Sampler(net).sample(cond, z0, 2, "rk4") - ref).abs().max()) < TOL
    assert launched == ([1] if on_cpu else [kode.choose_tile(10)])


def test_non_contiguous_inputs():
    net = make_net(40)
    cond, z0 = inputs(net, 9)
    cond_t = cond.t().contiguous().t()
    z0_t = z0.t().contiguous().t()
    assert not cond_t.is_contiguous() and not z0_t.is_contiguous()
    ref = reference(net, cond, z0, 2, "rk4")
    for backend in TAICHI:
        assert float((Sampler(net, backend).sample(cond_t, z0_t, 2, "rk4") - ref).abs().max()) < TOL


def test_choose_tile_prefers_small_tiles_for_small_batches():
    assert kode.choose_tile(1) == 1
    assert kode.choose_tile(100_000) == 16
    sizes = [kode.choose_tile(n) for n in range(1, 200)]
    assert all(t in kode.TILE_COST for t in sizes)


def test_bad_arguments():
    net = make_net(16, depth=1)
    cond, z0 = inputs(net, 4)
    with pytest.raises(ValueError, match="backend"):
        Sampler(net, "numpy")
    sampler = Sampler(net, "taichi-fused")
    with pytest.raises(ValueError, match="z0"):
        sampler.sample(cond, z0.double())
    with pytest.raises(ValueError, match="cond"):
        sampler.sample(cond[:, :5], z0)
    with pytest.raises(ValueError, match="rows"):
        sampler.sample(cond[:3], z0)
    with pytest.raises(ValueError, match="repeats"):
        sampler.sample(cond[:3], z0, repeats=2)
    with pytest.raises(ValueError, match="repeats"):
        sampler.sample(cond[:2], z0, repeats=torch.tensor([3, 2]))
    with pytest.raises(ValueError, match="method"):
        sampler.sample(cond, z0, method="heun")
    with pytest.raises(ValueError, match="steps"):
        sampler.sample(cond, z0, steps=0)
    with pytest.raises(ValueError, match="tile"):
        sampler.sample(cond, z0, tile=24)


@ti.kernel
def _elementwise(x: ti.types.ndarray(ndim=1), out: ti.types.ndarray(ndim=2)):
    for i in range(x.shape[0]):
        out[i, 0] = kode.fast_exp(x[i])
        out[i, 1] = kode.sigmoid(x[i])
        out[i, 2] = kode.activate(x[i], kode.ACTIVATIONS["silu"])
        out[i, 3] = kode.activate(x[i], kode.ACTIVATIONS["tanh"])


def test_fast_exp_and_activations_against_numpy():
    ensure_init()
    x = np.linspace(-80, 80, 200_001, dtype=np.float32)
    out = np.zeros((len(x), 4), dtype=np.float32)
    _elementwise(x, out)
    x64 = x.astype(np.float64)
    # float32 exp: a few rounding errors, plus one proportional to |x| from the argument reduction.
    assert (np.abs(out[:, 0] / np.exp(x64) - 1) <= 3e-7 + 6e-8 * np.abs(x64)).all()
    sig = 1 / (1 + np.exp(-x64))
    assert np.abs(out[:, 1] - sig).max() < 1e-6
    assert (np.abs(out[:, 2] - x64 * sig) <= 1e-6 * (1 + np.abs(x64))).all()
    assert np.abs(out[:, 3] - np.tanh(x64)).max() < 1e-6


def test_empty_batch():
    net = make_net(16, depth=1)
    cond, z0 = inputs(net, 0)
    for backend in TAICHI:
        assert Sampler(net, backend).sample(cond, z0).shape == (0, 7)


_read_cpu_flag = sampler_module.cpu_has_amx_bf16


@pytest.fixture(autouse=True)
def _float32_products(monkeypatch):
    """The 1e-4 comparisons above are of float32 products: keep "auto" off bfloat16 here."""
    monkeypatch.setattr(sampler_module, "cpu_has_amx_bf16", lambda: False)


def test_bfloat16_products_stay_close_to_torch():
    net = make_net(96, depth=4)
    cond, z0 = inputs(net, 300)
    ref = reference(net, cond, z0, 4, "rk4")
    out = Sampler(net, "taichi-split", matmul="bfloat16").sample(cond, z0, 4, "rk4")
    err = float((out - ref).abs().max())
    # Roughly 0.5 % per product: far above float32 rounding, far below the O(1) motion of the flow.
    assert 1e-4 < err < 5e-2


def test_matmul_auto_follows_the_cpu_and_bad_names_are_refused(monkeypatch):
    net = make_net(32, depth=2)
    assert Sampler(net).matmul == "float32"
    monkeypatch.setattr(sampler_module, "cpu_has_amx_bf16", lambda: True)
    assert Sampler(net).matmul == "bfloat16" and Sampler(net, matmul="float32").matmul == "float32"
    with pytest.raises(ValueError, match="matmul must be one of auto, float32, bfloat16"):
        Sampler(net, matmul="float16")


def test_cpu_flag_reader_matches_proc_cpuinfo():
    try:
        flags = next(line.split() for line in open("/proc/cpuinfo") if line.startswith("flags"))
    except (OSError, StopIteration):
        flags = []
    assert _read_cpu_flag() == ("amx_bf16" in flags)


def test_auto_with_bfloat16_products_follows_its_own_rule():
    on_cpu = ensure_init() == "cpu"
    for width, largest_fused, largest_torch in ((40, 32, 10_000), (100, 16, 10_000), (512, 4, 100), (600, 0, 100)):
        sampler = Sampler(make_net(width, depth=1), matmul="bfloat16")
        for n in (1, 2, 4, 5, 16, 17, 32, 33, 100, 101, 1000, 10_000, 10_001):
            m = min(n, sampler_module.CPU_PIECE) if on_cpu else n
            expected = ("taichi-fused" if m <= largest_fused else "torch" if m <= largest_torch
                        else "taichi-split")
            assert sampler.choose(n) == (expected if on_cpu else "taichi-fused")


def test_one_registry_per_choice():
    """One list per choice, which the implementations and the CLI share: tinode.choices, and for the
    integrators their registry, whose tableaus the kernels are handed (they hold none of their own)."""
    import click

    from tinode import choices
    from tinode.cli.main import cli

    assert not hasattr(choices, "METHODS")
    for verb in ("solve", "eval", "train"):
        params = {p.name: p for p in cli.get_command(click.Context(cli), verb).params}
        if verb == "train":
            assert params["ml_method"].metavar == "|".join(METHODS)
            continue
        assert tuple(params["method"].type.choices) == tuple(METHODS)
        assert tuple(params["backend"].type.choices) == choices.BACKENDS
        assert tuple(params["matmul"].type.choices) == choices.MATMULS
    net = make_net(16, depth=1)
    cond, _ = inputs(net, 2)
    sampler = Sampler(net, "taichi-fused")
    for name, rk in METHODS.items():
        row = sampler.constants(cond, name)[kode.C_TAB].numpy()
        np.testing.assert_array_equal(row[:2 * rk.stages], np.float32(rk.rows).ravel())
        assert not row[2 * rk.stages:].any()


def test_numpy_batches_match_the_tensor_path():
    """A small CPU batch on numpy arrays (held constants and a prepared launch per shape) gives what
    the tensor path gives, with rows shared as ``repeats`` says; a second call on the same shape
    reads its new inputs, and the answer is the caller's to keep."""
    net = make_net(64, depth=3)
    sampler = Sampler(net, "taichi-fused")
    counts = np.array([2, 3, 2])
    rows = np.repeat(np.arange(3, dtype=np.int32), counts)
    assert sampler.numpy_ready(len(rows))
    for seed in (1, 2):
        cond, z0 = inputs(net, 7, seed=seed, rows=3)
        ref = sampler.sample(cond, z0, 2, "midpoint", repeats=torch.as_tensor(counts))
        out = sampler.sample_numpy(cond.numpy(), z0.numpy(), 2, "midpoint", rows)
        np.testing.assert_allclose(out, ref.numpy(), atol=1e-5)
        out[:] = 0.0     # the caller's copy: the held state is not handed out
    assert len(sampler._held) == 1
    assert not Sampler(net, "torch").numpy_ready(7)

