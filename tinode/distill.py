"""The start flow a plain `tinode train` ends with: a small flow distilled from the one it just trained.

A refinement start only has to land in the right basin, and drawing starts from
the accurate flow is most of an exact solve's time (docs/models.md, "Start
flows"). The built-in models carry a small distilled start flow (`tinode train
--distill`, `tinode export --start-flow`); :func:`distill_start_flow` makes one
at the end of every training run, within its budget, and stores it in the same
model file, so a user's own robot solves at the built-in speed without a second
command (docs/training.md, "The start flow at the end of training").

The student is an ordinary distillation run (:class:`tinode.trainingdata.DistilledPairs`:
its teacher's latents and the joints its flow carries them to) of the shape
the shipped start flows have, whose checkpoints go into the model file itself,
under ``resume["start_flow"]``: an interrupted distillation resumes from there
(its pairs drawn again, the same ones), and the main flow it learns from, saved
before it began, is never lost.
"""

from __future__ import annotations

import dataclasses
import math
import time

from .errors import SettingError

# Share of a --time budget for the start flow (its pairs and its training): its steps cost a tenth
# of the main flow's, so it trains as many steps or more (docs/training.md, "The start flow at the end of training").
START_FLOW_SHARE = 0.2
# The shipped start flows' shape (docs/models.md, "Start flows").
START_WIDTH, START_DEPTH, START_REACH = 64, 3, "0"
# Pairs drawn from the main flow: --distill's default at most, a few thousand at least for a short run.
MAX_PAIRS, MIN_PAIRS = 131072, 4096
# Share of the start flow's time its pairs may take (the rest trains it).
PAIR_SHARE = 0.3
# Pairs drawn to time the main flow's sampling before the count is chosen.
PROBE_PAIRS = 256
# The main flow's steps a step budget gives the start flow (--steps without --time): as many.
STEP_RATIO = 1.0
# Warm-up steps at most: a short run's start flow takes a few hundred steps, too few for the main run's 200.
START_WARMUP = 50


class _Prefixed:
    """A Progress whose lines and status say they are the start flow's."""

    def __init__(self, inner, prefix: str = "start flow: "):
        self.inner, self.prefix = inner, prefix
        self.bar = inner.bar

    @property
    def enabled(self):
        return self.inner.enabled

    @enabled.setter
    def enabled(self, value):
        self.inner.enabled = value

    def due(self) -> bool:
        return self.inner.due()

    def status(self, text: str, force: bool = False) -> None:
        self.inner.status(self.prefix + text, force)

    def line(self, text: str) -> None:
        self.inner.line(self.prefix + text)

    def close(self) -> None:
        self.inner.close()


def teacher_model(trainer):
    """The IKModel of the flow a Trainer has just trained (its EMA weights, its metrics), in memory."""
    from .modelfile import IKModel, build_flow

    data = trainer.model_dict(with_resume=False)
    flow, space = build_flow(data, trainer.robot, str(trainer.output))
    return IKModel(robot=trainer.robot, flow=flow, space=space, path=trainer.output,
                   training=dict(data["training"]), metrics=dict(data["metrics"]))


def _student_class():
    from .train import Trainer

    class StartFlowTrainer(Trainer):
        """A distillation run of the main run's flow whose checkpoints go into the main run's model file."""

        def __init__(self, main, settings, resume=None):
            self.main, self._teacher = main, main._teacher
            super().__init__(main.robot, settings, main.output, main.world, resume=resume,
                             progress=_Prefixed(main.progress), collision=main.collision, start_flow=False)

        # Starts are drawn with the solver's start integrators (Euler-2, midpoint-2), not a raw one.
        tunes = False

        def _distilled(self, name: str):
            return self._teacher

        def save(self, finished: bool = False) -> None:
            self.main.save(start=self, start_finished=finished)

    return StartFlowTrainer


def student_settings(main, pairs: int):
    """The start flow's TrainSettings: the shipped start flows' shape, the main run's split otherwise,
    distilled from the main flow, its budget ``main``'s share."""
    from .settings import TrainSettings

    s = main.settings
    steps = None if s.steps is None else max(1, int(math.ceil(STEP_RATIO * s.steps)))
    time_s = None if s.time_s is None else START_FLOW_SHARE * s.time_s
    return TrainSettings(objective="fm", width=START_WIDTH, depth=START_DEPTH, activation=s.activation,
                         batch=s.batch if s.objective == "fm" else 0, lr=s.lr, lr_floor=s.lr_floor,
                         warmup=min(s.warmup, START_WARMUP), weight_decay=s.weight_decay,
                         clip=s.clip, ema=s.ema, steps=steps, time_s=time_s, seed=s.seed,
                         time_sampling=s.time_sampling if s.objective == "fm" else "uniform", chunk=s.chunk,
                         val_every=s.val_every, checkpoint_every=s.checkpoint_every, val_targets=s.val_targets,
                         val_seed=s.val_seed, val_steps=s.val_steps, val_method=s.val_method, val_stds=s.val_stds,
                         wrist=s.wrist, arms=s.arms, reach=START_REACH, fold=s.fold,
                         wrist_condition=s.wrist_condition, frame_noise=0.0, wrist_point=s.wrist_point,
                         distill=main.output.name, distill_pairs=int(pairs)).validate()


def pair_count(main, teacher, steps: int | None) -> int:
    """Pairs to draw, within [MIN_PAIRS, MAX_PAIRS]: what PAIR_SHARE of the start flow's time (its
    share of the budget, or less where the main flow's end left less of the run) draws at the main
    flow's measured sampling speed; without a time budget, as many as its ``steps`` batches hold
    (each pair seen about once)."""
    import numpy as np

    from .chainflow import ChainSampler
    from .solver import raw_integrator

    s = main.settings
    if s.time_s is None:
        return int(min(MAX_PAIRS, max(MIN_PAIRS, steps * s.batch)))
    robot = main.robot
    sampler = ChainSampler(robot, teacher.space, teacher.flow, backend="auto")
    method, steps = raw_integrator(teacher)
    rng = np.random.default_rng((s.seed, 1))
    pose = robot.fk(robot.uniform(PROBE_PAIRS, rng))
    z = rng.standard_normal((PROBE_PAIRS, robot.dof)).astype(np.float32)
    sampler.sample(pose[:8], z[:8], steps, method)  # compiles or loads the kernels, outside the timing
    t0 = time.perf_counter()
    sampler.sample(pose, z, steps, method)
    per_pair = (time.perf_counter() - t0) / PROBE_PAIRS
    fits = int(PAIR_SHARE * _start_flow_s(main) / max(per_pair, 1e-9))
    return int(min(MAX_PAIRS, max(MIN_PAIRS, fits)))


def _start_flow_s(main) -> float:
    """Seconds the start flow of ``main`` (a Trainer with a time budget, its main flow ended) has: its
    share, or what is left of the run where that is less."""
    return min(START_FLOW_SHARE * main.settings.time_s, main.time_left())


def distill_start_flow(main) -> dict:
    """Distill the start flow of a Trainer whose main flow has finished, into its model file.

    Resumes the distillation the file's ``resume["start_flow"]`` holds where it was made from
    the same main flow (``main._start_resume``), else starts one. Returns the model file's
    ``start_flow`` entry.

    Raises:
        KeyboardInterrupt: after saving the distillation's checkpoint, on Ctrl-C or SIGTERM.
    """
    if main.world.size > 1:
        # Rank 0 alone validated and tuned the main flow: every rank draws its pairs with its integrator.
        import torch.distributed as dist

        tuned = [main.metrics.get("raw_integrator")]
        dist.broadcast_object_list(tuned, src=0)
        if tuned[0] is not None:
            main.metrics["raw_integrator"] = tuned[0]
    main._teacher = teacher_model(main)
    stored = main._start_resume
    t0 = time.monotonic()
    if stored is not None:
        from .settings import TrainSettings

        settings = TrainSettings.from_dict(stored["training"]["settings"]).validate()
        main.progress.line(f"start flow: resuming its distillation at step {stored['training']['step']}")
    else:
        # Every rank draws rank 0's count (its clock chose it).
        steps = student_settings(main, MIN_PAIRS).steps
        pairs = int(main.world.agree(float(pair_count(main, main._teacher, steps)), False)[0])
        settings = student_settings(main, pairs)
    try:
        student = _student_class()(main, settings, resume=stored)
    except SettingError as exc:
        if stored is None:
            raise
        main.progress.line(f"start flow: its saved distillation does not resume ({exc}); starting it again")
        main._start_resume = None
        return distill_start_flow(main)
    except KeyboardInterrupt:
        # Drawing the pairs checks no signal; the main flow was saved before it began.
        main.progress.close()
        main.progress.line(f"interrupted while drawing the start flow's pairs: the main flow is saved in "
                           f"{main.output}; continue with --resume {main.output}")
        raise
    if stored is None and settings.time_s is not None:
        # The pairs came out of the start flow's time; the rest trains it.
        left = min(settings.time_s - (time.monotonic() - t0), main.time_left())
        student.settings = dataclasses.replace(student.settings, time_s=max(left, 0.25 * settings.time_s))
    student.run()
    return start_flow_entry(student, main.step)


def start_flow_entry(student, teacher_step: int) -> dict:
    """The model file's ``start_flow`` entry of a finished StartFlowTrainer (as `tinode export
    --start-flow` writes one, from a file), with the main flow's step it was distilled from."""
    data = student.model_dict(with_resume=False, finished=True)
    t = data["training"]
    return {"flow": data["flow"], "weights": data["weights"], "source": "tinode train (its end)",
            "training": {**{key: t.get(key) for key in ("settings", "step", "elapsed_s", "samples",
                                                         "n_parameters", "reused")},
                         "teacher_step": int(teacher_step), "history": t.get("history")},
            "metrics": {}}
