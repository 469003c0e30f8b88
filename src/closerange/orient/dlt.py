"""The direct linear transformation: Okamoto's 11 general collinearity parameters.

The general collinearity equations (Okamoto eqs. 1 and 5; DESIGN.md)::

    x = (L1 X + L2 Y + L3 Z + L4) / B,   y = (L5 X + L6 Y + L7 Z + L8) / B,
    B = L9 X + L10 Y + L11 Z + 1,

relate object points (X, Y, Z) to measured image coordinates (x, y) of any
central projection whose image may be affinely deformed: the 11 parameters
are those of a 3 x 4 projective camera ``P = [[L1..L4], [L5..L8], [L9, L10,
L11, 1]]``, i.e. 6 exterior and 5 interior parameters (principal distance,
principal point and two affinity parameters). Three parts, kept apart so that
each can be tested alone (DESIGN.md):

* :func:`linear_dlt`, the closed-form start (Abdel-Aziz & Karara 1971):
  the homogeneous linear system in the 12 elements of ``P``, solved by SVD
  after Hartley conditioning (image and object points centred and scaled),
  the conditioning undone, then ``P`` scaled to ``P34 = 1``. It needs at
  least 6 points that are not coplanar (coplanar points leave a 4-dimensional
  null space: their image is a homography). It is exact for noise-free data.
* :class:`DLTModel`, the refinement on the engine :func:`closerange.lsq.adjust`:
  11 unknowns, two observation equations per point linearised as Okamoto's
  eq. 6 (:func:`dlt_projection`), no conditions; it minimises the weighted
  image residuals, which the linear solution does not.
* :func:`decompose` into interior and exterior orientation in DESIGN.md's
  conventions (x right, y up, camera looking along -z, ``R`` image -> object,
  ``(X - C) = lambda R (x - x0, y - y0, -f)`` after the affinity correction).

The affinity. A DLT image is an affine image of a metric one; the affine part
that is not a rotation about the camera axis (which ``R`` absorbs) is the
upper-triangular matrix of the RQ decomposition. closerange writes it in
DESIGN.md's photogrammetric (Brown) convention: the measured point is
corrected by ``a = [[1 + b1, b2], [0, 1]] (x - x0, y - y0)`` and ``a``
obeys the collinearity equations with principal distance ``f``. So ``f`` is
the principal distance in y, ``b1`` the relative scale difference of x
against y and ``b2`` the shear; ``Camera(f, x0, y0, Brown(b1=b1, b2=b2))``
with ``R`` and ``center`` reproduces the DLT exactly. In the notation of the
upper-triangular calibration matrix ``K = [[fx, s, x0], [0, fy, y0], [0, 0,
1]]`` (``x ~ K diag(1, 1, -1) R^T (X - C)``): ``f = fy``, ``1 + b1 = fy /
fx``, ``b2 = -s / fx``.

The 11-parameter form needs ``P34 != 0``: the origin of the object frame
must not lie in the camera's principal plane (the plane through the
perspective centre parallel to the image). :func:`linear_dlt` says so if it
does; move the origin.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import lsq
from .._util.checks import points
from ..lsq import in_problem
from ..camera import Brown, Camera
from ..exceptions import DegenerateGeometryError, InputError

__all__ = ["dlt", "linear_dlt", "dlt_projection", "decompose", "homogeneous_dlt", "hartley_conditioning", "DLT", "DLTModel",
           "Decomposition", "NAMES"]

NAMES = tuple(f"L{i}" for i in range(1, 12))
MIN_POINTS = 6
_COPLANAR = 1e-8  # s3 / s1 of the centred object points below which they are coplanar
_DETERMINED = 1e-8  # second smallest / largest singular value of the conditioned design matrix
_PRINCIPAL_PLANE = 1e-10  # |P34| / max |P3 . (X, 1)|: the origin lies in the principal plane


# --------------------------------------------------------------------------
# the observation equations (eqs. 5, 6)
# --------------------------------------------------------------------------
def dlt_projection(L, XYZ):
    """General collinearity equations (Okamoto eq. 5) and their Jacobians (eq. 6).

    Parameters
    ----------
    L : array_like, shape (..., 11)
        DLT parameters ``L1 ... L11``.
    XYZ : array_like, shape (..., n, 3)
        Object points; the batch dimensions broadcast with those of ``L``.

    Returns
    -------
    xy : ndarray, shape (..., n, 2)
        Image coordinates ``(C / B, D / B)``.
    d_L : ndarray, shape (..., n, 2, 11)
        ``d(x, y) / d(L1 ... L11)``: ``(X, Y, Z, 1) / B`` for ``L1..4`` (x)
        and ``L5..8`` (y), ``-x (X, Y, Z) / B`` and ``-y (X, Y, Z) / B`` for
        ``L9..11``.
    d_XYZ : ndarray, shape (..., n, 2, 3)
        ``d(x, y) / d(X, Y, Z)``: ``(L1 - L9 x) / B`` ... (eq. 6's
        ``(A1 B - A9 C) / B^2``).
    B : ndarray, shape (..., n)
        The denominator ``L9 X + L10 Y + L11 Z + 1``.

    Examples
    --------
    >>> L = np.array([1.0, 0, 0, 0, 0, 1.0, 0, 0, 0, 0, 0.1])
    >>> xy, d_L, d_XYZ, B = dlt_projection(L, [[2.0, 3.0, 10.0]])
    >>> xy.tolist(), B.tolist()
    ([[1.0, 1.5]], [2.0])
    """
    L = np.asarray(L, dtype=float)
    XYZ = np.asarray(XYZ, dtype=float)
    Lb = L[..., None, :]
    B = np.einsum("...j,...nj->...n", L[..., 8:11], XYZ) + 1.0
    x = (np.einsum("...j,...nj->...n", L[..., 0:3], XYZ) + L[..., 3, None]) / B
    y = (np.einsum("...j,...nj->...n", L[..., 4:7], XYZ) + L[..., 7, None]) / B
    batch = np.broadcast_shapes(L.shape[:-1], XYZ.shape[:-2])
    n = XYZ.shape[-2]
    h = np.concatenate([np.broadcast_to(XYZ, batch + (n, 3)), np.ones(batch + (n, 1))], axis=-1) / B[..., None]
    d_L = np.zeros(batch + (n, 2, 11))
    d_L[..., 0, 0:4] = h
    d_L[..., 1, 4:8] = h
    d_L[..., 0, 8:11] = -x[..., None] * h[..., :3]
    d_L[..., 1, 8:11] = -y[..., None] * h[..., :3]
    d_XYZ = np.stack([Lb[..., 0:3] - x[..., None] * Lb[..., 8:11],
                      Lb[..., 4:7] - y[..., None] * Lb[..., 8:11]], axis=-2) / B[..., None, None]
    return np.stack([x, y], axis=-1), d_L, d_XYZ, B


class DLTModel:
    """DLT refinement for :func:`closerange.lsq.adjust` (Okamoto eqs. 5, 6).

    Unknowns ``L1 ... L11``; two observation equations per point, ordered
    ``x0, y0, x1, y1, ...``; no conditions. No validation: :func:`dlt` validates.

    Parameters
    ----------
    image_points : array_like, shape (..., n, 2)
        Measured image coordinates (mm).
    object_points : array_like, shape (..., n, 3)
    weights : array_like, shape (..., n, 2), optional
        ``1 / sigma^2`` of the image coordinates; None for unit weights.
    """

    title = "DLT: 11 general collinearity parameters (Okamoto eqs. 5-6)"
    names = NAMES

    def __init__(self, image_points, object_points, weights=None):
        self.image_points = np.asarray(image_points, dtype=float)
        self.object_points = np.asarray(object_points, dtype=float)
        self.weights = None if weights is None else np.asarray(weights, dtype=float)

    def linearize(self, L):
        xy, d_L, _, _ = dlt_projection(L, self.object_points)
        l = self.image_points - xy
        shape = l.shape[:-2] + (2 * l.shape[-2],)
        p = None if self.weights is None else np.broadcast_to(self.weights, l.shape).reshape(shape)
        return l.reshape(shape), d_L.reshape(shape + (11,)), p

    def conditions(self, L):
        return None


# --------------------------------------------------------------------------
# the closed-form start
# --------------------------------------------------------------------------
def linear_dlt(xy, XYZ):
    """Normalised linear DLT: the 11 parameters from >= 6 non-coplanar points.

    Parameters
    ----------
    xy : array_like, shape (..., n, 2)
        Image coordinates (mm), n >= 6.
    XYZ : array_like, shape (..., n, 3)
        Object points, not all in one plane. Batch dimensions broadcast.

    Returns
    -------
    L : ndarray, shape (..., 11)

    Raises
    ------
    InputError
        Wrong shapes, NaN or infinite values, fewer than 6 points.
    DegenerateGeometryError
        Coplanar or collinear object points, points that do not determine the
        11 parameters, or the object origin in the camera's principal plane.

    References
    ----------
    Y. I. Abdel-Aziz, H. M. Karara (1971), Direct linear transformation into
    object space coordinates in close-range photogrammetry. R. Hartley (1997),
    In defense of the eight-point algorithm, PAMI 19(6). Okamoto, eq. 1.

    Examples
    --------
    >>> L = np.array([1.0, 0.1, 0, 2, 0, 1.1, 0.2, -1, 0.01, 0, 0.02])
    >>> XYZ = np.array([[0, 0, 0], [9, 0, 1], [0, 8, 2], [7, 9, 0], [1, 2, 9], [8, 1, 7], [2, 9, 8.0]])
    >>> xy = dlt_projection(L, XYZ)[0]
    >>> bool(np.abs(linear_dlt(xy, XYZ) - L).max() < 1e-12)
    True
    """
    image_points, object_points, _, batch = _prepare(xy, XYZ, None)
    return _linear(image_points, object_points, batch).reshape(batch + (11,))


def _linear(image_points, object_points, batch):
    """L (m, 11) for the flat batch, with the geometric checks."""
    centred = object_points - object_points.mean(axis=1, keepdims=True)
    sv_object = np.linalg.svd(centred, compute_uv=False)
    flat = sv_object[:, 2] <= _COPLANAR * sv_object[:, 0]
    if flat.any():
        problem = int(np.flatnonzero(flat)[0])
        shape = "collinear" if sv_object[problem, 1] <= _COPLANAR * sv_object[problem, 0] else "coplanar"
        raise DegenerateGeometryError(
            f"dlt: the object points are {shape}{in_problem(problem, batch)}; the 11 DLT parameters need "
            "points that span three dimensions")
    P, sv = homogeneous_dlt(object_points, image_points)
    undetermined = sv[:, -2] <= _DETERMINED * sv[:, 0]
    if undetermined.any():
        problem = int(np.flatnonzero(undetermined)[0])
        raise DegenerateGeometryError(
            f"dlt: the points do not determine the 11 parameters{in_problem(problem, batch)} (e.g. all but one "
            "of them in a plane); add points off that plane")
    homogeneous = np.concatenate([object_points, np.ones(object_points.shape[:-1] + (1,))], axis=-1)
    depth = np.einsum("mj,mnj->mn", P[:, 2], homogeneous)  # proportional to B
    origin = np.abs(P[:, 2, 3]) <= _PRINCIPAL_PLANE * np.abs(depth).max(axis=1)
    if origin.any():
        problem = int(np.flatnonzero(origin)[0])
        raise DegenerateGeometryError(
            f"dlt: the origin of the object frame lies in the camera's principal plane{in_problem(problem, batch)}, "
            "where the 11-parameter form (P34 = 1) does not exist; shift the object coordinates")
    sides = (depth > 0).any(axis=1) & (depth < 0).any(axis=1)
    if sides.any():
        problem = int(np.flatnonzero(sides)[0])
        raise DegenerateGeometryError(
            f"dlt: the points lie on both sides of the camera's principal plane{in_problem(problem, batch)}, "
            "which no image can show; check the point numbering")
    P = P / P[:, 2:3, 3:4]
    return P.reshape(len(P), 12)[:, :11]


def homogeneous_dlt(source, target, gram=False):
    """Normalised (Hartley) linear DLT ``(target, 1) ~ P (source, 1)``, flat batch.

    ``source`` (m, n, d) with d = 2 (a homography) or 3 (a camera matrix),
    ``target`` (m, n, 2); returns ``P`` (m, 3, d + 1), conditioning undone,
    and the singular values of the conditioned design matrix (m, 3 d + 3),
    whose two smallest tell how well the points determine ``P``.

    ``gram=True`` takes the null vector from the eigen-decomposition of the
    design matrix's Gram matrix (one small symmetric eigenproblem instead of
    a QR and an SVD, a third of the time): exact for noise-free points, but
    its rounding grows with the square of the design's condition number
    (about ``eps (s1 / s_-2)^2``) and singular values below about 1e-8 of the
    largest are not resolved, so it serves starts that are refined.
    """
    s, Ts = hartley_conditioning(source)
    t, Tt = hartley_conditioning(target)
    sh = np.concatenate([s, np.ones(s.shape[:-1] + (1,))], axis=-1)
    k = sh.shape[-1]
    design = np.zeros(s.shape[:-1] + (2, 3 * k))
    design[..., 0, :k] = sh
    design[..., 1, k:2 * k] = sh
    design[..., :, 2 * k:] = -t[..., :, None] * sh[..., None, :]
    design = design.reshape(len(s), -1, 3 * k)
    if gram:
        eigenvalues, vectors = np.linalg.eigh(np.swapaxes(design, -1, -2) @ design)
        sv, null = np.sqrt(np.clip(eigenvalues[:, ::-1], 0.0, None)), vectors[:, :, 0]
    else:
        if design.shape[-2] > design.shape[-1]:  # tall: the triangle of a QR has the same singular values and V
            design = np.linalg.qr(design, mode="r")
        _, sv, Vt = np.linalg.svd(design, full_matrices=design.shape[-2] < design.shape[-1])
        null = Vt[:, -1]
    # undo the target's conditioning: Tt^-1 = [[1 / scale, 0, mean], [0, 1 / scale, mean], [0, 0, 1]]
    P = null.reshape(len(s), 3, k)
    scale, mean = Tt[:, 0, 0], -Tt[:, :2, 2] / Tt[:, :1, 0]
    P = np.concatenate([P[:, :2] / scale[:, None, None] + mean[:, :, None] * P[:, 2:], P[:, 2:]], axis=1)
    return P @ Ts, sv


def hartley_conditioning(points):
    """Hartley's conditioning of points (..., n, d): centroid 0, mean distance from it ``sqrt(d)``.

    Returns the conditioned points (..., n, d) and ``T`` (..., d + 1, d + 1) with ``(conditioned, 1) = T (points,
    1)``, the one conditioning of every linear estimate here (the DLT, homographies, essential matrices, the
    general bundle's projective start). Hartley (1997), IEEE PAMI 19(6).
    """
    d = points.shape[-1]
    mean = points.mean(axis=-2)
    centred = points - mean[..., None, :]
    scale = np.sqrt(d) / np.sqrt(np.einsum("...ni,...ni->...n", centred, centred)).mean(axis=-1)
    T = np.zeros(points.shape[:-2] + (d + 1, d + 1))
    T[..., _DIAGONAL[d], _DIAGONAL[d]] = scale[..., None]
    T[..., :d, d] = -scale[..., None] * mean
    T[..., d, d] = 1.0
    return centred * scale[..., None, None], T


_DIAGONAL = {d: np.arange(d) for d in (1, 2, 3)}


# --------------------------------------------------------------------------
# the decomposition
# --------------------------------------------------------------------------
@dataclass
class Decomposition:
    """Interior and exterior orientation carried by DLT parameters.

    Fields (batch dimensions ``...`` of ``L``)
    ------
    f : (...)
        Principal distance (image units, the principal distance in y).
    x0, y0 : (...)
        Principal point.
    b1, b2 : (...)
        Affinity and shear in DESIGN.md's Brown convention (module docstring).
    R : (..., 3, 3)
        Image -> object rotation.
    center : (..., 3)
        Perspective centre (object units).
    """

    f: np.ndarray
    x0: np.ndarray
    y0: np.ndarray
    b1: np.ndarray
    b2: np.ndarray
    R: np.ndarray
    center: np.ndarray

    def camera(self):
        """The :class:`~closerange.Camera` of one decomposition (f, x0, y0, Brown(b1, b2))."""
        if np.ndim(self.f) != 0:
            raise InputError("camera() needs a single decomposition; index the batch first")
        return Camera(float(self.f), float(self.x0), float(self.y0), Brown(b1=float(self.b1), b2=float(self.b2)))


def decompose(L):
    """Interior and exterior orientation from DLT parameters (RQ decomposition).

    ``P[:, :3] = rho K diag(1, 1, -1) R^T`` with ``K`` upper triangular with
    positive diagonal (the RQ decomposition) and ``center = -P[:, :3]^-1
    P[:, 3]``; see the module docstring for ``K`` against ``f, x0, y0, b1, b2``.

    Parameters
    ----------
    L : array_like, shape (..., 11)

    Returns
    -------
    Decomposition

    Examples
    --------
    A vertical camera 100 m above the origin, f = 150 mm, principal point (1, 2) mm:

    >>> L = np.array([1.5, 0, -0.01, 1, 0, 1.5, -0.02, 2, 0, 0, -0.01])
    >>> d = decompose(L)
    >>> [round(float(v), 9) + 0.0 for v in (d.f, d.x0, d.y0, d.b1, d.b2)]
    [150.0, 1.0, 2.0, 0.0, 0.0]
    >>> d.center.round(9) + 0.0, bool(np.abs(d.R - np.eye(3)).max() < 1e-15)
    (array([  0.,   0., 100.]), True)
    """
    L = np.asarray(L, dtype=float)
    if L.shape[-1:] != (11,):
        raise InputError(f"L must have shape (..., 11), got {L.shape}")
    if not np.isfinite(L).all():
        raise InputError("L contains NaN or infinite values")
    P = np.concatenate([L, np.ones(L.shape[:-1] + (1,))], axis=-1).reshape(L.shape[:-1] + (3, 4))
    M = P[..., :3]
    if np.any(np.abs(np.linalg.det(M)) <= 1e-300):
        raise DegenerateGeometryError("decompose: the 3 x 3 part of the DLT matrix is singular (no central projection)")
    K, Q = _rq(M)
    # Q = +-diag(1, 1, -1) R^T with det(diag(1, 1, -1) R^T) = -1
    sign = -np.sign(np.linalg.det(Q))
    R = sign[..., None, None] * np.swapaxes(Q, -1, -2) * np.array([1.0, 1.0, -1.0])
    K = K / K[..., 2:3, 2:3]
    f = K[..., 1, 1]
    return Decomposition(
        f=f, x0=K[..., 0, 2], y0=K[..., 1, 2], b1=f / K[..., 0, 0] - 1.0, b2=-K[..., 0, 1] / K[..., 0, 0],
        R=R, center=-np.linalg.solve(M, P[..., 3:])[..., 0],
    )


def _rq(M):
    """RQ decomposition ``M = K Q`` (batched), ``K`` upper triangular with positive diagonal."""
    flip = np.eye(3)[::-1]
    Q0, R0 = np.linalg.qr(np.swapaxes(flip @ M, -1, -2))
    K = flip @ np.swapaxes(R0, -1, -2) @ flip
    Q = flip @ np.swapaxes(Q0, -1, -2)
    s = np.sign(np.diagonal(K, axis1=-2, axis2=-1))
    s = np.where(s == 0, 1.0, s)
    return K * s[..., None, :], Q * s[..., :, None]


# --------------------------------------------------------------------------
# the result and the public function
# --------------------------------------------------------------------------
@dataclass
class DLT(lsq.Estimate):
    """Result of :func:`dlt` (batch dimensions ``...``).

    Fields
    ------
    L : (..., 11)
        ``L1 ... L11``.
    sigma0 : (...)
        A posteriori standard deviation of unit weight (mm with unit weights,
        dimensionless with ``sigma``), redundancy ``2 n - 11``.
    cov, cofactor : (..., 11, 11)
        ``sigma0^2 Q`` and ``Q``.
    residuals : (..., n, 2)
        Computed - observed image coordinates (mm).
    iterations, converged, termination : (...)
        From the engine; 0, True and "linear solution (not refined)" with
        ``refine=False``.
    adjustment : closerange.lsq.Adjustment or None
        The engine's result (None with ``refine=False``).
    """

    L: np.ndarray

    def project(self, XYZ):
        """Image coordinates (..., n, 2) of object points (..., n, 3) (eq. 5)."""
        XYZ = np.asarray(XYZ, dtype=float)
        if XYZ.ndim < 2 or XYZ.shape[-1] != 3:
            raise InputError(f"XYZ must have shape (..., n, 3), got {XYZ.shape}")
        return dlt_projection(self.L, XYZ)[0]

    def decompose(self):
        """Interior and exterior orientation, see :func:`decompose`."""
        return decompose(self.L)

    def summary(self):
        """The engine's report, the parameters with their standard deviations and the decomposition."""
        if self.adjustment is not None:
            lines = [self.adjustment.summary()]
        else:
            lines = [DLTModel.title + " (linear solution, not refined)"]
        if np.ndim(self.sigma0) == 0:
            std = np.sqrt(np.clip(np.diagonal(self.cov), 0.0, None))
            lines.append("  parameters (a posteriori std)")
            lines += [f"    {name:<5}{value:>18.9g} +- {s:.3g}" for name, value, s in zip(NAMES, self.L, std)]
            d = self.decompose()
            lines.append(f"  interior: f {d.f:.6g}  x0 {d.x0:.6g}  y0 {d.y0:.6g}  b1 {d.b1:.3g}  b2 {d.b2:.3g}")
            lines.append("  perspective centre " + "  ".join(f"{c:.6f}" for c in d.center))
        return "\n".join(lines)


def dlt(xy, XYZ, refine=True, sigma=None, options=None):
    """The 11 DLT parameters of an image from >= 6 non-coplanar known points.

    The normalised linear solution (:func:`linear_dlt`) refined on the
    engine :func:`closerange.lsq.adjust` (:class:`DLTModel`, eq. 6), which
    minimises the weighted image residuals.

    Parameters
    ----------
    xy : array_like, shape (..., n, 2)
        Measured image coordinates (mm; x right, y up), n >= 6.
    XYZ : array_like, shape (..., n, 3)
        Object points, not coplanar. Batch dimensions of ``xy``, ``XYZ`` and
        ``sigma`` broadcast; a single problem needs none.
    refine : bool
        Refine the linear solution (default). With False the linear solution
        is returned with its statistics at that solution.
    sigma : float or array_like, shape (..., n) or (..., n, 2), optional
        Standard deviation of the image coordinates (mm). None: unit weights.
    options : closerange.lsq.Options, optional

    Returns
    -------
    DLT
        ``L`` (..., 11), ``sigma0``, ``cov``, ``cofactor``, ``residuals``,
        ``iterations``, ``converged``, ``termination``, ``adjustment``;
        methods ``project``, ``decompose``, ``summary``.

    Raises
    ------
    InputError
        Wrong shapes, NaN or infinite values, fewer than 6 points, sigma not
        positive, bad ``options``.
    DegenerateGeometryError
        Coplanar or collinear object points, points that do not determine the
        parameters, the object origin in the principal plane, points on both
        sides of the camera.

    References
    ----------
    Okamoto, eqs. 1, 5, 6. Abdel-Aziz & Karara (1971). Hartley (1997).

    Examples
    --------
    A camera with f = 150 mm, principal point (1, -2) mm, 2 % affinity, 1 km up:

    >>> import closerange
    >>> camera = closerange.Camera(150.0)
    >>> XYZ = np.array([[0, 0, 0], [400, 0, 30], [0, 400, 60], [400, 400, 10],
    ...                 [200, 100, 90], [100, 300, 20], [300, 200, 50.0]])
    >>> xy = camera.project(np.eye(3), [200.0, 200.0, 1000.0], XYZ)
    >>> xy = xy * [1.02, 1.0] + [1.0, -2.0]
    >>> d = dlt(xy, XYZ).decompose()
    >>> [round(float(v), 6) + 0.0 for v in (d.f, d.x0, d.y0, 1 / (1 + d.b1), d.b2)]
    [150.0, 1.0, -2.0, 1.02, 0.0]
    >>> d.center.round(6) + 0.0
    array([ 200.,  200., 1000.])
    """
    options = lsq.checked_options(options)
    image_points, object_points, weights, batch = _prepare(xy, XYZ, sigma)
    n = image_points.shape[1]
    L = _linear(image_points, object_points, batch).reshape(batch + (11,))
    model = DLTModel(image_points.reshape(batch + (n, 2)), object_points.reshape(batch + (n, 3)),
                     None if weights is None else weights.reshape(batch + (n, 2)))
    if refine:
        adjustment = lsq.adjust(model, L, options)
        return DLT(L=adjustment.x, sigma0=adjustment.sigma0, cov=adjustment.cov, cofactor=adjustment.cofactor,
                   residuals=adjustment.residuals.reshape(batch + (n, 2)), iterations=adjustment.iterations,
                   converged=adjustment.converged, termination=lsq.deferred(lambda: adjustment.termination), adjustment=adjustment)
    l, A, p = model.linearize(L)
    p = np.ones_like(l) if p is None else p
    Q = np.linalg.inv(np.einsum("...ki,...k,...kj->...ij", A, p, A))
    v = -l
    _, sigma0 = lsq.redundancy_sigma0(np.einsum("...k,...k,...k->...", v, p, v), np.count_nonzero(p > 0, axis=-1),
                                      11, 0)
    return DLT(L=L, sigma0=sigma0[()], cov=np.asarray(sigma0)[..., None, None] ** 2 * Q, cofactor=Q,
               residuals=v.reshape(batch + (n, 2)), iterations=np.zeros(batch, dtype=int)[()],
               converged=np.ones(batch, dtype=bool)[()],
               termination=np.full(batch, "linear solution (not refined)")[()], adjustment=None)


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------
def _prepare(xy, XYZ, sigma):
    """Validated flat arrays: image (m, n, 2), object (m, n, 3), weights (m, n, 2) or None, batch shape."""
    image_points = points(xy, "xy", 2)
    object_points = points(XYZ, "XYZ", 3)
    n = image_points.shape[-2]
    if object_points.shape[-2] != n:
        raise InputError(f"xy has {n} points but XYZ has {object_points.shape[-2]}")
    if n < MIN_POINTS:
        raise InputError(f"dlt needs at least {MIN_POINTS} points (11 parameters, 2 equations per point), got {n}")
    shapes = [image_points.shape[:-2], object_points.shape[:-2]]
    weights = None
    if sigma is not None:
        s = np.asarray(sigma, dtype=float)
        if s.ndim == 0 or s.shape[-1] != 2 or s.shape[-2:-1] != (n,):
            s = s[..., None]  # per point (..., n) or a scalar
        try:
            s = np.broadcast_to(s, np.broadcast_shapes(s.shape[:-2], *shapes) + (n, 2))
        except ValueError:
            raise InputError(f"sigma must be a scalar or have shape (..., n) or (..., n, 2) with n = {n}, "
                             f"got {np.shape(sigma)}") from None
        if not (np.isfinite(s).all() and (s > 0).all()):
            raise InputError("sigma must be positive and finite")
        shapes.append(s.shape[:-2])
        weights = 1.0 / s**2
    try:
        batch = np.broadcast_shapes(*shapes)
    except ValueError:
        raise InputError(f"the batch dimensions of xy {image_points.shape[:-2]} and XYZ {object_points.shape[:-2]} "
                         "do not broadcast") from None
    flat = (int(np.prod(batch)), n)
    image_points = np.broadcast_to(image_points, batch + (n, 2)).reshape(flat + (2,))
    object_points = np.broadcast_to(object_points, batch + (n, 3)).reshape(flat + (3,))
    if weights is not None:
        weights = np.broadcast_to(weights, batch + (n, 2)).reshape(flat + (2,))
    return image_points, object_points, weights, batch
