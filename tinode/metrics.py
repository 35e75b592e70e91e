"""Summary statistics of IK results: error percentiles and solution diversity."""

from __future__ import annotations

import numpy as np


def error_summary(values) -> dict:
    """mean, median, p90, p98 and max of an error array (any shape; NaN-free)."""
    v = np.asarray(values, dtype=np.float64).ravel()
    if v.size == 0:
        return {"mean": float("nan"), "median": float("nan"), "p90": float("nan"), "p98": float("nan"),
                "max": float("nan")}
    p50, p90, p98 = np.percentile(v, [50, 90, 98])
    return {"mean": float(v.mean()), "median": float(p50), "p90": float(p90), "p98": float(p98),
            "max": float(v.max())}


def rate_by_bins(values, hits, edges) -> list[dict]:
    """How often ``hits`` holds within each bin of ``values``.

    Args:
        values: (N,) floats, e.g. the raw position error [mm] of each start.
        hits: (N,) bools, e.g. whether that start refined to an exact solution.
        edges: increasing bin edges; bin k holds edges[k] <= value < edges[k + 1], the last bin
            everything from edges[-1] on.
    Returns:
        one dict per bin: "from", "to" (None for the last), "count" and "rate" (None for an empty bin).
    """
    v, h = np.asarray(values, dtype=np.float64).ravel(), np.asarray(hits, dtype=bool).ravel()
    rows = []
    for k, lo in enumerate(edges):
        hi = edges[k + 1] if k + 1 < len(edges) else None
        inside = (v >= lo) & (v < hi) if hi is not None else v >= lo
        rows.append({"from": float(lo), "to": None if hi is None else float(hi), "count": int(inside.sum()),
                     "rate": float(h[inside].mean()) if inside.any() else None})
    return rows


def format_errors(label: str, unit: str, values) -> str:
    """One summary line: 'label [unit]: mean .. median .. p90 .. p98 ..'."""
    s = error_summary(values)
    return (f"{label} [{unit}]: mean {s['mean']:.4g}  median {s['median']:.4g}  "
            f"p90 {s['p90']:.4g}  p98 {s['p98']:.4g}")


def diversity(joints, mask=None) -> float:
    """Mean pairwise joint-space distance (Euclidean, rad/m) between the solutions of one target.

    Args:
        joints: (k, n, dof) solutions per target.
        mask: optional (k, n) bool; only these solutions count (e.g. the exact ones).
    Returns:
        the mean over targets with at least two counted solutions of the mean
        pairwise distance among them; NaN when no target has two.
    """
    joints = np.asarray(joints, dtype=np.float64)
    k, n, dof = joints.shape
    m = np.ones((k, n), bool) if mask is None else np.asarray(mask, bool)
    means = []
    # Chunks of targets keep the (chunk, n, n, dof) differences near 64 MB.
    chunk = max(1, int(8e6 // max(1, n * n * dof)))
    for a in range(0, k, chunk):
        x, mm = joints[a:a + chunk], m[a:a + chunk]
        d = np.linalg.norm(x[:, :, None] - x[:, None, :], axis=-1)
        pair = mm[:, :, None] & mm[:, None, :] & ~np.eye(n, dtype=bool)
        counts = pair.sum(axis=(1, 2))
        good = counts > 0
        # where(), not d * pair: an uncounted NaN answer (a solver that found nothing) must not spread.
        means.append(np.where(pair, d, 0.0).sum(axis=(1, 2))[good] / counts[good])
    means = np.concatenate(means)
    return float(means.mean()) if means.size else float("nan")
