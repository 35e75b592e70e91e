"""Other IK solvers behind one interface, one target set, and one independent judge.

Each adapter wraps one installed alternative (the ``bench`` extra installs them):

- ``trac-ik``: TRAC-IK through pytracik (KDL Newton and SQP racing; Speed mode,
  5 ms timeout, epsilon 1e-5, joint limits set explicitly);
- ``klampt``: Klamp't's Newton-Raphson IKSolver, restarted from random configurations;
- ``pytorch-kinematics``: its batched PseudoInverseIK, every target and every
  attempt in one call;
- ``pinocchio``: damped least squares written with pinocchio's kinematics
  (frame placement, log6, frame Jacobian), restarted from random configurations.

All share ``solve(targets (k, 7), n_per_target, rng) -> Solutions`` with joints
(k, n, dof) in the robot's joint order, the solver's own found flags and the
wall time. The adapters only report; :class:`Checker` decides which answers are
exact, using yourdfpy's FK (not tinode's kernel) and the URDF's limits as yourdfpy
reads them: position <= 0.1 mm, full geodesic rotation angle <= 0.1 deg, every
joint within its limits.

    python bench/alternatives.py [--quick] [--targets K] [--per-target N] [--json PATH]
"""

from __future__ import annotations

import contextlib
import os
import sys
import tempfile
import time
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path

import numpy as np

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402

POS_MM = 0.1
ROT_DEG = 0.1
# Joint values a solver clamps to a limit may land a few ulps outside it.
LIMIT_TOL = 1e-9


@dataclass
class Solutions:
    """What one solver returned for k targets, n attempts each.

    Attributes:
        solver: adapter name.
        joints: (k, n, dof) joint values [rad, m] in the robot's joint order;
            NaN where the solver returned nothing.
        found: (k, n) bool, the solver's own claim of success.
        wall_s: wall-clock seconds of the whole solve.
    """

    solver: str
    joints: np.ndarray
    found: np.ndarray
    wall_s: float


@dataclass
class Verdict:
    """The independent check of (k, n) answers: errors, limits, and the exact flags."""

    pos_mm: np.ndarray
    rot_deg: np.ndarray
    within_limits: np.ndarray
    exact: np.ndarray

    @property
    def exact_rate(self) -> float:
        return float(self.exact.mean()) if self.exact.size else 0.0


class Checker:
    """Judges IK answers by yourdfpy's FK and the URDF's joint limits, as yourdfpy parses them.

    Args:
        robot: a tinode Robot (its URDF text, base, end effectors and joint names are used).
        pos_mm, rot_deg: success thresholds (DESIGN.md defaults).
    """

    def __init__(self, robot, pos_mm: float = POS_MM, rot_deg: float = ROT_DEG):
        self.urdf = common.load_yourdfpy(robot.urdf_text)
        self.joint_names = list(robot.joint_names)
        self.ee_links, self.base = list(robot.ee_links), robot.base
        joints = {j.name: j for j in self.urdf.robot.joints}
        self.lower = np.array([_limit(joints[n], "lower") for n in self.joint_names])
        self.upper = np.array([_limit(joints[n], "upper") for n in self.joint_names])
        self.pos_mm, self.rot_deg = pos_mm, rot_deg

    def check(self, targets: np.ndarray, joints: np.ndarray, bounds=None) -> Verdict:
        """Verdict on (k, n, dof) ``joints`` for (k, 7 * n_ee) ``targets`` (x, y, z, qw, qx, qy, qz
        per end effector); errors are the worst over end effectors, and with (6,) ``bounds``
        (tinode's partial poses) those beyond the bounds."""
        from tinode.pose import bounded_errors, matrix_to_quat, pose_errors

        joints = np.asarray(joints, dtype=np.float64)
        k, n, dof = joints.shape
        targets = np.asarray(targets, dtype=np.float64).reshape(k, len(self.ee_links), 7)
        flat = joints.reshape(k * n, dof)
        finite = np.all(np.isfinite(flat), axis=1)
        pos = np.full(k * n, np.inf)
        rot = np.full(k * n, np.inf)
        if finite.any():
            goals = np.repeat(targets, n, axis=0)[finite]
            pos[finite], rot[finite] = 0.0, 0.0
            for e, ee in enumerate(self.ee_links):
                T = common.yourdfpy_transforms(self.urdf, self.joint_names, flat[finite], ee, self.base)
                reached = np.concatenate([T[:, :3, 3], matrix_to_quat(T[:, :3, :3])], axis=1)
                p, r = (pose_errors(goals[:, e], reached) if bounds is None
                        else bounded_errors(goals[:, e], reached, np.asarray(bounds, dtype=np.float64)))
                pos[finite], rot[finite] = np.maximum(pos[finite], p), np.maximum(rot[finite], r)
        within = finite & np.all((flat >= self.lower - LIMIT_TOL) & (flat <= self.upper + LIMIT_TOL), axis=1)
        exact = within & (pos <= self.pos_mm) & (rot <= self.rot_deg)
        return Verdict(pos.reshape(k, n), rot.reshape(k, n), within.reshape(k, n), exact.reshape(k, n))


def _limit(joint, side: str) -> float:
    if joint.type == "continuous":
        return -np.pi if side == "lower" else np.pi
    return float(getattr(joint.limit, side))


def make_targets(robot, k: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Reachable targets: FK of ``k`` seeded uniform configurations.

    Returns:
        targets (k, 7) x, y, z, qw, qx, qy, qz and the configurations (k, dof) that reach them.
    """
    q = robot.uniform(k, np.random.default_rng(seed))
    return robot.fk(q)[:, 0], q


def _version(dist: str) -> str | None:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return None


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level writes to fd 1 (Klamp't prints while it loads a robot)."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


class Adapter:
    """Base of the solver adapters: the robot, its limits, and the solve loop shape.

    Subclasses set ``name``, ``package`` (the distribution to report the version
    of) and ``module`` (what must import), and implement ``_solve``.
    """

    name = ""
    package = ""
    module = ""

    def __init__(self, robot):
        if robot.n_ee != 1:
            raise ValueError(f"{self.name}: one end effector only")
        self.robot = robot
        self.lower, self.upper = robot.lower.copy(), robot.upper.copy()

    @property
    def version(self) -> str | None:
        return _version(self.package)

    def options(self) -> dict:
        """The settings this adapter runs with (recorded beside its results)."""
        return {}

    def solve(self, targets: np.ndarray, n_per_target: int, rng: np.random.Generator) -> Solutions:
        """Up to ``n_per_target`` IK answers for each of (k, 7) ``targets``.

        Args:
            targets: (k, 7) poses x, y, z [m], qw, qx, qy, qz in the base frame.
            n_per_target: attempts per target, each from its own random start.
            rng: source of the random starts (uniform within the limits).
        Returns:
            Solutions with joints (k, n, dof), found (k, n) and the wall time.
        """
        targets = np.asarray(targets, dtype=np.float64)
        k = targets.shape[0]
        joints = np.full((k, n_per_target, self.robot.dof), np.nan)
        found = np.zeros((k, n_per_target), dtype=bool)
        start = time.perf_counter()
        self._solve(targets, joints, found, rng)
        return Solutions(self.name, joints, found, time.perf_counter() - start)

    def _solve(self, targets, joints, found, rng) -> None:
        raise NotImplementedError

    def _random_start(self, rng) -> np.ndarray:
        return self.lower + (self.upper - self.lower) * rng.random(self.robot.dof)


class TracIK(Adapter):
    """TRAC-IK (pytracik): one call per attempt from a random start, TRAC-IK's own restarts inside.

    pytracik reads the limits as float32 (-2.8973 -> -2.8973000049...), a few
    nanoradians off the URDF's and some of them wider, so they are set
    explicitly from the robot.
    """

    name, package, module = "trac-ik", "pytracik", "pytracik"

    def __init__(self, robot, timeout_s: float = 0.005, epsilon: float = 1e-5, solve_type: str = "Speed"):
        super().__init__(robot)
        import pytracik

        self._ik = pytracik.ik
        self.timeout_s, self.epsilon, self.solve_type = timeout_s, epsilon, solve_type
        self.solver = pytracik.TRAC_IK(robot.base, robot.ee_links[0], robot.urdf_text, timeout_s, epsilon,
                                       getattr(pytracik.SolveType, solve_type))
        if pytracik.get_num_joints(self.solver) != robot.dof:
            raise ValueError(f"{self.name}: chain has {pytracik.get_num_joints(self.solver)} joints, "
                             f"robot has {robot.dof}")
        pytracik.set_joint_limits(self.solver, self.lower.tolist(), self.upper.tolist())

    def options(self) -> dict:
        return {"timeout_s": self.timeout_s, "epsilon": self.epsilon, "solve_type": self.solve_type}

    def solve_from(self, target: np.ndarray, start: np.ndarray) -> tuple[bool, np.ndarray]:
        """One TRAC-IK call for one (7,) target from ``start`` (dof,): (found, joints (dof,))."""
        x, y, z, qw, qx, qy, qz = target
        # Returns [status, q...]; a negative status means no solution (q is then junk).
        out = self._ik(self.solver, np.asarray(start, dtype=np.float64), x, y, z, qx, qy, qz, qw)
        return out[0] >= 0, np.asarray(out[1:], dtype=np.float64)

    def _solve(self, targets, joints, found, rng):
        for t, target in enumerate(targets):
            for a in range(joints.shape[1]):
                found[t, a], joints[t, a] = self.solve_from(target, self._random_start(rng))


class Klampt(Adapter):
    """Klamp't IKSolver (Newton-Raphson, limits enforced), restarted from random configurations."""

    name, package, module = "klampt", "klampt", "klampt"

    def __init__(self, robot, iters: int = 100, tol: float = 1e-7, restarts: int = 100):
        super().__init__(robot)
        from klampt import WorldModel

        self.iters, self.tol, self.restarts = iters, tol, restarts
        self.world = WorldModel()
        with tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / f"{robot.name}.urdf"
            path.write_text(robot.urdf_text, encoding="utf-8")
            with _quiet_stdout():
                ok = self.world.loadRobot(str(path))
        if not ok:
            raise ValueError(f"{self.name}: Klamp't could not load the URDF")
        self.model = self.world.robot(0)
        child = {j.name: j.child for j in common.load_yourdfpy(robot.urdf_text).robot.joints}
        # Klamp't has one DOF per link; a joint moves its child link.
        self.dofs = [self.model.link(child[name]).getIndex() for name in robot.joint_names]
        self.ee_link = self.model.link(robot.ee_links[0])
        self.base_link = self.model.link(robot.base)

    def options(self) -> dict:
        return {"iters": self.iters, "tol": self.tol, "restarts": self.restarts}

    def _solve(self, targets, joints, found, rng):
        from klampt import IKSolver
        from klampt.math import so3
        from klampt.model import ik
        from tinode.pose import quat_to_matrix

        config = self.model.getConfig()
        # No active joint lies above the base, so its world transform is fixed.
        base_R, base_t = self.base_link.getTransform()
        for t, target in enumerate(targets):
            R = so3.mul(base_R, so3.from_matrix(quat_to_matrix(target[3:7])))
            p = [a + b for a, b in zip(so3.apply(base_R, target[:3].tolist()), base_t)]
            objective = ik.objective(self.ee_link, R=R, t=p)
            solver = IKSolver(self.model)
            solver.add(objective)
            solver.setActiveDofs(self.dofs)
            solver.setMaxIters(self.iters)
            solver.setTolerance(self.tol)
            for a in range(joints.shape[1]):
                for _ in range(1 + self.restarts):
                    for d, v in zip(self.dofs, self._random_start(rng)):
                        config[d] = v
                    self.model.setConfig(config)
                    if solver.solve():
                        found[t, a] = True
                        break
                joints[t, a] = np.asarray(self.model.getConfig())[self.dofs]


class PyTorchKinematics(Adapter):
    """pytorch-kinematics PseudoInverseIK: all targets x attempts in one batched call (float64, CPU).

    Its own joint-limit handling is on (wrap revolute joints by 2 pi, clamp,
    refine): without it most converged answers lie outside the limits. Torch
    keeps its own thread count by default, as tinode's benchmarks do; while
    this 2-core machine was shared with other work, two threads made the same
    solve 10-25x slower than one (5-11 s against 0.4 s for 500 attempts), so
    pass ``torch_threads=1`` on a busy machine.
    """

    name, package, module = "pytorch-kinematics", "pytorch-kinematics", "pytorch_kinematics"

    def __init__(self, robot, max_iterations: int = 50, lr: float = 0.5, pos_tol_m: float = 1e-5,
                 rot_tol_rad: float = 1e-4, torch_threads: int | None = None):
        super().__init__(robot)
        import pytorch_kinematics as pk
        import torch

        self.max_iterations, self.lr, self.torch_threads = max_iterations, lr, torch_threads
        self.pos_tol_m, self.rot_tol_rad = pos_tol_m, rot_tol_rad
        self.chain = pk.build_serial_chain_from_urdf(robot.urdf_text.encode(), robot.ee_links[0],
                                                     robot.base).to(dtype=torch.float64)
        names = self.chain.get_joint_parameter_names()
        self.cols = [names.index(n) for n in robot.joint_names]
        # The chain parses its limits in float32 (3.7525 -> 3.75250006) and keeps
        # them through .to(float64), so answers clamped to them can land outside
        # the URDF's limits: set them from the robot.
        inv = np.argsort(self.cols)
        self.chain.low = torch.as_tensor(self.lower[inv])
        self.chain.high = torch.as_tensor(self.upper[inv])

    def options(self) -> dict:
        return {"max_iterations": self.max_iterations, "lr": self.lr, "pos_tol_m": self.pos_tol_m,
                "rot_tol_rad": self.rot_tol_rad, "torch_threads": self.torch_threads}

    def _solve(self, targets, joints, found, rng):
        import pytorch_kinematics as pk
        import torch

        k, n, dof = joints.shape
        # One set of n starts shared by every target: the solver takes (n, dof) retry configs.
        starts = self.lower + (self.upper - self.lower) * rng.random((n, dof))
        inv = np.argsort(self.cols)
        solver = pk.PseudoInverseIK(
            self.chain, pos_tolerance=self.pos_tol_m, rot_tolerance=self.rot_tol_rad,
            retry_configs=torch.as_tensor(starts[:, inv]),
            joint_limits=torch.as_tensor(np.stack([self.lower, self.upper], 1)[inv]),
            max_iterations=self.max_iterations, lr=self.lr, early_stopping_any_converged=False,
            early_stopping_no_improvement=None)
        goal = pk.Transform3d(pos=torch.as_tensor(targets[:, :3]), rot=torch.as_tensor(targets[:, 3:7]),
                              dtype=torch.float64)
        threads = torch.get_num_threads()
        if self.torch_threads:
            torch.set_num_threads(self.torch_threads)
        try:
            with torch.no_grad():
                sol = solver.solve(goal)
        finally:
            torch.set_num_threads(threads)
        joints[:] = sol.solutions.numpy()[:, :, self.cols]
        found[:] = sol.converged.numpy()


class Pinocchio(Adapter):
    """Damped least squares on pinocchio's kinematics, restarted from random configurations.

    Each iteration: error e = log6(T_target^-1 T(q)) in the end-effector frame,
    Jacobian Jlog6 · J_local, step dq = -J^T (J J^T + damping I)^-1 e, clamp to the limits.
    """

    name, package, module = "pinocchio", "pin", "pinocchio"

    def __init__(self, robot, iters: int = 30, damping: float = 1e-6, tol: float = 1e-8,
                 restarts: int = 50):
        super().__init__(robot)
        import pinocchio as pin

        self.iters, self.damping, self.tol, self.restarts = iters, damping, tol, restarts
        self.model = pin.buildModelFromXML(robot.urdf_text)
        self.data = self.model.createData()
        if self.model.nq != robot.dof:
            raise ValueError(f"{self.name}: the model has {self.model.nq} joint values, robot {robot.dof}; "
                             "the adapter needs every movable joint to be active")
        self.idx = [self.model.joints[self.model.getJointId(n)].idx_q for n in robot.joint_names]
        self.frame = self.model.getFrameId(robot.ee_links[0])
        self.base_frame = self.model.getFrameId(robot.base)

    def options(self) -> dict:
        return {"iters": self.iters, "damping": self.damping, "tol": self.tol, "restarts": self.restarts}

    def _solve(self, targets, joints, found, rng):
        import pinocchio as pin
        from tinode.pose import quat_to_matrix

        model, data = self.model, self.data
        lo = np.empty(model.nq)
        hi = np.empty(model.nq)
        lo[self.idx], hi[self.idx] = self.lower, self.upper
        pin.framesForwardKinematics(model, data, pin.neutral(model))
        world_base = data.oMf[self.base_frame].copy()  # fixed: no active joint lies above the base
        eye = self.damping * np.eye(6)
        for t, target in enumerate(targets):
            goal = world_base * pin.SE3(quat_to_matrix(target[3:7]), target[:3].copy())
            for a in range(joints.shape[1]):
                for _ in range(1 + self.restarts):
                    q = np.empty(model.nq)
                    q[self.idx] = self._random_start(rng)
                    ok = False
                    for _ in range(self.iters):
                        pin.computeJointJacobians(model, data, q)
                        pin.updateFramePlacement(model, data, self.frame)
                        err_frame = goal.actInv(data.oMf[self.frame])
                        err = pin.log6(err_frame).vector
                        if err @ err < self.tol ** 2:
                            ok = True
                            break
                        J = pin.Jlog6(err_frame) @ pin.getFrameJacobian(model, data, self.frame, pin.LOCAL)
                        q = np.clip(q - J.T @ np.linalg.solve(J @ J.T + eye, err), lo, hi)
                    if ok:
                        break
                found[t, a] = ok
                joints[t, a] = q[self.idx]


ADAPTERS = (TracIK, Klampt, PyTorchKinematics, Pinocchio)


def unavailable_reason(cls) -> str | None:
    """None when the adapter's package imports, else why not."""
    try:
        __import__(cls.module)
    except Exception as exc:  # a broken binary wheel raises OSError/ImportError/RuntimeError alike
        return f"{cls.package} does not import: {type(exc).__name__}: {exc}"
    return None


def evaluate(adapter: Adapter, targets: np.ndarray, n_per_target: int, seed: int,
             checker: Checker) -> tuple[dict, Solutions, Verdict]:
    """Run one adapter on the targets and judge its answers.

    Returns:
        a row (wall time, claimed rate, exact rate by the checker, exact
        solutions per second, share of targets with an exact answer), the raw
        Solutions and the Verdict.
    """
    sols = adapter.solve(targets, n_per_target, np.random.default_rng(seed))
    verdict = checker.check(targets, sols.joints)
    exact = int(verdict.exact.sum())
    row = {"solver": adapter.name, "version": adapter.version, "targets": int(targets.shape[0]),
           "per_target": n_per_target, "wall_s": sols.wall_s,
           "ms_per_attempt": 1e3 * sols.wall_s / sols.found.size,
           "claimed_rate": float(sols.found.mean()), "exact_rate": verdict.exact_rate,
           "claimed_not_exact": int((sols.found & ~verdict.exact).sum()),
           "targets_solved": float(verdict.exact.any(axis=1).mean()),
           "exact_per_s": exact / sols.wall_s if sols.wall_s > 0 else None,
           "options": adapter.options()}
    return row, sols, verdict


def main(argv=None) -> int:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--targets", type=int, default=None, help="targets (default 100, 20 with --quick)")
    ap.add_argument("--per-target", type=int, default=1, help="attempts per target (default 1)")
    ap.add_argument("--seed", type=int, default=7, help="target and start seed")
    args = ap.parse_args(argv)
    from tinode import load_robot

    robot = load_robot("panda")
    k = args.targets or (20 if args.quick else 100)
    targets, _ = make_targets(robot, k, args.seed)
    checker = Checker(robot)
    rows, skipped = [], []
    for cls in ADAPTERS:
        reason = unavailable_reason(cls)
        if reason:
            skipped.append({"solver": cls.name, "reason": reason})
            continue
        row, _, _ = evaluate(cls(robot), targets, args.per_target, args.seed + 1, checker)
        rows.append(row)
    common.report("alternatives", args, rows, [
        "solver", "version", "targets", ("per_target", "per target"), ("wall_s", "wall s"),
        ("ms_per_attempt", "ms/attempt"), ("claimed_rate", "claimed"), ("exact_rate", "exact (checked)"),
        ("targets_solved", "targets solved"), ("exact_per_s", "exact solutions/s")],
        title=f"IK alternatives, panda, {k} targets", robot="panda", seed=args.seed,
        thresholds={"pos_mm": POS_MM, "rot_deg": ROT_DEG, "limit_tol": LIMIT_TOL}, skipped=skipped)
    for s in skipped:
        print(f"skipped {s['solver']}: {s['reason']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
