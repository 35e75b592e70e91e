"""The device-resident pipeline: device choice, GPU branches run on the CPU, and what crosses to the host."""

import numpy as np
import pytest
import torch

from tinode import IKSolver, device
from tinode.errors import SettingError
from tinode.kernels import concatsquash as kode
from tinode.kernels import fk as kfk
from tinode.kernels import refine as krefine
from tinode.kernels import runtime

from conftest import REPO, assert_one_line_error, run_cli
from reference import pose_matrices, yourdfpy_fk


@pytest.fixture
def gpu_branches(monkeypatch):
    """The CUDA code paths on the CPU: tensors handed to the kernels as they are, kernels laid out for a GPU."""
    monkeypatch.setattr(runtime, "PASS_TENSORS_ON_CPU", True)
    monkeypatch.setattr(runtime, "GPU_LAYOUT_ON_CPU", True)


def test_device_choices_parse_and_bad_ones_name_the_setting():
    assert device.parse("auto") == ("auto", None)
    assert device.parse(" CUDA:1 ") == ("cuda", 1)
    assert device.parse("cpu") == ("cpu", None)
    for bad in ("gpu", "cuda:x", "cuda:", ""):
        with pytest.raises(SettingError, match="device"):
            device.parse(bad)


def test_cuda_without_a_gpu_is_a_one_line_error(tmp_path, monkeypatch):
    # As in a fresh process on a machine without CUDA: nothing chosen, Taichi not started, no GPU seen.
    monkeypatch.setattr(device, "_cuda_count", lambda: 0)
    monkeypatch.setattr(device, "_selected", None)
    monkeypatch.setattr(runtime, "started", lambda: None)
    with pytest.raises(SettingError, match="no CUDA GPU"):
        device.select("cuda")
    monkeypatch.undo()
    poses = tmp_path / "poses.csv"
    poses.write_text("x,y,z,qw,qx,qy,qz\n0.4,0,0.5,0,1,0,0\n")
    examples = REPO / "examples"
    # Valid invocations of every command with --device, each with the output option it has.
    for command, out in ((["solve", poses, "-o"], "out.csv"),
                         (["fk", "panda", examples / "panda_joints.csv", "-o"], "out.csv"),
                         (["eval", "--model", "panda", "--targets", "2", "--samples", "2", "--json"], "out.json"),
                         (["path", "circle", examples / "panda_circle.toml", "-o"], "out.csv"),
                         (["reach", "panda", "--voxel", "0.3", "--orientations", "2", "-o"], "out.h5"),
                         (["train", "planar3", "--steps", "1", "-o"], "out.tinode")):
        code, _, err = run_cli(*command, tmp_path / out, "--device", "cuda")
        assert_one_line_error(code, err, "--device", "cuda")
        assert not (tmp_path / out).exists()


def _result_bytes(k: int, n: int, dof: int) -> int:
    # joints, iterations, both errors, success, then the starts per target.
    return k * n * (8 * dof + 4 + 8 + 8 + 1) + 8 * k


def _traffic(monkeypatch):
    """Counters of bytes from tensors to the host (numpy(), cpu(), tolist()) and from numpy to tensors,
    and the list of host arrays any kernel launch was given."""
    count = {"down": 0, "up": 0}
    host_args = []

    def down(name):
        original = getattr(torch.Tensor, name)

        def wrapper(self, *a, **kw):
            # numpy() of what cpu() returned has been counted (on a CPU cpu() returns the tensor itself);
            # numpy() of any other tensor would fail on CUDA, and counts.
            if not getattr(self, "_on_host", False):
                count["down"] += self.element_size() * self.nelement()
            out = original(self, *a, **kw)
            if name == "cpu":
                out._on_host = True
            return out
        monkeypatch.setattr(torch.Tensor, name, wrapper)

    for name in ("numpy", "cpu", "tolist"):
        down(name)

    def up(module, name):
        original = getattr(module, name)

        def wrapper(data, *a, **kw):
            if isinstance(data, np.ndarray):
                count["up"] += data.nbytes
            return original(data, *a, **kw)
        monkeypatch.setattr(module, name, wrapper)

    for name in ("as_tensor", "from_numpy", "tensor"):
        up(torch, name)

    def watched(kernel):
        def launch(*args):
            host_args.extend(a.shape for a in args if isinstance(a, np.ndarray))
            return kernel(*args)
        return launch

    for module, name in ((krefine, "_refine_kernel"), (kfk, "_fk_kernel"), (kode, "_split_layer"),
                         (kode, "_split_last")):
        monkeypatch.setattr(module, name, watched(getattr(module, name)))
    fused = kode._fused_kernel
    monkeypatch.setattr(kode, "_fused_kernel", lambda *key: watched(fused(*key)))
    return count, host_args


@pytest.mark.parametrize("backend", ["taichi-fused", "taichi-split", "torch"])
def test_the_round_loop_keeps_every_start_on_the_device(gpu_branches, monkeypatch, panda_model, backend):
    """Between the latents and the returned solutions nothing per start crosses to the host: the kernels
    take tensors (on CUDA: no launcher copies), the host receives the solutions alone, and what goes up
    grows with the targets only, not with the starts."""
    robot = panda_model.robot
    q = robot.uniform(320, np.random.default_rng(3))
    targets = robot.fk(q).reshape(len(q), -1)
    solver = IKSolver(panda_model, backend=backend)
    solver.solve(targets[:4], n=2, seed=0)                   # compile and warm the caches first
    count, host_args = _traffic(monkeypatch)
    seen = {}
    for k in (40, 320):
        count["down"] = count["up"] = 0
        res = solver.solve(targets[:k], n=4, seed=0, near=q[:k] + 0.05)
        seen[k] = dict(count, starts=int(res.starts.sum()))
        assert res.exact_rate >= 0.99
        assert count["down"] == _result_bytes(k, 4, robot.dof)
    assert host_args == []
    assert seen[320]["starts"] > 6 * seen[40]["starts"]
    # Up: the targets and references (k x (7 + dof) float64), never the starts (several per target).
    grew = seen[320]["up"] - seen[40]["up"]
    assert grew <= 280 * 8 * (7 + robot.dof)


def test_gpu_branches_give_the_cpu_layouts_solutions(gpu_branches, monkeypatch, tocabi_model):
    """The GPU layout (fused kernel tile 1 in blocks of 32, a worker per start, device scratch) on the CPU:
    exact solutions, confirmed by yourdfpy's FK, as often as the CPU layout finds them."""
    robot = tocabi_model.robot
    targets = robot.fk(robot.uniform(60, np.random.default_rng(4))).reshape(60, -1)
    assert kode.choose_tile(1000) == 1
    assert kode.scratch_shape(IKSolver(tocabi_model).sampler.samplers[0].flat, 1000, 1)[0] == 1000
    gpu = IKSolver(tocabi_model, backend="auto").solve(targets, n=2, seed=1)
    monkeypatch.setattr(runtime, "PASS_TENSORS_ON_CPU", False)
    monkeypatch.setattr(runtime, "GPU_LAYOUT_ON_CPU", False)
    cpu = IKSolver(tocabi_model).solve(targets, n=2, seed=1)
    assert gpu.exact_rate >= 0.99 and abs(gpu.exact_rate - cpu.exact_rate) <= 0.02
    ok = gpu.joints[gpu.success]
    want = pose_matrices(np.repeat(targets.reshape(60, 1, -1, 7), 2, 1)[gpu.success])
    got = yourdfpy_fk(REPO / "robots" / "tocabi.urdf", robot.joint_names, robot.ee_links, robot.base, ok)
    assert np.abs(got[..., :3, 3] - want[..., :3, 3]).max() < 2e-4


def test_kernels_answer_tensors_in_kind(gpu_branches, panda_model):
    """FK and refinement of tensors return tensors on their device, equal to the numpy path's values."""
    robot = panda_model.robot
    q = robot.uniform(50, np.random.default_rng(5))
    poses, jac = kfk.forward(robot.chain, torch.from_numpy(q), with_jacobian=True)
    ref_poses, ref_jac = kfk.forward(robot.chain, q, with_jacobian=True)
    assert isinstance(poses, torch.Tensor) and isinstance(jac, torch.Tensor)
    assert np.abs(poses.numpy() - ref_poses).max() < 1e-12 and np.abs(jac.numpy() - ref_jac).max() < 1e-12
    start = np.clip(q + 0.05, robot.lower, robot.upper)
    got = krefine.refine(robot.chain, torch.from_numpy(start), torch.from_numpy(ref_poses), robot.lower, robot.upper)
    ref = krefine.refine(robot.chain, start, ref_poses, robot.lower, robot.upper)
    assert isinstance(got.q, torch.Tensor) and bool(got.converged.all()) == bool(ref.converged.all())
    assert np.abs(got.q.numpy() - ref.q).max() < 1e-9


def test_auto_products_are_chosen_by_the_device_that_runs_them(monkeypatch):
    from tinode import sampler

    for amx in (True, False):
        monkeypatch.setattr(sampler, "cpu_has_amx_bf16", lambda: amx)
        assert sampler.resolve_matmul("auto", "cpu") == ("bfloat16" if amx else "float32")
        assert sampler.resolve_matmul("auto", "cuda:0") == "float32"   # a GPU's bfloat16 was never measured
        assert sampler.resolve_matmul("bfloat16", "cuda") == "bfloat16"
