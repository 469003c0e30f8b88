"""The metric camera: interior orientation, distortion, collinearity.

Conventions (DESIGN.md): image coordinates x right, y up, in the unit of the
focal length (mm by default); the camera looks along -z of its own frame;
``R`` maps image-space vectors to object space, so an object point ``X`` has
the image-space vector ``u = R^T (X - center)`` and projects by the
collinearity equations (Lu Jue, eq. 1)::

    x - x0 = -f u_x / u_z,    y - y0 = -f u_y / u_z,

in front of the camera when ``u_z < 0``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .exceptions import InputError

__all__ = ["Camera", "Brown", "DISTORTION_PARAMETERS", "backward_correction", "brown_partials", "brown_terms",
           "collinearity"]


#: Brown's coefficients, in the order of :func:`backward_correction` (and of the bundle's camera vector after
#: ``f, x0, y0``)
DISTORTION_PARAMETERS = ("k1", "k2", "k3", "p1", "p2", "b1", "b2")
#: the magnitude of any number closerange computes with (0 aside): squares and products of such numbers stay
#: finite and normal in float64
MAGNITUDE = (1e-100, 1e100)


def _check_number(name, value):
    """``value`` itself if it is a real, finite number (not a bool, not complex) of magnitude 0 or within
    :data:`MAGNITUDE`; an array of such numbers (one per problem of a batch) as a read-only float array;
    else an InputError naming ``name`` (and the element at fault)."""
    if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, (bool, np.bool_)):
        a, where = np.asarray(value, dtype=float), ""
    elif isinstance(value, (list, tuple, np.ndarray)) and np.ndim(value) > 0:
        a = np.asarray(value)
        if a.dtype.kind not in "iuf" or a.size == 0:
            raise InputError(f"{name} must be a real number or a non-empty array of real numbers, got {value!r}")
        a = a.astype(float)
        bad = ~np.isfinite(a) | ((a != 0) & ((np.abs(a) < MAGNITUDE[0]) | (np.abs(a) > MAGNITUDE[1])))
        k = np.unravel_index(int(np.argmax(bad)), a.shape)
        where = "[" + ", ".join(str(int(i)) for i in k) + "]"
        value = float(a[k])
    else:
        raise InputError(f"{name} must be a real number, got {value!r}")
    if not np.isfinite(value):
        raise InputError(f"{name}{where} must be a finite number, got {value!r}")
    if value != 0 and not MAGNITUDE[0] <= abs(value) <= MAGNITUDE[1]:
        raise InputError(f"{name}{where} = {value!r} is outside the range closerange computes with "
                         f"({MAGNITUDE[0]:g} to {MAGNITUDE[1]:g} in magnitude, or 0)")
    if a.ndim == 0:
        return value
    a.setflags(write=False)
    return a


def _per_point(value):
    """A parameter of each problem (shape (...)) against points (..., n): a trailing axis for arrays."""
    return value[..., None] if isinstance(value, np.ndarray) else value


class _Parameters:
    """What :class:`Brown` and :class:`Camera` share: numbers or arrays (one per problem of a batch), checked."""

    _fields: tuple = ()

    def _check(self, prefix):
        for name in self._fields:
            object.__setattr__(self, name, _check_number(f"{prefix}{name}", getattr(self, name)))

    def _arrays(self):
        return [getattr(self, name) for name in self._fields if isinstance(getattr(self, name), np.ndarray)]

    def _set_shape(self):
        """Fix ``shape`` once (the parameters are frozen); ValueError where they do not broadcast."""
        arrays = self._arrays()
        object.__setattr__(self, "_shape", np.broadcast_shapes(*(a.shape for a in arrays)) if arrays else ())

    @property
    def shape(self):
        """The batch shape of the parameters: () for one camera."""
        return self._shape

    def _replaced(self, change):
        """A copy with ``change(array)`` applied to every array parameter."""
        values = {name: getattr(self, name) for name in self._fields}
        for name, value in values.items():
            if isinstance(value, np.ndarray):
                values[name] = change(value)
        return values

    def _key(self):
        values = [getattr(self, n) for n in self._fields]
        return tuple((v.shape, v.tobytes()) if isinstance(v, np.ndarray) else v for v in values)

    def __eq__(self, other):
        return type(self) is type(other) and self._key() == other._key()

    def __hash__(self):
        return hash(self._key())


@dataclass(frozen=True, eq=False)
class Brown(_Parameters):
    """Photogrammetric ("backward") Brown distortion, as PhotoModeler, Australis
    and DBAT use it: the *measured* point is corrected (DESIGN.md).

    With ``d = (x - x0, y - y0)``, ``a = [[1 + b1, b2], [0, 1]] d``, ``r^2 = |a|^2``::

        corrected = a + a (k1 r^2 + k2 r^4 + k3 r^6)
                    + [p1 (r^2 + 2 ax^2) + 2 p2 ax ay, 2 p1 ax ay + p2 (r^2 + 2 ay^2)]

    Coefficients in powers of the focal-length unit (k1 in mm^-2 ...): numbers,
    or arrays of one value per problem of a batch (leading dimensions that
    broadcast with the problems', see :class:`Camera`).
    """

    k1: float = 0.0
    k2: float = 0.0
    k3: float = 0.0
    p1: float = 0.0
    p2: float = 0.0
    b1: float = 0.0
    b2: float = 0.0
    _fields = ("k1", "k2", "k3", "p1", "p2", "b1", "b2")

    def __post_init__(self):
        self._check("distortion ")
        try:
            self._set_shape()
        except ValueError:
            raise InputError("the distortion coefficients' batch shapes " + ", ".join(
                f"{n} {getattr(self, n).shape}" for n in self._fields if isinstance(getattr(self, n), np.ndarray))
                + " do not broadcast") from None

    def correct(self, d, derivatives=False):
        """Corrected reduced coordinates from measured ``d = (x - x0, y - y0)``, shape (..., 2); with
        ``derivatives`` also their derivatives (:func:`backward_correction`)."""
        coefficients = np.stack(np.broadcast_arrays(*(_per_point(getattr(self, name)) for name in self._fields)),
                                axis=-1)
        return backward_correction(d, coefficients, derivatives)


def brown_terms(dx, dy, k1, k2, k3, p1, p2, b1, b2):
    """The terms of Brown's backward correction of the reduced point ``(dx, dy)`` (mm), elementwise on arrays
    or scalars: the affine-corrected point ``(ax, ay)``, ``r^2``, ``K = k1 r^2 + k2 r^4 + k3 r^6`` and the
    corrected point ``(cx, cy)``. The one copy of the formula: :func:`backward_correction` calls it on arrays,
    the bundle's compiled kernels compile it.

    >>> [round(float(v), 12) for v in brown_terms(10.0, 0.0, 1e-4, 0, 0, 0, 0, 0, 0)]
    [10.0, 0.0, 100.0, 0.01, 10.1, 0.0]
    """
    ax = (1.0 + b1) * dx + b2 * dy
    ay = dy
    r2 = ax * ax + ay * ay
    K = r2 * (k1 + r2 * (k2 + r2 * k3))
    cx = ax * (1.0 + K) + p1 * (r2 + 2 * ax * ax) + 2 * p2 * ax * ay
    cy = ay * (1.0 + K) + 2 * p1 * ax * ay + p2 * (r2 + 2 * ay * ay)
    return ax, ay, r2, K, cx, cy


def brown_partials(ax, ay, r2, K, k1, k2, k3, p1, p2):
    """``d c / d a`` of Brown's correction at the affine-corrected point ``(ax, ay)`` (with ``r^2`` and ``K`` of
    :func:`brown_terms`), elementwise: ``(dcx/dax, dcx/day, dcy/day)``; ``dcy/dax = dcx/day``. The one copy:
    :func:`backward_correction` and the bundle's compiled kernels call it."""
    Kp2 = 2.0 * (k1 + r2 * (2.0 * k2 + 3.0 * r2 * k3))  # 2 dK / d r^2
    cx_ax = 1.0 + K + ax * ax * Kp2 + 6 * p1 * ax + 2 * p2 * ay
    cx_ay = ax * ay * Kp2 + 2 * p1 * ay + 2 * p2 * ax
    cy_ay = 1.0 + K + ay * ay * Kp2 + 2 * p1 * ax + 6 * p2 * ay
    return cx_ax, cx_ay, cy_ay


def backward_correction(d, coefficients, derivatives=False):
    """Brown's backward correction of measured reduced coordinates (docs/CONVENTIONS.md), batched.

    The one copy of the formula: :meth:`Brown.correct` and the bundle
    (:func:`closerange.bundle.metric.brown_correction`, on its camera vectors) call it.

    Parameters
    ----------
    d : array_like, shape (..., 2)
        Measured coordinates reduced to the principal point, ``x - x0, y - y0``.
    coefficients : array_like, shape (..., 7)
        ``k1, k2, k3, p1, p2, b1, b2`` (:data:`DISTORTION_PARAMETERS`), one set for all points or one per
        point (leading dimensions broadcasting with ``d``'s).
    derivatives : bool
        Also return the derivatives.

    Returns
    -------
    corrected : ndarray, shape (..., 2)
    d_measured : ndarray, shape (..., 2, 2)
        ``d corrected / d d`` (with ``derivatives``).
    d_coefficients : ndarray, shape (..., 2, 7)
        ``d corrected / d (k1, k2, k3, p1, p2, b1, b2)`` (with ``derivatives``).

    Examples
    --------
    >>> backward_correction([10.0, 0.0], [1e-4, 0, 0, 0, 0, 0, 0]).round(12).tolist()  # 10 + 10 * 1e-4 * 100
    [10.1, 0.0]
    """
    d = np.asarray(d, dtype=float)
    c = np.asarray(coefficients, dtype=float)
    k1, k2, k3, p1, p2, b1, b2 = (c[..., i] for i in range(7))
    dx, dy = d[..., 0], d[..., 1]
    ax, ay, r2, K, cx, cy = brown_terms(dx, dy, k1, k2, k3, p1, p2, b1, b2)
    corrected = np.stack([cx, cy], -1)
    if not derivatives:
        return corrected
    cx_ax, cx_ay, cy_ay = brown_partials(ax, ay, r2, K, k1, k2, k3, p1, p2)
    cy_ax = cx_ay
    one = 1.0 + b1
    d_measured = np.stack([np.stack([cx_ax * one, cx_ax * b2 + cx_ay], -1),
                           np.stack([cy_ax * one, cy_ax * b2 + cy_ay], -1)], -2)
    d_coefficients = np.stack([
        np.stack([ax * r2, ax * r2**2, ax * r2**3, r2 + 2 * ax * ax, 2 * ax * ay, cx_ax * dx, cx_ax * dy], -1),
        np.stack([ay * r2, ay * r2**2, ay * r2**3, 2 * ax * ay, r2 + 2 * ay * ay, cy_ax * dx, cy_ax * dy], -1),
    ], -2)
    return corrected, d_measured, d_coefficients


@dataclass(frozen=True, eq=False)
class Camera(_Parameters):
    """Interior orientation of a metric camera, or of one camera per problem of a batch.

    Parameters
    ----------
    f : float or array_like
        Principal distance (mm, or whatever unit the image coordinates use).
    x0, y0 : float or array_like
        Principal point, same unit.
    distortion : Brown or None
        Applied to measured points by :meth:`image_vectors`.

    Every parameter (and every coefficient of ``distortion``) may be an
    array of one value per problem: its shape (``shape``, the broadcast of
    them all) is a batch shape that broadcasts with the leading dimensions of
    the problems, so that problems with different cameras are solved in one
    call (:func:`closerange.resection`, :func:`closerange.relative_orientation`).

    Examples
    --------
    >>> cam = Camera(50.0)
    >>> xy = cam.project(np.eye(3), np.zeros(3), [[1.0, 2.0, -10.0]])
    >>> xy.tolist()
    [[5.0, 10.0]]
    >>> cam.image_vectors(xy).tolist()
    [[5.0, 10.0, -50.0]]
    >>> two = Camera([50.0, 25.0])  # one camera per problem
    >>> two.shape, two.project(np.eye(3), np.zeros(3), [[1.0, 2.0, -10.0]]).tolist()
    ((2,), [[[5.0, 10.0]], [[2.5, 5.0]]])
    """

    f: float
    x0: float = 0.0
    y0: float = 0.0
    distortion: Brown | None = None
    _fields = ("f", "x0", "y0")

    def __post_init__(self):
        self._check("camera ")
        if np.any(np.asarray(self.f) <= 0):
            if np.ndim(self.f) == 0:
                raise InputError(f"camera principal distance f must be positive, got {self.f!r}")
            k = np.unravel_index(int(np.argmax(self.f <= 0)), self.f.shape)
            raise InputError(f"camera principal distance f[{', '.join(str(int(i)) for i in k)}] must be positive, "
                             f"got {float(self.f[k])!r}")
        if self.distortion is not None and not isinstance(self.distortion, Brown):
            raise InputError("camera distortion must be a closerange.Brown or None")
        try:
            self._set_shape()
        except ValueError:
            raise InputError("the camera parameters' batch shapes " + ", ".join(
                f"{n} {getattr(self, n).shape}" for n in self._fields if isinstance(getattr(self, n), np.ndarray))
                + " do not broadcast" + (" with the distortion's" if self.distortion is not None else "")) from None

    def _arrays(self):
        return super()._arrays() + ([] if self.distortion is None else self.distortion._arrays())

    def _key(self):
        return super()._key() + (self.distortion,)

    @property
    def principal_point(self):
        """``(x0, y0)``: a pair of numbers, or an array (..., 2) for a batch."""
        if isinstance(self.x0, np.ndarray) or isinstance(self.y0, np.ndarray):
            x0, y0 = np.broadcast_arrays(self.x0, self.y0)
            return np.stack([x0, y0], axis=-1)
        return (self.x0, self.y0)

    def _at_points(self):
        """f (scalar or (..., 1)) and the principal point ((2,) or (..., 1, 2)) against points (..., n, ...)."""
        pp = self.principal_point
        return _per_point(self.f), (pp[..., None, :] if isinstance(pp, np.ndarray) else pp)

    def flat(self, batch):
        """The camera of every problem of a batch of shape ``batch`` (which ``shape`` broadcasts to),
        flattened to ``(prod(batch),)``; ``self`` for one camera."""
        if self._shape == ():
            return self

        def change(a):
            return np.broadcast_to(a, batch).reshape(-1)

        distortion = None if self.distortion is None else Brown(**self.distortion._replaced(change))
        return Camera(**self._replaced(change), distortion=distortion)

    def take(self, index):
        """The cameras of the problems ``index`` of a flat batch (:meth:`flat`); ``self`` for one camera."""
        if self._shape == ():
            return self
        distortion = None if self.distortion is None else Brown(**self.distortion._replaced(lambda a: a[index]))
        return Camera(**self._replaced(lambda a: a[index]), distortion=distortion)

    def image_vectors(self, xy):
        """Image-space vectors ``(x - x0, y - y0, -f)`` of measured points, distortion corrected.

        ``xy`` has shape (..., 2); the result (..., 3). For a batch of cameras
        ``xy`` is (..., n, 2), its leading dimensions broadcasting with ``shape``.
        """
        xy = np.asarray(xy, dtype=float)
        f, pp = self._at_points()
        d = xy - pp
        if self.distortion is not None:
            d = self.distortion.correct(d)
        return np.concatenate([d, np.broadcast_to(-f, d.shape[:-1])[..., None]], axis=-1)

    def project(self, R, center, XYZ):
        """Collinearity projection (eq. 1) of object points, without distortion.

        ``R`` (..., 3, 3), ``center`` (..., 3), ``XYZ`` (..., n, 3) broadcast;
        returns (..., n, 2).
        """
        return _projection(self, R, center, XYZ)[-1]

    def correction_jacobian(self, xy):
        """``d corrected / d measured`` (..., 2, 2) at measured image coordinates ``xy`` (..., 2) (the identity
        without distortion): the weights of observations that enter through corrected coordinates."""
        xy = np.asarray(xy, dtype=float)
        if self.distortion is None:
            return np.broadcast_to(np.eye(2), xy.shape + (2,)).copy()
        return self.distortion.correct(xy - self._at_points()[1], derivatives=True)[1]

    def corrected(self, xy):
        """Measured image coordinates (..., 2) corrected for distortion (photogrammetric model): ``xy``
        itself without distortion, else the corrected reduced coordinates plus the principal point."""
        if self.distortion is None:
            return np.asarray(xy, dtype=float)
        pp = self._at_points()[1]
        return self.distortion.correct(np.asarray(xy, dtype=float) - pp) + pp


def collinearity(camera, R, center, XYZ):
    """Collinearity equations (Lu Jue eq. 1) and their Jacobian (eq. 5).

    Parameters
    ----------
    camera : Camera
    R : array_like, shape (..., 3, 3)
        Image -> object rotation; its nine elements are the unknowns
        ``a1 a2 a3 b1 b2 b3 c1 c2 c3`` (row-major ``R.ravel()``).
    center : array_like, shape (..., 3)
        Perspective centre.
    XYZ : array_like, shape (..., n, 3)
        Object points.

    Returns
    -------
    xy : ndarray, shape (..., n, 2)
        Projected image coordinates (no distortion).
    d_center : ndarray, shape (..., n, 2, 3)
        ``d(x, y) / d(Xs, Ys, Zs)``; ``d(x, y) / d(X, Y, Z)`` is its negative.
    d_R : ndarray, shape (..., n, 2, 9)
        ``d(x, y) / d(a1 ... c3)``.
    depth : ndarray, shape (..., n)
        ``u_z = a3 dX + b3 dY + c3 dZ`` (Z-bar of eq. 5); negative in front.
    """
    D, u, zbar, f, reduced, xy = _projection(camera, R, center, XYZ)
    # both rows of the Jacobian share coef[a, k] = f delta_ak + (x, y)_a delta_k2: d(x, y)_a / d R[i, k] =
    # -coef[a, k] dX_i / zbar and d(x, y)_a / d center_i = (f R[i, a] + (x, y)_a R[i, 2]) / zbar (eq. 5)
    coef = reduced[..., :, None] * _E2 + (f * _E01 if np.ndim(f) == 0 else f[..., None, None] * _E01)
    Rt = np.swapaxes(R, -1, -2)[..., None, :, :]
    f_point = f if np.ndim(f) == 0 else f[..., None, None]
    d_center = (f_point * Rt[..., :2, :] + reduced[..., :, None] * Rt[..., 2:, :]) / zbar[..., None]
    d_R = (D / -zbar)[..., None, :, None] * coef[..., :, None, :]
    return xy, d_center, d_R.reshape(xy.shape + (9,)), np.broadcast_to(zbar[..., 0], xy.shape[:-1])


def _projection(camera, R, center, XYZ):
    """Eq. 1: dX = X - center (..., n, 3), u = R^T dX, zbar = u_z (..., n, 1), f against the points,
    the reduced image coordinates (x - x0, y - y0) and xy (..., n, 2)."""
    D = np.asarray(XYZ, dtype=float) - np.asarray(center, dtype=float)[..., None, :]
    u = np.einsum("...ik,...ni->...nk", np.asarray(R, dtype=float), D)  # u_k = sum_i R[i, k] dX_i
    zbar = u[..., 2:]
    f, pp = camera._at_points()
    reduced = (-f * u[..., :2]) / zbar if np.ndim(f) == 0 else (-f[..., None] * u[..., :2]) / zbar
    return D, u, zbar, f, reduced, reduced + pp


_E01 = np.eye(2, 3)  # (x, y)_a against the rotation column k: delta_ak
_E2 = np.array([0.0, 0.0, 1.0])  # ... and delta_k2
