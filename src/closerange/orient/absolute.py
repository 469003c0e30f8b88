"""Absolute orientation: the 3D similarity transformation (Lu Jue, section 3.5).

The model coordinates of control points are carried into the object frame by

    object = t + s R model,

seven degrees of freedom solved, as the paper does, with thirteen unknowns
``X0 Y0 Z0 lambda a1 ... c3`` (``t``, ``s = lambda`` and the nine elements of
``R`` row-major) and the six orthogonality conditions (eqs. 3, 6) on the
engine :func:`closerange.lsq.adjust`. The observation equations are eq. 18
with its typo fixed (the third row needs the 1 for ``dZ0``).

Three parts, kept apart so each can be tested alone:

* :func:`similarity_start`: the closed-form start, the weighted Horn/Umeyama
  solution (SVD of the cross-covariance, ``det R = +1``). The paper's own
  start (``lambda = 1``, ``R = I``) fails for big rotations: beyond about
  120 degrees the iteration often wanders off and ends in a false minimum
  with a negative scale (for a half-turn, and for most rotations of 150-180
  degrees in the tests), or does not converge.
* :func:`refine_similarity`: the conditioned adjustment of eq. 18 from a start.
* :func:`absolute_orientation`: both, with no approximate values needed.

As in the paper the coordinates are centralised first (weighted centroids of
the control points); the returned translation, cofactor and covariance are
those of the original, uncentralised coordinates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .._util.checks import points, spread
from ..exceptions import DegenerateGeometryError, InputError
from ..lsq import Estimate, adjust, checked_options, deferred, in_problem
from ..rotation import angles_jacobian, orthogonality, to_angles
from .minimal import umeyama

__all__ = [
    "Similarity",
    "AbsoluteOrientationModel",
    "similarity_start",
    "refine_similarity",
    "absolute_orientation",
]

NAMES = ("X0", "Y0", "Z0", "lambda", "a1", "a2", "a3", "b1", "b2", "b3", "c1", "c2", "c3")
COLLINEAR_TOLERANCE = 1e-9  # second / first singular value of the centred points


@dataclass
class Similarity(Estimate):
    """Result of :func:`absolute_orientation`: ``object = t + s R model``.

    Arrays carry the batch dimensions ``(...)`` of the input.

    Fields
    ------
    scale : (...,)
        ``s`` (lambda).
    R : (..., 3, 3)
        Rotation from the model frame to the object frame.
    translation : (..., 3)
        ``t = (X0, Y0, Z0)``, object units.
    sigma0 : (...,)
        A posteriori standard deviation of unit weight (object units with
        unit weights; NaN when the redundancy is 0).
    residuals : (..., n, 3)
        ``t + s R model - object`` (computed - observed), object units; also
        for zero-weight points, which thus act as check points.
    cov, cofactor : (..., 13, 13)
        A posteriori covariance ``sigma0^2 Q`` and cofactor ``Q`` of
        ``X0 Y0 Z0 lambda a1 ... c3`` (the uncentralised translation).
        ``Q`` is the a priori covariance when the weights are inverse
        variances.
    iterations, converged, termination
        From the engine.
    adjustment : closerange.lsq.Adjustment
        The engine's result (centralised coordinates).
    """

    scale: np.ndarray
    R: np.ndarray
    translation: np.ndarray

    def transform(self, points):
        """Model points ``(..., m, 3)`` into the object frame: ``t + s R points``."""
        points = np.asarray(points, dtype=float)
        if points.ndim < 2 or points.shape[-1] != 3:
            raise InputError(f"points must have shape (..., m, 3), got {points.shape}")
        rotated = np.einsum("...ij,...nj->...ni", self.R, points)
        return self.translation[..., None, :] + np.asarray(self.scale)[..., None, None] * rotated

    def summary(self):
        """The engine's report plus scale, translation, angles and RMS residuals."""
        text = [self.adjustment.summary(), ""]
        weighted = self.adjustment.weights.reshape(self.residuals.shape) > 0
        v2 = np.where(weighted, self.residuals, 0.0) ** 2
        with np.errstate(invalid="ignore"):
            rms = np.sqrt(v2.sum(axis=tuple(range(v2.ndim - 1))) / weighted.sum(axis=tuple(range(v2.ndim - 1))))
        if np.ndim(self.scale) == 0:
            std = np.sqrt(np.diagonal(self.cov))
            try:
                angles, J = to_angles(self.R, degrees=True), angles_jacobian(self.R)
            except InputError:  # R is no rotation yet: the adjustment did not converge
                angles, J = np.full(3, np.nan), np.full((3, 9), np.nan)
            angles_std = np.degrees(np.sqrt(np.diagonal(J @ self.cov[4:, 4:] @ J.T)))
            text += [
                f"  {'scale':<24}{float(self.scale):.9g} +- {std[3]:.2g}",
                "  translation X0 Y0 Z0    "
                + "  ".join(f"{t:.6f} +- {s:.2g}" for t, s in zip(self.translation, std[:3])),
                "  phi omega kappa (deg)   "
                + "  ".join(f"{a:.6f} +- {s:.2g}" for a, s in zip(angles, angles_std)),
            ]
        text.append("  RMS residual X Y Z      " + "  ".join(f"{r:.3g}" for r in rms))
        return "\n".join(text)


class AbsoluteOrientationModel:
    """Observation equations of eq. 18 and conditions of eq. 6 for the engine.

    Unknowns ``x = (X0, Y0, Z0, lambda, a1 ... c3)``, shape (..., 13);
    observations: the object coordinates of the ``n`` points, point by point
    ``(X1, Y1, Z1, X2, ...)``. ``model_points``, ``object_points`` and
    ``weights`` (per coordinate) have shape (..., n, 3) (already centralised
    when used by :func:`refine_similarity`).
    """

    title = "absolute orientation: 3D similarity with 9 rotation elements (Lu Jue eq. 18)"
    names = NAMES

    def __init__(self, model_points, object_points, weights):
        self.model_points = model_points
        self.object_points = object_points
        self.weights = weights

    def computed(self, x):
        """``t + lambda R model`` at ``x``, shape (..., n, 3)."""
        x = np.asarray(x, dtype=float)
        R = x[..., 4:].reshape(x.shape[:-1] + (3, 3))
        rotated = np.einsum("...ij,...nj->...ni", R, self.model_points)
        return x[..., None, :3] + x[..., 3, None, None] * rotated

    def linearize(self, x):
        x = np.asarray(x, dtype=float)
        R = x[..., 4:].reshape(x.shape[:-1] + (3, 3))
        m = self.model_points
        rotated = np.einsum("...ij,...nj->...ni", R, m)
        computed = x[..., None, :3] + x[..., 3, None, None] * rotated
        batch = np.broadcast_shapes(x.shape[:-1], m.shape[:-2])
        n = m.shape[-2]
        A = np.zeros(batch + (n, 3, 13))
        A[..., :, :, :3] = np.eye(3)  # d / d(X0, Y0, Z0): all three rows (eq. 18's third lacks it)
        A[..., :, :, 3] = rotated  # d / d lambda = R model
        # d row / d (a, b or c) = lambda model: the 3 x 9 block of each point is I3 (x) lambda model
        A[..., :, :, 4:].reshape(batch + (n, 3, 3, 3))[..., _ROWS, _ROWS, :] = (x[..., 3, None, None] * m)[..., None, :]
        l = self.object_points - computed
        shape = batch + (3 * n,)
        return (
            l.reshape(shape),
            A.reshape(shape + (13,)),
            np.broadcast_to(self.weights, batch + (n, 3)).reshape(shape),
        )

    def conditions(self, x):
        x = np.asarray(x, dtype=float)
        W, C9 = orthogonality(x[..., 4:].reshape(x.shape[:-1] + (3, 3)))
        C = np.zeros(x.shape[:-1] + (6, 13))
        C[..., 4:] = C9
        return W, C


_ROWS = np.arange(3)


def similarity_start(model, object, weights=None):
    """Closed-form similarity: weighted Horn/Umeyama (SVD, ``det R = +1``).

    Minimises ``sum_i w_i |object_i - (t + s R model_i)|^2`` exactly; the
    solution is unique for non-collinear points, so there is one candidate.
    With per-coordinate weights, a point takes part with the mean of its
    three weights if all three are positive (else it is left out of the
    start; the adjustment still uses every weighted coordinate).

    Parameters
    ----------
    model, object : array_like, shape (..., n, 3)
        Model and object coordinates of the same points.
    weights : None or array_like, shape (..., n) or (..., n, 3)
        Inverse variances per point or per coordinate; 0 leaves a point out.

    Returns
    -------
    scale : ndarray (...,)
    R : ndarray (..., 3, 3)
    translation : ndarray (..., 3)

    Raises
    ------
    InputError
        Wrong shapes, NaN, negative weights, fewer than 3 fully weighted points.
    DegenerateGeometryError
        If the model or object points are collinear.

    References
    ----------
    Horn, Hilden, Negahdaripour (1988), J. Opt. Soc. Am. A 5(7); Umeyama
    (1991), IEEE PAMI 13(4), eqs. 38-42 (here weighted).

    Examples
    --------
    >>> from closerange.rotation import from_angles
    >>> model = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> R = from_angles(150, -60, 170, degrees=True)
    >>> s, R_start, t = similarity_start(model, [1., 2, 3] + 4 * model @ R.T)
    >>> round(float(s), 9), t.round(9).tolist(), bool(np.allclose(R_start, R))
    (4.0, [1.0, 2.0, 3.0], True)
    """
    model_points, object_points, w = _validate(model, object, weights)
    return umeyama(model_points, object_points, _point_weights(w))


def refine_similarity(model, object, start, weights=None, options=None):
    """Conditioned adjustment of eq. 18 from a start ``(scale, R, translation)``.

    Parameters as :func:`absolute_orientation`; ``start`` holds arrays of
    shapes (...,), (..., 3, 3), (..., 3). The coordinates are centralised
    (weighted centroids) before the adjustment and the result is given back
    in the original coordinates.

    Returns
    -------
    Similarity

    Examples
    --------
    The paper's start (``lambda = 1``, ``R = I``) for a half-turn ends in a
    false minimum with a negative scale:

    >>> model = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]])
    >>> obj = 2.0 * model @ np.diag([-1.0, -1.0, 1.0])
    >>> paper = refine_similarity(model, obj, (1.0, np.eye(3), obj.mean(0) - model.mean(0)))
    >>> bool(paper.converged), round(float(paper.scale), 3), round(float(paper.sigma0), 3)
    (True, -1.556, 0.843)
    >>> round(float(absolute_orientation(model, obj).scale), 9)
    2.0
    """
    model_points, object_points, w = _validate(model, object, weights)
    try:
        scale, R, translation = (np.asarray(a, dtype=float) for a in start)
        batch = np.broadcast_shapes(scale.shape, R.shape[:-2], translation.shape[:-1], model_points.shape[:-2])
    except (TypeError, ValueError):
        batch = None
    if batch is None or R.shape[-2:] != (3, 3) or translation.shape[-1:] != (3,):
        raise InputError("start must be (scale (...,), R (..., 3, 3), translation (..., 3)) matching the batch")
    if not all(np.isfinite(a).all() for a in (scale, R, translation)):
        raise InputError("start contains NaN or infinite values")
    return _refine(model_points, object_points, w, scale, R, translation, checked_options(options))


def absolute_orientation(model, object, weights=None, options=None):
    """Absolute orientation ``object = t + s R model`` without approximate values.

    The closed-form weighted Horn/Umeyama solution (:func:`similarity_start`)
    starts the paper's adjustment with conditions (:func:`refine_similarity`):
    13 unknowns, 3 observations per point, 6 orthogonality conditions.

    Parameters
    ----------
    model : array_like, shape (..., n, 3)
        Model coordinates of the control points.
    object : array_like, shape (..., n, 3)
        Their object coordinates (batch dimensions broadcast with ``model``).
    weights : None or array_like, shape (..., n) or (..., n, 3)
        Inverse variances of the object coordinates, per point or per
        coordinate (per coordinate when the last two axes are ``(n, 3)``);
        None means unit weights. Zero weight leaves a point (or coordinate)
        out, which pads problems of unequal size in a batch.
    options : closerange.lsq.Options or None

    Returns
    -------
    Similarity
        ``scale``, ``R``, ``translation``, ``sigma0``, ``residuals`` (..., n, 3),
        ``cov``/``cofactor`` (..., 13, 13), ``iterations``, ``converged``,
        ``termination``, ``adjustment``, ``transform(points)``, ``summary()``.

    Raises
    ------
    InputError
        Wrong shapes, NaN or infinite values, negative weights, fewer than 3
        fully weighted points (naming the problem in a batch).
    DegenerateGeometryError
        If the model (or object) points are collinear.

    References
    ----------
    Lu Jue, section 3.5, eq. 18 (observation equations) and eqs. 3, 6
    (orthogonality conditions).

    Examples
    --------
    >>> from closerange.rotation import from_angles, to_angles
    >>> model = np.array([[0., 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1], [1, 1, 1]])
    >>> R = from_angles(120, -50, 170, degrees=True)
    >>> sim = absolute_orientation(model, [10., 20, 30] + 2.5 * model @ R.T)
    >>> round(float(sim.scale), 9), sim.translation.round(9).tolist()
    (2.5, [10.0, 20.0, 30.0])
    >>> to_angles(sim.R, degrees=True).round(6).tolist(), int(sim.adjustment.redundancy)
    ([120.0, -50.0, 170.0], 8)
    """
    model_points, object_points, w = _validate(model, object, weights)
    scale, R, translation = umeyama(model_points, object_points, _point_weights(w))
    return _refine(model_points, object_points, w, scale, R, translation, checked_options(options))


def _point_weights(w):
    """Per-point weights of the start and the centroids: mean of three positive weights, else 0."""
    return np.where((w > 0).all(axis=-1), w.mean(axis=-1), 0.0)


def _centroids(points, wp):
    return np.einsum("...n,...ni->...i", wp, points) / wp.sum(axis=-1)[..., None]


def _refine(model_points, object_points, w, scale, R, translation, options):
    wp = _point_weights(w)
    mean_model = _centroids(model_points, wp)
    mean_object = _centroids(object_points, wp)
    # centralised: object - mean_object = t_c + s R (model - mean_model)
    t_c = translation + scale[..., None] * np.einsum("...ij,...j->...i", R, mean_model) - mean_object
    batch = np.broadcast_shapes(scale.shape, R.shape[:-2], translation.shape[:-1], model_points.shape[:-2])
    x0 = np.concatenate(
        [np.broadcast_to(t_c, batch + (3,)), np.broadcast_to(scale, batch)[..., None],
         np.broadcast_to(R, batch + (3, 3)).reshape(batch + (9,))],
        axis=-1,
    )
    eq = AbsoluteOrientationModel(
        model_points - mean_model[..., None, :], object_points - mean_object[..., None, :], w
    )
    adj = adjust(eq, x0, options)
    s = adj.x[..., 3]
    R = adj.x[..., 4:].reshape(batch + (3, 3))
    R_mean = np.einsum("...ij,...j->...i", R, mean_model)
    translation = mean_object + adj.x[..., :3] - s[..., None] * R_mean
    # undo the centralisation in the cofactor: t = t_c - s R mean_model + const
    J = np.broadcast_to(np.eye(13), batch + (13, 13)).copy()
    J[..., :3, 3] = -R_mean
    for row in range(3):
        J[..., row, 4 + 3 * row : 7 + 3 * row] = -s[..., None] * mean_model
    Q = J @ adj.cofactor @ np.swapaxes(J, -1, -2)
    return Similarity(
        scale=s, R=R, translation=translation, sigma0=adj.sigma0,
        residuals=adj.residuals.reshape(batch + model_points.shape[-2:]),
        cov=np.asarray(adj.sigma0)[..., None, None] ** 2 * Q, cofactor=Q,
        iterations=adj.iterations, converged=adj.converged, termination=deferred(lambda: adj.termination), adjustment=adj,
    )


def _validate(model, object, weights):
    """Arrays (model, object, per-coordinate weights), checked, never modified."""
    model_points, object_points = points(model, "model", 3), points(object, "object", 3)
    if model_points.shape[-2] != object_points.shape[-2]:
        raise InputError(
            f"model and object must hold the same number of points, got {model_points.shape[-2]} and "
            f"{object_points.shape[-2]}"
        )
    n = model_points.shape[-2]
    try:
        batch = np.broadcast_shapes(model_points.shape[:-2], object_points.shape[:-2])
    except ValueError:
        raise InputError(
            f"the batch shapes of model {model_points.shape} and object {object_points.shape} do not broadcast"
        ) from None
    if weights is None:
        w = np.ones(batch + (n, 3))
    else:
        try:
            w = np.asarray(weights, dtype=float)
        except (TypeError, ValueError):
            raise InputError("weights must be an array of numbers") from None
        if not (w.ndim >= 2 and w.shape[-2:] == (n, 3)):  # per point
            w = w[..., None]
        try:
            w = np.broadcast_to(w, np.broadcast_shapes(batch, w.shape[:-2]) + (n, 3))
        except ValueError:
            raise InputError(f"weights must have shape (..., {n}) or (..., {n}, 3), got {np.shape(weights)}") from None
        batch = w.shape[:-2]
    model_points = np.broadcast_to(model_points, batch + (n, 3))
    object_points = np.broadcast_to(object_points, batch + (n, 3))
    bad = ~np.isfinite(w).all(axis=-1)
    if bad.any():
        flat = np.flatnonzero(bad)[0]
        raise InputError(f"weights contains NaN or infinite values at point {flat % n}{in_problem(flat // n, batch)}")
    negative = (w < 0).any(axis=-1)
    if negative.any():
        flat = np.flatnonzero(negative)[0]
        raise InputError(f"weights must not be negative (point {flat % n}{in_problem(flat // n, batch)})")
    full = (w > 0).all(axis=-1)
    count = full.sum(axis=-1)
    if (count < 3).any():
        flat = np.flatnonzero(count < 3)[0]
        raise InputError(
            f"absolute orientation needs at least 3 points with all three coordinates weighted, "
            f"got {int(np.ravel(count)[flat])}{in_problem(flat, batch)}"
        )
    for name, a in (("model", model_points), ("object", object_points)):
        centred = a - _centroids(a, full.astype(float))[..., None, :]
        sv = spread(np.where(full[..., None], centred, 0.0).reshape((-1,) + centred.shape[-2:]))[0]
        collinear = (sv[..., 1] <= COLLINEAR_TOLERANCE * sv[..., 0]).reshape(batch)
        if collinear.any():
            flat = np.flatnonzero(collinear)[0]
            raise DegenerateGeometryError(
                f"the {name} points are collinear{in_problem(flat, batch)}: a similarity needs at least "
                "3 non-collinear points"
            )
    return model_points, object_points, w
