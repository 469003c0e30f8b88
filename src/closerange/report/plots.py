"""Figures of the reports (matplotlib, no display needed)."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["check_point_errors"]


def check_point_errors(points, errors_mm, labels, path, control=None, centers=None, edges=None,
                       title="Check-point errors"):
    """Save a Figure-2 style plot: check points with their error vectors, enlarged.

    Parameters
    ----------
    points : (n, 3) array, m; the check points
    errors_mm : (n, 3) array, computed - true, mm
    labels : n point ids
    path : str or Path of the PNG to write (written to a temporary file, then renamed)
    control : (k, 3) array of control points to mark, optional
    centers : (m, 3) array of perspective centres to mark, optional
    edges : sequence of ((3,), (3,)) segments drawn as lines (e.g. the house), optional
    """
    points, errors_mm = np.asarray(points, float), np.asarray(errors_mm, float)
    longest = np.linalg.norm(errors_mm, axis=1).max()
    exaggeration = 1.5 / longest if longest > 0 else 1.0  # longest arrow 1.5 m
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for a, b in edges or ():
        ax.plot(*np.stack([a, b]).T, color="tab:green", lw=0.8)
    ax.scatter(*points.T, color="tab:blue", s=12, label="check points")
    if control is not None:
        ax.scatter(*np.asarray(control, float).T, color="tab:orange", s=40, marker="s", label="control points")
    ax.quiver(*points.T, *(errors_mm * exaggeration).T, color="tab:red", arrow_length_ratio=0.25)
    for p, label in zip(points, labels):
        ax.text(*p, f" {label}", fontsize=7)
    if centers is not None:
        ax.scatter(*np.asarray(centers, float).T, color="darkred", s=25, marker="^", label="perspective centres")
    ax.legend(loc="upper left", fontsize=7)
    ax.set_xlabel("X (m)")
    ax.set_ylabel("Y (m)")
    ax.set_zlabel("Z (m)")
    ax.set_title(f"{title}\n(arrows: error x {exaggeration:.3g}; longest {longest:.3g} mm)", fontsize=9)
    path = Path(path)
    fd, tmp = tempfile.mkstemp(suffix=".png", dir=path.parent if str(path.parent) else ".")
    os.close(fd)
    try:
        fig.savefig(tmp, dpi=120)
        os.replace(tmp, path)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.remove(tmp)
    return path
