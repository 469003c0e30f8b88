"""Space intersection: object points from two or more oriented images (Lu Jue, section 3.2).

Each image ``j`` with rotation ``R_j`` (image -> object), perspective centre
``C_j`` and camera gives two collinearity equations (eq. 1) for the point
``X``; linearised they are eq. 13 with unknowns ``dX, dY, dZ``, no
conditions, solved on the engine :func:`closerange.lsq.adjust`. The
derivatives come from :func:`closerange.camera.collinearity` (the derivative
with respect to the point is minus ``d_center``).

Three parts, kept apart so each can be tested alone:

* :func:`linear_intersection`: the closed-form start, the point nearest to
  all rays in the least-squares sense, ``sum_j |(I - d_j d_j^T)(X - C_j)|^2``
  with unit ray directions ``d_j``: the 3 x 3 normal equations
  ``sum_j (I - d_j d_j^T) X = sum_j (I - d_j d_j^T) C_j``, batched, no SVD.
  :func:`intersect_rays` is the same closed form for rays listed one by one
  (a network's observations), accumulated per point without a dense
  image axis.
* :func:`refine_point`: the collinearity adjustment of eq. 13 from a start.
* :func:`intersect`: both.

Many points are intersected at once: ``xy`` (..., m, 2) with the orientations
of the ``m`` images shared, and an ``observed`` mask (..., m) for points not
seen in every image (an unobserved ray gets zero weight). The coordinates are
reduced to the mean of the perspective centres during the adjustment, which
keeps the engine's relative step test meaningful for large (e.g. UTM)
coordinates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..camera import Camera, collinearity
from ..exceptions import DegenerateGeometryError, InputError
from ..lsq import Estimate, adjust, checked_options, deferred

__all__ = ["Point", "IntersectionModel", "linear_intersection", "intersect_rays", "refine_point", "intersect"]

PARALLEL_TOLERANCE = 1e-10  # smallest / largest eigenvalue of sum (I - d d^T): about 4 arcsec for two rays
_UNIT_CAMERA = Camera(1.0)


@dataclass
class Point(Estimate):
    """Result of :func:`intersect`. Arrays carry the batch dimensions ``(...)``.

    Fields
    ------
    xyz : (..., 3)
        Object coordinates.
    cov, cofactor : (..., 3, 3)
        A posteriori covariance ``sigma0^2 Q`` and cofactor ``Q``; ``Q`` is
        the a priori covariance when ``sigma`` was given.
    sigma0 : (...,)
        A posteriori standard deviation of unit weight (mm with unit
        weights, unitless with ``sigma``); NaN when the redundancy is 0.
    residuals : (..., m, 2)
        Computed - observed image coordinates (mm, distortion-corrected
        measurements); also for unobserved rays with finite coordinates,
        NaN where the input was NaN.
    iterations, converged, termination
        From the engine.
    adjustment : closerange.lsq.Adjustment
        The engine's result (coordinates reduced to the mean perspective centre).
    """

    xyz: np.ndarray

    def summary(self):
        """The engine's report plus the coordinates and their standard deviations."""
        std = np.sqrt(np.diagonal(self.cov, axis1=-2, axis2=-1))
        text = [self.adjustment.summary(), ""]
        if self.xyz.ndim == 1:
            text.append("  X Y Z                   " + "  ".join(f"{c:.6f} +- {s:.2g}" for c, s in zip(self.xyz, std)))
        else:
            median = np.median(std.reshape(-1, 3), axis=0)
            text.append("  std X Y Z (median)      " + "  ".join(f"{s:.3g}" for s in median))
        weighted = self.adjustment.weights.reshape(self.residuals.shape) > 0
        rms = np.sqrt((np.where(weighted, self.residuals, 0.0) ** 2).sum() / weighted.sum())
        text.append(f"  {'RMS image residual':<24}{rms:>10.3g}")
        return "\n".join(text)


class IntersectionModel:
    """Observation equations of eq. 13 for the engine.

    Unknowns ``x = (X, Y, Z)`` (..., 3); observations: the reduced,
    distortion-corrected image coordinates ``(x - x0, y - y0)`` of the ``m``
    images, image by image. ``image_points`` (..., m, 2), ``R`` (..., m, 3, 3),
    ``centers`` (..., m, 3), ``f`` (m,) principal distances, ``weights``
    (..., m, 2).
    """

    title = "space intersection: collinearity equations (Lu Jue eq. 13)"
    names = ("X", "Y", "Z")

    def __init__(self, image_points, R, centers, f, weights):
        self.image_points = image_points
        self.R = R
        self.centers = centers
        self.f = f
        self.weights = weights

    def project(self, x):
        """Reduced image coordinates ``(..., m, 2)`` and ``d computed / d x`` ``(..., m, 2, 3)``."""
        x = np.asarray(x, dtype=float)
        xy, d_center, _, _ = collinearity(_UNIT_CAMERA, self.R, self.centers, x[..., None, None, :])
        # collinearity is proportional to f: scale the unit-camera projection per image
        return self.f[:, None] * xy[..., 0, :], -self.f[:, None, None] * d_center[..., 0, :, :]

    def linearize(self, x):
        computed, A = self.project(x)
        l = self.image_points - computed
        shape = l.shape[:-2] + (2 * l.shape[-2],)
        return l.reshape(shape), A.reshape(shape + (3,)), np.broadcast_to(self.weights, l.shape).reshape(shape)

    def conditions(self, x):
        return None


def linear_intersection(xy, R, centers, cameras, observed=None):
    """Closed-form start: the point nearest to all observed rays (least squares).

    Solves ``sum_j (I - d_j d_j^T) X = sum_j (I - d_j d_j^T) C_j`` with the unit
    ray directions ``d_j = R_j (x - x0, y - y0, -f) / |.|`` (distortion
    corrected), for every point at once. Unique when the rays are not
    parallel, so there is one candidate.

    Parameters and Raises as :func:`intersect`.

    Returns
    -------
    xyz : ndarray, shape (..., 3)

    Examples
    --------
    >>> from closerange import Camera
    >>> cam = Camera(50.0)
    >>> R = np.stack([np.eye(3), np.eye(3)])
    >>> centers = np.array([[0.0, 0.0, 10.0], [2.0, 0.0, 10.0]])
    >>> xy = cam.project(R, centers, [[1.0, 1.0, 0.0]])[:, 0]  # (m, 2)
    >>> linear_intersection(xy, R, centers, cam).round(9).tolist()
    [1.0, 1.0, 0.0]
    """
    data = _validate(xy, R, centers, cameras, None, observed)
    return data["reference"] + _start(data)


def _ray_projectors(d):
    """``I - d d^T`` (..., 3, 3) across unit ray directions ``d`` (..., 3): the normal-equation block of a ray."""
    return np.eye(3) - d[..., :, None] * d[..., None, :]


def intersect_rays(directions, centers, point, n_points):
    """The closed form of :func:`linear_intersection` for rays listed one by one.

    Ray ``k`` leaves ``centers[k]`` along ``directions[k]`` (object frame, any length) towards point
    ``point[k]``; per point ``sum_k (I - d_k d_k^T) X = sum_k (I - d_k d_k^T) C_k`` is accumulated with
    ``bincount`` (no loop over rays, no dense image axis) and solved where the rays are not parallel.

    Parameters
    ----------
    directions, centers : array_like, shape (k, 3)
    point : array_like of int, shape (k,)
        The point of each ray, in ``range(n_points)``.
    n_points : int

    Returns
    -------
    xyz : ndarray, shape (n_points, 3)
        NaN for points whose rays are parallel (smallest eigenvalue of the
        normal matrix at most ``PARALLEL_TOLERANCE`` times the largest) or
        that have fewer than two rays.
    eigenvalues : ndarray, shape (n_points, 3)
        Of each normal matrix, ascending: for two unit rays meeting at
        angle ``g`` the smallest is ``1 - cos g``; the caller tests the angle
        with them.

    Examples
    --------
    >>> C = np.array([[0.0, 0, 10], [2, 0, 10], [0, 0, 10]])
    >>> X = np.array([[1.0, 1, 0], [1.0, 1, 0], [5, 5, 5]])
    >>> xyz, ev = intersect_rays(X - C, C, [0, 0, 1], 2)
    >>> (xyz[0].round(12) + 0.0).tolist(), bool(np.isnan(xyz[1]).all())
    ([1.0, 1.0, 0.0], True)
    """
    d = np.asarray(directions, dtype=float)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    point = np.asarray(point, dtype=np.int64)
    P = _ray_projectors(d).reshape(-1, 9)
    b = np.einsum("kij,kj->ki", P.reshape(-1, 3, 3), np.asarray(centers, dtype=float))
    M = np.stack([np.bincount(point, P[:, i], n_points) for i in range(9)], axis=-1).reshape(-1, 3, 3)
    b = np.stack([np.bincount(point, b[:, i], n_points) for i in range(3)], axis=-1)
    eigenvalues = np.linalg.eigvalsh(M)
    good = eigenvalues[:, 0] > PARALLEL_TOLERANCE * eigenvalues[:, -1]
    xyz = np.full((n_points, 3), np.nan)
    xyz[good] = np.linalg.solve(M[good], b[good][..., None])[..., 0]
    return xyz, eigenvalues


def refine_point(xy, R, centers, cameras, xyz, sigma=None, observed=None, options=None):
    """Collinearity adjustment of eq. 13 from approximate object coordinates ``xyz`` (..., 3).

    Parameters, Returns and Raises as :func:`intersect`.

    Examples
    --------
    >>> from closerange import Camera
    >>> cam = Camera(50.0)
    >>> R = np.stack([np.eye(3), np.eye(3)])
    >>> centers = np.array([[0.0, 0.0, 10.0], [2.0, 0.0, 10.0]])
    >>> xy = cam.project(R, centers, [[1.0, 1.0, 0.0]])[:, 0]
    >>> point = refine_point(xy, R, centers, cam, [0.5, 0.5, 1.0])
    >>> point.xyz.round(9).tolist(), bool(point.converged)
    ([1.0, 1.0, 0.0], True)
    """
    data = _validate(xy, R, centers, cameras, sigma, observed)
    xyz = _array("xyz", xyz, "(..., 3)")
    if xyz.shape[-1:] != (3,) or not np.isfinite(xyz).all():
        raise InputError(f"xyz must be finite with shape (..., 3), got shape {xyz.shape}")
    try:
        start = np.broadcast_to(xyz - data["reference"], data["batch"] + (3,))
    except ValueError:
        raise InputError(f"xyz of shape {xyz.shape} does not match the points {data['batch']}") from None
    return _refine(data, start, checked_options(options))


def intersect(xy, R, centers, cameras, sigma=None, observed=None, options=None):
    """Object coordinates of points measured in two or more oriented images.

    The linear ray intersection (:func:`linear_intersection`) starts the
    collinearity adjustment (:func:`refine_point`): 3 unknowns, 2
    observations per ray, no conditions.

    Parameters
    ----------
    xy : array_like, shape (..., m, 2)
        Measured image coordinates (mm; x right, y up) of each point in the
        ``m`` images. Entries of unobserved rays may be NaN.
    R : array_like, shape (m, 3, 3) or (..., m, 3, 3)
        Rotations image -> object of the images (shared by all points, or
        per point).
    centers : array_like, shape (m, 3) or (..., m, 3)
        Perspective centres, object units.
    cameras : Camera or sequence of m Camera
        One camera for all images, or one per image; measured points are
        corrected for its distortion.
    sigma : None, float or array_like (..., m)
        Standard deviation (mm) of the image coordinates, for all or per
        image point; None means unit weights.
    observed : None or array_like of bool, shape (..., m)
        Which rays exist; None means all. A point needs at least 2 observed
        rays; unobserved rays get zero weight.
    options : closerange.lsq.Options or None

    Returns
    -------
    Point
        ``xyz`` (..., 3), ``cov``/``cofactor`` (..., 3, 3), ``sigma0``,
        ``residuals`` (..., m, 2), ``iterations``, ``converged``,
        ``termination``, ``adjustment``, ``summary()``.

    Raises
    ------
    InputError
        Wrong shapes, NaN in an observed ray, in ``R`` or ``centers``, a
        matrix that is not a rotation, a point with fewer than 2 observed
        rays (naming the point in a batch).
    DegenerateGeometryError
        Parallel rays, or a point that lies behind an image (naming image and
        point).

    References
    ----------
    Lu Jue, section 3.2, eq. 13; collinearity eq. 1 and its derivatives eq. 5.

    Examples
    --------
    Two convergent images of Lu Jue's case study (Table 1):

    >>> from closerange import Camera
    >>> from closerange.rotation import from_angles
    >>> cam = Camera(50.0)
    >>> R = from_angles([-30, 0], [0, -30], [0, 0], degrees=True)
    >>> centers = np.array([[18.0, 5.0, 12.0], [5.0, 18.0, 12.0]])
    >>> xy = cam.project(R, centers, [[5.0, 5.0, 11.0]])[:, 0]
    >>> point = intersect(xy, R, centers, cam)
    >>> point.xyz.round(9).tolist(), int(point.adjustment.redundancy)
    ([5.0, 5.0, 11.0], 1)
    """
    data = _validate(xy, R, centers, cameras, sigma, observed)
    return _refine(data, _start(data), checked_options(options))


def _point(batch, flat):
    """'point (i, ...) ' in a batch, 'the point ' for one point."""
    return f"point {tuple(int(i) for i in np.unravel_index(flat, batch))}" if batch else "the point"


def _start(data):
    """Linear intersection in reduced coordinates, checked for parallel rays and depth."""
    image_points = data["image_points"]
    minus_f = np.broadcast_to(-data["f"][:, None], image_points.shape[:-1] + (1,))
    vectors = np.concatenate([image_points, minus_f], axis=-1)
    d = np.einsum("...ij,...j->...i", data["R"], vectors)
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    P = _ray_projectors(d) * data["observed"][..., None, None]
    M = P.sum(axis=-3)
    b = np.einsum("...mij,...mj->...i", P, data["centers"])
    _check_baseline(data)
    eig = np.linalg.eigvalsh(M)
    parallel = eig[..., 0] <= PARALLEL_TOLERANCE * eig[..., -1]
    if parallel.any():
        flat = np.flatnonzero(parallel)[0]
        raise DegenerateGeometryError(
            f"the rays of {_point(data['batch'], flat)} are parallel: they do not intersect"
        )
    xyz = np.linalg.solve(M, b[..., None])[..., 0]
    _check_depth(data, xyz)
    return xyz


def _check_baseline(data):
    """Rays that all start from one perspective centre meet there: no baseline, no distance (a point behind
    its images would be the wrong reason)."""
    C, observed = data["centers"], data["observed"]
    C = np.broadcast_to(C, observed.shape + (3,))
    mean = (C * observed[..., None]).sum(axis=-2) / np.maximum(observed.sum(axis=-1), 1)[..., None]
    spread = np.where(observed, np.linalg.norm(C - mean[..., None, :], axis=-1), 0.0).max(axis=-1)
    scale = 1.0 + np.abs(C).max(axis=(-2, -1))
    one = spread <= 1e-12 * scale
    if one.any():
        flat = np.flatnonzero(one)[0]
        raise DegenerateGeometryError(f"the rays of {_point(data['batch'], flat)} all start from one perspective "
                                      "centre (the images' centres coincide): with no baseline its distance is not "
                                      "determined")


def _check_depth(data, xyz):
    # depth u_z = (R^T (X - C))_z of eq. 5 (Z-bar); negative in front of the camera
    depth = np.einsum("...mi,...mi->...m", data["R"][..., :, 2], xyz[..., None, :] - data["centers"])
    behind = (depth >= 0) & data["observed"]
    if behind.any():
        flat = np.flatnonzero(behind)[0]
        m = behind.shape[-1]
        raise DegenerateGeometryError(
            f"{_point(data['batch'], flat // m)} lies behind image {flat % m}: its rays do not meet in front "
            "of the cameras"
        )


def _equations(data):
    weights = np.repeat((data["observed"] * data["weight"])[..., None], 2, axis=-1)
    return IntersectionModel(data["image_points"], data["R"], data["centers"], data["f"], weights)


def _refine(data, xyz0, options):
    eq = _equations(data)
    adj = adjust(eq, xyz0, options)
    _check_depth(data, adj.x)
    residuals = adj.residuals.reshape(adj.x.shape[:-1] + data["image_points"].shape[-2:])
    residuals = np.where(data["missing"][..., None], np.nan, residuals)
    return Point(
        xyz=adj.x + data["reference"], cov=adj.cov, cofactor=adj.cofactor, sigma0=adj.sigma0,
        residuals=residuals, iterations=adj.iterations, converged=adj.converged,
        termination=deferred(lambda: adj.termination), adjustment=adj,
    )


def _array(name, value, shape_text):
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be an array of numbers with shape {shape_text}") from None


def _validate(xy, R, centers, cameras, sigma, observed):
    """Checked arrays in reduced coordinates; the inputs are never modified."""
    xy = _array("xy", xy, "(..., m, 2)")
    if xy.ndim < 2 or xy.shape[-1] != 2:
        raise InputError(f"xy must have shape (..., m, 2), got {xy.shape}")
    m = xy.shape[-2]
    R = _array("R", R, "(m, 3, 3)")
    if R.ndim < 3 or R.shape[-3:] != (m, 3, 3):
        raise InputError(f"R must have shape (m, 3, 3) or (..., m, 3, 3) with m = {m} images, got {R.shape}")
    centers = _array("centers", centers, "(m, 3)")
    if centers.ndim < 2 or centers.shape[-2:] != (m, 3):
        raise InputError(f"centers must have shape (m, 3) or (..., m, 3) with m = {m} images, got {centers.shape}")
    if isinstance(cameras, Camera):
        cameras = [cameras] * m
    elif not (hasattr(cameras, "__len__") and len(cameras) == m and all(isinstance(c, Camera) for c in cameras)):
        raise InputError(f"cameras must be a closerange.Camera or a sequence of {m} Camera, one per image")
    if any(c.shape != () for c in cameras):
        raise InputError("cameras must be single cameras (one per image), not batches of cameras")
    for name, bad in (("R", ~np.isfinite(R).all(axis=(-2, -1))), ("centers", ~np.isfinite(centers).all(axis=-1))):
        if bad.any():
            raise InputError(f"{name} contains NaN or infinite values for image {np.flatnonzero(bad)[0] % m}")
    err = np.abs(np.swapaxes(R, -1, -2) @ R - np.eye(3)).max(axis=(-2, -1))
    not_rotation = (err > 1e-6) | (np.linalg.det(R) < 0)
    if not_rotation.any():
        image = np.flatnonzero(not_rotation)[0] % m
        raise InputError(f"R of image {image} is not a rotation matrix (R^T R != I or det R < 0)")
    if observed is None:
        seen = np.ones(xy.shape[:-1], dtype=bool)
    else:
        seen = np.asarray(observed)
        if seen.dtype != bool:
            raise InputError(f"observed must be a boolean array of shape (..., {m}), got dtype {seen.dtype}")
    if sigma is None:
        weight = np.ones(())
    else:
        s = _array("sigma", sigma, f"(..., {m})")
        if not (np.isfinite(s).all() and (s > 0).all()):
            raise InputError("sigma must be positive and finite (mm)")
        weight = 1.0 / s**2
    try:
        batch = np.broadcast_shapes(xy.shape[:-2], R.shape[:-3], centers.shape[:-2], seen.shape[:-1],
                                    np.shape(weight)[:-1])
        seen = np.broadcast_to(seen, batch + (m,))
        weight = np.broadcast_to(weight, batch + (m,))
    except (ValueError, IndexError):
        raise InputError(
            f"the shapes of xy {xy.shape}, R {R.shape}, centers {centers.shape}, observed {np.shape(observed)} "
            f"and sigma {np.shape(sigma)} do not broadcast to (..., {m})"
        ) from None
    xy = np.broadcast_to(xy, batch + (m, 2))
    missing = ~np.isfinite(xy).all(axis=-1)
    if (missing & seen).any():
        flat = np.flatnonzero(missing & seen)[0]
        raise InputError(f"xy of {_point(batch, flat // m)} in image {flat % m} is NaN or infinite but observed")
    count = seen.sum(axis=-1)
    if (count < 2).any():
        flat = np.flatnonzero(count < 2)[0]
        raise InputError(
            f"{_point(batch, flat)} is observed in {int(np.ravel(count)[flat])} image(s); "
            "intersection needs at least 2 rays"
        )
    xy = np.where(missing[..., None], 0.0, xy)
    if len(set(cameras)) == 1:
        image_points = cameras[0].image_vectors(xy)[..., :2]
    else:
        image_points = np.stack([c.image_vectors(xy[..., j, :])[..., :2] for j, c in enumerate(cameras)], axis=-2)
    reference = centers.mean(axis=-2)
    return {
        "batch": batch, "image_points": image_points, "R": R, "centers": centers - reference[..., None, :],
        "reference": reference, "f": np.array([c.f for c in cameras]), "observed": seen,
        "weight": weight, "missing": missing,
    }
