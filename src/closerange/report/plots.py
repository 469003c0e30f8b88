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


def check_point_errors(points, errors_mm, labels, path, centers=None, title="Check-point errors", lines=None):
    """Save a Figure-2 style plot: check points with their error vectors, enlarged.

    Parameters
    ----------
    points : (n, 3) array, m
    errors_mm : (n, 3) array, computed - true, mm
    labels : n point ids
    path : str or Path of the PNG to write (written to a temporary file, then renamed)
    centers : (m, 3) array of perspective centres to draw, optional
    lines : list of (i, j) index pairs into ``points`` drawn as edges, optional
    """
    points, errors_mm = np.asarray(points, float), np.asarray(errors_mm, float)
    longest = np.linalg.norm(errors_mm, axis=1).max()
    exaggeration = 1.5 / longest if longest > 0 else 1.0  # longest arrow 1.5 m
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    for i, j in lines or ():
        ax.plot(*np.stack([points[i], points[j]]).T, color="0.6", lw=0.8)
    ax.scatter(*points.T, color="tab:blue", s=12)
    d = errors_mm * exaggeration
    ax.quiver(*points.T, *d.T, color="tab:red", arrow_length_ratio=0.25)
    for p, label in zip(points, labels):
        ax.text(*p, f" {label}", fontsize=7)
    if centers is not None:
        ax.scatter(*np.asarray(centers, float).T, color="darkred", s=25, marker="^")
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
