"""--device on the commands: one option, one parser, one set of messages; torchrun ranks on their own GPUs."""

import numpy as np
import pytest

from tinode import device
from tinode.cluster import gpu_share
from tinode.distributed import World, rank_device
from tinode.errors import SettingError
from tinode.jobs import Work, job_device
from tinode.kernels import runtime
from tinode.workers import FKWorker

from conftest import REPO, assert_one_line_error, run_cli

COMMANDS = (["solve"], ["fk"], ["eval"], ["path", "circle"], ["path", "line"], ["path", "waypoints"], ["reach"],
            ["train"])


def test_every_command_offers_the_one_device_option():
    for command in COMMANDS:
        code, out, _ = run_cli(*command, "--help")
        assert code == 0
        text = " ".join(out.split())
        assert "--device auto|cpu|cuda[:N]" in text, command
        assert "TINODE_ARCH" in text and "CUDA_VISIBLE_DEVICES" in text, command


def test_a_bad_device_is_a_one_line_error_naming_the_option(tmp_path):
    out = tmp_path / "out.csv"
    code, _, err = run_cli("solve", REPO / "examples" / "panda_poses.csv", "--device", "gpu", "-o", out)
    assert_one_line_error(code, err, "--device", "'gpu'", "cuda:N")
    assert not out.exists()
    code, _, err = run_cli("train", "planar3", "--steps", "1", "--device", "cuda:x", "-o", tmp_path / "m.tinode")
    assert_one_line_error(code, err, "--device", "'cuda:x'")


def test_the_summary_lines_name_the_device(tmp_path):
    code, _, err = run_cli("solve", REPO / "examples" / "panda_poses.csv", "--device", "cpu", "--seed", "0",
                           "-o", tmp_path / "s.csv")
    assert code == 0, err
    assert err.strip().splitlines()[-1].endswith("starts, on cpu")
    code, out, err = run_cli("eval", "--model", "panda", "--targets", "3", "--samples", "2", "--device", "cpu",
                             "--json", tmp_path / "e.json")
    assert code == 0, err
    assert "raw sampling 3 x 2 on cpu" in err and "ms on cpu |" in out
    code, _, err = run_cli("reach", "panda", "--voxel", "0.4", "--orientations", "2", "--device", "cpu",
                           "-o", tmp_path / "m.h5")
    assert code == 0, err
    assert "s solving on cpu" in err


def test_fk_on_device_tensors_matches_the_host_path(monkeypatch):
    """The branch `fk --device cuda` takes (a chunk crosses as one tensor, poses come back once), on the CPU."""
    from tinode.robot import load_robot

    robot = load_robot("tocabi")
    q = robot.uniform(40, np.random.default_rng(2))
    host = FKWorker(robot, device.Device("cpu"))(Work(0, {"joints": q})).arrays["poses"]
    monkeypatch.setattr(runtime, "PASS_TENSORS_ON_CPU", True)
    assert device.Device("cpu").resident
    moved = FKWorker(robot, device.Device("cpu"))(Work(0, {"joints": q})).arrays["poses"]
    assert isinstance(moved, np.ndarray) and moved.dtype == np.float64
    assert np.abs(moved - host).max() < 1e-12 and np.abs(host - robot.fk(q)).max() == 0
    q32 = q.astype(np.float32)   # computed in the dtype given, as robot.fk does
    moved = FKWorker(robot, device.Device("cpu"))(Work(0, {"joints": q32})).arrays["poses"]
    assert moved.dtype == np.float32 and np.abs(moved - robot.fk(q32)).max() < 1e-6


def test_fk_command_with_device_cpu_writes_what_it_writes_without(tmp_path):
    joints = REPO / "examples" / "panda_joints.csv"
    assert run_cli("fk", "panda", joints, "-o", tmp_path / "a.csv")[0] == 0
    assert run_cli("fk", "panda", joints, "--device", "cpu", "-o", tmp_path / "b.csv")[0] == 0
    assert (tmp_path / "a.csv").read_text() == (tmp_path / "b.csv").read_text()


def test_ranks_take_their_own_gpu_or_one_clear_error(monkeypatch):
    monkeypatch.delenv("TINODE_ARCH", raising=False)
    # One process: the choice as given (tinode.device.select decides).
    for spec in (None, "auto", "cuda", "cuda:1", "cpu"):
        assert rank_device(spec, 0, 1, 4) == spec
    # Several ranks on a node: rank i on GPU i.
    assert [rank_device("cuda", r, 4, 4) for r in range(4)] == ["cuda:0", "cuda:1", "cuda:2", "cuda:3"]
    assert rank_device("auto", 2, 3, 8) == "cuda:2"
    assert rank_device(None, 1, 2, 2) == "cuda:1"                       # auto by default
    assert rank_device("auto", 1, 2, 0) == "cpu" and rank_device("cpu", 1, 2, 4) == "cpu"
    assert rank_device("cuda", 1, 2, 0) == "cuda"                       # select says: no CUDA GPU
    with pytest.raises(SettingError, match="4 ranks on this node, but torch sees 2 CUDA GPU") as err:
        rank_device("cuda", 3, 4, 2)
    assert err.value.setting == "device" and "--nproc_per_node 2" in err.value.message
    with pytest.raises(SettingError, match="3 ranks on this node, but torch sees 1"):
        rank_device("auto", 0, 3, 1)
    with pytest.raises(SettingError, match="all 2 ranks of this node on one GPU"):
        rank_device("cuda:1", 0, 2, 2)
    with pytest.raises(SettingError, match="'gpu' is not one of"):
        rank_device("gpu", 0, 2, 2)
    monkeypatch.setenv("TINODE_ARCH", "cpu")
    assert rank_device(None, 1, 2, 2) == "cpu"
    monkeypatch.setenv("CUDA_VISIBLE_DEVICES", "0,1")
    with pytest.raises(SettingError, match=r"CUDA_VISIBLE_DEVICES=0,1"):
        rank_device("cuda", 0, 3, 2)


def test_more_ranks_than_gpus_stop_before_any_process_group(monkeypatch, tmp_path):
    """torchrun's fourth rank on a node of two GPUs: the one error, from World and from `tinode train`."""
    import tinode.distributed as dist

    for name, value in (("WORLD_SIZE", "4"), ("RANK", "3"), ("LOCAL_RANK", "3"), ("LOCAL_WORLD_SIZE", "4")):
        monkeypatch.setenv(name, value)
    monkeypatch.setattr(dist, "gpu_count", lambda: 2)
    with pytest.raises(SettingError, match="4 ranks on this node"):
        World("cuda")
    out = tmp_path / "m.tinode"
    code, _, err = run_cli("train", "planar3", "--steps", "1", "--device", "auto", "-o", out)
    assert_one_line_error(code, err, "--device", "4 ranks on this node", "2 CUDA GPU")
    assert not out.exists()


def test_a_world_of_one_holds_the_process_device():
    world = World("cpu")
    assert world.selected is device.select() and world.device.type == "cpu" and str(world.selected) == "cpu"


def test_ray_actors_share_the_gpus():
    assert gpu_share(0, 4) == 0.0
    assert gpu_share(1, 1) == gpu_share(4, 2) == gpu_share(8, 8) == 1.0
    assert gpu_share(1, 4) == 0.25 and gpu_share(2, 3) == 0.6666
    for gpus, actors in ((1, 3), (1, 7), (3, 16), (2, 9)):
        assert 0 < gpu_share(gpus, actors) * actors <= gpus


def test_jobs_resume_only_on_the_kind_of_device_they_started_on():
    assert job_device(device.Device("cpu")) is None      # as manifests from before --device read
    assert job_device(device.Device("cuda", 1)) == job_device(device.Device("cuda", 0)) == "cuda"


def test_device_errors_of_the_default_name_tinode_arch(monkeypatch):
    from tinode.cli.options import device_errors

    monkeypatch.setenv("TINODE_ARCH", "cuda")
    with pytest.raises(SettingError, match=r"no GPU \(the default, from TINODE_ARCH=cuda\)"):
        with device_errors(None):
            raise SettingError("device", "no GPU")
    with pytest.raises(SettingError, match="^device: no GPU$"):   # --device given: its own words
        with device_errors("cuda"):
            raise SettingError("device", "no GPU")
