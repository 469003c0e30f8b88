"""Compiled (numba) residuals and Jacobians of Snavely's camera, for one BAL problem.

The same expressions as the numpy path of :meth:`closerange.bundle.bal.SnavelyModel.residuals` (whose
docstring gives the formulas), observation by observation, without the per-observation temporaries (equal to
rounding, which the tests check). Used where :class:`~closerange.bundle.bal.SnavelyModel`'s ``kernel``
(``Options.kernel``) compiles (:func:`closerange.bundle.schur.use_compiled`), as the solver's kernels.
The outputs are
arrays of the caller's, kept from one call to the next (fresh pages cost a page fault each). Cached on disk
(``cache=True``); importing this module imports numba.
"""
from __future__ import annotations

import numba
import numpy as np

__all__ = ["residuals", "jacobians"]


@numba.njit(cache=True, inline="always")
def _projection(cam, X):
    """R X (3), -1 / P_z, p = -P_xy / P_z (2), r^2 and the distortion factor d of one observation."""
    RX0 = cam[0] * X[0] + cam[1] * X[1] + cam[2] * X[2]
    RX1 = cam[3] * X[0] + cam[4] * X[1] + cam[5] * X[2]
    RX2 = cam[6] * X[0] + cam[7] * X[1] + cam[8] * X[2]
    inv = -1.0 / (RX2 + cam[11])
    px, py = (RX0 + cam[9]) * inv, (RX1 + cam[10]) * inv
    r2 = px * px + py * py
    d = 1.0 + r2 * (cam[13] + cam[14] * r2)
    return RX0, RX1, RX2, inv, px, py, r2, d


@numba.njit(cache=True)
def residuals(cams, camera, X, xy, v):
    """v (k, 2) = predicted - observed, into ``v``; ``cams`` (m, 15): each camera's R (row by row), t, f, k1,
    k2."""
    for o in range(X.shape[0]):
        cam = cams[camera[o]]
        _, _, _, _, px, py, _, d = _projection(cam, X[o])
        fd = cam[12] * d
        v[o, 0], v[o, 1] = fd * px - xy[o, 0], fd * py - xy[o, 1]
    return v


@numba.njit(cache=True)
def jacobians(cams, camera, X, xy, v, Jc, Jp):
    """v (k, 2) and its Jacobians with respect to the camera increment (k, 2, 9) and the point (k, 2, 3), into
    ``v``, ``Jc``, ``Jp``."""
    k = X.shape[0]
    G = np.empty((2, 3))
    for o in range(k):
        cam = cams[camera[o]]
        RX0, RX1, RX2, inv, px, py, r2, d = _projection(cam, X[o])
        f, k1, k2 = cam[12], cam[13], cam[14]
        fd = f * d
        v[o, 0], v[o, 1] = fd * px - xy[o, 0], fd * py - xy[o, 1]
        curve = 2.0 * f * (k1 + 2.0 * k2 * r2)
        g00, g01, g11 = fd + curve * px * px, curve * px * py, fd + curve * py * py
        G[0, 0], G[0, 1], G[0, 2] = g00 * inv, g01 * inv, (g00 * px + g01 * py) * inv
        G[1, 0], G[1, 1], G[1, 2] = g01 * inv, g11 * inv, (g01 * px + g11 * py) * inv
        fr2 = f * r2
        for r, p in ((0, px), (1, py)):
            J = Jc[o, r]
            J[0] = RX1 * G[r, 2] - RX2 * G[r, 1]
            J[1] = RX2 * G[r, 0] - RX0 * G[r, 2]
            J[2] = RX0 * G[r, 1] - RX1 * G[r, 0]
            J[3], J[4], J[5] = G[r, 0], G[r, 1], G[r, 2]
            J[6], J[7], J[8] = d * p, fr2 * p, fr2 * r2 * p
            for j in range(3):
                Jp[o, r, j] = G[r, 0] * cam[j] + G[r, 1] * cam[3 + j] + G[r, 2] * cam[6 + j]
    return v, Jc, Jp
