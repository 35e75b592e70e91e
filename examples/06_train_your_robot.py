"""06: a model for your own robot: train a tiny flow on a URDF, then solve with it.

examples/arm6_offset.urdf is a 6-joint arm with a UR5's offsets. tinode.train_model
(what `tinode train` runs; progress goes to stderr) trains for 20 s with a small network:
far too short for good raw samples, yet the refinement still makes every solution exact,
since the flow only has to give it starts. A real run takes an hour or more and the
default network (docs/training.md).

Output:
    trained steps: 226                optimizer steps done in the 20 s budget, less the time kept
                                      for its validation and integrator tuning (depends on the machine)
    raw median pos err mm: 724.1      the flow alone, unrefined: barely trained
    exact rate: 1.000                 refined, 50 targets x 4 solutions
    targets solved: 1.000             share of targets with all 4 solutions exact
"""

import tempfile
from pathlib import Path

import numpy as np

import tinode

with tempfile.TemporaryDirectory() as tmp:
    model = tinode.train_model(                 # the trained model, read back from the file it wrote
        "examples/arm6_offset.urdf", Path(tmp) / "arm6.tinode",
        time_s=20,                              # wall-clock budget, the end of the run included
        threads=1,                              # leave the other cores alone
        width=64, batch=512,                    # small and quick (defaults: 256, 4096)
        val_targets=100,                        # a small validation set: its end-of-run checks are quick
        start_flow=False)                       # all 20 s for the one flow (no distilled start flow)

robot = model.robot                             # rebuilt from the URDF stored in the model file
targets = robot.fk(robot.uniform(50, np.random.default_rng(0))).reshape(50, 7)
solver = tinode.IKSolver(model)
raw = solver.solve(targets, n=4, seed=0, refine=False)
res = solver.solve(targets, n=4, seed=0)
print(f"trained steps: {model.training['step']}")
print(f"raw median pos err mm: {np.median(raw.pos_err_mm):.1f}")
print(f"exact rate: {res.exact_rate:.3f}")
print(f"targets solved: {res.targets_solved:.3f}")
