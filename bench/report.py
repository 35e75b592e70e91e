"""docs/RESULTS.md from the benchmark JSON in bench/results/, with plots beside it in docs/img/.

Every JSON file a benchmark script wrote becomes a section: each of its tables
(``rows`` and every other list of records) with the machine, the date and the
command that produced it. A ``--quick`` file is used only where no full run of
the same benchmark exists, and is marked so. Files written before the
refinement's start configurations were called starts say "seeds" for them;
they stay as written and render as new ones do (:func:`current_names`). Plots: time against batch size
(fk, sample) and exact rate against wall time (solve's budget rows). The NODE
IK and IKFlow figures from DESIGN.md are shown beside ours, marked as quoted.
The `tinode eval` records of the shipped models (``eval-panda.json``,
``eval-tocabi.json``; the dated eval-*.json are the models they replaced) get
a section each.

    python bench/report.py [--results DIR] [-o docs/RESULTS.md]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

if __package__ in (None, ""):  # run as a script: make `bench` importable
    sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from bench import common  # noqa: E402

REPO = Path(__file__).resolve().parent.parent
DEFAULT_OUT = REPO / "docs" / "RESULTS.md"
ORDER = ("solve", "path", "alternatives", "fk", "sample", "refine", "train")

# Columns per (benchmark, table); other tables show their scalar columns.
COLUMNS = {
    ("fk", "rows"): [("impl", "implementation"), "dtype", "what", ("n", "configs"), ("best_ms", "best ms"),
                     ("median_ms", "median ms"), ("configs_per_s", "configs/s"), ("vs_yourdfpy", "x yourdfpy"),
                     ("extrapolated", "extrapolated")],
    ("sample", "rows"): ["width", "batch", "method", "steps", "repeats", "backend", ("median_ms", "median ms"),
                         ("best_ms", "best ms"), ("samples_per_s", "samples/s"), ("chosen_by_auto", "auto")],
    ("alternatives", "rows"): ["solver", "version", "targets", ("per_target", "per target"), ("wall_s", "wall s"),
                               ("ms_per_attempt", "ms/attempt"), ("claimed_rate", "claimed"),
                               ("exact_rate", "exact (checked)"), ("exact_per_s", "exact/s")],
    ("goals", None): ["goal", "measured", "met"],
}
TITLES = {
    "solve": "IK: tinode against the alternatives on the same targets",
    "path": "Cartesian paths: circles to exact, continuous joint paths",
    "alternatives": "The IK alternatives on their own",
    "fk": "Batched forward kinematics",
    "sample": "CNF sampling backends",
    "refine": "Refinement kernel",
    "train": "Training speed",
}
# DESIGN.md's reference figures, quoted from the papers (not measured here).
QUOTED = [
    {"system": "NODE IK paper", "what": "Panda, raw, 1000 targets x 250 solutions",
     "figures": "path errors 4.39 mm / 0.32 deg (half-angle metric); 3.2 M parameters; "
                "85.9 ms per 1000 solutions on an RTX 2080 Ti"},
    {"system": "NODE IK, measured by PAIK", "what": "Panda, 1000 solutions per pose",
     "figures": "3.2 mm / 0.3 deg half-angle (about 0.6 deg full angle), 543 ms"},
    {"system": "NODE IK paper", "what": "TOCABI dual arm, 19 joints", "figures": "48.09 mm / 8.71 deg"},
    {"system": "IKFlow", "what": "Panda, 12 coupling blocks, 50.9 M parameters",
     "figures": "6.8 mm / 2.3 deg; 10 ms per 100 solutions; with LM refinement about 0.19 s per 1000 "
                "exact solutions"},
    {"system": "TRAC-IK", "what": "Panda, CPU, 1e-5 tolerance, 5 ms timeout",
     "figures": "99.7 % solved, 0.38 ms per solve"},
    {"system": "cuRobo / pyroki", "what": "Panda, GPU, batch 1000", "figures": "26 ms / 14 ms, 100 % at 5 mm"},
]
# Result files from before "seed" meant only the RNG seed: their keys for start configurations, by today's name,
# and the same words inside setting labels. Keys that say "seed" (one) are RNG seeds and keep their name.
OLD_KEYS = {"seeds": "starts", "seeds_per_target": "starts_per_target",
            "taichi_conv_us_per_seed": "taichi_conv_us_per_start", "torch_conv_us_per_seed": "torch_conv_us_per_start",
            "us_per_seed_10_iters": "us_per_start_10_iters", "near_seed_deg": "near_start_deg"}
OLD_WORDS = (("seeds/solution", "starts/solution"), ("max seeds", "max starts"), ("seed = reference", "start = reference"),
             ("seeded with the previous waypoint", "started from the previous waypoint"))


def current_names(value):
    """A result payload (or any part of one) with the old names of start configurations replaced by today's."""
    if isinstance(value, dict):
        return {OLD_KEYS.get(k, k): (_current_words(v) if k in ("setting", "method") else current_names(v))
                for k, v in value.items()}
    if isinstance(value, list):
        return [current_names(v) for v in value]
    return value


def _current_words(text):
    if not isinstance(text, str):
        return current_names(text)
    for old, new in OLD_WORDS:
        text = text.replace(old, new)
    return text


def load_results(results: Path) -> list[tuple[Path, dict]]:
    """(file, payload) of every benchmark JSON, quick runs only where no full run of that benchmark exists."""
    found = []
    for path in sorted(results.glob("*.json")):
        try:
            payload = json.loads(path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            print(f"warning: skipping {path}: {exc}", file=sys.stderr)
            continue
        if isinstance(payload, dict) and "benchmark" in payload and "machine" in payload:
            found.append((path, current_names(payload)))
    full = {p["benchmark"] for _, p in found if not p.get("quick")}
    kept = [(f, p) for f, p in found if not p.get("quick") or p["benchmark"] not in full]
    rank = {name: i for i, name in enumerate(ORDER)}
    return sorted(kept, key=lambda fp: (rank.get(fp[1]["benchmark"], len(ORDER)), fp[0].name))


def load_evals(folder: Path = common.RESULTS) -> dict:
    """The `tinode eval --json` records in ``folder`` (bench/results/eval-<name>.json), by name, in today's keys.

    ``eval-panda.json`` and ``eval-tocabi.json`` measure the shipped models; the dated ones
    (``eval-panda-2026-12-12.json``, ...) are the records of models they replaced."""
    from tinode.evaluate import normalized

    found = {}
    for path in sorted(folder.glob("eval-*.json")):
        try:
            found[path.stem[len("eval-"):]] = normalized(json.loads(path.read_text(encoding="utf-8")))
        except (OSError, json.JSONDecodeError) as exc:
            print(f"warning: skipping {path}: {exc}", file=sys.stderr)
    return found


def machine_line(payload: dict) -> str:
    """Where and when a run happened and what started it (one markdown line)."""
    m = payload["machine"]
    gpu = m.get("gpu") or "no GPU"
    # common.report samples the load when it writes the results; some scripts also record their start.
    start = payload.get("load_avg_start", payload.get("load_avg_start_of_grid"))
    load = (f"load average {start:.2f} at the start, {m.get('load_avg')} at the end" if start is not None
            else f"load average {m.get('load_avg')} when the results were written")
    return (f"Machine: {m.get('cpu')}, {m.get('cores')} cores, {m.get('ram_gib')} GiB, {m.get('os')}; "
            f"Python {m.get('python')}, numpy {m.get('numpy')}, torch {m.get('torch')}, Taichi {m.get('taichi')} "
            f"on {m.get('taichi_arch')}, {gpu}; {load}. Date: {payload['date']}. Command: `{payload['command']}`")


def tables(payload: dict) -> list[tuple[str, list[dict]]]:
    """(key, records) of every table in a payload: 'rows' first, then other lists of dicts."""
    out = [("rows", payload["rows"])] if payload.get("rows") else []
    for key, value in payload.items():
        if key != "rows" and isinstance(value, list) and value and all(isinstance(v, dict) for v in value):
            out.append((key, value))
    return out


def scalar_columns(records: list[dict], limit: int = 16) -> list[str]:
    """Keys whose values are scalars (or None) in every record, in first-seen order."""
    cols = []
    for r in records:
        for k, v in r.items():
            if k not in cols and not k.startswith("_"):
                cols.append(k)
    ok = [k for k in cols if all(not isinstance(r.get(k), (dict, list)) for r in records)]
    return ok[:limit]


def columns_for(benchmark: str, key: str, records: list[dict]):
    if (benchmark, key) in COLUMNS:
        return COLUMNS[(benchmark, key)]
    if key == "goals":
        return COLUMNS[("goals", None)]
    if benchmark in ("solve", "path"):
        from bench import path as bpath
        from bench import solve as bsolve

        known = {("solve", "rows"): bsolve.MAIN_COLUMNS, ("solve", "raw"): bsolve.RAW_COLUMNS,
                 ("solve", "diversity"): bsolve.DIVERSITY_COLUMNS, ("solve", "budget"): bsolve.BUDGET_COLUMNS,
                 ("path", "rows"): bpath.ROW_COLUMNS}
        if (benchmark, key) in known:
            return known[(benchmark, key)]
    return scalar_columns(records)


def model_lines(payload: dict) -> list[str]:
    """The model each solve/path run used, one line each."""
    from bench.solve import model_line

    infos = [payload["model"]] if isinstance(payload.get("model"), dict) else []
    infos += list(payload.get("models", {}).values()) if isinstance(payload.get("models"), dict) else []
    return [model_line(info) for info in infos]


def _plot_lines(ax, series: dict, xlabel: str, ylabel: str, title: str) -> None:
    for label, points in sorted(series.items()):
        points = sorted(points)
        ax.plot([p[0] for p in points], [p[1] for p in points], marker="o", label=label)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)


def plot_batches(runs: dict, img: Path) -> list[tuple[str, Path]]:
    """Time against batch size from the fk and sample rows; returns (caption, file) pairs."""
    import matplotlib.pyplot as plt

    out = []
    if "fk" in runs:
        series = {}
        for r in runs["fk"]["rows"]:
            series.setdefault(f"{r['impl']} {r['dtype']} {r['what']}", []).append((r["n"], r["best_ms"]))
        fig, ax = plt.subplots(figsize=(6.5, 4.5))
        _plot_lines(ax, series, "configurations", "best ms per call", "Panda FK: time against batch size")
        out.append(("FK time against batch size", _save(fig, img / "fk_batch.png")))
    if "sample" in runs:
        series = {}
        for r in runs["sample"]["rows"]:
            if r.get("method") == "rk4" and not r.get("repeats"):
                series.setdefault(f"{r['backend']} w{r['width']}", []).append((r["batch"], r["median_ms"]))
        if series:
            fig, ax = plt.subplots(figsize=(6.5, 4.5))
            _plot_lines(ax, series, "samples", "median ms per call",
                        "CNF sampling (RK4, 4 steps): time against batch size")
            out.append(("CNF sampling time against batch size", _save(fig, img / "sample_batch.png")))
    return out


def plot_budget(runs: dict, img: Path) -> list[tuple[str, Path]]:
    """Exact rate against wall time from solve's budget rows."""
    import matplotlib.pyplot as plt

    rows = runs.get("solve", {}).get("budget") or []
    if not rows:
        return []
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    def label(r):
        return f"{r['solver']} {r['integrator']}" if r.get("integrator") else r["solver"]

    for name in sorted({label(r) for r in rows}):
        pts = sorted((r["wall_s"], r["exact_rate"]) for r in rows if label(r) == name)
        # Points, not a line: the settings are not a sequence, and timings on a shared machine are noisy.
        ax.plot([p[0] for p in pts], [100 * p[1] for p in pts], marker="o", linestyle="none", label=name)
    ax.set_xscale("log")
    ax.set_xlabel(f"wall time for {rows[0]['targets']} targets [s]")
    ax.set_ylabel("exact rate (checked) [%]")
    ax.set_title("Exact rate against time budget, one solution per target")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    return [("Exact rate against time budget (tinode: starts and iterations; TRAC-IK: timeout)",
             _save(fig, img / "solve_budget.png"))]


def _have_matplotlib() -> bool:
    """Plots are optional: without matplotlib the tables are still written, and stderr says why not."""
    os.environ.setdefault("MPLBACKEND", "Agg")
    try:
        import matplotlib
    except ImportError:
        print("note: matplotlib is not installed, so no plots (pip install -e '.[bench]')", file=sys.stderr)
        return False
    matplotlib.use("Agg")
    return True


def _save(fig, path: Path) -> Path:
    from tinode.atomic import atomic_path

    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            fig.savefig(f, format="png", dpi=110)
    import matplotlib.pyplot as plt

    plt.close(fig)
    return path


def side_by_side(runs: dict, evals: dict | None = None) -> list[dict]:
    """Our measured figures next to the quoted ones they compare with; ``evals`` is
    :func:`load_evals`' `tinode eval` JSON of the built-in models, by robot."""
    from tinode.integration import name as integrator_name

    rows = []
    for robot, name, quoted in (
            ("panda", "Panda", "NODE IK 4.39 mm / 0.32 deg half angle (0.64 deg full); IKFlow 6.8 mm / 2.3 deg"),
            ("tocabi", "TOCABI", "NODE IK 48.09 mm / 8.71 deg (mean)")):
        e = (evals or {}).get(robot)
        if e:
            p, pos, rot = e["protocol"], e["raw"]["position_mm"], e["raw"]["rotation_deg"]
            rows.append({"figure": f"{name} raw error, NODE IK protocol (`tinode eval`)",
                         "quoted": quoted,
                         "tinode": f"median {pos['median']:.3g} mm / {rot['median']:.3g} deg, mean {pos['mean']:.3g} "
                                   f"mm / {rot['mean']:.3g} deg full angle ({p['targets']} x {p['samples']}, latent "
                                   f"std {p['latent_std']}, {integrator_name((p['method'], p['steps']))}, {e['machine']['date']}; "
                                   f"bench/results/eval-{robot}.json)"})
    solve = runs.get("solve")
    if solve:
        defaults = [r for r in solve.get("raw", []) if r.get("default")]
        raw = min(defaults, key=lambda r: r["wall_ms"]) if defaults else None
        if raw:
            rows.append({"figure": "Panda raw median error, solve benchmark (fastest backend)",
                         "quoted": "NODE IK 4.39 mm / 0.32 deg half angle (0.64 deg full); IKFlow 6.8 mm / 2.3 deg",
                         "tinode": f"{raw['pos_mm_median']:.3g} mm / {raw['rot_deg_median']:.3g} deg full angle "
                                   f"({raw['solutions']} targets, one latent each at std {raw['latent_std']}, "
                                   f"{integrator_name((raw['method'], raw['steps']))})"})
            rows.append({"figure": "Panda raw sampling, per 1000 solutions",
                         "quoted": "NODE IK 85.9 ms (RTX 2080 Ti); IKFlow about 100 ms (10 ms per 100)",
                         "tinode": f"{raw['wall_ms'] * 1000 / raw['solutions']:.3g} ms ({raw['used']}, {integrator_name((raw['method'], raw['steps']))}, "
                                   f"{raw['solutions']} solutions timed, this CPU)"})
        n1 = [r for r in solve["rows"] if r["solver"] == "tinode" and r["per_target"] == 1]
        trac = next((r for r in solve["rows"] if r["solver"] == "trac-ik"), None)
        for label, r in (("default setting", n1[0] if n1 else None),
                         ("fastest setting", max(n1, key=lambda r: r["exact_per_s"]) if n1 else None),
                         ("TRAC-IK measured here", trac)):
            if r is None or (label == "fastest setting" and r is n1[0]):
                continue
            rows.append({"figure": f"Panda exact solutions (one per target), per 1000: {label}",
                         "quoted": "IKFlow + LM about 0.19 s; TRAC-IK 0.38 ms per solve (0.38 s), 99.7 %",
                         "tinode": f"{r['wall_s'] * 1000 / r['targets']:.3g} s, {100 * r['exact_rate']:.4g} % exact "
                                   f"(checked; {r['setting']}; {r['targets']} targets timed)"})
    path = runs.get("path")
    if path:
        tin = [r for r in path["rows"] if r.get("robot") == "tocabi" and r.get("checked_pos_mm")]
        if tin:
            r = tin[0]
            rows.append({"figure": "TOCABI dual circles, path errors",
                         "quoted": "NODE IK 48.09 mm / 8.71 deg (raw)",
                         "tinode": f"max {r['checked_pos_mm']['max']:.3g} mm / {r['checked_rot_deg']['max']:.3g} deg "
                                   "(refined, checked)"})
    return rows


def eval_sections(evals: dict) -> list[str]:
    """A section per shipped model's `tinode eval` record (eval-<robot>.json of a built-in robot)."""
    from tinode.evaluate import markdown

    lines = []
    for robot in ("panda", "tocabi"):
        e = evals.get(robot)
        if not e:
            continue
        m = e.get("machine", {})
        lines += [f"## The built-in {robot} model: `tinode eval` (`eval-{robot}.json`)", "", markdown(e).rstrip(), "",
                  f"*Date: {m.get('date')}; {m.get('processor')}, {m.get('device')}. Command: `tinode eval "
                  f"--model {robot} --json eval-{robot}.json --save` (the protocol: "
                  "[models.md](models.md#how-they-measure)).*", ""]
    return lines


def render(kept: list[tuple[Path, dict]], out: Path, results: Path = common.RESULTS) -> str:
    """The markdown of RESULTS.md; writes its plots into ``out``'s folder, img/. ``results``: where the
    `tinode eval` records (eval-*.json) are read from."""
    runs = {}
    for _, payload in kept:
        runs.setdefault(payload["benchmark"], payload)
    img = out.parent / "img"
    lines = ["# Results", "",
             "Generated by `python bench/report.py` from the JSON files in `bench/results/` (how each script "
             "works: [bench/README.md](../bench/README.md)). Every table says the machine, the date and the "
             "command that produced it. The development machine has 2 CPU cores, at times shared with other "
             "jobs: compare numbers within one table (one run), and look at its load average.", ""]
    lines += ["## Reference figures (quoted, not measured here)", "",
              "From DESIGN.md, as published by the papers and projects named; other hardware, other metrics "
              "where said. NODE IK's own scripts report half the geodesic angle; tinode reports the full angle.",
              "", common.markdown_table(QUOTED, ["system", "what", "figures"]), ""]
    evals = load_evals(results)
    beside = side_by_side(runs, evals)
    if beside:
        lines += ["### Ours beside them", "", "The right column is measured here (see the tables below for the "
                  "machine, date and command); the quoted column is not.", "",
                  common.markdown_table(beside, ["figure", ("quoted", "quoted (not measured here)"),
                                                 ("tinode", "measured here")]), ""]
    plots = plot_batches(runs, img) + plot_budget(runs, img) if _have_matplotlib() else []
    if plots:
        lines += ["## Plots", ""]
        lines += [f"![{caption}](img/{path.name})" for caption, path in plots]
        lines.append("")
    lines += eval_sections(evals)
    for file, payload in kept:
        name = payload["benchmark"]
        title = TITLES.get(name, name)
        lines += [f"## {title} (`{file.name}`{', quick run' if payload.get('quick') else ''})", ""]
        lines += [f"- {line}" for line in model_lines(payload)]
        if model_lines(payload):
            lines.append("")
        for key, records in tables(payload):
            lines += [f"### {name}: {key}", "", common.markdown_table(records, columns_for(name, key, records)), "",
                      f"*{machine_line(payload)}*", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--results", type=Path, default=common.RESULTS, help="folder of benchmark JSON files")
    ap.add_argument("-o", "--output", type=Path, default=DEFAULT_OUT, help="markdown file to write")
    args = ap.parse_args(argv)
    kept = load_results(args.results)
    if not kept:
        print(f"error: no benchmark JSON in {args.results}", file=sys.stderr)
        return 1
    text = render(kept, args.output, args.results)
    _write(args.output, text)
    print(f"wrote {args.output} from {len(kept)} result file(s): {', '.join(f.name for f, _ in kept)}")
    return 0


def _write(path: Path, text: str) -> None:
    from tinode.atomic import write_text_atomic

    path.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(path, text + "\n")


if __name__ == "__main__":
    sys.exit(main())
