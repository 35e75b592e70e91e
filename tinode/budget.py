"""What a training run's time budget holds besides the training: the main flow's end, priced ahead.

A `tinode train --time T` run ends within T: the main flow trains, then
validates on its held-out targets and tunes its raw integrator on them
(:func:`tinode.integration.tune`), then distills its start flow
(:mod:`tinode.distill`). The end costs what integrating the network costs, and
a fixed-step integration costs the same whatever the weights, so it is priced
before training from the untrained network (:func:`time_steps`), kept from the
main flow's share of the budget (:func:`end_reserve`), and, when the end comes,
the tuning takes as many validation targets as fit the time left
(:func:`tune_targets`).

Costs are counted in steps of every factor: one network evaluation of each
factor on a batch of targets, whose time is :class:`StepCost`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .integration import CANDIDATES, DEFAULT, START, cost

# Most of the main flow's share of a time budget its end takes when tuning on every validation
# target would take more: the tuning then takes fewer targets.
END_SHARE = 0.1
# The fewest validation targets the integrator is tuned on (fewer would choose by noise); the end
# keeps the time they need past END_SHARE, up to all but MIN_MAIN_SHARE of the main flow's share.
MIN_TUNE_TARGETS = 100
MIN_MAIN_SHARE = 0.5
# Euler steps of each timed pass: enough to see a step's cost beyond the pass's fixed work.
PROBE_STEPS = 4


@dataclass(frozen=True)
class StepCost:
    """Seconds of one step of every factor on ``n`` targets: ``fixed + per_target * n`` (the fixed part, the
    dispatch of each layer, dominates small batches)."""

    fixed: float
    per_target: float

    def seconds(self, steps: float, n: int) -> float:
        """Seconds of ``steps`` steps of every factor on ``n`` targets."""
        return steps * (self.fixed + self.per_target * n)

    def scaled(self, factor: float) -> StepCost:
        """This cost ``factor`` times slower (a machine that got busier since it was timed)."""
        return StepCost(self.fixed * factor, self.per_target * factor)


def time_steps(sampler, poses: np.ndarray, z: np.ndarray, small: int = MIN_TUNE_TARGETS) -> StepCost:
    """The :class:`StepCost` of ``sampler`` (a tinode.chainflow.ChainSampler), timed on all of ``poses``
    ((M, n_ee, 7) targets, ``z`` their (M, dof) float32 latents) and on the first ``small`` of them."""
    sampler.sample(poses[:8], z[:8], 1, "euler")  # torch's first call allocates, outside the timing
    sizes = sorted({min(small, len(poses)), len(poses)})
    per_step = []
    for n in sizes:
        t0 = time.perf_counter()
        sampler.sample(poses[:n], z[:n], PROBE_STEPS, "euler")
        per_step.append((time.perf_counter() - t0) / PROBE_STEPS)
    if len(sizes) == 1:
        return StepCost(per_step[0], 0.0)
    per_target = max((per_step[1] - per_step[0]) / (sizes[1] - sizes[0]), 0.0)
    return StepCost(max(per_step[0] - per_target * sizes[0], 0.0), per_target)


def validation_steps(settings) -> float:
    """Steps of every factor in one validation of ``settings`` (a TrainSettings): each latent std's pass."""
    return len(settings.val_stds) * cost((settings.val_method, settings.val_steps), 1)


def tuning_steps(n_factors: int) -> float:
    """Steps of every factor :func:`tinode.integration.tune` takes for a flow of ``n_factors``: its
    untuned, start and final measurements and every candidate of every factor, the other factors
    counted at the search's start."""
    start = cost(START, 1)
    measured = cost(DEFAULT, 1) + 2 * start
    # A candidate of one factor beside the others at the start is (cost + (F - 1) start) / F steps of
    # every factor; F factors try each.
    searched = sum(cost(c, 1) + start * (n_factors - 1) for c in CANDIDATES)
    return measured + searched


def end_reserve(budget_s: float, step: StepCost, targets: int, val_steps: float, tune_steps: float) -> float:
    """Seconds kept at the end of the main flow's share of a time budget for its validation and tuning.

    What they take on all ``targets`` validation targets; past END_SHARE of ``budget_s``, that share or
    what the validation and MIN_TUNE_TARGETS of tuning take, whichever is more; never past
    1 - MIN_MAIN_SHARE of ``budget_s``. ``val_steps``, ``tune_steps``: their steps of every factor
    (:func:`validation_steps`, :func:`tuning_steps`; 0 for a run that does not tune).
    """
    def end(n: int) -> float:
        return step.seconds(val_steps, targets) + step.seconds(tune_steps, n)

    want = end(targets)
    if want > END_SHARE * budget_s:
        want = max(END_SHARE * budget_s, end(min(targets, MIN_TUNE_TARGETS)))
    return min(want, (1 - MIN_MAIN_SHARE) * budget_s)


def tune_targets(left_s: float, step: StepCost, targets: int, tune_steps: float) -> int:
    """How many of ``targets`` validation targets a tuning of ``tune_steps`` steps of every factor
    measures in ``left_s`` seconds: all that fit, at least MIN_TUNE_TARGETS (or all there are)."""
    floor = min(targets, MIN_TUNE_TARGETS)
    if step.per_target <= 0:
        return targets if step.seconds(tune_steps, targets) <= left_s else floor
    fits = (left_s / tune_steps - step.fixed) / step.per_target
    return int(min(targets, max(floor, fits)))
