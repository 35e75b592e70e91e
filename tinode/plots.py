"""Figures for `tinode path --plot` and `tinode eval --plot` (matplotlib, an optional extra)."""

from __future__ import annotations

import numpy as np

from .atomic import atomic_path
from .errors import SettingError, TinodeError
from .optional import require


def _pyplot():
    try:
        matplotlib = require("matplotlib")
    except TinodeError as exc:
        raise SettingError("plot", str(exc)) from None
    matplotlib.use("Agg")
    return require("matplotlib.pyplot")


def _save(fig, path) -> None:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=120)


def plot_path(path, targets: np.ndarray, reached: np.ndarray, joints: np.ndarray, joint_names,
              ee_links, title: str = "") -> None:
    """Target curve and reached end-effector positions in 3D, beside joint values per waypoint.

    Args:
        targets, reached: (N, n_ee, 7) poses; joints: (N, dof).
    """
    plt = _pyplot()
    fig = plt.figure(figsize=(13, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for e, link in enumerate(ee_links):
        ax.plot(*targets[:, e, :3].T, "-", lw=3, alpha=0.35, label=f"{link} target")
        ax.plot(*reached[:, e, :3].T, ".", ms=2, label=f"{link} reached")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.legend(fontsize=7)
    ax2 = fig.add_subplot(1, 2, 2)
    for j, name in enumerate(joint_names):
        ax2.plot(joints[:, j], lw=1, label=name)
    ax2.set_xlabel("waypoint")
    ax2.set_ylabel("joint value [rad or m]")
    ax2.legend(fontsize=6, ncol=2)
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_error_histograms(path, pos_mm: np.ndarray, rot_deg: np.ndarray, title: str = "") -> None:
    """Histograms of raw position [mm] and rotation [deg] errors on log-spaced bins."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for ax, values, label in ((axes[0], pos_mm, "position error [mm]"), (axes[1], rot_deg, "rotation error [deg]")):
        v = np.asarray(values).ravel()
        v = v[v > 0]
        bins = np.logspace(np.log10(max(v.min(), 1e-6)), np.log10(v.max()), 60) if v.size else 10
        ax.hist(v, bins=bins)
        ax.set_xscale("log")
        ax.axvline(np.median(v), color="k", ls="--", lw=1, label=f"median {np.median(v):.3g}")
        ax.set_xlabel(label)
        ax.set_ylabel("solutions")
        ax.legend()
    fig.suptitle(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)


def plot_reach(path, index: np.ndarray, grid, link: str, title: str = "") -> None:
    """Horizontal slices of a reachability map: the reachability index per voxel, one panel per height.

    Args:
        path: PNG to write.
        index: (V,) reachable share of orientations per voxel, in the grid's order.
        grid: the :class:`tinode.reach.Grid` of the voxels.
        link: the end effector's name (panel titles).
    """
    plt = _pyplot()
    nx, ny, nz = grid.shape
    cube = np.asarray(index).reshape(nx, ny, nz)
    # Slices spread over the heights where something is reachable (all of them when nothing is).
    seen = np.flatnonzero(cube.max(axis=(0, 1)) > 0)
    low, high = (seen[0], seen[-1]) if len(seen) else (0, nz - 1)
    heights = np.unique(np.linspace(low, high, min(high - low + 1, 6)).round().astype(int))
    fig, axes = plt.subplots(1, len(heights), figsize=(2.9 * len(heights) + 1.2, 3.3), squeeze=False,
                             layout="constrained")
    extent = [grid.origin[0] - grid.voxel / 2, grid.origin[0] + (nx - 0.5) * grid.voxel,
              grid.origin[1] - grid.voxel / 2, grid.origin[1] + (ny - 0.5) * grid.voxel]
    for ax, k in zip(axes[0], heights):
        image = ax.imshow(cube[:, :, k].T, origin="lower", extent=extent, vmin=0, vmax=1, cmap="viridis")
        ax.set_title(f"{link}, z = {grid.origin[2] + k * grid.voxel:.2f} m", fontsize=9)
        ax.set_xlabel("x [m]")
    axes[0][0].set_ylabel("y [m]")
    fig.colorbar(image, ax=axes[0].tolist(), shrink=0.85, label="reachability index")
    if title:
        fig.suptitle(title, fontsize=10)
    _save(fig, path)
    plt.close(fig)
