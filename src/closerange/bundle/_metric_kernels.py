"""Compiled (numba) residuals and Jacobians of the metric model's "corrected" observation equation, for one
problem.

The same expressions as the numpy path of :meth:`closerange.bundle.metric_model.MetricModel.residuals`
(collinearity ``x_proj = -f u_xy / u_z``, ``u = R^T (X - C)``, minus Brown's backward correction of
:func:`closerange.camera.backward_correction`, Lu Jue eqs. 1 and 5), observation by observation, without the
per-observation temporaries (equal to rounding, which the tests check). Each image carries its own 10
interior orientation parameters (the state's), so image-variant parameters need nothing more; the caller
maps the Jacobian's columns to unknowns. Used where :class:`~closerange.bundle.metric_model.MetricModel`
compiles (:func:`closerange.bundle.schur.use_compiled`). The outputs are arrays of the caller's, kept from
one call to the next. Cached on disk (``cache=True``); importing this module imports numba.
"""
from __future__ import annotations

import numba
import numpy as np

from ..camera import brown_partials, brown_terms

__all__ = ["residuals", "jacobians"]


@numba.njit(cache=True, inline="always")
def _observation(img, X):
    """``D = X - C`` (3) and ``u = R^T D`` (3) of one observation; ``img`` the image's ``(Xs, Ys, Zs, R row
    by row)``."""
    D0, D1, D2 = X[0] - img[0], X[1] - img[1], X[2] - img[2]
    u0 = img[3] * D0 + img[6] * D1 + img[9] * D2
    u1 = img[4] * D0 + img[7] * D1 + img[10] * D2
    u2 = img[5] * D0 + img[8] * D1 + img[11] * D2
    return D0, D1, D2, u0, u1, u2


_brown_terms = numba.njit(cache=True, inline="always")(brown_terms)
_brown_partials = numba.njit(cache=True, inline="always")(brown_partials)


@numba.njit(cache=True, inline="always")
def _corrected(cam, x, y):
    """Brown's backward correction of the measured point ``(x, y)`` with the camera vector ``cam`` (10):
    the reduced point, ``r^2``, ``K`` and the corrected point (:func:`closerange.camera.brown_terms`)."""
    dx, dy = x - cam[1], y - cam[2]
    ax, ay, r2, K, cx, cy = _brown_terms(dx, dy, cam[3], cam[4], cam[5], cam[6], cam[7], cam[8], cam[9])
    return dx, dy, ax, ay, r2, K, cx, cy


@numba.njit(cache=True)
def residuals(images, io, image, X, xy, v):
    """v (k, 2) = x_proj - corrected, into ``v``; ``images`` (m, 12), ``io`` (m, 10) per image, ``image`` (k,),
    ``X`` (k, 3) each observation's point, ``xy`` (k, 2) measured."""
    for o in range(X.shape[0]):
        i = image[o]
        img, cam = images[i], io[i]
        _, _, _, u0, u1, u2 = _observation(img, X[o])
        f = cam[0]
        _, _, _, _, _, _, cx, cy = _corrected(cam, xy[o, 0], xy[o, 1])
        v[o, 0], v[o, 1] = -f * u0 / u2 - cx, -f * u1 / u2 - cy
    return v


@numba.njit(cache=True)
def jacobians(images, io, image, X, xy, calibrated, v, Jc, Jp):
    """v (k, 2) and its Jacobians with respect to the image's ``(dXs, dYs, dZs, theta)`` and the interior
    orientation parameters ``calibrated`` (k, 2, 6 + len(calibrated)) and the point (k, 2, 3), into ``v``,
    ``Jc``, ``Jp``."""
    d_camera = np.empty((2, 10))
    for o in range(X.shape[0]):
        i = image[o]
        img, cam = images[i], io[i]
        D0, D1, D2, u0, u1, u2 = _observation(img, X[o])
        f = cam[0]
        px, py = -f * u0 / u2, -f * u1 / u2
        dx, dy, ax, ay, r2, K, cx, cy = _corrected(cam, xy[o, 0], xy[o, 1])
        v[o, 0], v[o, 1] = px - cx, py - cy
        # d x_proj / d u = G (2, 3); d x_proj / d X = G R^T, row r: (g_r0 R[a, 0] + g_r1 R[a, 1] + g_r2 R[a, 2])_a
        g = -f / u2
        for r, gx, gy, gz in ((0, g, 0.0, -px / u2), (1, 0.0, g, -py / u2)):
            A0 = gx * img[3] + gy * img[4] + gz * img[5]
            A1 = gx * img[6] + gy * img[7] + gz * img[8]
            A2 = gx * img[9] + gy * img[10] + gz * img[11]
            J = Jc[o, r]
            J[0], J[1], J[2] = -A0, -A1, -A2
            J[3], J[4], J[5] = A1 * D2 - A2 * D1, A2 * D0 - A0 * D2, A0 * D1 - A1 * D0  # G R^T [D]x
            Jp[o, r, 0], Jp[o, r, 1], Jp[o, r, 2] = A0, A1, A2
        k1, k2, k3, p1, p2, b1, b2 = cam[3], cam[4], cam[5], cam[6], cam[7], cam[8], cam[9]
        cx_ax, cx_ay, cy_ay = _brown_partials(ax, ay, r2, K, k1, k2, k3, p1, p2)
        cy_ax = cx_ay
        one = 1.0 + b1
        r4 = r2**2
        r6 = r2**3
        # d v / d (f, x0, y0, k1 ... b2): x_proj / f, d corrected / d d, -d corrected / d coefficients
        d_camera[0, 0], d_camera[1, 0] = px / f, py / f
        d_camera[0, 1], d_camera[0, 2] = cx_ax * one, cx_ax * b2 + cx_ay
        d_camera[1, 1], d_camera[1, 2] = cy_ax * one, cy_ax * b2 + cy_ay
        d_camera[0, 3], d_camera[0, 4], d_camera[0, 5] = -(ax * r2), -(ax * r4), -(ax * r6)
        d_camera[1, 3], d_camera[1, 4], d_camera[1, 5] = -(ay * r2), -(ay * r4), -(ay * r6)
        d_camera[0, 6], d_camera[0, 7] = -(r2 + 2 * ax * ax), -(2 * ax * ay)
        d_camera[1, 6], d_camera[1, 7] = -(2 * ax * ay), -(r2 + 2 * ay * ay)
        d_camera[0, 8], d_camera[0, 9] = -(cx_ax * dx), -(cx_ax * dy)
        d_camera[1, 8], d_camera[1, 9] = -(cy_ax * dx), -(cy_ax * dy)
        for j in range(len(calibrated)):
            Jc[o, 0, 6 + j], Jc[o, 1, 6 + j] = d_camera[0, calibrated[j]], d_camera[1, calibrated[j]]
    return v, Jc, Jp
