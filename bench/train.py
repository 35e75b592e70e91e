"""Training throughput and equal-time accuracy of the two objectives on Panda.

Part 1 (speed): steps/s and samples/s of flow matching (batch 4096) and
maximum likelihood (batch 1024: RK4 with 8 steps and a Hutchinson probe keeps
every stage's double-backward graph, about 4x the memory per sample of one fm
evaluation, so ml's default batch is a quarter of fm's) at widths 256, 512 and
1024, depth 4, timed on `Trainer.train_step` after warm-up steps (on-the-fly
data included).

Part 2 (accuracy, --minutes M > 0): each configuration trains for the same
wall time M with the default recipe (warm-up, cosine to the floor over the
time budget, EMA) and reports the raw Panda error of the final EMA weights on
the standard validation set (1000 held-out targets, RK4-8, one latent each): median position
[mm] and full-angle rotation [deg] at latent std 1.0 and 0.5.

    python bench/train.py --minutes 0          # speed only (about 2 minutes here)
    python bench/train.py                      # speed + 15 minutes per configuration (90 min)
    python bench/train.py --quick              # seconds: tiny widths, for the tests
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import parser, report  # noqa: E402

BATCH = {"fm": 4096, "ml": 1024}


def _trainer(robot, objective: str, width: int, batch: int, out: Path, **kw):
    from tinode.distributed import World
    from tinode.settings import TrainSettings
    from tinode.train import Trainer

    settings = TrainSettings(objective=objective, width=width, batch=batch, checkpoint_every="0", **kw)
    return Trainer(robot, settings.validate(), out, World("cpu"))


def speed(robot, objective: str, width: int, batch: int, steps: int, warmup: int, out: Path, **kw) -> dict:
    """Mean steps/s over ``steps`` optimizer steps after ``warmup`` untimed ones."""
    trainer = _trainer(robot, objective, width, batch, out, steps=10**9, val_targets=10, **kw)
    for _ in range(warmup):
        trainer.train_step(0.0)
    start = time.perf_counter()
    for _ in range(steps):
        trainer.train_step(0.0)
    rate = steps / (time.perf_counter() - start)
    return {"objective": objective, "width": width, "batch": batch, "parameters": trainer.net.n_parameters(),
            "steps_per_s": rate, "samples_per_s": rate * batch, "timed_steps": steps}


def accuracy(robot, objective: str, width: int, batch: int, seconds: float, out: Path, **kw) -> dict:
    """Train for ``seconds`` of wall time; the final raw error at each latent std."""
    from tinode.progress import Progress

    trainer = _trainer(robot, objective, width, batch, out, time_s=seconds, val_every="0",
                       warmup=min(500, max(1, int(seconds))), **kw)
    trainer.progress = Progress(enabled=False)
    # Every configuration trains for the same time: its end (validation, tuning) comes after, unpriced.
    trainer.end_s = 0.0
    trainer.run()
    row = {"objective": objective, "width": width, "batch": batch, "train_s": trainer.elapsed,
           "steps": trainer.step, "samples": trainer.samples}
    for raw in trainer.metrics["raw"]:
        tag = f"{raw['std']:g}"
        row[f"mm_std{tag}"] = raw["pos_mm"]["median"]
        row[f"mm_p90_std{tag}"] = raw["pos_mm"]["p90"]
        row[f"deg_std{tag}"] = raw["rot_deg"]["median"]
    return row


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=15.0,
                    help="wall time per configuration for the accuracy part (0: skip it)")
    ap.add_argument("--widths", type=int, nargs="+", default=[256, 512, 1024])
    ap.add_argument("--objectives", nargs="+", default=["fm", "ml"], choices=["fm", "ml"])
    ap.add_argument("--steps", type=int, default=None, help="timed steps per speed row (default 20 fm, 5 ml)")
    ap.add_argument("--threads", type=int, default=None, help="torch CPU threads (default: torch's)")
    args = ap.parse_args(argv)

    import torch

    from tinode import load_robot

    if args.threads:
        torch.set_num_threads(args.threads)
    robot = load_robot("panda")
    widths = [16, 32] if args.quick else args.widths
    minutes = 0.02 if args.quick else args.minutes
    batch = {"fm": 256, "ml": 64} if args.quick else BATCH
    small = {"chunk": 2048} if args.quick else {}
    speed_rows, accuracy_rows = [], []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "bench.tinode"
        for objective in args.objectives:
            steps = 2 if args.quick else args.steps or {"fm": 20, "ml": 5}[objective]
            for width in widths:
                row = speed(robot, objective, width, batch[objective], steps, 1 if args.quick else 3, out,
                            **small)
                print(f"speed {objective} w{width}: {row['steps_per_s']:.2f} steps/s", file=sys.stderr)
                speed_rows.append(row)
        if minutes > 0:
            for objective in args.objectives:
                for width in widths:
                    row = accuracy(robot, objective, width, batch[objective], 60 * minutes, out,
                                   val_targets=100 if args.quick else 1000, **small)
                    print(f"accuracy {objective} w{width}: {row['mm_std0.5']:.1f} mm at std 0.5",
                          file=sys.stderr)
                    accuracy_rows.append(row)
    rows = [{**r, "part": "speed"} for r in speed_rows] + [{**r, "part": "accuracy"} for r in accuracy_rows]
    columns = ["part", "objective", "width", "batch", "parameters", ("steps_per_s", "steps/s"),
               ("samples_per_s", "samples/s")]
    if accuracy_rows:
        columns += [("train_s", "train s"), "steps", ("mm_std1", "mm std 1"), ("deg_std1", "deg std 1"),
                    ("mm_std0.5", "mm std 0.5"), ("deg_std0.5", "deg std 0.5")]
    report("train", args, rows, columns,
           title=f"Panda training: speed{' and equal-time accuracy' if accuracy_rows else ''} "
                 f"(torch threads {torch.get_num_threads()})",
           minutes=minutes, threads=torch.get_num_threads())
    return 0


if __name__ == "__main__":
    sys.exit(main())
