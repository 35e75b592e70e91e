"""Collision-free IK beside the plain solve, judged by an independent checker (yourdfpy FK + coal).

Cases, each on targets that are FK of collision-free configurations (so a free
solution exists for every target), with the upstream URDFs' primitive geometry
(``--geometry``) on the built-in models:

- ``panda``: 1000 targets, one solution each: the plain solve (no check; the
  checker counts its solutions in collision) and the self-collision solve.
- ``tocabi``: TOCABI's two arms with the waist, the same.
- ``panda-scene``: a table under the base and two obstacles in the workspace
  (``SCENE``), targets free of both.

Every solution tinode calls free is checked by ``bench.collision_reference``
(all of them, not a subset); times are medians of ``--repeats`` calls after a
warm-up call (same seed, same work).

    python bench/collision.py [--quick] [--repeats R] [--panda-targets K] [--tocabi-targets K]
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402
from bench.collision_reference import Checker  # noqa: E402

UPSTREAM = Path(__file__).resolve().parent.parent.parent / "shared" / "robots" / "upstream"
# A table top 2 cm thick whose surface is the base's plane, a ball and a post in the Panda's workspace.
SCENE = {"box": [{"name": "table", "center": [0.3, 0.0, -0.02], "size": [1.6, 1.6, 0.04]}],
         "sphere": [{"name": "ball", "center": [0.45, 0.25, 0.45], "radius": 0.08}],
         "capsule": [{"name": "post", "a": [0.4, -0.35, 0.0], "b": [0.4, -0.35, 0.7], "radius": 0.04}]}


def _coal_scene(scene):
    """The scene's primitives as (coal shape, 4x4 pose) for the checker."""
    import coal

    from tinode.kernels.distance import BOX, CAPSULE, CYLINDER, SPHERE
    from tinode.pose import quat_to_matrix

    out = []
    for t, size, pose in zip(scene.types, scene.sizes, scene.poses):
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = quat_to_matrix(pose[3:]), pose[:3]
        shape = {SPHERE: lambda s: coal.Sphere(s[0]), CAPSULE: lambda s: coal.Capsule(s[0], 2 * s[1]),
                 BOX: lambda s: coal.Box(*(2 * s)), CYLINDER: lambda s: coal.Cylinder(s[0], 2 * s[1])}[int(t)](size)
        out.append((shape, T))
    return out


def _targets(solver, robot, k: int, rng, scene=None) -> np.ndarray:
    mode = "scene" if scene is not None else "self"
    kept = []
    while sum(len(q) for q in kept) < k:
        q = robot.uniform(20 * k, rng)
        kept.append(q[solver.clearance(q, mode, scene) > 0])
    return robot.fk(np.concatenate(kept)[:k]).reshape(k, -1)


def _case(name, model_name, urdf, k, repeats, rng, scene=None) -> dict:
    import tinode
    from tinode.scene import as_scene
    from tinode.solver import IKSolver

    model = tinode.load_model(model_name)
    robot = model.robot
    solver = IKSolver(model, geometry=str(urdf))
    scene_obj = as_scene(scene) if scene is not None else None
    targets = _targets(solver, robot, k, rng, scene_obj)
    mode = "scene" if scene_obj is not None else "self"
    plain = common.time_call(lambda: solver.solve(targets, n=1, seed=0, collision="none"), repeats)
    free = common.time_call(lambda: solver.solve(targets, n=1, seed=0, collision=mode, scene=scene_obj), repeats)
    pairs = [(solver.geometry.links[a], solver.geometry.links[b]) for a, b in solver.geometry.pairs]
    checker = Checker(urdf.read_text(), robot.joint_names, robot.base,
                      _coal_scene(scene_obj) if scene_obj is not None else ())
    compiled = solver.collision_check(mode, scene_obj)[1]
    # The (link, obstacle) pairs tinode checks: a link touching an obstacle in every configuration
    # (the base on its table) is left out by the rule, and said in the notes.
    n_robot = solver.geometry.n_geoms
    scene_pairs = sorted({(solver.geometry.links[solver.geometry.geom_link[a]], int(b) - n_robot)
                          for a, b in compiled.cset.pairs if b >= n_robot})

    def colliding(joints) -> np.ndarray:
        d = checker.pair_distances(joints, pairs).min(axis=1)
        if scene_obj is not None:
            d = np.minimum(d, checker.scene_distances(joints, scene_pairs))
        return d <= 0

    p_res, f_res = plain.result, free.result
    p_ok, f_ok = p_res.success[:, 0], f_res.success[:, 0]
    p_hit = colliding(p_res.joints[p_ok, 0])
    f_hit = colliding(f_res.joints[f_ok, 0])
    return {"case": name, "targets": k, "pairs": len(pairs) + len(scene_pairs),
            "plain_s": plain.median, "plain_exact": float(p_ok.mean()),
            "plain_colliding": float(p_hit.mean()) if len(p_hit) else 0.0,
            "free_s": free.median, "free_solved": float(f_ok.mean()), "free_reported_but_colliding": int(f_hit.sum()),
            "checked": int(f_ok.sum()), "starts_per_target": float(f_res.starts.mean()),
            "slowdown": free.median / plain.median, "free_per_s": float(f_ok.sum()) / free.median,
            "plain_first_s": plain.first, "free_first_s": free.first, "notes": list(solver.notes)}


def main() -> None:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--panda-targets", type=int, default=None)
    ap.add_argument("--tocabi-targets", type=int, default=None)
    args = ap.parse_args()
    panda_k = args.panda_targets or (20 if args.quick else 1000)
    tocabi_k = args.tocabi_targets or (10 if args.quick else 200)
    repeats = 1 if args.quick else args.repeats
    rng = np.random.default_rng(0)
    rows = [_case("panda", "panda", UPSTREAM / "panda_arm.urdf", panda_k, repeats, rng),
            _case("tocabi (both arms)", "tocabi", UPSTREAM / "dyros_tocabi.urdf", tocabi_k, repeats, rng),
            _case("panda + table, ball, post", "panda", UPSTREAM / "panda_arm.urdf", panda_k, repeats, rng, SCENE)]
    goals = [{"goal": "solutions reported free that the checker finds colliding (0)",
              "measured": sum(r["free_reported_but_colliding"] for r in rows),
              "met": all(r["free_reported_but_colliding"] == 0 for r in rows)},
             {"goal": "Panda targets with a free exact solution (>= 99 %)", "measured": 100 * rows[0]["free_solved"],
              "met": rows[0]["free_solved"] >= 0.99},
             {"goal": "TOCABI dual-arm targets with a free exact solution (>= 98 %)",
              "measured": 100 * rows[1]["free_solved"], "met": rows[1]["free_solved"] >= 0.98},
             {"goal": "Panda, free solve time / plain solve time (<= 2)", "measured": rows[0]["slowdown"],
              "met": rows[0]["slowdown"] <= 2},
             {"goal": "Panda, free exact solutions per second (moonshot 10,000)", "measured": rows[0]["free_per_s"],
              "met": rows[0]["free_per_s"] >= 10000},
             {"goal": "Panda with a scene: reachable free targets solved (>= 99 %)",
              "measured": 100 * rows[2]["free_solved"], "met": rows[2]["free_solved"] >= 0.99}]
    common.report("collision", args, rows,
                  ["case", "targets", "pairs", ("plain_s", "plain s"), ("plain_exact", "plain exact"),
                   ("plain_colliding", "plain colliding"), ("free_s", "free s"), ("free_solved", "free exact"),
                   ("free_reported_but_colliding", "free but colliding"), ("starts_per_target", "starts"),
                   "slowdown", ("free_per_s", "free/s")],
                  title="Collision-free IK, one solution per target (the checker: yourdfpy + coal)",
                  goals=goals, scene=SCENE)
    common.print_goals(goals)


if __name__ == "__main__":
    main()
