"""The GPU check: one prepared run on a lent CUDA machine, CUDA and the CPU back to back, results to JSON.

Parts, in this order (each in its own process: a process chooses its device
once, and a crash on the GPU takes only its part down):

- ``probe``: torch and its CUDA build, the card (name, memory, compute
  capability; ``nvidia-smi``'s driver line), CUDA_VISIBLE_DEVICES, the
  Taichi arch that starts for ``--device cuda`` and how long it takes, and one
  FK launch on device tensors checked against the host's FK.
- ``bench``: per device (cuda, then cpu), with the built-in Panda model:
  1000 targets x 1 exact solution, 1000 x 100 (100k exact solutions), FK of
  100k configurations (host arrays; device tensors in float64 and float32),
  and the flow sampling 100k solutions per backend (device tensors, the
  midpoint-2 integrator of the 100k job). Median of repeated calls after a
  first call (Taichi compiles or loads its kernels there: ``first_ms``).
- ``train``: ``tinode train panda --steps 300 --device cuda`` (wall time,
  the summary lines).
- ``profile``: the bench's jobs once more per device with Taichi's kernel
  profiler on (``TI_KERNEL_PROFILER=1``, which Taichi's ``ti.init`` reads): time
  per kernel, and the share of the wall time the kernels account for.
- ``tests``: ``pytest tests/test_device.py tests/test_sampler.py
  tests/test_refine.py tests/test_fk.py tests/test_solver.py`` with
  ``TINODE_ARCH=cuda``: pass/fail/skip counts and the failures.

The whole run keeps to ``--budget`` seconds (default 540: under 10 minutes
with start-up): each part gets what is left, at most its own cap (``CAPS``),
the parts before the tests leaving them ``TESTS_RESERVE`` seconds. A child
prints each result as it has it (a JSON line), and the JSON is rewritten after
every part (``complete`` false until the end), so a part or a run cut short
still leaves what it measured. Without a CUDA GPU it says so in
one line and exits 1; ``--cpu`` runs every part on the CPU instead (``--cpu
--quick``: seconds, what tests/test_bench_scripts.py runs).

    python bench/gpu_check.py [--json PATH] [--parts probe,bench,train,profile,tests] [--budget S]
    python bench/gpu_check.py --cpu --quick --json /tmp/gpu-check.json

Default JSON: bench/results/gpu-check-<date>.json (``-cpu`` with --cpu, ``-quick`` with --quick).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import platform
import re
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
PARTS = ("probe", "bench", "train", "profile", "tests")
TEST_FILES = ("tests/test_device.py", "tests/test_sampler.py", "tests/test_refine.py", "tests/test_fk.py",
              "tests/test_solver.py")
QUICK_TESTS = ("tests/test_device.py::test_device_choices_parse_and_bad_ones_name_the_setting",)
# Seconds each part may take at most (per device where it runs per device); the budget caps them all,
# and the parts before the tests leave them TESTS_RESERVE.
CAPS = {"probe": 90, ("bench", "cuda"): 200, ("bench", "cpu"): 120, "train": 150, ("profile", "cuda"): 90,
        ("profile", "cpu"): 60, "tests": 360}
TESTS_RESERVE = 150.0
# Job sizes: (targets, solutions per target) and FK configurations.
FULL = {"one": (1000, 1), "many": (1000, 100), "fk": 100_000, "sample": (1000, 100), "repeats": 5}
QUICK = {"one": (20, 1), "many": (20, 5), "fk": 1000, "sample": (20, 5), "repeats": 2}
SAMPLE_INTEGRATOR = ("midpoint", 2)
BACKENDS = ("torch", "taichi-fused", "taichi-split")
# The goals on a GPU (issue 16): ms for 1000 x 1 and for 100k exact solutions.
GOALS = {"solve 1000 x 1": 5.0, "solve 1000 x 100": 100.0}
COLUMNS = ["job", "arch", "backend", "size", ("median_ms", "median ms"), ("best_ms", "best ms"),
           ("first_ms", "first ms"), ("per_s", "per s"), ("exact_rate", "exact"), ("x_cpu", "x cpu")]


# -- the children: one device per process ----------------------------------------------------------------------

def _sync(dev) -> None:
    if dev.arch == "cuda":
        import torch

        torch.cuda.synchronize(dev.torch)


def child_probe(spec: str) -> dict:
    """torch, the card, the Taichi arch that starts for ``spec``, one FK launch on device tensors."""
    import numpy as np
    import torch

    info = {"torch": torch.__version__, "torch_cuda": torch.version.cuda,
            "cuda_available": torch.cuda.is_available(),
            "cuda_devices": torch.cuda.device_count() if torch.cuda.is_available() else 0,
            "cuda_visible_devices": os.environ.get("CUDA_VISIBLE_DEVICES"), "gpus": []}
    for i in range(info["cuda_devices"]):
        p = torch.cuda.get_device_properties(i)
        info["gpus"].append({"index": i, "name": p.name, "memory_gib": round(p.total_memory / 2**30, 1),
                             "capability": f"{p.major}.{p.minor}", "multiprocessors": p.multi_processor_count})
    if shutil.which("nvidia-smi"):
        try:
            out = subprocess.run(["nvidia-smi", "--query-gpu=name,driver_version,memory.total",
                                  "--format=csv,noheader"], capture_output=True, text=True, timeout=20)
            info["nvidia_smi"] = out.stdout.strip().splitlines()
        except (OSError, subprocess.SubprocessError) as exc:
            info["nvidia_smi"] = [f"failed: {exc}"]
    from tinode import device
    from tinode.kernels import fk as kfk
    from tinode.kernels import runtime
    from tinode.robot import load_robot

    t0 = time.perf_counter()
    dev = device.select(spec)
    info.update(device=str(dev), arch=dev.arch, taichi_arch=runtime.started(), select_s=time.perf_counter() - t0)
    robot = load_robot("panda")
    q = robot.uniform(1000, np.random.default_rng(0))
    t0 = time.perf_counter()
    poses = kfk.forward(robot.chain, torch.as_tensor(q, device=dev.torch))[0]
    _sync(dev)
    info["first_fk_s"] = time.perf_counter() - t0
    info["fk_on"] = str(poses.device)
    info["fk_max_diff_vs_host"] = float(np.abs(poses.cpu().numpy() - robot.fk(q)).max())
    info["machine"] = common.machine()
    return info


def _jobs(spec: str, sizes: dict):
    """(name, backend, size, fn, solutions per call) per bench job, and the device."""
    import numpy as np
    import torch

    from tinode import device
    from tinode.kernels import fk as kfk
    from tinode.modelfile import load_model
    from tinode.pose import as_targets
    from tinode.solver import IKSolver

    dev = device.select(spec)
    model = load_model("panda")
    robot = model.robot
    rng = np.random.default_rng(7)
    k1, _ = sizes["one"]
    km, nm = sizes["many"]
    ks, ns = sizes["sample"]
    targets = robot.fk(robot.uniform(max(k1, km, ks), rng)).reshape(-1, robot.n_ee * 7)
    solver = IKSolver(model, device=spec)
    jobs = []

    def solve(k, n):
        def fn():
            return solver.solve(targets[:k], n=n, seed=0)
        return fn
    jobs.append((f"solve {k1} x 1", "auto", k1, solve(k1, 1), k1))
    jobs.append((f"solve {km} x {nm}", "auto", km * nm, solve(km, nm), km * nm))

    q = robot.uniform(sizes["fk"], rng)
    q64 = torch.as_tensor(q, device=dev.torch)
    q32 = q64.float()

    def fk_tensor(qt):
        def fn():
            out = kfk.forward(robot.chain, qt)[0]
            _sync(dev)
            return out
        return fn
    jobs.append(("fk host float64", "-", len(q), lambda: robot.fk(q), len(q)))
    jobs.append(("fk tensor float64", "-", len(q), fk_tensor(q64), len(q)))
    jobs.append(("fk tensor float32", "-", len(q), fk_tensor(q32), len(q)))

    T = torch.as_tensor(as_targets(targets[:ks], robot.n_ee), device=dev.torch)
    z = torch.randn(ks * ns, robot.dof, generator=torch.Generator(device=dev.torch).manual_seed(0),
                    device=dev.torch)
    for backend in BACKENDS:
        sampler = IKSolver(model, backend=backend, device=spec)

        def sample(s=sampler):
            out = s.flow(T, z, SAMPLE_INTEGRATOR, repeats=ns)
            _sync(dev)
            return out
        jobs.append((f"sample {ks} x {ns} {'-'.join(map(str, SAMPLE_INTEGRATOR))}", backend, ks * ns, sample,
                     ks * ns))
    return dev, jobs, solver.sampler.choose(ks * ns)


def emit(kind: str, record: dict) -> None:
    """One record of a child's results: a JSON line, flushed (a part killed at its limit keeps what it printed)."""
    print(json.dumps({kind: record}, default=common._jsonable), flush=True)


def child_bench(spec: str, quick: bool) -> None:
    """A row of median/best/first ms per job on ``spec``."""
    sizes = QUICK if quick else FULL
    dev, jobs, auto = _jobs(spec, sizes)
    emit("auto_sample_backend", {"arch": dev.arch, "backend": auto})
    for name, backend, size, fn, solutions in jobs:
        t = common.time_call(fn, repeats=sizes["repeats"])
        row = {"job": name, "arch": dev.arch, "device": str(dev), "backend": backend, "size": size,
               "median_ms": 1000 * t.median, "best_ms": 1000 * t.best, "first_ms": 1000 * t.first,
               "per_s": solutions / t.median, "repeats": t.repeats}
        if name.startswith("solve"):
            row["exact_rate"] = float(t.result.success.mean())
            row["starts_per_target"] = float(t.result.starts.mean())
        emit("row", row)


def child_profile(spec: str, quick: bool) -> None:
    """Each job once after a warm-up call, with Taichi's kernel profiler on: time per kernel."""
    import taichi as ti
    from taichi.profiler.kernel_profiler import get_default_kernel_profiler

    sizes = QUICK if quick else FULL
    dev, jobs, _ = _jobs(spec, sizes)
    if not ti.lang.impl.current_cfg().kernel_profiler:
        raise SystemExit("the kernel profiler is off: run with TI_KERNEL_PROFILER=1 in the environment")
    profiler = get_default_kernel_profiler()
    for name, backend, size, fn, _ in jobs:
        fn()
        ti.profiler.clear_kernel_profiler_info()
        t0 = time.perf_counter()
        fn()
        wall = time.perf_counter() - t0
        profiler._update_records()   # the public API prints; these two are what it prints from
        profiler._count_statistics()
        stats = sorted(profiler._statistical_results.values(), key=lambda r: -r.total_time)
        total = sum(r.total_time for r in stats)
        for r in stats[:8]:
            emit("profile_kernel", {"job": name, "arch": dev.arch, "backend": backend, "kernel": r.name,
                                    "count": r.counter, "total_ms": r.total_time,
                                    "avg_ms": r.total_time / max(r.counter, 1), "share": r.total_time / max(total, 1e-9)})
        emit("profile_job", {"job": name, "arch": dev.arch, "backend": backend, "size": size, "wall_ms": 1000 * wall,
                             "kernel_ms": total, "kernel_share": total / max(1000 * wall, 1e-9),
                             "launches": sum(r.counter for r in stats)})


def run_child(args) -> int:
    if args.child == "probe":
        emit("probe", child_probe(args.device))
    elif args.child == "bench":
        child_bench(args.device, args.quick)
    else:
        child_profile(args.device, args.quick)
    return 0


# -- the parent: parts in subprocesses, one JSON -------------------------------------------------------------

def _text(value) -> str:
    if value is None:
        return ""
    return value.decode("utf-8", "replace") if isinstance(value, bytes) else value


def _run(cmd, timeout: float, env: dict | None = None) -> dict:
    """rc, wall_s, stdout, stderr and timed_out of a subprocess (killed at ``timeout``)."""
    t0 = time.perf_counter()
    full_env = {**os.environ, "ENABLE_TAICHI_HEADER_PRINT": "0", "PYTHONUNBUFFERED": "1", **(env or {})}
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=full_env, cwd=REPO)
        out = {"rc": proc.returncode, "stdout": proc.stdout, "stderr": proc.stderr, "timed_out": False}
    except subprocess.TimeoutExpired as exc:
        out = {"rc": None, "stdout": _text(exc.stdout), "stderr": _text(exc.stderr), "timed_out": True}
    out["wall_s"] = time.perf_counter() - t0
    return out


def _child(part: str, spec: str, quick: bool, timeout: float, env: dict | None = None) -> tuple[list, dict]:
    """The (kind, record) pairs a child part printed (JSON lines, also those before a crash or its time limit),
    and how it ran."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--child", part, "--device", spec]
    if quick:
        cmd.append("--quick")
    ran = _run(cmd, timeout, {"TINODE_ARCH": spec, **(env or {})})
    records = []
    for line in ran["stdout"].splitlines():
        try:
            record = json.loads(line)
        except ValueError:
            continue
        if isinstance(record, dict) and len(record) == 1:
            records.extend(record.items())
    return records, _status(ran, ok=ran["rc"] == 0 and bool(records))


def _status(ran: dict, ok: bool) -> dict:
    status = {"ok": ok, "rc": ran["rc"], "wall_s": round(ran["wall_s"], 2), "timed_out": ran["timed_out"]}
    if not ok:
        status["stderr_tail"] = ran["stderr"][-3000:]
    return status


_TEST_LINE = re.compile(r"^(\S+::.+?) (PASSED|FAILED|SKIPPED|ERROR|XFAIL|XPASS)\b")
_COUNT = re.compile(r"(\d+) (passed|failed|skipped|errors?|xfailed|xpassed|deselected|warnings?)\b")
# pytest's words, in -v lines and in the final line, to one key each.
_KEYS = {"passed": "passed", "failed": "failed", "skipped": "skipped", "error": "errors", "errors": "errors",
         "xfail": "xfailed", "xfailed": "xfailed", "xpass": "xpassed", "xpassed": "xpassed",
         "deselected": "deselected", "warning": "warnings", "warnings": "warnings"}


def parse_pytest(stdout: str) -> dict:
    """Counts per outcome and the failed tests of ``pytest -v`` output (complete or cut short)."""
    outcomes = {}
    for line in stdout.splitlines():
        m = _TEST_LINE.match(line.strip())
        if m:
            outcomes[m.group(1)] = m.group(2)
    counts = {}
    for outcome in outcomes.values():
        key = _KEYS[outcome.lower()]
        counts[key] = counts.get(key, 0) + 1
    summary = next((line.strip("= ").strip() for line in reversed(stdout.splitlines())
                    if re.match(r"^=+ .*\d+ (passed|failed|skipped|error)", line)), None)
    if summary:  # the final line also counts what -v lines do not show (e.g. collection errors)
        counts = {_KEYS[what]: int(n) for n, what in _COUNT.findall(summary)}
    return {"counts": counts, "summary": summary,
            "failed": sorted(t for t, o in outcomes.items() if o in ("FAILED", "ERROR"))}


def part_tests(arch: str, quick: bool, timeout: float) -> tuple[dict, dict]:
    files = QUICK_TESTS if quick else TEST_FILES
    cmd = [sys.executable, "-m", "pytest", "-v", "-p", "no:cacheprovider", *files]
    ran = _run(cmd, timeout, {"TINODE_ARCH": arch})
    parsed = parse_pytest(ran["stdout"])
    result = {"files": list(files), "arch": arch, **parsed, "timed_out": ran["timed_out"], "rc": ran["rc"],
              "wall_s": round(ran["wall_s"], 1)}
    if ran["rc"] != 0:
        result["output_tail"] = (ran["stdout"] + ran["stderr"])[-6000:]
    # pytest exits 1 for failed tests: the part ran; its result says how they went.
    return result, _status(ran, ok=ran["rc"] in (0, 1) and not ran["timed_out"])


def part_train(arch: str, quick: bool, timeout: float) -> tuple[dict, dict]:
    with tempfile.TemporaryDirectory(prefix="tinode-gpu-check-") as tmp:
        out = Path(tmp) / "x.tinode"
        if quick:
            what = ["planar3", "--steps", "3", "--batch", "64", "--width", "32", "--depth", "2", "--val-targets", "8"]
        else:
            what = ["panda", "--steps", "300"]
        cmd = [sys.executable, "-m", "tinode.cli", "train", *what, "--device", arch, "-o", str(out)]
        ran = _run(cmd, timeout)
        written = out.is_file()
    lines = [line.strip() for line in re.split(r"[\r\n]+", ran["stderr"]) if line.strip()]
    done = next((line for line in reversed(lines) if line.startswith("done:")), None)
    result = {"command": " ".join(["tinode", *cmd[3:-2]]), "wall_s": round(ran["wall_s"], 1), "written": written,
              "first_line": lines[0] if lines else None,
              "validation": next((line for line in reversed(lines) if line.startswith("val ")), None), "done": done}
    m = done and re.search(r"done: (\d+) steps, (\d+) samples in ([\d.]+)s", done)
    if m:
        steps, samples, seconds = int(m.group(1)), int(m.group(2)), float(m.group(3))
        result.update(steps=steps, samples=samples, train_s=seconds, steps_per_s=steps / max(seconds, 1e-9))
    ok = ran["rc"] == 0 and written
    if not ok:
        result["stderr_tail"] = ran["stderr"][-3000:]
    return result, _status(ran, ok=ok)


def _host_machine() -> dict:
    """The machine without starting Taichi (when the probe did not run)."""
    return {"cpu": common._cpu_model(), "cores": os.cpu_count(), "ram_gib": common._ram_gib(),
            "os": platform.platform(), "python": platform.python_version(), "numpy": common._version("numpy"),
            "torch": common._version("torch"), "taichi": common._version("taichi"),
            "tinode": common._version("tinode"), "taichi_arch": None, "gpu": None,
            "load_avg": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None}


def default_path(cpu: bool, quick: bool) -> Path:
    date = _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d")
    return common.default_json_path(f"gpu-check{'-cpu' if cpu else ''}-{date}", quick)


def goals(rows: list[dict], arch: str) -> list[dict]:
    met = []
    for row in rows:
        for job, limit in GOALS.items():
            if row["job"] == job and row["arch"] == arch:
                met.append({"goal": f"{job} exact <= {limit:g} ms on {arch}", "measured": row["median_ms"],
                            "met": row["median_ms"] <= limit})
    return met


def main(argv=None) -> int:
    ap = common.parser(__doc__.splitlines()[0])
    ap.add_argument("--cpu", action="store_true",
                    help="no GPU needed: every part on the CPU (with --quick: the seconds-long run the tests use)")
    ap.add_argument("--parts", default=",".join(PARTS), help=f"which parts, comma-separated (default {','.join(PARTS)})")
    ap.add_argument("--budget", type=float, default=540.0,
                    help="seconds for the whole check (default 540); each part gets what is left, at most its cap")
    ap.add_argument("--child", choices=("probe", "bench", "profile"), help=argparse.SUPPRESS)
    ap.add_argument("--device", default="cuda", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:
        return run_child(args)
    parts = [p.strip() for p in args.parts.split(",") if p.strip()]
    unknown = sorted(set(parts) - set(PARTS))
    if unknown:
        ap.error(f"unknown part(s) {', '.join(unknown)}; choose from {', '.join(PARTS)}")

    import torch

    if not args.cpu and not torch.cuda.is_available():
        print(f"gpu_check: no CUDA GPU is present (torch {torch.__version__} sees none); run it on a GPU machine, "
              "or with --cpu to exercise it on the CPU", file=sys.stderr)
        return 1
    deadline = time.monotonic() + args.budget
    main_arch = "cpu" if args.cpu else "cuda"
    devices = [main_arch] if args.cpu else ["cuda", "cpu"]
    path = args.json or default_path(args.cpu, args.quick)
    if args.json is None:
        common.RESULTS.mkdir(parents=True, exist_ok=True)
    payload = {"benchmark": "gpu-check", "quick": bool(args.quick), "cpu_only": bool(args.cpu), "complete": False,
               "date": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
               "command": common.command_line(), "machine": _host_machine(), "card": None, "parts": [],
               "probe": None, "rows": [], "auto_sample_backend": {}, "profile_jobs": [], "profile_kernels": [],
               "train": None, "tests": None, "goals": []}

    def left(part: str, arch: str) -> float:
        # Parts before the tests leave them TESTS_RESERVE seconds, the tests take what is left.
        reserve = TESTS_RESERVE if part != "tests" and "tests" in parts else 0.0
        return min(CAPS.get((part, arch), CAPS.get(part, 60)), deadline - time.monotonic() - reserve)

    def record(part: str, arch: str, status: dict) -> None:
        payload["parts"].append({"part": part, "arch": arch, **status})
        common.write_json(path, payload)
        print(f"gpu_check: {part} on {arch}: {'ok' if status['ok'] else 'FAILED'} in {status['wall_s']:.1f} s"
              + (" (timed out)" if status.get("timed_out") else ""), file=sys.stderr)

    def skip(part: str, arch: str) -> bool:
        if left(part, arch) >= 10:
            return False
        payload["parts"].append({"part": part, "arch": arch, "ok": False, "skipped": "the --budget is spent"})
        common.write_json(path, payload)
        return True

    if "probe" in parts and not skip("probe", main_arch):
        got, status = _child("probe", main_arch, args.quick, left("probe", main_arch))
        for _, probe in got:
            payload["machine"] = probe.pop("machine")
            payload["probe"] = probe
            payload["card"] = probe["gpus"][0]["name"] if probe["gpus"] and main_arch == "cuda" else None
        record("probe", main_arch, status)
    if "bench" in parts:
        for arch in devices:
            if skip("bench", arch):
                continue
            got, status = _child("bench", arch, args.quick, left("bench", arch))
            for kind, value in got:
                if kind == "row":
                    payload["rows"].append(value)
                else:
                    payload["auto_sample_backend"][value["arch"]] = value["backend"]
            record("bench", arch, status)
        by_job = {(r["job"], r["backend"]): r for r in payload["rows"] if r["arch"] == "cpu"}
        for r in payload["rows"]:
            cpu = by_job.get((r["job"], r["backend"]))
            if r["arch"] != "cpu" and cpu is not None:
                r["x_cpu"] = cpu["median_ms"] / max(r["median_ms"], 1e-9)
        payload["goals"] = goals(payload["rows"], main_arch)
    if "train" in parts and not skip("train", main_arch):
        payload["train"], status = part_train(main_arch, args.quick, left("train", main_arch))
        record("train", main_arch, status)
    if "profile" in parts:
        for arch in devices:
            if skip("profile", arch):
                continue
            got, status = _child("profile", arch, args.quick, left("profile", arch), {"TI_KERNEL_PROFILER": "1"})
            for kind, value in got:
                payload["profile_jobs" if kind == "profile_job" else "profile_kernels"].append(value)
            record("profile", arch, status)
    if "tests" in parts and not skip("tests", main_arch):
        payload["tests"], status = part_tests(main_arch, args.quick, left("tests", main_arch))
        record("tests", main_arch, status)
    payload["complete"] = all(p["ok"] for p in payload["parts"])
    common.write_json(path, payload)

    m = payload["machine"]
    print(f"## GPU check: {payload['card'] or 'no GPU (--cpu)'}\n")
    print(common.markdown_table(payload["rows"], COLUMNS))
    if payload["profile_jobs"]:
        print("\n## Kernel profiler: the kernels' share of each job's wall time\n")
        print(common.markdown_table(payload["profile_jobs"], ["job", "arch", "backend", ("wall_ms", "wall ms"),
                                                              ("kernel_ms", "kernel ms"), ("kernel_share", "share"),
                                                              "launches"]))
    if payload["train"]:
        t = payload["train"]
        print(f"\ntrain: {t['command']}: {t.get('done')} ({t['wall_s']} s wall); {t.get('validation')}")
    if payload["tests"]:
        t = payload["tests"]
        print(f"tests on {t['arch']}: {t['counts']}" + (f"; failed: {', '.join(t['failed'])}" if t["failed"] else "")
              + (" (timed out)" if t["timed_out"] else ""))
    for p in payload["parts"]:
        if not p["ok"]:
            print(f"part {p['part']} on {p['arch']} did not finish: "
                  + (p.get("skipped") or f"rc {p['rc']}{', timed out' if p['timed_out'] else ''}"))
    common.print_goals(payload["goals"])
    print(f"\n{m['cpu']}, {m['cores']} cores, Taichi {m['taichi']} on {m.get('taichi_arch')}, GPU {m.get('gpu')}; "
          f"{payload['date']}\n`{payload['command']}`\nJSON: {path}")
    return 0 if payload["complete"] else 1


if __name__ == "__main__":
    sys.exit(main())
