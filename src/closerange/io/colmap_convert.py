"""COLMAP's conventions to closerange's and back: poses, pixels and cameras (the conventions and the
measured accuracy of the distortion fits: :mod:`closerange.io.colmap`)."""
from __future__ import annotations

import numpy as np

from ..camera import Brown, Camera
from ..exceptions import InputError
from ..rotation import from_quaternion, to_quaternion
from .colmap_model import CAMERA_MODELS, _SUPPORTED, ColmapCamera, _integer

__all__ = ["pose_to_closerange", "pose_from_closerange", "pixels_to_image", "image_to_pixels",
           "camera_to_closerange", "camera_from_closerange", "forward_distortion"]

_FLIP = np.array([1.0, -1.0, -1.0])  # F = diag(1, -1, -1): COLMAP's camera frame -> closerange's image frame
_GRID = 33  # points per image side of the distortion fit


# --------------------------------------------------------------------------
# poses and pixels
# --------------------------------------------------------------------------
def _array(value, what, tail):
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise InputError(f"{what} must be numeric ({error})") from None
    if a.shape[a.ndim - len(tail):] != tail or a.ndim < len(tail):
        raise InputError(f"{what} must have shape (..., {', '.join(map(str, tail))}), got {a.shape}")
    if not np.isfinite(a).all():
        bad = np.argwhere(~np.isfinite(a).all(axis=tuple(range(-len(tail), 0))))[0]
        raise InputError(f"{what}{bad.tolist()} is not finite" if a.ndim > len(tail) else f"{what} is not finite")
    return a


def pose_to_closerange(qvec, tvec):
    """COLMAP's pose (world -> camera quaternion and translation) as closerange's ``(R, center)``.

    ``R_cw`` from the quaternion (normalised), then ``R = R_cw^T F`` with
    ``F = diag(1, -1, -1)`` and ``center = -R_cw^T T`` (see the module
    docstring): ``R`` maps image-space vectors (x right, y up, looking along
    -z) to object space, Lu Jue eq. 2.

    Parameters
    ----------
    qvec : array_like (..., 4)
        ``QW QX QY QZ``, unit norm within 1e-6.
    tvec : array_like (..., 3)
        ``TX TY TZ``; broadcasts with ``qvec``.

    Returns
    -------
    R : ndarray (..., 3, 3)
    center : ndarray (..., 3)

    Raises
    ------
    InputError
        Wrong shape, non-finite values, a quaternion whose norm is not 1.

    Examples
    --------
    >>> R, center = pose_to_closerange([1, 0, 0, 0], [0, 0, 5])
    >>> R + 0.0, center + 0.0
    (array([[ 1.,  0.,  0.],
           [ 0., -1.,  0.],
           [ 0.,  0., -1.]]), array([ 0.,  0., -5.]))
    """
    q, t = _array(qvec, "qvec", (4,)), _array(tvec, "tvec", (3,))
    norm = np.linalg.norm(q, axis=-1)
    if not np.all(np.abs(norm - 1) <= 1e-6):
        bad = np.argwhere(~(np.abs(np.atleast_1d(norm) - 1) <= 1e-6))[0]
        at = f"qvec{bad.tolist()}" if q.ndim > 1 else "qvec"
        raise InputError(f"{at} has norm {np.atleast_1d(norm)[tuple(bad)]:.9g}, not 1: not a unit quaternion")
    R_cw = from_quaternion(q / norm[..., None])
    return np.swapaxes(R_cw, -1, -2) * _FLIP, -np.einsum("...ji,...j->...i", R_cw, t)


def pose_from_closerange(R, center):
    """closerange's ``(R, center)`` as COLMAP's pose; inverse of :func:`pose_to_closerange`.

    ``R_cw = F R^T``, ``T = -R_cw center``; the quaternion has ``QW >= 0``.

    Parameters
    ----------
    R : array_like (..., 3, 3)
        Image -> object rotations.
    center : array_like (..., 3)
        Perspective centres; broadcasts with ``R``.

    Returns
    -------
    qvec : ndarray (..., 4)
    tvec : ndarray (..., 3)

    Raises
    ------
    InputError
        Wrong shape, non-finite values, an ``R`` that is not a rotation
        (``|R^T R - I| > 1e-9`` or ``det R < 0``).

    Examples
    --------
    >>> qvec, tvec = pose_from_closerange(np.diag([1.0, -1.0, -1.0]), [0, 0, -5])
    >>> qvec + 0.0, tvec + 0.0
    (array([1., 0., 0., 0.]), array([0., 0., 5.]))
    """
    R, c = _array(R, "R", (3, 3)), _array(center, "center", (3,))
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    wrong = ~(err <= 1e-9) | ~(np.linalg.det(R) > 0)
    if np.any(wrong):
        bad = np.argwhere(np.atleast_1d(wrong))[0]
        at = f"R{bad.tolist()}" if R.ndim > 2 else "R"
        raise InputError(f"{at} is not a rotation matrix (|R^T R - I| = {np.atleast_1d(err)[tuple(bad)]:.2g}, "
                         f"det > 0 required)")
    R_cw = _FLIP[:, None] * np.swapaxes(R, -1, -2)
    return to_quaternion(R_cw), -np.einsum("...ij,...j->...i", R_cw, c)


def _positive(value, what="pixel_size"):
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) or \
            not (np.isfinite(value) and value > 0):
        raise InputError(f"{what} must be a positive number, got {value!r}")
    return float(value)


def pixels_to_image(xy_px, pixel_size):
    """COLMAP pixels (x right, y down, origin at the image corner) -> closerange image coordinates.

    ``x = col * pixel_size``, ``y = -row * pixel_size`` (DESIGN.md); the same
    origin, so no half-pixel shift.

    Parameters
    ----------
    xy_px : array_like (..., 2)
    pixel_size : float
        mm per pixel (1.0: image coordinates in pixels, y up).

    Returns
    -------
    ndarray (..., 2)

    Examples
    --------
    >>> pixels_to_image([[0.5, 0.5], [640, 480]], 0.005).tolist()
    [[0.0025, -0.0025], [3.2, -2.4]]
    """
    ps = _positive(pixel_size)
    return _array(xy_px, "xy_px", (2,)) * (ps, -ps)


def image_to_pixels(xy, pixel_size):
    """closerange image coordinates -> COLMAP pixels; inverse of :func:`pixels_to_image`.

    Examples
    --------
    >>> image_to_pixels([[3.2, -2.4]], 0.005).tolist()
    [[640.0, 480.0]]
    """
    ps = _positive(pixel_size)
    return _array(xy, "xy", (2,)) / (ps, -ps)


# --------------------------------------------------------------------------
# cameras
# --------------------------------------------------------------------------
def _grid(width, height):
    col, row = np.meshgrid(np.linspace(0.0, width, _GRID), np.linspace(0.0, height, _GRID))
    return col.ravel(), row.ravel()


def _forward(coefficients, u, v):
    """COLMAP's OPENCV distortion of normalised points and its Jacobian (models.h, OpenCVCameraModel)."""
    k1, k2, p1, p2 = coefficients
    r2 = u * u + v * v
    radial = k1 * r2 + k2 * r2 * r2
    ud = u + u * radial + 2 * p1 * u * v + p2 * (r2 + 2 * u * u)
    vd = v + v * radial + 2 * p2 * u * v + p1 * (r2 + 2 * v * v)
    dr = 2 * k1 + 4 * k2 * r2  # d radial / d u = dr u
    J = np.array([[1 + radial + dr * u * u + 2 * p1 * v + 6 * p2 * u, dr * u * v + 2 * p1 * u + 2 * p2 * v],
                  [dr * u * v + 2 * p2 * v + 2 * p1 * u, 1 + radial + dr * v * v + 2 * p2 * u + 6 * p1 * v]])
    return ud, vd, J


def _undistort(camera, ud, vd):
    """Invert COLMAP's forward distortion at measured normalised points (Newton's method)."""
    with np.errstate(all="ignore"):  # a folding distortion may diverge: judged below
        u, v = _newton(camera, ud, vd)
        fu, fv, J = _forward(camera.distortion, u, v)
        worst = np.abs(fu - ud) + np.abs(fv - vd)
        inverted = np.all(worst <= 1e-12) and np.all(J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0] > 0)
    if not inverted:
        raise InputError(f"COLMAP camera {camera.camera_id} ({camera.model}, distortion {camera.distortion}) "
                         "cannot be inverted over its image format: the distortion folds the image")
    return u, v


def _newton(camera, ud, vd):
    u, v = ud.copy(), vd.copy()
    for _ in range(50):
        fu, fv, J = _forward(camera.distortion, u, v)
        det = J[0, 0] * J[1, 1] - J[0, 1] * J[1, 0]
        du, dv = (J[1, 1] * (fu - ud) - J[0, 1] * (fv - vd)) / det, (J[0, 0] * (fv - vd) - J[1, 0] * (fu - ud)) / det
        u, v = u - du, v - dv
        if np.all(np.abs(du) + np.abs(dv) <= 1e-15 * (1 + np.abs(u) + np.abs(v))):
            break
    return u, v


def _lstsq(columns, target):
    """Least squares of ``target`` (2, N) on ``columns`` (n, 2, N): (coefficients, residuals (2, N))."""
    A = columns.reshape(len(columns), -1).T
    c = np.linalg.lstsq(A, target.ravel(), rcond=None)[0]
    return c, (target.ravel() - A @ c).reshape(target.shape)


def camera_to_closerange(camera, pixel_size=1.0):
    """A COLMAP camera as a closerange :class:`~closerange.Camera` (mm, y up, Brown's correction).

    ``f = fy ps``, ``x0 = cx ps``, ``y0 = -cy ps``, ``b1 = fy / fx - 1``
    (exact, see the module docstring). COLMAP's forward distortion is
    converted by fitting Brown's ``k1, k2, k3`` (and ``p1, p2`` when the
    camera has decentering) by linear least squares: on a 33 x 33 grid of
    measured pixels spanning the image format, COLMAP's model is inverted by
    Newton's method to machine precision, and Brown's correction of the
    measured point (linear in its coefficients) is fitted to the undistorted
    point. ``fit_rms_px`` is the RMS length of the remaining misfit over the
    grid in pixels: how far the corrected point misses the true undistorted
    point. Zero distortion converts exactly (``fit_rms_px = 0``; the
    distortion is None unless ``fx != fy``).

    Parameters
    ----------
    camera : ColmapCamera
    pixel_size : float
        mm per pixel; 1.0 keeps closerange's image coordinates in pixels.

    Returns
    -------
    camera : closerange.Camera
    fit_rms_px : float

    Raises
    ------
    InputError
        Not a ColmapCamera, a bad pixel size, a distortion that folds the image.

    References
    ----------
    Lu Jue's paper, eq. 1 (collinearity, with the corrected image point).

    Examples
    --------
    >>> cam, rms = camera_to_closerange(ColmapCamera(1, "PINHOLE", 1000, 800, (1000.0, 1010.0, 500.0, 400.0)), 0.01)
    >>> round(cam.f, 12), round(cam.x0, 12), round(cam.y0, 12), round(cam.distortion.b1, 12), rms
    (10.1, 5.0, -4.0, 0.01, 0.0)
    >>> cam, rms = camera_to_closerange(ColmapCamera(1, "SIMPLE_RADIAL", 1000, 800, (1000.0, 500.0, 400.0, 0.05)))
    >>> print(f"k1 = {cam.distortion.k1 * cam.f ** 2:.4f}, fit {rms:.1e} px")
    k1 = -0.0500, fit 1.5e-05 px
    """
    if not isinstance(camera, ColmapCamera):
        raise InputError(f"camera must be a ColmapCamera, got {type(camera).__name__}")
    ps = _positive(pixel_size)
    fx, fy, cx, cy = camera.intrinsics
    f, b1 = fy * ps, fy / fx - 1.0
    brown = {}
    rms = 0.0
    if any(camera.distortion):
        col, row = _grid(camera.width, camera.height)
        ud, vd = (col - cx) / fx, (row - cy) / fy
        u, v = _undistort(camera, ud, vd)
        # Brown's affinity-corrected point a = f (ud, -vd); fit its correction in units of f
        ax, ay = ud, -vd
        r2 = ax * ax + ay * ay
        terms = {"k1": (ax * r2, ay * r2), "k2": (ax * r2 ** 2, ay * r2 ** 2), "k3": (ax * r2 ** 3, ay * r2 ** 3)}
        if any(camera.distortion[2:]):
            terms.update(p1=(r2 + 2 * ax * ax, 2 * ax * ay), p2=(2 * ax * ay, r2 + 2 * ay * ay))
        c, res = _lstsq(np.array(list(terms.values())), np.array([u - ax, -v - ay]))
        power = {"k1": 2, "k2": 4, "k3": 6, "p1": 1, "p2": 1}
        brown = {name: float(value) / f ** power[name] for name, value in zip(terms, c)}
        rms = float(np.sqrt(np.mean((res[0] * fx) ** 2 + (res[1] * fy) ** 2)))
    distortion = Brown(**brown, b1=b1) if brown or b1 else None
    return Camera(f, cx * ps, -cy * ps, distortion), rms


def camera_from_closerange(camera, model, width, height, pixel_size=1.0, camera_id=1, area=None):
    """A closerange :class:`~closerange.Camera` as a COLMAP camera of ``model``.

    ``fy = f / ps``, ``fx = f / ((1 + b1) ps)``, ``cx = x0 / ps``,
    ``cy = -y0 / ps``. Brown's correction is converted to COLMAP's forward
    distortion by linear least squares: on a 33 x 33 grid of measured pixels
    spanning the image format, Brown's correction gives the undistorted point
    exactly, and COLMAP's distortion of it (linear in its coefficients) is
    fitted to the measured point. ``fit_rms_px`` is the RMS length of the
    remaining reprojection misfit over the grid in pixels. Zero distortion
    converts exactly.

    Parameters
    ----------
    camera : closerange.Camera
    model : str
        One of :data:`CAMERA_MODELS`.
    width, height : int
        Image format, pixels.
    pixel_size : float
        mm per pixel of the image coordinates (1.0 if they are in pixels).
    camera_id : int
    area : (col0, row0, col1, row1), optional
        The part of the image the fit covers, px (default: all of it; :func:`forward_distortion`).

    Returns
    -------
    camera : ColmapCamera
    fit_rms_px : float

    Raises
    ------
    InputError
        What the model cannot hold: the shear ``b2`` (COLMAP has no skew), the
        affinity ``b1`` with a single focal length (SIMPLE_PINHOLE,
        SIMPLE_RADIAL, RADIAL), any distortion with a pinhole model; a bad
        model name, size or pixel size.

    Examples
    --------
    >>> colmap, rms = camera_from_closerange(Camera(10.1, 5.0, -4.0, Brown(b1=0.01)), "PINHOLE", 1000, 800, 0.01)
    >>> [round(p, 9) for p in colmap.params], rms
    ([1000.0, 1010.0, 500.0, 400.0], 0.0)
    """
    if not isinstance(camera, Camera):
        raise InputError(f"camera must be a closerange.Camera, got {type(camera).__name__}")
    if model not in CAMERA_MODELS:
        raise InputError(f"model must be one of {_SUPPORTED}, got {model!r}")
    width, height = _integer(width, "width", 1), _integer(height, "height", 1)
    ps = _positive(pixel_size)
    b = camera.distortion or Brown()
    names = CAMERA_MODELS[model]
    if b.b2:
        raise InputError(f"the camera's shear b2 = {b.b2:.6g} cannot be converted: COLMAP's camera models have no "
                         "skew")
    if b.b1 and "fx" not in names:
        raise InputError(f"the camera's affinity b1 = {b.b1:.6g} needs two focal lengths, which COLMAP model {model} "
                         "does not have: use PINHOLE or OPENCV")
    terms = [name for name in ("k1", "k2", "p1", "p2") if name in names or (name == "k1" and "k" in names)]
    if any((b.k1, b.k2, b.k3, b.p1, b.p2)) and not terms:
        raise InputError(f"the camera's lens distortion cannot be held by COLMAP model {model}, which has none: use "
                         "SIMPLE_RADIAL, RADIAL or OPENCV")
    (fx, fy, cx, cy), coefficients, rms = forward_distortion(camera, terms, width, height, ps, area)
    values = {"f": fy, "fx": fx, "fy": fy, "cx": cx, "cy": cy, "k": coefficients.get("k1"), **coefficients}
    return ColmapCamera(camera_id, model, width, height, tuple(values[name] for name in names)), rms


def forward_distortion(camera, terms, width, height, pixel_size=1.0, area=None):
    """OpenCV's (and COLMAP's) forward distortion ``terms`` (of ``k1 k2 k3 p1 p2``) fitted to a closerange
    camera's Brown correction (:func:`camera_from_closerange`: linear least squares on a grid over the format,
    or over ``area`` ``(col0, row0, col1, row1)`` px: where the calibration has points, since a polynomial
    fitted to a part of the image says nothing beyond it).

    Returns ``((fx, fy, cx, cy) px, {term: coefficient}, fit_rms_px)``; the principal point in closerange's pixel
    frame (the image's corner; OpenCV's is half a pixel off).

    Examples
    --------
    >>> (fx, fy, cx, cy), c, rms = forward_distortion(Camera(10.0, 5.0, -4.0), ("k1",), 1000, 800, 0.01)
    >>> (fx, fy, cx, cy), c, rms
    ((1000.0, 1000.0, 500.0, 400.0), {'k1': 0.0}, 0.0)
    """
    ps = _positive(pixel_size)
    b = camera.distortion or Brown()
    fx, fy, cx, cy = camera.f / ((1 + b.b1) * ps), camera.f / ps, camera.x0 / ps, -camera.y0 / ps
    coefficients, rms = dict.fromkeys(terms, 0.0), 0.0
    if any((b.k1, b.k2, b.k3, b.p1, b.p2)):
        col0, row0, col1, row1 = (0.0, 0.0, width, height) if area is None else area
        col, row = _grid(col1 - col0, row1 - row0)
        col, row = col + col0, row + row0
        corrected = b.correct(np.stack([col * ps - camera.x0, -row * ps - camera.y0], axis=-1))
        u, v = corrected[:, 0] / camera.f, -corrected[:, 1] / camera.f
        r2 = u * u + v * v
        basis = {"k1": (u * r2, v * r2), "k2": (u * r2 ** 2, v * r2 ** 2), "k3": (u * r2 ** 3, v * r2 ** 3),
                 "p1": (2 * u * v, r2 + 2 * v * v), "p2": (r2 + 2 * u * u, 2 * u * v)}
        c, res = _lstsq(np.array([basis[name] for name in terms]), np.array([(col - cx) / fx - u, (row - cy) / fy - v]))
        coefficients = dict(zip(terms, c.tolist()))
        rms = float(np.sqrt(np.mean((res[0] * fx) ** 2 + (res[1] * fy) ** 2)))
    return (fx, fy, cx, cy), coefficients, rms


# --------------------------------------------------------------------------
# projects and results
# --------------------------------------------------------------------------
