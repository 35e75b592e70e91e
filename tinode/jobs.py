"""Big jobs in chunks: each finished chunk is stored at once, a killed job resumes, the output is assembled at the end.

A job maps chunks of input rows to chunks of result arrays with a picklable
worker (so Ray actors can run it, :mod:`tinode.cluster`). With a file output,
each chunk's result goes to a *part* (an .npz in a hidden directory beside
the output, written through a rename, so a part is there whole or not at
all) together with a manifest of what the job is. Started again with
``resume=True``, the job checks the manifest, skips the parts that exist and
goes on; once every chunk is done the output is written from the parts
(:func:`tinode.resultfiles.write_chunks`) and the directory removed. The output
file therefore appears only when it is complete.

Chunk ``i`` of a job seeded with ``s`` draws its latents from
``numpy.random.default_rng([s, i])`` (:func:`chunk_seed`), so a job's result
depends on its seed and chunk size, not on whether it was interrupted or on
how many processes ran it.
"""

from __future__ import annotations

import json
import os
import secrets
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable, Iterator

import numpy as np

from .errors import TinodeError
from .atomic import atomic_path, write_text_atomic
from .progress import Progress, format_duration

# Targets per chunk unless the caller says: big enough that per-call costs vanish
# (bench/solve.py "sizes": 85 us per target at 1000, 58 us at 200,000), small
# enough that a chunk's working memory stays far below a gigabyte.
DEFAULT_CHUNK = 20_000
STATS = "_stats"
# Seconds before a job shows its progress line.
QUIET_S = 2.0


def chunk_seed(seed: int, index: int, *stage: int) -> list[int]:
    """The RNG seed of chunk ``index`` of a job seeded with ``seed`` (numpy.random.default_rng accepts it);
    ``stage`` tells apart several draws of one chunk."""
    return [int(seed), int(index), *map(int, stage)]


def new_seed() -> int:
    """A fresh job seed, for a job started without one (recorded in its manifest and output)."""
    return secrets.randbelow(2**31)


def job_device(device) -> str | None:
    """What a job's manifest records of its :class:`tinode.device.Device`: None on the CPU (as manifests
    written before the device was a choice), else the arch. Torch draws other latents on a GPU and its
    kernels round differently, so a job resumes only on the kind of device it started on."""
    return None if device.arch == "cpu" else device.arch


@dataclass
class Work:
    """One chunk for a worker: its number and input arrays (name -> (rows, ...) array)."""

    index: int
    inputs: dict


@dataclass
class Done:
    """A worker's result for one chunk: output arrays and summable statistics (name -> float)."""

    index: int
    arrays: dict
    stats: dict = field(default_factory=dict)


class Parts:
    """The finished chunks of one job, kept in ``.NAME.parts/`` beside its output ``NAME``.

    Args:
        output: the job's output file.
        manifest: JSON-ready description of the job (input fingerprint, model,
            options, chunk size, seed); a resumed job must match it.
        resume: continue a job whose parts exist; without it, existing parts are an error.
    Raises:
        TinodeError: parts exist and ``resume`` is off, or they belong to another job.
    """

    def __init__(self, output, manifest: dict, resume: bool):
        output = Path(output)
        self.dir = output.parent / f".{output.name}.parts"
        self.manifest = manifest
        path = self.dir / "manifest.json"
        if self.dir.exists():
            if not resume:
                raise TinodeError(f"{output}: an interrupted run left its finished chunks in {self.dir}; "
                                  "run the same command with --resume to continue it, or delete that directory")
            try:
                stored = json.loads(path.read_text())
            except (OSError, ValueError):
                raise TinodeError(f"{self.dir}: no readable manifest.json; delete the directory to start over") from None
            for key in sorted(set(stored) | set(manifest)):
                if stored.get(key) != manifest.get(key):
                    raise TinodeError(f"--resume: {self.dir} holds another job: {key} was {stored.get(key)!r}, "
                                      f"now {manifest.get(key)!r}; delete the directory to start over")
        else:
            if not output.parent.is_dir() and str(output.parent):
                raise TinodeError(f"{output}: directory {output.parent} does not exist")
            self.dir.mkdir()
            write_text_atomic(path, json.dumps(manifest, indent=1, sort_keys=True))

    def _file(self, index: int) -> Path:
        return self.dir / f"{index:08d}.npz"

    def done(self) -> int:
        """How many chunks are finished, counted from the first (a gap ends the count)."""
        i = 0
        while self._file(i).exists():
            i += 1
        return i

    def save(self, done: Done) -> None:
        """Store one chunk's result (atomically)."""
        with atomic_path(self._file(done.index)) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, **done.arrays, **{STATS: np.array(json.dumps(done.stats))})

    def load(self, index: int) -> Done:
        """One stored chunk (arrays loaded as they are used)."""
        data = np.load(self._file(index))
        arrays = {name: data[name] for name in data.files if name != STATS}
        return Done(index, arrays, json.loads(str(data[STATS])))

    def remove(self) -> None:
        """Delete the parts directory (after the output is written)."""
        shutil.rmtree(self.dir, ignore_errors=True)


def job_seed(seed: int | None, output, resume: bool) -> int:
    """The seed of a job: the caller's; else, resuming, the one its parts recorded; else a fresh one."""
    if seed is not None:
        return int(seed)
    if resume and output is not None and str(output) != "-":
        path = Path(output).parent / f".{Path(output).name}.parts" / "manifest.json"
        try:
            stored = json.loads(path.read_text()).get("seed")
        except (OSError, ValueError):
            stored = None
        if stored is not None:
            return int(stored)
    return new_seed()


def run_chunks(work: Iterable[Work], worker: Callable[[Work], Done] | None, parts: Parts | None,
               rows: int, label: str, done_rows: int = 0, pool=None,
               progress: Progress | None = None) -> Iterator[Done]:
    """Run a job's chunks in order, with a progress line (rows/s, ETA) on stderr.

    Args:
        work: the chunks still to do, in order (a resumed job starts after ``parts.done()``).
        worker: computes one chunk (used when ``pool`` is None).
        parts: where finished chunks are stored as they come (None: not stored, e.g. CSV on stdout).
        rows: total rows of the job, for the progress line; done_rows: those a resumed job had finished.
        label: what a row is ('targets', 'poses').
        pool: an object with ``map(work) -> iterator of Done in order`` (e.g. :class:`tinode.cluster.RayPool`).
        progress: where the status goes (default: stderr).
    Yields:
        each chunk's :class:`Done` as it finishes, in chunk order.
    Raises:
        KeyboardInterrupt: after saying how to resume (the finished chunks stay stored).
    """
    progress = progress or Progress()
    start = time.monotonic()
    finished, shown = 0, False
    results = pool.map(work) if pool is not None else map(worker, work)
    try:
        for done in results:
            if parts is not None:
                parts.save(done)
            finished += len(next(iter(done.arrays.values())))
            at = min(done_rows + finished, rows)
            elapsed = time.monotonic() - start
            # Jobs of a few seconds show nothing; a shown line ends at 100 %.
            if (elapsed >= QUIET_S and progress.due()) or (shown and at >= rows):
                shown = True
                rate = finished / max(elapsed, 1e-9)
                eta = (rows - at) / rate if rate > 0 else float("inf")
                progress.status(f"{label}: {progress.bar(at / max(rows, 1))} {at:,}/{rows:,} {label}, "
                                f"{rate:,.0f} {label}/s, ETA {format_duration(eta)}", force=True)
            yield done
    except KeyboardInterrupt:
        if parts is not None:
            progress.line(f"interrupted: {parts.done()} chunks are stored in {parts.dir}; "
                          "the same command with --resume continues from there")
        raise
    finally:
        progress.close()


@dataclass
class JobResult:
    """What :func:`run_job` reports.

    Attributes:
        stats: the workers' statistics summed over all chunks.
        values: name -> 1-D float32, the ``keep`` arrays of every chunk, flattened and joined (for summaries).
        chunks: chunks in the output; resumed: how many of them an earlier run had finished.
    """

    stats: dict
    values: dict
    chunks: int
    resumed: int


def run_job(source, inputs: Callable, worker: Callable[[Work], Done], output, write: Callable,
            manifest: dict, chunk: int = DEFAULT_CHUNK, resume: bool = False, label: str = "rows",
            keep: tuple = (), pool=None, progress: Progress | None = None) -> JobResult:
    """Run ``worker`` over ``source`` a chunk at a time and write the output (see the module's docstring).

    Args:
        source: rows to work on: ``count()``, ``chunks(rows, first)`` yielding
            :class:`tinode.sources.Chunk` and ``fingerprint()`` (a :class:`tinode.sources.Source`).
        inputs: a chunk -> the worker's input arrays.
        worker: computes one chunk (also what ``pool`` runs, elsewhere).
        output: result file, or None / '-' for CSV on stdout (nothing stored, so no resume).
        write: ``write(output, chunks)`` writes the result from ``chunks``, a callable returning an
            iterator over the chunks' arrays (e.g. :func:`tinode.resultfiles.write_chunks` with its columns).
        manifest: what makes this job this job (options, model, seed); the source's fingerprint and
            ``chunk`` are added. A resumed job must match it.
        chunk: rows per chunk; resume: continue an interrupted job's parts; label: what a row is.
        keep: names of result arrays to return joined in :attr:`JobResult.values`.
        pool: runs the workers elsewhere (:class:`tinode.cluster.RayPool`); None runs them here.
    Raises:
        TinodeError: bad input (named by file and row), parts of another job, or ``resume`` with stdout.
    """
    to_file = output is not None and str(output) != "-"
    if resume and not to_file:
        raise TinodeError("--resume needs an output file (-o): a run on stdout keeps nothing to resume from")
    if chunk < 1:
        raise TinodeError(f"chunk must be at least 1 row, got {chunk}")
    rows = source.count()
    manifest = {**manifest, "input": source.fingerprint(), "chunk": int(chunk), "rows": rows,
                "output": Path(output).suffix.lower() if to_file else "csv on stdout"}
    parts = Parts(output, manifest, resume) if to_file else None
    first = parts.done() if parts is not None else 0
    stats: dict = {}
    kept: dict = {name: [] for name in keep}
    count = 0

    def take(done: Done):
        nonlocal count
        count += 1
        for name, value in done.stats.items():
            stats[name] = stats.get(name, 0.0) + float(value)
        for name in keep:
            kept[name].append(np.asarray(done.arrays[name], dtype=np.float32).ravel())

    for i in range(first):
        take(parts.load(i))
    work = (Work(c.index, inputs(c)) for c in source.chunks(chunk, first))
    results = run_chunks(work, worker, parts, rows, label, done_rows=min(first * chunk, rows), pool=pool,
                         progress=progress)
    if parts is None:
        def live():
            for done in results:
                take(done)
                yield done.arrays
        write(None, live)
    else:
        try:
            for done in results:
                take(done)
        except TinodeError:
            # Bad input: the file must change before a rerun, and a changed file cannot resume.
            parts.remove()
            raise
        write(output, lambda: (parts.load(i).arrays for i in range(count)))
        parts.remove()
    values = {name: np.concatenate(v) if v else np.zeros(0, np.float32) for name, v in kept.items()}
    return JobResult(stats, values, count, first)


def fingerprint(path) -> dict:
    """What identifies a file for a resumed job: resolved path, size and modification time."""
    st = os.stat(path)
    return {"path": os.path.realpath(path), "bytes": st.st_size, "mtime_ns": st.st_mtime_ns}
