"""The .tinode model file: weights-only loading, the rebuilt robot and network, refusal of bad files."""

from __future__ import annotations

import io
import os
import pickle
import subprocess
import sys
import zipfile

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from tinode import TinodeError, load_robot
from tinode import robots as builtin_robots
from tinode.cli.main import cli
from tinode.modelfile import FORMAT, IKModel, export_model, load_model, read_model_file, save_model
from tinode.pose import pose_features
from tinode.distributed import World
from tinode.settings import TrainSettings
from tinode.train import Trainer


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A tiny planar3 model after 6 steps: (path, trainer)."""
    torch.set_num_threads(1)
    path = tmp_path_factory.mktemp("model") / "p3.tinode"
    settings = TrainSettings(width=16, depth=2, batch=64, steps=6, val_every="3", checkpoint_every="0",
                             val_targets=40, chunk=512).validate()
    trainer = Trainer(load_robot("planar3"), settings, path, World("cpu"))
    trainer.run()
    return path, trainer


def test_file_loads_weights_only_and_describes_itself(trained):
    path, trainer = trained
    data = torch.load(path, weights_only=True)
    assert data["format"] == FORMAT and data["version"] == 2
    # planar3's parallel axes cannot orient a tool on their own: one factor over all joints.
    assert data["flow"] == {"factors": [{"joints": ["joint1", "joint2", "joint3"], "ee": None, "condition": "pose"}],
                            "networks": [{"dof": 3, "cond_dim": 9, "width": 16, "depth": 2, "activation": "silu"}],
                            "fold": True}
    robot = load_robot("planar3")
    assert data["robot"]["urdf"] == robot.urdf_text and data["robot"]["joint_names"] == list(robot.joint_names)
    assert data["training"]["step"] == 6 and data["training"]["settings"]["width"] == 16
    assert [h["step"] for h in data["training"]["history"]] == [3, 6]
    assert data["metrics"]["raw"][0]["std"] == 1.0 and "median" in data["metrics"]["raw"][0]["pos_mm"]
    assert set(data["resume"]) == {"weights", "optimizer", "val_loss"} and len(data["checksum"]) == 64
    # The inference weights are the EMA, not the raw weights.
    key = "nets.0.layers.0.linear.weight"
    ema, raw = data["weights"][key], data["resume"]["weights"][key]
    assert not torch.equal(ema, raw)


def test_load_model_rebuilds_robot_and_network(trained):
    path, trainer = trained
    m = load_model(path)
    assert isinstance(m, IKModel) and m.path == path and m.resumable
    robot = load_robot("planar3")
    assert m.joint_names == robot.joint_names and m.ee_links == robot.ee_links
    np.testing.assert_array_equal(m.robot.lower, robot.lower)
    np.testing.assert_array_equal(m.robot.upper, robot.upper)
    assert m.n_parameters == trainer.net.n_parameters() and not m.flow.training and m.version == 2
    assert next(m.flow.parameters()).dtype == torch.float32
    poses = robot.fk(robot.uniform(5, np.random.default_rng(0)))
    feats = torch.from_numpy(pose_features(poses).astype(np.float32))
    z, t = torch.randn(5, 3), torch.full((5, 1), 0.3)
    with torch.no_grad():
        assert torch.allclose(m.flow.nets[0](t, z, feats), trainer.ema.nets[0](t, z, feats), atol=1e-6)
    assert m.training["step"] == 6 and m.metrics["step"] == 6


def test_a_version_1_file_still_loads_and_solves(tmp_path):
    """Files of the first format (one network over all joints, its weights unprefixed) load as one factor."""
    from reference import pose_matrices, yourdfpy_fk

    from tinode import IKSolver
    from tinode.modelfile import VERSION
    from tinode.network import Dynamics, NetworkConfig
    from tinode.robots import builtin

    robot = load_robot("panda")
    torch.manual_seed(0)
    config = NetworkConfig(dof=7, cond_dim=9, width=16, depth=2)
    net = Dynamics(config)
    old = {"format": FORMAT, "version": 1, "network": config.to_dict(), "weights": net.state_dict(),
           "robot": {**robot.describe(), "fingerprint": robot.fingerprint},
           "training": {"settings": {"width": 16}, "history": [], "step": 0}, "metrics": {}}
    save_model(tmp_path / "old.tinode", old)
    m = load_model(tmp_path / "old.tinode")
    assert m.version == 1 and VERSION == 2 and len(m.factors) == 1 and m.factors[0].dof == 7
    assert not m.space.folded.any()
    for a, b in zip(m.flow.nets[0].parameters(), net.parameters()):
        assert torch.equal(a, b)
    targets = robot.fk(robot.uniform(4, np.random.default_rng(1)))
    res = IKSolver(m).solve(targets.reshape(4, 7), n=2, seed=0, max_starts=200)
    assert res.success.all()
    ref = yourdfpy_fk(builtin("panda").urdf_path, robot.joint_names, robot.ee_links, robot.base,
                      res.joints.reshape(-1, 7))
    np.testing.assert_allclose(ref, pose_matrices(np.repeat(targets, 2, axis=0)), atol=2e-3)


def test_loading_a_model_parses_no_urdf(trained):
    """The compiled chain in the file rebuilds the robot: yourdfpy (and trimesh) are never imported."""
    path, _ = trained
    code = ("import sys, numpy as np, tinode; m = tinode.load_model(sys.argv[1]); "
            "print(m.robot.fk(np.zeros(3)).tolist()); print('yourdfpy' in sys.modules, 'trimesh' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True, check=True,
                         env={**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0"}).stdout.splitlines()
    assert out[-1] == "False False"
    np.testing.assert_allclose(eval(out[-2]), load_robot("planar3").fk(np.zeros(3)).tolist(), atol=1e-12)


def test_export_drops_resume_and_still_loads(trained, tmp_path):
    path, _ = trained
    out = export_model(path, tmp_path / "small.tinode")
    assert "resume" not in read_model_file(out)
    assert out.stat().st_size < 0.6 * path.stat().st_size
    m = load_model(out)
    assert not m.resumable
    ref = load_model(path)
    for a, b in zip(m.flow.parameters(), ref.flow.parameters()):
        assert torch.equal(a, b)


def test_builtin_names_find_their_shipped_model(trained, monkeypatch):
    path, _ = trained
    monkeypatch.setattr(builtin_robots.BuiltinRobot, "model_path", property(lambda self: None))
    with pytest.raises(TinodeError, match="built-in robot 'planar3' has no trained model"):
        load_model("planar3")
    monkeypatch.setattr(builtin_robots.BuiltinRobot, "model_path", property(lambda self: path))
    assert load_model("planar3").path == path
    with pytest.raises(TinodeError, match="no such model file, and not a built-in robot"):
        load_model("no-such-robot.tinode")


class _Evil:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (str(self.marker), "w"))


def test_bad_files_are_refused_without_running_them(trained, tmp_path):
    path, _ = trained
    blob = path.read_bytes()
    cases = {}
    (tmp_path / "truncated.tinode").write_bytes(blob[: len(blob) // 2])
    cases["truncated.tinode"] = "not a readable tinode model"
    (tmp_path / "text.tinode").write_text("hello\n")
    cases["text.tinode"] = r"not a readable tinode model \(not the zip archive"
    (tmp_path / "robot.urdf").write_text('<?xml version="1.0"?>\n<robot name="r"></robot>\n')
    cases["robot.urdf"] = r"not a readable tinode model \(it is XML, a URDF\?"
    torch.save({"layers.0.weight": torch.zeros(2)}, tmp_path / "foreign.tinode")
    cases["foreign.tinode"] = "not a tinode model file"
    marker = tmp_path / "executed"
    with open(tmp_path / "evil.tinode", "wb") as f:
        pickle.dump({"format": FORMAT, "x": _Evil(marker)}, f, protocol=2)
    cases["evil.tinode"] = "not a readable tinode model"
    buf = io.BytesIO()
    torch.save({"format": FORMAT, "x": _Evil(marker)}, buf)
    (tmp_path / "evil2.tinode").write_bytes(buf.getvalue())
    cases["evil2.tinode"] = "pickled objects"
    data = read_model_file(path)
    data["version"] = 99
    save_model(tmp_path / "future.tinode", data)
    cases["future.tinode"] = "version 99"
    data = read_model_file(path)
    data["robot"]["lower"] = data["robot"]["lower"][:-1]
    save_model(tmp_path / "limits.tinode", data)
    cases["limits.tinode"] = "robot entry is incomplete or inconsistent"
    data = read_model_file(path)
    data["robot"]["chain"]["node_int"] = [[0, 5, -2, -1, 1, 1]]  # a joint index past the dof
    save_model(tmp_path / "chain.tinode", data)
    cases["chain.tinode"] = "compiled chain does not fit"
    data = read_model_file(path)
    del data["robot"]["chain"]  # without the compiled chain, the URDF is parsed and the limits checked against it
    data["robot"]["lower"] = [x - 0.1 for x in data["robot"]["lower"]]
    save_model(tmp_path / "urdf-limits.tinode", data)
    cases["urdf-limits.tinode"] = "limits differ"
    data = read_model_file(path)
    data["weights"].pop("nets.0.layers.0.linear.bias")
    save_model(tmp_path / "weights.tinode", data)
    cases["weights.tinode"] = "network does not load"
    for name, message in cases.items():
        with pytest.raises(TinodeError, match=message):
            load_model(tmp_path / name)
        result = CliRunner().invoke(cli, ["info", str(tmp_path / name)])
        assert result.exit_code == 1, name
        assert result.stderr.startswith("error: ") and result.stderr.count("\n") == 1, result.stderr
    assert not marker.exists()


def test_corrupt_record_inside_the_archive_is_refused(trained, tmp_path):
    """A flipped byte inside a tensor record fails the archive's CRC instead of loading altered weights."""
    path, _ = trained
    blob = bytearray(path.read_bytes())
    with zipfile.ZipFile(path) as z:
        info = max((i for i in z.infolist() if "/data/" in i.filename), key=lambda i: i.file_size)
    start = info.header_offset + 30 + len(info.filename.encode()) + len(info.extra)
    blob[start + info.file_size // 2] ^= 0xFF
    (tmp_path / "flipped.tinode").write_bytes(bytes(blob))
    with pytest.raises(TinodeError, match="checksum mismatch"):
        load_model(tmp_path / "flipped.tinode")


def test_save_refuses_objects_a_weights_only_load_would_not_read(tmp_path):
    with pytest.raises(TypeError, match="weights-only"):
        save_model(tmp_path / "x.tinode", {"format": FORMAT, "bad": np.float64(1.0)})
    assert list(tmp_path.iterdir()) == []


def test_info_prints_robot_settings_history_and_metrics(trained):
    path, _ = trained
    result = CliRunner().invoke(cli, ["info", str(path)])
    assert result.exit_code == 0, result.output
    out = result.stdout
    for text in ("planar3: 3 joints", "joint1", "1 factor(s)", "width 16 x depth 2", "objective=fm", "6 steps",
                 "2 validation(s)", "std 0.5", "median", "resumable yes"):
        assert text in out, text
    n = load_model(path).n_parameters
    assert f"{n:,} parameters" in out
