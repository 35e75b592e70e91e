"""Equal-time training recipes: what makes the flow learn, per robot (issue: the flow learns every robot).

Each case x variant trains for the same wall time with one torch thread and
reports the raw error of the final EMA weights on the standard validation set
(1000 held-out targets, one latent each, the validation's integrator:
RK4-8 until 2026-12-17, Euler-32 since): median position [mm] and
full-angle rotation [deg] at latent std 1.0 and 0.5, and the 90th percentile of
the position error at std 0.5 (the far tail), with the steps it made.

Cases: ``panda``; ``tocabi-arm`` (TOCABI's left arm with the waist,
L_Wrist2_Link, 11 joints); ``arm7`` (examples/arm7_wide.urdf, four ±2 pi
joints, a spherical wrist); ``arm6`` (examples/arm6_offset.urdf, six joints
with a UR5's offsets: no redundancy, an offset wrist). Variants
(TrainSettings overrides): ``one-flow`` (one network over
all joints, no folding: the first-round recipe), ``factorized`` (the
defaults: chain split, folding, since 2026-12-16's study the wrist
point, since 2026-12-17's the automatic reach factor, since 2026-12-18 an
offset wrist that sees the pose, its frame shifted 5 % of the reach),
``rotation-wrist`` (the defaults before that: every wrist sees the rotation
alone), ``no-reach`` (the
defaults before the reach), ``no-wrist-point`` (the defaults before the wrist point
as well), ``unfolded`` (split, no folding),
``w512`` (factorized at width 512), ``logit-normal`` (factorized, fm times
drawn logit-normal), ``wrist-pose`` (wrist factors see the relative position
too, exact teacher forcing), ``wrist-pose-noise`` / ``wrist-pose-noise10``
(the same with frame noise 0.03 / 0.1 of each joint's half range),
``wrist-point`` (the factors above the wrists also see each target's wrist
point, tinode.factors.wrist_offsets), ``reach3`` (three joints above each
wrist a factor of their own, explicitly); these and the ones below keep
the rotation wrist of their time; ``wrist-shift`` (the defaults with the
wrist seeing the relative position, its frame shifted by 0.03 m in training:
``--wrist-condition pose --wrist-shift 0.03``). The variants below change one thing from
the defaults as they were before the wrist point became one, so they keep it
(and the reach) off: ``lr3e-3`` / ``lr3e-4`` (peak learning
rate, default 1e-3), ``batch1024`` / ``batch16384`` (default 4096),
``depth3`` / ``depth6`` (default 4), ``ema0.9999`` (default 0.999); then,
without the wrist point like the rows they are compared with, ``lr1e-2`` and
``lr3e-3-batch1024`` (both changes at once).
``--seeds`` repeats every row with other initialisation and data seeds, to
tell a recipe's effect from a seed's.

    python bench/recipe.py --cases tocabi-arm --variants one-flow factorized --minutes 10
    python bench/recipe.py --cases panda --variants factorized wrist-point --seeds 0 1 --minutes 10
    python bench/recipe.py --quick          # seconds, for the tests

The load average at the start of each row is recorded: rows made while other
jobs shared the two cores made fewer steps than a quiet machine would.
"""

from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

if __package__ in (None, ""):
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench.common import parser, report  # noqa: E402
from bench.train import accuracy  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
CASES = {
    "panda": ("panda", None),
    "tocabi-arm": ("tocabi", "L_Wrist2_Link"),
    "arm7": (str(REPO / "examples" / "arm7_wide.urdf"), None),
    "arm6": (str(REPO / "examples" / "arm6_offset.urdf"), None),
}
# The variants that change one thing from an earlier set of defaults keep the rest of those defaults.
BEFORE_AUTO_WRIST = {"wrist_condition": "rotation"}
BEFORE_REACH = {**BEFORE_AUTO_WRIST, "reach": "0"}
BEFORE_WRIST_POINT = {**BEFORE_REACH, "wrist_point": False}
VARIANTS = {
    "one-flow": {"wrist": "0", "fold": False},
    "factorized": {},
    "rotation-wrist": BEFORE_AUTO_WRIST,
    "no-reach": BEFORE_REACH,
    "unfolded": {**BEFORE_WRIST_POINT, "fold": False},
    "w512": {**BEFORE_WRIST_POINT, "width": 512},
    "logit-normal": {**BEFORE_WRIST_POINT, "time_sampling": "logit-normal"},
    "wrist-pose": {**BEFORE_WRIST_POINT, "wrist_condition": "pose", "wrist_shift": 0.0},
    "wrist-pose-noise": {**BEFORE_WRIST_POINT, "wrist_condition": "pose", "wrist_shift": 0.0, "frame_noise": 0.03},
    "wrist-pose-noise10": {**BEFORE_WRIST_POINT, "wrist_condition": "pose", "wrist_shift": 0.0, "frame_noise": 0.1},
    "wrist-point": {**BEFORE_REACH, "wrist_point": True},
    "no-wrist-point": BEFORE_WRIST_POINT,
    "reach3": {**BEFORE_AUTO_WRIST, "reach": "3"},
    "wrist-shift": {"wrist_condition": "pose", "wrist_shift": 0.03},
    "lr3e-3": {**BEFORE_WRIST_POINT, "lr": 3e-3},
    "lr3e-4": {**BEFORE_WRIST_POINT, "lr": 3e-4},
    "batch1024": {**BEFORE_WRIST_POINT, "batch": 1024},
    "batch16384": {**BEFORE_WRIST_POINT, "batch": 16384},
    "depth3": {**BEFORE_WRIST_POINT, "depth": 3},
    "depth6": {**BEFORE_WRIST_POINT, "depth": 6},
    "ema0.9999": {**BEFORE_WRIST_POINT, "ema": 0.9999},
    "lr1e-2": {**BEFORE_WRIST_POINT, "lr": 1e-2},
    "lr3e-3-batch1024": {**BEFORE_WRIST_POINT, "lr": 3e-3, "batch": 1024},
}


def main(argv=None) -> int:
    ap = parser(__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="wall time per row")
    ap.add_argument("--cases", nargs="+", default=list(CASES), choices=list(CASES))
    ap.add_argument("--variants", nargs="+", default=["one-flow", "factorized"], choices=list(VARIANTS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds; one row per seed")
    args = ap.parse_args(argv)

    import torch

    from tinode import load_robot
    from tinode.settings import TrainSettings

    torch.set_num_threads(1)
    seconds = 2.0 if args.quick else 60 * args.minutes
    small = {"chunk": 2048, "val_targets": 50, "batch": 256} if args.quick else {}
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for case in args.cases:
            source, ee = CASES[case]
            robot = load_robot(source, ee=ee)
            for variant in args.variants:
                for seed in args.seeds:
                    settings = {**VARIANTS[variant], **small, "seed": seed}
                    if args.quick:
                        settings["width"] = 16
                    width = settings.pop("width", TrainSettings.width)
                    batch = settings.pop("batch", TrainSettings().batch)
                    load = os.getloadavg()[0]
                    row = accuracy(robot, "fm", width, batch, seconds, Path(tmp) / "recipe.tinode", **settings)
                    row.update(case=case, variant=variant, seed=seed, load_at_start=round(load, 2))
                    print(f"{case} {variant} seed {seed}: {row['steps']} steps, {row['mm_std0.5']:.1f} mm "
                          f"{row['deg_std0.5']:.1f} deg at std 0.5", file=sys.stderr, flush=True)
                    rows.append(row)
    columns = ["case", "variant", "seed", "width", "steps", ("train_s", "train s"), ("load_at_start", "load"),
               ("mm_std1", "mm std 1"), ("deg_std1", "deg std 1"), ("mm_std0.5", "mm std 0.5"),
               ("deg_std0.5", "deg std 0.5"), ("mm_p90_std0.5", "mm p90 std 0.5")]
    report("recipe", args, rows, columns, title=f"Equal-time recipes, {seconds / 60:g} min each, one thread",
           minutes=seconds / 60)
    return 0


if __name__ == "__main__":
    sys.exit(main())
