"""The raw integrator of each factor, measured on the model it is for.

A raw sample is only as good as the integration of the flow's ODE, and a
factorized flow's factors need different integrators: a wrist factor's
velocity field turns sharply where its branches part, so it may need many
more steps than the factor upstream of it, and past a point more steps make a
factor worse (the integrator that lands nearest the target is not the
converged one). So it is chosen by measuring, factor by factor, not by an
error estimate (docs/history.md, "Integrators per factor").

:func:`tune` measures it for a model: from :data:`START` for every factor,
for each factor in stage order, every candidate of :data:`CANDIDATES` with
the other factors at their current choice, keeping the cheapest within
:data:`SLACK` of the best score. Training
runs it at its end on its validation targets, `tinode tune` on targets drawn
from the training's validation seed (:func:`draw`); neither set is
`tinode eval`'s, so what eval reports is measured on targets the choice never
saw.

An integrator is a method of :data:`tinode.integrators.METHODS` (the registry
of methods and their tableaus) and a step count, each one value or one per
factor (:func:`per_factor`).
"""

from __future__ import annotations

import numpy as np

from .integrators import lookup
from .pose import pose_errors

# Every candidate costs at most 128 network evaluations per sample and factor.
CANDIDATES = (("euler", 8), ("euler", 16), ("euler", 32), ("euler", 64), ("euler", 128),
              ("midpoint", 8), ("midpoint", 16), ("midpoint", 32), ("rk4", 8), ("rk4", 16), ("rk4", 32))
# The integrator of a model that was never tuned.
DEFAULT = ("rk4", 8)
# Where the search begins: as cheap as DEFAULT and near the best for every factor measured, so
# each factor is judged with the others already close to theirs (from DEFAULT, TOCABI's left
# wrist, tuned while the right one still had RK4-8's error, kept Euler-32 where the right took 64).
START = ("euler", 32)
# A candidate within 2 % of the best score counts as good as the best; the cheapest such is kept.
SLACK = 0.02
TARGETS = 1000
LATENT_STD = 0.5


def per_factor(value, n_factors: int) -> tuple:
    """An integrator's steps or method as one value per factor: one value (every factor's) or a sequence of ``n_factors``."""
    if isinstance(value, (str, int, np.integer)):
        return (int(value) if isinstance(value, (int, np.integer)) else value,) * n_factors
    value = tuple(int(v) if isinstance(v, (int, np.integer)) else v for v in value)
    if len(value) != n_factors:
        raise ValueError(f"{len(value)} integrator values for {n_factors} factors")
    return value


def name(integrator: tuple) -> str:
    """'rk4-8' for one integrator of every factor, 'euler-32/euler-64' for one per factor."""
    method, steps = integrator
    if isinstance(method, str) and isinstance(steps, (int, np.integer)):
        return f"{method}-{int(steps)}"
    n = len(steps) if not isinstance(steps, (int, np.integer)) else len(method)
    return "/".join(f"{m}-{s}" for m, s in zip(per_factor(method, n), per_factor(steps, n)))


def cost(integrator: tuple, n_factors: int) -> int:
    """Network evaluations per sample, all factors together."""
    return sum(lookup(m).stages * s
               for m, s in zip(per_factor(integrator[0], n_factors), per_factor(integrator[1], n_factors)))


def search(measure, n_factors: int, candidates=CANDIDATES, slack: float = SLACK, progress=None):
    """The integrator per factor that ``measure`` scores best, cheapest among near-equals.

    Args:
        measure: callable((methods, steps) tuples of one value per factor) -> (position, rotation)
            error figures, lower better (medians [mm], [deg]).
        n_factors: how many factors; candidates: (method, steps) pairs to try for each.
        slack: a candidate within this fraction of the best score is as good as the best.
        progress: optional callable(str).
    Returns:
        (integrator, record): integrator as (methods, steps), tuples of one value per factor;
        record a JSON-ready dict of every measurement: 'untuned' (DEFAULT for every factor), 'start',
        'factors' (per factor what was tried and chosen) and 'chosen', each with its two figures.
    """
    say = progress or (lambda _msg: None)

    def as_integrator(choice):
        return tuple(m for m, _ in choice), tuple(s for _, s in choice)

    def figures(integrator, err):
        return {"integrator": name(integrator), "position_mm": err[0], "rotation_deg": err[1]}

    untuned = as_integrator([DEFAULT] * n_factors)
    current = [START] * n_factors
    start = measure(as_integrator(current))
    # Each figure relative to where the search starts, so millimetres and degrees weigh alike.
    scale = [max(v, 1e-9) for v in start]

    def score(err):
        return sum(e / s for e, s in zip(err, scale))

    record = {"untuned": figures(untuned, measure(untuned)), "start": figures(as_integrator(current), start),
              "factors": []}
    for i in range(n_factors):
        tried = []
        for c in candidates:
            trial = current[:i] + [c] + current[i + 1:]
            err = measure(as_integrator(trial))
            tried.append((c, err, score(err)))
        best = min(t[2] for t in tried)
        good = [t for t in tried if t[2] <= best * (1 + slack)]
        chosen = min(good, key=lambda t: (cost(t[0], 1), t[2]))
        current[i] = chosen[0]
        say(f"factor {i + 1} of {n_factors}: {chosen[0][0]}-{chosen[0][1]} "
            f"({chosen[1][0]:.2f} mm, {chosen[1][1]:.2f} deg)")
        record["factors"].append({"chosen": f"{chosen[0][0]}-{chosen[0][1]}",
                                  "tried": [{"integrator": f"{c[0]}-{c[1]}", "position_mm": e[0], "rotation_deg": e[1]}
                                            for c, e, _ in tried]})
    integrator = as_integrator(current)
    record["chosen"] = figures(integrator, measure(integrator))
    return integrator, record


def measure_on(sampler, robot, poses: np.ndarray, z: np.ndarray):
    """A ``measure`` for :func:`search`: median raw errors of ``sampler`` on ``poses`` from latents ``z``.

    Args:
        sampler: a ChainSampler; robot: its Robot.
        poses: (M, n_ee, 7) targets; z: (M, dof) float32 latents (already scaled by the latent std).
    Returns:
        callable(integrator) -> (position [mm], rotation [deg]): each end effector's median, the mean
        over end effectors (NODE IK's figure for two arms). Not the worse arm's: a factor that serves one
        arm would then count only where that arm is the worse, and the other arm's factor would hide it.
    """
    def measure(integrator):
        q = sampler.sample(poses, z, steps=integrator[1], method=integrator[0])
        pos, rot = pose_errors(poses, robot.fk(q))
        return float(np.median(pos, axis=0).mean()), float(np.median(rot, axis=0).mean())

    return measure


def draw(robot, targets: int = TARGETS, seed: int = 20261212, latent_std: float = LATENT_STD):
    """(poses, z) to tune on: (targets, n_ee, 7) FK of uniform configurations and (targets, dof) float32 latents, from ``seed``."""
    rng = np.random.default_rng(seed)
    poses = robot.fk(robot.uniform(targets, rng))
    return poses, (rng.standard_normal((targets, robot.dof)) * latent_std).astype(np.float32)


def tune(sampler, poses: np.ndarray, z: np.ndarray, progress=None) -> tuple[tuple, dict]:
    """The raw integrator per factor for ``sampler``'s flow, measured on ``poses`` from latents ``z``.

    Args:
        sampler: a ChainSampler (any backend).
        poses: (M, n_ee, 7) targets; z: (M, dof) float32 latents, already scaled (e.g. :func:`draw`).
        progress: optional callable(str).
    Returns:
        (integrator, record) as :func:`search`; the record, what the model file stores as
        ``metrics.raw_integrator``, also holds the chosen ``method`` and ``steps`` lists and the target count.
    """
    integrator, record = search(measure_on(sampler, sampler.robot, poses, z), len(sampler.flow.factors),
                                progress=progress)
    return integrator, {**record, "targets": len(poses), "method": list(integrator[0]), "steps": list(integrator[1])}
