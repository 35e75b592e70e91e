"""Training the conditional CNF: the loop behind `tinode train`.

One run trains one :class:`~tinode.chainflow.ChainFlow` (a network per factor
of the chain, see :mod:`tinode.factors`) for one robot with one
objective (flow matching or maximum likelihood, see :mod:`tinode.flow`) and
writes ``.tinode`` checkpoints (see :mod:`tinode.modelfile`) at intervals, at
the end, and on Ctrl-C or SIGTERM.

Every random draw is a function of (seed, rank, step): the training data
stream (shard ``i`` of :mod:`tinode.datasets.shards`), and the per-step torch
generator behind latents, times and Hutchinson probes. A checkpoint therefore
needs no RNG snapshot to continue exactly where it stopped: resuming from step
k replays the same stream an uninterrupted run would have seen (with the same
number of ranks).

The learning rate warms up linearly over ``warmup`` steps, then follows a
cosine from ``lr`` down to ``lr * lr_floor`` over the budget. With a time
budget the cosine follows elapsed / budget, so a run of any speed anneals
fully by its deadline; with both budgets the further-along one rules.

A run ends with a start flow (:mod:`tinode.distill`): a small flow distilled
from the one it trained, stored in the same model file, that draws a solve's
refinement starts. With a time budget the main flow has all but
:data:`tinode.distill.START_FLOW_SHARE` of it and the start flow the rest;
``start_flow=False`` (`--no-start-flow`) gives the main flow the whole budget
and makes none. The main flow's share holds its final validation and
integrator tuning too: they are priced before it trains and their time kept
from its training (:mod:`tinode.budget`), so that the whole run ends within
the budget.

:func:`train_model` is the public entry point (`tinode train` calls it):
arguments in, a trained model file and its loaded model out.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .budget import end_reserve, time_steps, tune_targets, tuning_steps, validation_steps
from .trainingdata import DistilledPairs, FreshSamples, StoredSamples
from .distributed import World
from .errors import SettingError, TinodeError
from .progress import Progress, format_duration
from .runcontrol import Every, RunningMean, deferred_interrupt
from .settings import TrainSettings
from .validation import Validation, format_raw

if TYPE_CHECKING:
    from .modelfile import IKModel

# Draws of twice the wanted configurations a collision-free shard may take before the robot is
# deemed to have (almost) no free configurations.
FREE_DRAWS = 64


def _seed(*keys: int) -> int:
    """A 63-bit torch seed mixed from integer keys."""
    return int(np.random.SeedSequence([int(k) for k in keys]).generate_state(1, np.uint64)[0] >> np.uint64(1))


def _to_cpu(obj):
    """A copy of a nested state (dicts, lists, tensors) with every tensor on the CPU."""
    import torch

    if isinstance(obj, torch.Tensor):
        return obj.detach().cpu()
    if isinstance(obj, dict):
        return {k: _to_cpu(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_to_cpu(v) for v in obj)
    return obj


class Trainer:
    """One training run (new or resumed); :meth:`run` trains to the budget and saves.

    Args:
        robot: the Robot to train for.
        settings: validated TrainSettings.
        output: the model file to write (checkpoints and the final model).
        world: this process's World (device, rank).
        data: a shard directory to train from (None: draw on the fly).
        cache: with on-the-fly data, a directory to save the drawn shards in.
        resume: a model dict (tinode.modelfile.read_model_file) to continue.
        reuse: (path, model dict) of a model whose factors that are the same
            here (joints, condition, network, folding) are copied and held
            fixed, for a new run: only the other factors train. Teacher
            forcing trains every factor on true joints, so a factor learns
            the same alone as beside the others.
        progress: where status and log lines go (rank 0 only).
        start_flow: end with a distilled start flow (tinode.distill), as `tinode train` does
            unless told not to; None: a resumed run's own choice (none for a new run, or one
            stored before start flows were made at the end of training).
    """

    # Whether the run ends by tuning its raw integrator (a start flow's starts use the solver's own).
    tunes = True

    def __init__(self, robot, settings: TrainSettings, output: str | os.PathLike, world: World,
                 data: str | os.PathLike | None = None, cache: str | os.PathLike | None = None,
                 resume: dict | None = None, reuse: tuple | None = None, progress: Progress | None = None,
                 collision=None, start_flow: bool | None = None):
        import torch

        from .chainflow import ChainFlow, FlowInputs, configs_for
        from .factors import split
        from .folding import FlowSpace

        self.robot, self.world = robot, world
        # The robot's CollisionModel (or None), stored in the model file as it is.
        self.collision = collision
        self.output = Path(output)
        self.data = None if data is None else Path(data)
        self.progress = progress or Progress(enabled=world.main)
        if not world.main:
            self.progress.enabled = False
        device = world.device
        if device.type == "cuda":
            torch.set_float32_matmul_precision("high")

        if resume is not None:
            # Before anything is built from the resumed run's settings for this robot.
            self._check_robot(resume, "resume")
        self.space = FlowSpace.of(robot, settings.fold)
        factors = split(robot, settings.wrist_size, settings.arms, settings.wrist_condition, settings.wrist_point,
                        settings.reach_size)
        # The model file records the shift the run trains with, automatic or not.
        self.settings = settings = dataclasses.replace(settings, wrist_shift=settings.shift_for(robot, factors))
        torch.manual_seed(settings.seed)
        self.net = ChainFlow(factors, configs_for(robot, factors, settings.width, settings.depth,
                                                  settings.activation)).to(device)
        # Factors held fixed: copied from a reused model now, or recorded by the run being resumed.
        self.reused = self._reuse(*reuse) if reuse is not None else dict(
            (resume or {}).get("training", {}).get("reused") or {"from": None, "factors": []})
        self.trained = [k for k in range(len(factors)) if k not in self.reused["factors"]]
        if not self.trained:
            raise SettingError("reuse", f"{self.reused['from']} has every factor of this run; nothing is left "
                                        "to train")
        for k in self.reused["factors"]:
            self.net.nets[k].requires_grad_(False)
        self.params = self._trained_parameters(self.net)
        self.opt = torch.optim.AdamW(self.params, lr=settings.lr, weight_decay=settings.weight_decay)
        self.ema = None
        if settings.ema > 0:
            self.ema = copy.deepcopy(self.net).requires_grad_(False)
            self.ema_params = self._trained_parameters(self.ema)
        self.step, self.elapsed_prior, self.samples = 0, 0.0, 0
        self.history: list[dict] = []
        self.metrics: dict = {}
        # Loss since the last validation, kept in checkpoints so a resumed run's first
        # validation reports the same mean an uninterrupted one would.
        self.val_loss = RunningMean(world.device)
        # The main flow's clock stops when it has trained (the start flow keeps its own).
        self._main_done = False
        if resume is not None:
            self._restore(resume)
        stored_choice = ((resume or {}).get("training") or {}).get("start_flow") or {}
        if start_flow is None:
            start_flow = stored_choice.get("enabled", False)
        self.start_flow = bool(start_flow)
        if self.start_flow and settings.distill is not None:
            raise SettingError("distill", "a distillation is itself a start flow; train it without one "
                                          "(--no-start-flow)")
        # The start flow distilled from this main flow (its model-file entry), and the checkpoint of
        # an unfinished distillation of it, from a resumed file; None where the main flow has moved on.
        self.start_entry, self._start_resume = self._stored_start(resume)
        # Seconds of a time budget kept for the main flow's end (tinode.budget), priced when the run
        # starts; a resumed run keeps the price of the same budget, so its main flow ends where it did.
        self.end_s = self._stored_reserve(resume)
        # The StepCost of the inference network on the validation targets, timed on first use.
        self._step_cost = None
        # Wall-clock time (monotonic) by which a time budget's run ends, set when the main flow has trained.
        self._ends_at = None
        world.broadcast(self.net)
        if self.ema is not None:
            world.broadcast(self.ema)

        if settings.collision_free and (self.data is not None or settings.distill is not None):
            raise SettingError("collision_free", "filters freshly drawn configurations; not with --data or --distill")
        inputs = FlowInputs(robot, self.space, factors, settings.frame_noise, settings.wrist_shift)
        if settings.distill is not None:
            self.source = DistilledPairs(robot, inputs, self._distilled(settings.distill), settings.seed,
                                         settings.distill_pairs, settings.chunk, world, self.progress)
        elif self.data is not None:
            self.source = StoredSamples(robot, inputs, self.data, world, settings.seed)
        else:
            self.source = FreshSamples(robot, inputs, settings.seed, settings.chunk, world,
                                       None if cache is None else Path(cache), self._sampler())
        self.validation = Validation(robot, self.space, settings) if world.main else None
        self.gen = torch.Generator(device=device)
        self._t0 = time.monotonic()

    def _sampler(self):
        """What draws training configurations: uniform within the limits, or (``collision_free``) uniform
        among the configurations free of self-collision, by rejection."""
        if not self.settings.collision_free:
            return self.robot.uniform
        if self.collision is None:
            raise SettingError("collision_free", f"{self.robot.name} has no collision geometry (no <collision> "
                                                 "elements in its URDF)")
        from .collision import collision_set
        from .kernels.collision import min_distance

        cset, robot = collision_set(self.robot, self.collision).cset, self.robot

        def free(n: int, rng, dtype=np.float64):
            kept, have = [], 0
            for _ in range(FREE_DRAWS):
                q = robot.uniform(2 * n, rng)
                q = q[min_distance(cset, q) > 0]
                kept.append(q)
                have += len(q)
                if have >= n:
                    return np.concatenate(kept)[:n].astype(dtype)
            raise SettingError("collision_free", f"fewer than one in {2 * FREE_DRAWS} random configurations of "
                                                 f"{robot.name} is free of self-collision")
        return free

    # -- state -----------------------------------------------------------------------------------------

    def _stored_start(self, data: dict | None) -> tuple:
        """(start_flow entry, distillation checkpoint) of a resumed model dict that were made from
        the main flow as restored (the same step), else None for each."""
        if not data or not self.start_flow:
            return None, None
        entry, partial = data.get("start_flow"), (data.get("resume") or {}).get("start_flow")
        def ours(d):
            return d if isinstance(d, dict) and (d.get("training") or {}).get("teacher_step") == self.step else None
        return ours(entry), ours(partial)

    def _stored_reserve(self, data: dict | None) -> float | None:
        """The end's reserve a resumed model dict priced for this run's main budget, else None."""
        end = ((data or {}).get("training") or {}).get("end")
        if not isinstance(end, dict) or self.main_budget_s is None or end.get("budget_s") != self.main_budget_s:
            return None
        return float(end["reserve_s"])

    def _check_robot(self, data: dict, setting: str, where: str = "") -> None:
        """SettingError naming ``setting`` unless the model dict was trained for this robot and end effectors."""
        stored = data.get("robot", {})
        if stored.get("fingerprint") != self.robot.fingerprint:
            raise SettingError(setting, f"{where}the model was trained for robot {stored.get('name')!r} with end "
                                        f"effector(s) {', '.join(stored.get('ee_links', []))}, not this "
                                        f"{self.robot.name!r} with {', '.join(self.robot.ee_links)}")

    def _trained_parameters(self, net) -> list:
        """The parameters of the factors this run trains (the others stay as they are)."""
        return [p for k in self.trained for p in net.nets[k].parameters()]

    def _distilled(self, name: str):
        """The model a distillation learns from: loaded, and checked to be of the run's robot."""
        from .modelfile import load_model

        try:
            model = load_model(name)
        except TinodeError as exc:
            raise SettingError("distill", str(exc)) from None
        bot = model.robot
        self._check_robot({"robot": {"fingerprint": bot.fingerprint, "name": bot.name, "ee_links": bot.ee_links}},
                          "distill", f"{model.path}: ")
        return model

    def _reuse(self, path, data: dict) -> dict:
        """Copy the factors ``data`` (a model dict) shares with this run into its network; their record."""
        import torch

        from .modelfile import flow_description

        self._check_robot(data, "reuse", f"{path}: ")
        theirs, ours = data.get("flow") or {}, flow_description(self.net, self.robot, self.settings.fold)
        if bool(theirs.get("fold")) != ours["fold"]:
            raise SettingError("reuse", f"{path}: the model {'folds' if theirs.get('fold') else 'does not fold'} "
                                        f"wide joints and this run {'does' if ours['fold'] else 'does not'}; "
                                        "--fold must match")
        pairs = list(zip(theirs.get("factors", []), theirs.get("networks", [])))
        factors = []
        for k, mine in enumerate(zip(ours["factors"], ours["networks"])):
            if mine not in pairs:
                continue
            j = pairs.index(mine)
            prefix = f"nets.{j}."
            state = {name[len(prefix):]: torch.as_tensor(v) for name, v in data["weights"].items()
                     if name.startswith(prefix)}
            self.net.nets[k].load_state_dict(state)
            factors.append(k)
        if not factors:
            raise SettingError("reuse", f"{path}: none of its factors is the same as one of this run's (joints, "
                                        "condition and network must all match)")
        return {"from": str(path), "factors": factors}

    def _restore(self, data: dict) -> None:
        """Load weights, optimizer, EMA, counters and history from a model dict (of this robot: __init__ checked)."""
        if data.get("flow") != self.flow_description():
            raise SettingError("resume", f"the model's flow {data.get('flow', data.get('network'))} differs from "
                                         f"{self.flow_description()}")
        resume = data.get("resume")
        if not isinstance(resume, dict):
            raise SettingError("resume", "the model file has no resume state (an exported, inference-only "
                                         "copy?); resume from the training output instead")
        try:
            self.net.load_state_dict(resume["weights"])
            self.opt.load_state_dict(resume["optimizer"])
            if self.ema is not None:
                self.ema.load_state_dict(data["weights"])
            training = data["training"]
            self.step = int(training["step"])
            self.elapsed_prior = float(training["elapsed_s"])
            self.samples = int(training["samples"])
            self.history = list(training["history"])
            self.metrics = dict(data["metrics"])
            self.val_loss = RunningMean(self.world.device, *resume["val_loss"])
        except (KeyError, TypeError, ValueError, RuntimeError) as exc:
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise SettingError("resume", f"the model's resume state does not load ({first[:160]})") from None

    @property
    def elapsed(self) -> float:
        """Training wall time [s] of the main flow, earlier sessions included (the start flow's is its own)."""
        if self._main_done:
            return self.elapsed_prior
        return self.elapsed_prior + time.monotonic() - self._t0

    def _stop_clock(self) -> None:
        """The main flow has trained: its elapsed time stays as it is now."""
        if not self._main_done:
            self.elapsed_prior, self._main_done = self.elapsed, True

    @property
    def main_budget_s(self) -> float | None:
        """The main flow's share of a time budget [s], its end included: all of it, or all but the start
        flow's share; None without a time budget."""
        from .distill import START_FLOW_SHARE

        s = self.settings
        if s.time_s is None:
            return None
        return s.time_s * (1 - START_FLOW_SHARE) if self.start_flow else s.time_s

    @property
    def main_time_s(self) -> float | None:
        """The main flow's training time of a time budget [s]: its share less the end's reserve."""
        budget = self.main_budget_s
        return None if budget is None else budget - (self.end_s or 0.0)

    def time_left(self) -> float | None:
        """Seconds left of a time budget's run (the start flow's, once the main flow has ended); None
        without a time budget or before the main flow's end."""
        return None if self._ends_at is None else self._ends_at - time.monotonic()

    def _deadline(self, budget_s: float | None) -> float | None:
        """The monotonic time at which ``budget_s`` of main-flow clock will have passed (None: no budget)."""
        return None if budget_s is None else time.monotonic() + budget_s - self.elapsed

    def _step_costs(self):
        """The inference network's tinode.budget.StepCost on the validation targets (rank 0)."""
        from .chainflow import ChainSampler

        if self._step_cost is None:
            sampler = ChainSampler(self.robot, self.space, self.inference_net, backend="torch")
            self._step_cost = time_steps(sampler, self.validation.poses, self.validation.z)
        return self._step_cost

    def _price_end(self) -> None:
        """Keep the end's reserve from a time budget's main flow (rank 0, which validates and tunes)."""
        if self.main_budget_s is None or self.end_s is not None or not self.world.main:
            return
        tune = tuning_steps(len(self.net.factors)) if self.tunes else 0.0
        self.end_s = end_reserve(self.main_budget_s, self._step_costs(), len(self.validation.poses),
                                 validation_steps(self.settings), tune)

    @property
    def inference_net(self):
        """The network validation uses and the model file stores: the EMA copy when kept."""
        return self.ema if self.ema is not None else self.net

    def fraction(self) -> float:
        """How far through the budget the run is (>= 1: done)."""
        s = self.settings
        parts = []
        if s.steps is not None:
            parts.append(self.step / s.steps)
        if s.time_s is not None:
            parts.append(self.elapsed / self.main_time_s)
        return max(parts)

    def lr_at(self, fraction: float) -> float:
        """Learning rate at this step: linear warm-up, then cosine to lr * lr_floor by the budget's end."""
        s = self.settings
        warm = min(1.0, (self.step + 1) / s.warmup) if s.warmup > 0 else 1.0
        cosine = 0.5 * (1 + math.cos(math.pi * min(max(fraction, 0.0), 1.0)))
        return s.lr * warm * (s.lr_floor + (1 - s.lr_floor) * cosine)

    def flow_description(self) -> dict:
        from .modelfile import flow_description

        return flow_description(self.net, self.robot, self.settings.fold)

    def model_dict(self, with_resume: bool = True, finished: bool = False) -> dict:
        """The model file's dict at this point (see tinode.modelfile)."""
        import torch

        from .modelfile import FORMAT, VERSION

        out = {"format": FORMAT, "version": VERSION, "flow": self.flow_description(),
               "weights": _to_cpu(self.inference_net.state_dict()),
               "robot": {**self.robot.describe(), "fingerprint": self.robot.fingerprint},
               "training": {"settings": self.settings.to_dict(), "history": list(self.history),
                            "step": self.step, "elapsed_s": self.elapsed, "samples": self.samples,
                            "finished": finished, "world_size": self.world.size,
                            "device": self.world.device.type, "data": None if self.data is None else str(self.data),
                            "n_parameters": self.net.n_parameters(), "torch": str(torch.__version__),
                            "reused": dict(self.reused), "start_flow": self._start_choice(),
                            "end": None if self.end_s is None else {"budget_s": self.main_budget_s,
                                                                    "reserve_s": self.end_s}},
               "metrics": dict(self.metrics),
               "collision": {} if self.collision is None else self.collision.describe()}
        if self.start_entry is not None:
            out["start_flow"] = self.start_entry
        if with_resume:
            out["resume"] = {"weights": _to_cpu(self.net.state_dict()),
                             "optimizer": _to_cpu(self.opt.state_dict()), "val_loss": self.val_loss.state()}
        return out

    def _start_choice(self) -> dict:
        """What the model file records of the run's start flow: whether it makes one, and its share."""
        from .distill import START_FLOW_SHARE

        return {"enabled": self.start_flow, "share": START_FLOW_SHARE if self.start_flow else 0.0}

    def save(self, finished: bool = False, start=None, start_finished: bool = False) -> None:
        """Write the model file atomically (rank 0 only); ``start``: the start flow's run (a
        tinode.distill StartFlowTrainer) whose checkpoint, or when ``start_finished`` its
        entry, goes in too."""
        from .distill import start_flow_entry
        from .modelfile import save_model

        if not self.world.main:
            return
        data = self.model_dict(finished=finished)
        if start is not None and start_finished:
            data["start_flow"] = start_flow_entry(start, self.step)
        elif start is not None:
            partial = start.model_dict()
            partial["training"]["teacher_step"] = self.step
            data["resume"]["start_flow"] = partial
        save_model(self.output, data)

    # -- training --------------------------------------------------------------------------------------

    def loss(self, qn, cond, z=None):
        """The objective's scalar loss on (N, dof) normalized joints and per-factor (N, cond_dim) conditions
        (the trained factors' terms only); ``z``: (N, dof) latents paired with qn (a distillation's)."""
        s = self.settings
        if s.objective == "fm":
            return self.net.fm_loss(qn, cond, self.gen, s.time_sampling, self.trained, z)
        return self.net.ml_loss(qn, cond, self.trained, steps=s.ml_steps, method=s.ml_method, trace=s.trace,
                                generator=self.gen, probe=s.probe)

    def train_step(self, fraction: float):
        """One optimizer step; returns (detached loss, learning rate used)."""
        import torch

        s = self.settings
        lr = self.lr_at(fraction)
        for group in self.opt.param_groups:
            group["lr"] = lr
        self.gen.manual_seed(_seed(s.seed, self.world.rank, self.step))
        loss = self.loss(*self.source.batch(self.step, s.batch, self.gen))
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.world.average_gradients(self.params)
        if s.clip > 0:
            torch.nn.utils.clip_grad_norm_(self.params, s.clip)
        self.opt.step()
        if self.ema is not None:
            # Bias-corrected warm-up: early on the average follows the weights closely.
            decay = min(s.ema, (1 + self.step) / (10 + self.step))
            with torch.no_grad():
                torch._foreach_lerp_(self.ema_params, self.params, 1 - decay)
        self.step += 1
        self.samples += s.batch * self.world.size
        return loss.detach(), lr

    def validate(self, loss_mean: float | None) -> dict:
        """Run the validation (rank 0), append it to the history and make it the metrics."""
        raw = self.validation.run(self.inference_net)
        entry = {"step": self.step, "elapsed_s": self.elapsed, "samples": self.samples,
                 "lr": self.lr_at(self.fraction()), "loss": loss_mean, "raw": raw}
        self.history.append(entry)
        s = self.settings
        self.metrics = {"raw": raw, "step": self.step, "targets": s.val_targets, "val_seed": s.val_seed,
                        "integrator": f"{s.val_method}-{s.val_steps}", "ema": self.ema is not None,
                        "note": "raw network output clamped to the limits, no refinement; position error of "
                                "the worst end effector per sample [mm], full geodesic rotation angle [deg]"}
        loss_text = "" if loss_mean is None else f" loss {loss_mean:.4f}"
        self.progress.line(f"val step {self.step} {format_duration(self.elapsed)}{loss_text} | "
                           f"{format_raw(raw)}")
        return entry

    def tune_integrator(self, targets: int | None = None) -> None:
        """Measure the raw integrator per factor on the first ``targets`` validation targets (None: all;
        tinode.integration) into the metrics."""
        from .chainflow import ChainSampler
        from .integration import LATENT_STD, name, tune

        v = self.validation
        n = len(v.poses) if targets is None else targets
        sampler = ChainSampler(self.robot, self.space, self.inference_net, backend="torch")
        integrator, record = tune(sampler, v.poses[:n], np.float32(LATENT_STD) * v.z[:n])
        self.metrics["raw_integrator"] = {**record, "seed": self.settings.val_seed, "latent_std": LATENT_STD}
        start, chosen = record["untuned"], record["chosen"]
        fewer = f"; on {n} of {len(v.poses)} targets, what the time budget held" if n < len(v.poses) else ""
        self.progress.line(f"raw integrator {name(integrator)}: std {LATENT_STD:g}: {chosen['position_mm']:.1f} mm "
                           f"{chosen['rotation_deg']:.2f} deg (with {start['integrator']}: "
                           f"{start['position_mm']:.1f} mm {start['rotation_deg']:.2f} deg){fewer}")

    def _tune_targets(self, end_by: float | None, slowdown: float) -> int | None:
        """Validation targets the tuning takes to end by ``end_by`` (monotonic; None: all), its cost
        ``slowdown`` times the priced one."""
        if end_by is None:
            return None
        return tune_targets(end_by - time.monotonic(), self._step_costs().scaled(slowdown),
                            len(self.validation.poses), tuning_steps(len(self.net.factors)))

    def _final_validation(self, loss_mean: float | None) -> float:
        """The validation at the end of the main flow; returns how many times slower it ran than priced
        (1 without a time budget)."""
        t0 = time.perf_counter()
        self.validate(loss_mean)
        if self.main_budget_s is None:
            return 1.0
        priced = self._step_costs().seconds(validation_steps(self.settings), len(self.validation.poses))
        return (time.perf_counter() - t0) / max(priced, 1e-9)

    def _status(self, loss: float, rate: float, lr: float, fraction: float) -> str:
        s = self.settings
        budget = []
        if s.steps is not None:
            budget.append(f"step {self.step}/{s.steps}")
        else:
            budget.append(f"step {self.step}")
        budget.append(format_duration(self.elapsed) + (f"/{format_duration(s.time_s)}" if s.time_s else ""))
        return (f"{s.objective} {Progress.bar(fraction)} {' '.join(budget)} loss {loss:.4f} "
                f"{rate:.2f} steps/s {rate * s.batch * self.world.size:.0f} samples/s lr {lr:.2e}")

    def run(self) -> dict:
        """Train to the budget, validating and checkpointing at intervals; returns the final model dict.

        Raises:
            KeyboardInterrupt: after saving a checkpoint, on Ctrl-C or SIGTERM.
        """
        s = self.settings
        val_every = Every(s.val_every, "val_every", self.step)
        save_every = Every(s.checkpoint_every, "checkpoint_every", self.step)
        device = self.world.device
        window, since_val = RunningMean(device), self.val_loss
        window_start = (time.monotonic(), self.step)
        p = self.progress
        from .factors import describe, wrists

        split_text = " + ".join(str(len(f["joints"])) for f in describe(self.robot, self.net.factors))
        seen = [self.net.factors[k] for k in wrists(self.robot.chain, self.net.factors)]
        if seen:
            split_text += " (wrist{} {})".format("s" if len(seen) > 1 else "", ", ".join(
                "rotation" if f.rotation_only else f"pose, shifted {s.wrist_shift:g} m" for f in seen))
        folded = int(self.space.folded.sum())
        p.line(f"training {s.objective} for {self.robot.name} ({self.robot.dof} joints, "
               f"{', '.join(self.robot.ee_links)}): factors {split_text}"
               f"{f', {folded} joint(s) folded to one turn' if folded else ''}; width {s.width} x {s.depth} {s.activation}, "
               f"{self.net.n_parameters():,} parameters, batch {s.batch}"
               f"{f' x {self.world.size} ranks' if self.world.size > 1 else ''}, on {self.world.selected}"
               f"{f', resuming at step {self.step}' if self.step else ''}")
        if self.reused["factors"]:
            p.line(f"factor(s) {', '.join(str(k + 1) for k in self.reused['factors'])} copied from "
                   f"{self.reused['from']} and held fixed: only factor(s) {', '.join(str(k + 1) for k in self.trained)} "
                   "train")
        if s.distill is not None:
            p.line(f"distilling {s.distill}: {self.source.n:,} pairs of its latents and the joints its flow "
                   f"carries them to")
        if self.start_flow:
            from .distill import START_DEPTH, START_FLOW_SHARE, START_WIDTH

            share = f"the last {100 * START_FLOW_SHARE:.0f} % of the time" if s.time_s else "as many steps"
            p.line(f"then a start flow for the solver's refinement starts, distilled from this flow: width "
                   f"{START_WIDTH} x {START_DEPTH}, {share} (--no-start-flow: none)")
        self._price_end()
        with deferred_interrupt() as interrupted:
            while True:
                fraction, stop = self.world.agree(self.fraction(), interrupted())
                if stop or fraction >= 1:
                    break
                # The main flow moves on: a start flow stored for it as it was is stale.
                self.start_entry = self._start_resume = None
                loss, lr = self.train_step(fraction)
                window.add(loss)
                since_val.add(loss)
                if p.due():
                    now = time.monotonic()
                    rate = (self.step - window_start[1]) / max(now - window_start[0], 1e-9)
                    p.status(self._status(window.mean(), rate, lr, fraction))
                    window, window_start = RunningMean(device), (now, self.step)
                if self.world.main and val_every.due(self.step):
                    self.validate(since_val.mean())
                    since_val.reset()
                    val_every.mark(self.step)
                if save_every.due(self.step):
                    self.save()
                    save_every.mark(self.step)
            if stop:
                self.save()
                self.world.barrier()
                p.close()
                p.line(f"interrupted at step {self.step}: saved {self.output}; continue with "
                       f"--resume {self.output}")
                raise KeyboardInterrupt
        p.close()
        self._stop_clock()
        end_by, self._ends_at = self._deadline(self.main_budget_s), self._deadline(s.time_s)
        slowdown = 1.0
        if self.world.main and not (self.history and self.history[-1]["step"] == self.step):
            slowdown = self._final_validation(since_val.mean())
        if self.world.main and self.tunes and not ("raw_integrator" in self.metrics
                                                   and self.metrics.get("step") == self.step):
            self.tune_integrator(self._tune_targets(end_by, slowdown))
        if self.start_flow and self.start_entry is None:
            self._distill_start_flow()
        self.save(finished=True)
        self.world.barrier()
        start = ""
        if self.start_entry is not None:
            t = self.start_entry["training"]
            start = f" and a start flow of {t['step']} steps in {format_duration(t['elapsed_s'])}"
        p.line(f"done: {self.step} steps, {self.samples:,} samples in {format_duration(self.elapsed)}{start}; "
               f"saved {self.output}")
        return self.model_dict(with_resume=False, finished=True)

    def _distill_start_flow(self) -> None:
        """Distill the start flow from the main flow just trained (tinode.distill), the main flow
        saved first so that an interrupted distillation loses none of it."""
        from .distill import distill_start_flow

        self.save()
        self.world.barrier()
        self.progress.line(f"main flow done: {self.step} steps in {format_duration(self.elapsed)}; saved "
                           f"{self.output}")
        self.start_entry = distill_start_flow(self)


def train_model(robot, output: str | os.PathLike, *, steps: int | None = None, time_s: float | str | None = None,
                resume: str | os.PathLike | None = None, reuse: str | os.PathLike | None = None,
                data: str | os.PathLike | None = None, cache: str | os.PathLike | None = None,
                start_flow: bool | None = None, device: str | None = None, threads: int | None = None,
                ee=None, base: str | None = None, xacro_args: dict | None = None, **settings) -> IKModel:
    """Train a model for ``robot``, write it to ``output``, and return it as :func:`tinode.load_model` reads it.

    `tinode train` is this call (docs/training.md): progress goes to stderr, checkpoints are written
    atomically at intervals, at the end and on Ctrl-C or SIGTERM.

    Args:
        robot: a :class:`tinode.Robot`, or what :func:`tinode.load_robot` takes: a built-in name or a URDF,
            MJCF or xacro file (the relative mesh names of its collision geometry start beside the file;
            a Robot's, in the working directory).
        output: the .tinode file to write, in a folder that exists.
        steps: budget in optimizer steps. time_s: budget in wall-clock seconds, or a duration such as
            '20m' or '1h30m': the main flow's training, its final validation and integrator tuning, and
            the start flow, all within it (docs/training.md, "The budget"). A new run needs one or both
            and stops at whichever comes first; a resumed run keeps its own unless given a larger one.
        resume: a model file written by an earlier run (an unfinished one, or one to extend) to
            continue; its settings stay, only steps, time_s, val_every and checkpoint_every may change.
        reuse: for a new run, a model file whose factors that are the same here (joints, condition,
            network, folding) are copied and held fixed: only the other factors train.
        data: a folder of training shards (tinode.datasets) to train on instead of fresh samples.
        cache: with fresh samples, a folder to also write them into as shards.
        start_flow: end with a start flow distilled from the trained one, in the same file (None: yes
            for a new run unless it distills, a resumed run's own choice).
        device: 'auto', 'cpu', 'cuda' or 'cuda:N' (None: ``TINODE_ARCH``, else auto); under torchrun each
            rank takes its own GPU.
        threads: torch's CPU threads for this process (None: as they are).
        ee, base, xacro_args: :func:`tinode.load_robot`'s, for a robot given by name or file.
        **settings: :class:`tinode.settings.TrainSettings` fields, e.g. ``width=64, batch=512, seed=1,
            val_every='2m'``; one given as None is left as it is (the default, or the resumed run's).
    Returns:
        The trained :class:`tinode.IKModel` read back from ``output``.
    Raises:
        SettingError: the setting or argument named, e.g. one that is not a field of TrainSettings,
            a bad value, a setting that differs from the resumed run's.
        TinodeError: no budget, an unreadable robot, resume or reuse file, data folder.
        KeyboardInterrupt: on Ctrl-C or SIGTERM, after writing a checkpoint that ``resume`` continues.
    """
    from .modelfile import load_model, read_model_file
    from .robot import Robot, load_robot
    from .settings import parse_duration, settings_for_run

    fields = [f.name for f in dataclasses.fields(TrainSettings)]
    unknown = sorted(set(settings) - set(fields))
    if unknown:
        raise SettingError(unknown[0], f"is not a training setting; the settings are {', '.join(fields)}")
    given = {k: v for k, v in {**settings, "steps": steps, "time_s": time_s}.items() if v is not None}
    if "time_s" in given:
        given["time_s"] = parse_duration(given["time_s"])
    out = Path(output)
    if not out.parent.is_dir():
        raise SettingError("output", f"{output}: directory {out.parent} does not exist")
    if data is not None and cache is not None:
        raise SettingError("cache", "writes freshly drawn samples; it cannot be combined with data")
    if given.get("distill") is not None and (data is not None or cache is not None):
        raise SettingError("distill", f"trains on the model's samples; it cannot be combined with "
                                      f"{'data' if data is not None else 'cache'}")
    if threads is not None:
        import torch

        if threads < 1:
            raise SettingError("threads", f"must be at least 1, got {threads}")
        torch.set_num_threads(threads)
    if reuse is not None and resume is not None:
        raise SettingError("reuse", "a resumed run keeps the factors it reused; give reuse to a new run only")
    stored = read_model_file(resume) if resume is not None else None
    reused = read_model_file(reuse) if reuse is not None else None
    run = settings_for_run(given, stored)
    if start_flow is None and stored is None:
        # A new run ends with a start flow unless it is a distillation (itself one).
        start_flow = run.distill is None
    if isinstance(robot, Robot):
        if ee is not None or base is not None or xacro_args:
            raise SettingError("ee" if ee is not None else "base" if base is not None else "xacro_args",
                               "is for a robot given by name or file; a Robot has its own")
        bot, source = robot, None
    else:
        bot, source = load_robot(robot, ee=ee, base=base, xacro_args=xacro_args), str(robot)
    collision = _collision_model(bot, source, stored)
    world = World(device)
    try:
        Trainer(bot, run, out, world, data=data, cache=cache, resume=stored,
                reuse=None if reused is None else (reuse, reused), collision=collision, start_flow=start_flow).run()
    finally:
        world.close()
    return load_model(out)


def _collision_model(bot, source: str | None, stored: dict | None):
    """The robot's collision model for the model file: a resumed run's own, else built from the URDF's
    <collision> elements (None where it has none), said in one line; ``source``: the name or file the
    robot was loaded from (None: a Robot given as it is)."""
    from .collision import build_collision_model, collision_from_description

    if stored is not None and "collision" in stored:
        return collision_from_description(stored["collision"], "resume") if stored["collision"] else None
    if "<collision" not in bot.urdf_text:
        return None
    where = Path(source) if source is not None else None
    model = build_collision_model(bot, where=source or bot.name,
                                  base_dir=where.parent if where is not None and where.is_file() else None)
    if model is not None:
        Progress().line(f"collision model: {model.summary()}")
    return model
