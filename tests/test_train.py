"""Training: both objectives learn, the schedule, exact resume after Ctrl-C, torchrun, one-line errors."""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import signal
import subprocess
import sys

import numpy as np
import pytest
import torch
from click.testing import CliRunner

from tinode import TinodeError, load_robot
from tinode.cli.main import cli
from tinode.datasets.shards import shard_meta, write_dataset
from tinode.modelfile import export_model, load_model, read_model_file
from tinode.pose import pose_errors
from tinode.distributed import World
from tinode.errors import SettingError
from tinode.settings import TrainSettings, parse_duration, parse_interval, resumed_settings
from tinode.chainflow import ChainSampler
from tinode.solver import raw_integrator
from tinode.train import Trainer
from tinode.trainingdata import DistilledPairs

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def planar():
    return load_robot("planar3")


def random_median_errors(robot, validation) -> tuple[float, float]:
    """Median position [mm] / rotation [deg] error of uniform random configurations on the val targets."""
    q = robot.uniform(len(validation.poses), np.random.default_rng(99))
    pos, rot = pose_errors(validation.poses, robot.fk(q))
    return float(np.median(pos)), float(np.median(rot))


def _train(robot, path, **kw) -> Trainer:
    defaults = dict(checkpoint_every="0", val_targets=500)
    trainer = Trainer(robot, TrainSettings(**{**defaults, **kw}).validate(), path, World("cpu"))
    trainer.run()
    return trainer


def test_flow_matching_learns_planar3(planar, tmp_path):
    settings = dict(width=128, depth=3, batch=512, lr=5e-3, warmup=50, steps=800, val_every="400", seed=1)
    trainer = Trainer(planar, TrainSettings(checkpoint_every="0", val_targets=500, **settings).validate(),
                      tmp_path / "fm.tinode", World("cpu"))
    qn, cond = trainer.source.batch(0, 4096, None)
    with torch.no_grad():
        initial = float(trainer.net.fm_loss(qn, cond, torch.Generator().manual_seed(0)))
    trainer.run()
    pos_rand, rot_rand = random_median_errors(planar, trainer.validation)
    last = trainer.history[-1]
    at_half = last["raw"][1]
    assert at_half["std"] == 0.5
    # Thresholds: the loss at least halves; the median raw error at latent std 0.5 is under a quarter
    # of that of uniform random configurations (about 770 mm / 90 deg on planar3).
    assert last["loss"] < 0.5 * initial, (last["loss"], initial)
    assert at_half["pos_mm"]["median"] < 0.25 * pos_rand, (at_half, pos_rand)
    assert at_half["rot_deg"]["median"] < 0.25 * rot_rand, (at_half, rot_rand)
    assert trainer.history[0]["loss"] > last["loss"]


def test_maximum_likelihood_learns_planar3(planar, tmp_path):
    trainer = _train(planar, tmp_path / "ml.tinode", objective="ml", width=64, depth=3, batch=256, lr=1e-2,
                     warmup=30, steps=400, ml_steps=4, ema=0.99, val_every="200", seed=1)
    pos_rand, rot_rand = random_median_errors(planar, trainer.validation)
    first, last = trainer.history[0], trainer.history[-1]
    # Thresholds: -log p falls by at least 1 nat between the two validation windows, and the median raw
    # error at latent std 0.5 is under half that of uniform random configurations.
    assert last["loss"] < first["loss"] - 1.0, (first["loss"], last["loss"])
    at_half = last["raw"][1]
    assert at_half["pos_mm"]["median"] < 0.5 * pos_rand, (at_half, pos_rand)
    assert at_half["rot_deg"]["median"] < 0.5 * rot_rand, (at_half, rot_rand)


def test_learning_rate_schedule(planar, tmp_path):
    s = TrainSettings(width=8, depth=1, batch=8, steps=100, lr=1e-3, lr_floor=0.1, warmup=10, val_targets=10)
    trainer = Trainer(planar, s.validate(), tmp_path / "x.tinode", World("cpu"))
    trainer.step = 4
    assert trainer.lr_at(0.04) == pytest.approx(1e-3 * 0.5 * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi * 0.04))))
    trainer.step = 50
    assert trainer.lr_at(0.5) == pytest.approx(1e-3 * (0.1 + 0.9 * 0.5))
    assert trainer.lr_at(1.0) == pytest.approx(1e-4) and trainer.lr_at(3.0) == pytest.approx(1e-4)
    assert trainer.fraction() == pytest.approx(0.5)


def test_time_budget_anneals_to_the_floor(planar, tmp_path):
    trainer = _train(planar, tmp_path / "t.tinode", width=16, depth=2, batch=64, time_s=2.0, warmup=1,
                     lr_floor=0.05, val_every="0", val_targets=50)
    # The main flow trains to the budget less what its end (validation, tuning) was priced at.
    assert trainer.end_s > 0 and trainer.main_time_s == pytest.approx(2.0 - trainer.end_s)
    assert trainer.main_time_s <= trainer.elapsed < 60
    assert trainer.history[-1]["lr"] == pytest.approx(TrainSettings.lr * 0.05)
    assert read_model_file(tmp_path / "t.tinode")["training"]["finished"] is True


def _interrupt_at(monkeypatch, step: int):
    """Make training send itself SIGINT (a Ctrl-C) right after optimizer step ``step``."""
    original = Trainer.train_step

    def train_step(self, fraction):
        out = original(self, fraction)
        if self.step == step:
            os.kill(os.getpid(), signal.SIGINT)
        return out

    monkeypatch.setattr(Trainer, "train_step", train_step)


TINY = dict(width=32, depth=2, batch=128, steps=40, warmup=10, val_every="10", chunk=1000, val_targets=100,
            seed=3)


@pytest.mark.parametrize("distill", [False, True], ids=["fresh", "distilled"])
def test_interrupt_then_resume_continues_the_same_run(planar, tmp_path, monkeypatch, request, distill):
    # A distillation's pairs are drawn again on resume: the same ones, so the same run.
    tiny = dict(TINY, distill=str(request.getfixturevalue("distilled")[0]), distill_pairs=3000) if distill else TINY
    straight = _train(planar, tmp_path / "straight.tinode", **tiny)
    path = tmp_path / "run.tinode"
    _interrupt_at(monkeypatch, 17)
    with pytest.raises(KeyboardInterrupt):
        _train(planar, path, **tiny)
    monkeypatch.undo()
    saved = read_model_file(path)
    assert saved["training"]["step"] == 17 and saved["training"]["finished"] is False
    assert [h["step"] for h in saved["training"]["history"]] == [10]
    settings = resumed_settings(saved["training"]["settings"], {}).validate()
    resumed = Trainer(planar, settings, path, World("cpu"), resume=saved)
    assert resumed.step == 17 and resumed.samples == 17 * 128
    resumed.run()
    # Step count, schedule, data stream, optimizer state and loss all continue: the interrupted and
    # resumed run ends bit for bit where the uninterrupted one does.
    assert resumed.step == 40
    assert [h["step"] for h in resumed.history] == [10, 20, 30, 40]
    for a, b in zip(resumed.history, straight.history):
        assert a["loss"] == pytest.approx(b["loss"], rel=1e-6) and a["lr"] == pytest.approx(b["lr"])
    for a, b in zip(resumed.net.parameters(), straight.net.parameters()):
        assert torch.allclose(a, b, atol=1e-6)
    for a, b in zip(resumed.ema.parameters(), straight.ema.parameters()):
        assert torch.allclose(a, b, atol=1e-6)
    assert resumed.elapsed > saved["training"]["elapsed_s"]


def test_resume_with_a_larger_budget_extends_the_run(planar, tmp_path):
    path = tmp_path / "run.tinode"
    first = _train(planar, path, **{**TINY, "steps": 20})
    saved = read_model_file(path)
    settings = resumed_settings(saved["training"]["settings"], {"steps": 30}).validate()
    assert settings.steps == 30 and dataclasses.replace(settings, steps=20) == first.settings
    trainer = Trainer(planar, settings, path, World("cpu"), resume=saved)
    trainer.run()
    assert trainer.step == 30 and trainer.samples == 30 * 128
    assert [h["step"] for h in trainer.history] == [10, 20, 30]
    assert trainer.history[-1]["lr"] == pytest.approx(TrainSettings.lr * 0.02)
    with pytest.raises(SettingError, match="width: 64 differs from the resumed run's 32"):
        resumed_settings(saved["training"]["settings"], {"width": 64})


def test_reuse_trains_only_the_factors_it_does_not_have(tmp_path):
    """--reuse copies the factors that match and holds them fixed, through a resume too; the rest train."""
    panda = load_robot("panda")
    small = dict(width=16, depth=1, batch=64, warmup=2, val_every="0", chunk=1000, val_targets=20, seed=5)
    _train(panda, tmp_path / "first.tinode", **small, steps=3, wrist_condition="rotation")
    first = read_model_file(tmp_path / "first.tinode")
    settings = TrainSettings(**small, steps=6, checkpoint_every="0", wrist_condition="pose",
                             wrist_shift=0.03).validate()
    out = tmp_path / "wrist.tinode"
    trainer = Trainer(panda, settings, out, World("cpu"), reuse=(tmp_path / "first.tinode", first))
    init = [p.detach().clone() for p in trainer.net.nets[2].parameters()]
    trainer.run()
    saved = read_model_file(out)
    assert saved["training"]["reused"] == {"from": str(tmp_path / "first.tinode"), "factors": [0, 1]}
    assert [f["condition"] for f in saved["flow"]["factors"]] == ["pose+wrist"] * 3
    held = {k: v for k, v in first["weights"].items() if k.startswith(("nets.0.", "nets.1."))}
    for weights in (saved["weights"], saved["resume"]["weights"]):
        for k, v in held.items():
            assert torch.equal(torch.as_tensor(weights[k]), torch.as_tensor(v)), k
    assert any(not torch.equal(a, b) for a, b in zip(init, trainer.net.nets[2].parameters()))
    resumed = Trainer(panda, resumed_settings(saved["training"]["settings"], {"steps": 8}).validate(), out,
                      World("cpu"), resume=saved)
    resumed.run()
    again = read_model_file(out)
    assert again["training"]["step"] == 8 and again["training"]["reused"] == saved["training"]["reused"]
    for k, v in held.items():
        assert torch.equal(torch.as_tensor(again["weights"][k]), torch.as_tensor(v)), k
    assert any(not torch.equal(torch.as_tensor(again["weights"][k]), torch.as_tensor(saved["weights"][k]))
               for k in saved["weights"] if k.startswith("nets.2."))
    info = CliRunner().invoke(cli, ["info", str(out)])
    assert info.exit_code == 0 and f"factor(s) 1, 2 copied from {tmp_path / 'first.tinode'}" in info.output
    assert "wrist_condition=pose, wrist_shift=0.03" in info.output


@pytest.fixture(scope="module")
def distilled(planar, tmp_path_factory):
    """A barely trained planar3 model (its map is its own, far from the data's) and two students of
    it, one on its pairs, one on fresh samples, same settings otherwise."""
    d = tmp_path_factory.mktemp("distill")
    _train(planar, d / "teacher.tinode", width=64, depth=2, batch=512, lr=5e-3, warmup=20, steps=30, seed=1,
           val_every="0", val_targets=50)
    common = dict(width=32, depth=2, batch=512, lr=5e-3, warmup=20, steps=150, seed=3, val_every="0",
                  val_targets=50)
    return (d / "teacher.tinode",
            _train(planar, d / "student.tinode", distill=str(d / "teacher.tinode"), distill_pairs=20000,
                   chunk=7000, **common),
            _train(planar, d / "plain.tinode", **common))


def test_distilled_pairs_are_the_models_own_samples(planar, distilled):
    teacher_path, student, _ = distilled
    pairs = student.source
    assert isinstance(pairs, DistilledPairs) and pairs.n == 20000 and pairs.poses.shape == (20000, 1, 7)
    z = pairs.z.numpy()
    assert abs(z.mean()) < 0.02 and abs(z.std() - 1) < 0.02
    # Each latent's joints are where the model's own sampler, with its raw integrator, carries it.
    teacher = load_model(teacher_path)
    method, steps = raw_integrator(teacher)
    want = ChainSampler(planar, teacher.space, teacher.flow, backend="torch").sample(
        pairs.poses[:500].astype(np.float64), z[:500], steps, method)
    got = student.space.denormalize(pairs.qn[:500].double().numpy())
    assert np.abs(got - want).max() < 1e-4
    # Its poses are the run's shards' (three chunks of 7000, 7000 and 6000), not one draw repeated.
    assert len(np.unique(pairs.poses.reshape(20000, -1), axis=0)) == 20000
    saved = read_model_file(student.output)["training"]["settings"]
    assert saved["distill"] == str(teacher_path) and saved["distill_pairs"] == 20000


def test_distillation_learns_where_the_model_sends_each_latent(planar, distilled):
    """The student of a model's pairs goes where the model goes for a latent; one of fresh samples,
    trained alike, where the data lies (the model here is far from both)."""
    teacher_path, student, plain = distilled
    teacher = load_model(teacher_path)
    rng = np.random.default_rng(5)
    pose = planar.fk(planar.uniform(500, rng))
    z = rng.standard_normal((500, planar.dof)).astype(np.float32)

    def joints(space, flow):
        return ChainSampler(planar, space, flow, backend="torch").sample(pose, z, 8, "rk4")

    want = joints(teacher.space, teacher.flow)
    off = {name: float(np.abs(joints(t.space, t.inference_net) - want).mean())
           for name, t in (("student", student), ("plain", plain))}
    # Threshold: measured 0.29 against 0.87 rad (2026-12-18); the student at most half the other's.
    assert off["student"] < 0.5 * off["plain"], off


def test_runs_stored_before_the_automatic_reach_resume_with_their_own():
    # A run stored before --reach existed had none; one stored since kept a count, once as a number.
    stored = TrainSettings(steps=10).to_dict()
    assert stored["reach"] == "auto" and TrainSettings().reach_size is None
    before = {k: v for k, v in stored.items() if k != "reach"}
    assert resumed_settings(before, {}).reach_size == 0
    assert resumed_settings({**stored, "reach": 3}, {"reach": "3"}).reach_size == 3
    with pytest.raises(SettingError, match="reach: 'auto' differs from the resumed run's '0'"):
        resumed_settings(before, {"reach": "auto"})


def test_cli_ctrl_c_saves_and_exits_130_then_resume(tmp_path, monkeypatch):
    out = tmp_path / "m.tinode"
    args = ["train", "planar3", "--width", "16", "--depth", "2", "--batch", "64", "--steps", "12",
            "--val-targets", "50", "--val-every", "0", "-o", str(out)]
    _interrupt_at(monkeypatch, 5)
    result = CliRunner().invoke(cli, args)
    monkeypatch.undo()
    assert result.exit_code == 130, result.output
    assert "interrupted at step 5" in result.stderr
    assert read_model_file(out)["training"]["step"] == 5
    result = CliRunner().invoke(cli, ["train", "planar3", "--resume", str(out), "-o", str(out), "--steps", "8"])
    assert result.exit_code == 0, result.output
    data = read_model_file(out)
    assert data["training"]["step"] == 8 and data["training"]["finished"] is True
    assert "resuming at step 5" in result.stderr


def test_torchrun_two_processes_write_one_model(tmp_path):
    torchrun = shutil.which("torchrun") or os.path.join(os.path.dirname(sys.executable), "torchrun")
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TINODE_ARCH": "cpu"}
    cmd = [torchrun, "--standalone", "--nproc_per_node", "2", "-m", "tinode.cli", "train", "planar3",
           "--width", "16", "--depth", "2", "--batch", "64", "--steps", "12", "--val-targets", "50",
           "--val-every", "6", "--device", "cpu", "--threads", "1", "-o", str(out_dir / "m.tinode")]
    proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert [p.name for p in out_dir.iterdir()] == ["m.tinode"]
    data = read_model_file(out_dir / "m.tinode")
    t = data["training"]
    assert t["world_size"] == 2 and t["step"] == 12 and t["samples"] == 12 * 64 * 2
    assert [h["step"] for h in t["history"]] == [6, 12]
    # Only rank 0 reports: one validation line per validation, the start flow's its own.
    lines = proc.stderr.splitlines()
    assert sum(line.startswith("val step 6 ") for line in lines) == 1
    assert sum(line.startswith("start flow: val step 6 ") for line in lines) == 1
    # Every rank distilled its share of the start flow's pairs; rank 0 wrote it with the model.
    assert data["start_flow"]["training"]["teacher_step"] == 12 and data["start_flow"]["training"]["step"] == 12


def test_parse_duration_and_interval():
    assert parse_duration("1h30m") == 5400 and parse_duration("90s") == 90 and parse_duration("20m") == 1200
    assert parse_duration("1.5h") == 5400 and parse_duration("600") == 600
    assert parse_interval("500", "--val-every") == ("steps", 500)
    assert parse_interval("2m", "--val-every") == ("seconds", 120)
    for bad in ("abc", "10x", "m", "1h 2q"):
        with pytest.raises(TinodeError, match="cannot read duration"):
            parse_duration(bad)


@pytest.fixture(scope="module")
def bad_inputs(tmp_path_factory, planar):
    """Files for the error cases: a planar3 model, its export, a panda model, broken and foreign files."""
    d = tmp_path_factory.mktemp("bad")
    tiny = dict(width=8, depth=1, batch=16, steps=2, val_every="0", checkpoint_every="0", val_targets=10)
    Trainer(planar, TrainSettings(**tiny).validate(), d / "planar.tinode", World("cpu")).run()
    export_model(d / "planar.tinode", d / "exported.tinode")
    panda = load_robot("panda")
    Trainer(panda, TrainSettings(**tiny).validate(), d / "panda.tinode", World("cpu")).run()
    blob = (d / "planar.tinode").read_bytes()
    (d / "corrupt.tinode").write_bytes(blob[: len(blob) // 3])
    torch.save({"state_dict": {"w": torch.zeros(3)}}, d / "foreign.tinode")
    (d / "empty").mkdir()
    (paths := write_dataset(d / "truncated", planar.uniform, planar.chain, shard_meta(planar), 100, 100))
    data = paths[0].read_bytes()
    paths[0].write_bytes(data[: len(data) - 200])
    write_dataset(d / "pandashards", panda.uniform, panda.chain, shard_meta(panda), 50, 50)
    return d


@pytest.mark.parametrize("extra, message", [
    (["--objective", "xx"], "--objective: unknown value 'xx'; choose one of fm, ml"),
    (["--width", "0"], "--width: must be at least 1, got 0"),
    (["--activation", "relu"], "--activation: unknown value 'relu'"),
    (["--ee", "nope"], "unknown end-effector link 'nope'"),
    (["--time", "abc"], "--time: cannot read duration 'abc'"),
    (["--data", "{d}/missing"], "no such data directory"),
    (["--data", "{d}/empty"], "no data shards"),
    (["--data", "{d}/truncated"], "truncated or corrupt"),
    (["--data", "{d}/pandashards"], "drawn for robot 'panda'"),
    (["--resume", "{d}/corrupt.tinode"], "not a readable tinode model"),
    (["--resume", "{d}/foreign.tinode"], "not a tinode model file"),
    (["--resume", "{d}/missing.tinode"], "no such model file"),
    (["--resume", "{d}/exported.tinode"], "no resume state"),
    (["--resume", "{d}/panda.tinode"], "trained for robot 'panda'"),
    (["--resume", "{d}/planar.tinode", "--width", "64"], "--width: 64 differs from the resumed run's 8"),
    (["-o", "{d}/no/such/dir/m.tinode"], "does not exist"),
    (["--device", "tpu"], "--device: 'tpu' is not one of auto, cpu, cuda, cuda:N"),
    (["--wrist-condition", "position"], "--wrist-condition: unknown value 'position'; choose one of auto, rotation, pose"),
    (["--frame-noise", "-0.1"], "--frame-noise: must not be negative"),
    (["--reach", "-1"], "--reach: 'auto', 0 (none) or a joint count, got '-1'"),
    (["--reach", "three"], "--reach: 'auto', 0 (none) or a joint count, got 'three'"),
    (["--reach", "1"], "reach: the robot has no wrist factor to place"),
    (["--wrist-condition", "rotation", "--wrist-shift", "0.02"],
     "--wrist-shift: moves the frame a wrist sees the target's position from"),
    (["--wrist-shift", "0.02"], "--wrist-shift: no wrist of planar3 sees the pose"),
    (["--reuse", "{d}/panda.tinode"], "--reuse: {d}/panda.tinode: the model was trained for robot 'panda'"),
    (["--reuse", "{d}/planar.tinode"], "--reuse: {d}/planar.tinode has every factor of this run"),
    (["--reuse", "{d}/planar.tinode", "--width", "16"], "none of its factors is the same as one of this run's"),
    (["--reuse", "{d}/missing.tinode"], "no such model file"),
    (["--reuse", "{d}/planar.tinode", "--no-fold"], "the model folds wide joints and this run does not"),
    (["--distill", "{d}/panda.tinode"], "--distill: {d}/panda.tinode: the model was trained for robot 'panda'"),
    (["--distill", "{d}/missing.tinode"], "--distill: {d}/missing.tinode: no such model file"),
    (["--distill", "{d}/planar.tinode", "--objective", "ml"], "--distill: pairs a latent with the joints"),
    (["--distill", "{d}/planar.tinode", "--data", "{d}/empty"], "--distill trains on the model's samples; it "
                                                                "cannot be combined with --data"),
    (["--distill-pairs", "0"], "--distill-pairs: must be at least 1, got 0"),
])
def test_bad_train_input_gives_one_line_errors(bad_inputs, tmp_path, extra, message):
    args = ["train", "planar3", "--steps", "2", "--width", "8", "--depth", "1", "--batch", "16",
            "--val-targets", "10", "-o", str(tmp_path / "out.tinode")]
    extra = [e.format(d=bad_inputs) for e in extra]
    message = message.format(d=bad_inputs)
    if "--resume" in extra:  # a resumed run takes its settings from the file
        args = ["train", "planar3", "-o", str(tmp_path / "out.tinode")]
    if "-o" in extra:
        args = args[:-2]
    result = CliRunner().invoke(cli, args + extra)
    assert result.exit_code == 1, result.output
    assert result.stderr.startswith("error: ") and result.stderr.count("\n") == 1, result.stderr
    assert message in result.stderr
    assert not (tmp_path / "out.tinode").exists()


def test_library_errors_name_the_setting_and_the_cli_the_option():
    """A Python caller reads the field's name; `tinode train` maps it to its option (tests above)."""
    for kwargs, setting, text in ((dict(width=0, steps=1), "width", "width: must be at least 1, got 0"),
                                  (dict(time_s=-1.0), "time_s", "time_s: must be positive, got -1.0 s"),
                                  (dict(steps=1, val_every="5x"), "val_every", "val_every: cannot read duration")):
        with pytest.raises(SettingError) as info:
            TrainSettings(**kwargs).validate()
        assert info.value.setting == setting and str(info.value).startswith(text) and "--" not in str(info.value)
    with pytest.raises(SettingError, match="^device: 'tpu' is not one of"):
        World("tpu")
    with pytest.raises(TinodeError, match="no training budget: set steps and/or time_s"):
        TrainSettings().validate()


def test_reuse_is_for_a_new_run(bad_inputs, tmp_path):
    result = CliRunner().invoke(cli, ["train", "planar3", "-o", str(tmp_path / "m.tinode"), "--resume",
                                      str(bad_inputs / "planar.tinode"), "--reuse", str(bad_inputs / "planar.tinode")])
    assert result.exit_code == 1 and result.stderr.startswith("error: --reuse: a resumed run keeps the factors")


def test_no_budget_is_an_error(tmp_path):
    result = CliRunner().invoke(cli, ["train", "planar3", "-o", str(tmp_path / "m.tinode")])
    assert result.exit_code == 1 and "no training budget" in result.stderr


@pytest.mark.bench
def test_bench_quick_reports_every_configuration(tmp_path):
    repo = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = tmp_path / "train.json"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "TINODE_ARCH": "cpu"}
    proc = subprocess.run([sys.executable, os.path.join(repo, "bench", "train.py"), "--quick", "--threads", "1",
                           "--json", str(out)], cwd=repo, env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr[-2000:]
    import json

    payload = json.loads(out.read_text())
    assert payload["quick"] is True and payload["machine"]["torch"] and payload["command"].endswith(str(out))
    rows = payload["rows"]
    speed = {(r["objective"], r["width"]): r for r in rows if r["part"] == "speed"}
    acc = {(r["objective"], r["width"]): r for r in rows if r["part"] == "accuracy"}
    assert set(speed) == set(acc) == {(o, w) for o in ("fm", "ml") for w in (16, 32)}
    for r in speed.values():
        assert r["steps_per_s"] > 0 and r["samples_per_s"] == pytest.approx(r["steps_per_s"] * r["batch"])
    for r in acc.values():
        assert r["train_s"] >= 1.2 and r["steps"] >= 1 and r["samples"] == r["steps"] * r["batch"]
        assert 0 < r["mm_std0.5"] < 5000 and 0 <= r["deg_std1"] <= 180
    assert "| speed | fm | 16 |" in proc.stdout


def test_a_default_run_records_its_automatic_wrist(tmp_path):
    """`tinode train` with the defaults: the Panda's offset wrist sees the pose, its frame shifted 5 % of the
    reach; the banner says so and the model file keeps the shift in metres, which a resume then keeps."""
    from tinode.factors import WRIST_SHIFT_SHARE, robot_reach

    out = tmp_path / "p.tinode"
    args = ["train", "panda", "-o", str(out), "--width", "16", "--depth", "1", "--batch", "64", "--chunk", "1000",
            "--val-targets", "20", "--val-every", "0", "--checkpoint-every", "0"]
    result = CliRunner().invoke(cli, args + ["--steps", "2"])
    assert result.exit_code == 0, result.output
    shift = round(WRIST_SHIFT_SHARE * robot_reach(load_robot("panda")), 3)
    assert f"factors 1 + 3 + 3 (wrist pose, shifted {shift:g} m)" in result.stderr
    saved = read_model_file(out)
    assert saved["training"]["settings"]["wrist_condition"] == "auto"
    assert saved["training"]["settings"]["wrist_shift"] == shift
    assert [f["condition"] for f in saved["flow"]["factors"]] == ["pose+wrist"] * 3
    again = CliRunner().invoke(cli, args + ["--steps", "3", "--resume", str(out)])
    assert again.exit_code == 0, again.output
    assert read_model_file(out)["training"]["settings"]["wrist_shift"] == shift
