"""The metric model of the bundle (:mod:`closerange.bundle.metric` describes it): the interior orientation
as a parameter vector, Brown's backward correction with its derivatives and its inverse, and
:class:`MetricModel`, the block model of the solver (exterior orientation per image, interior orientation
per camera or per image, the points held among the outer unknowns).

References: Lu Jue, eqs. 1 and 5; D. C. Brown (1971), Close-range camera calibration.
"""
from __future__ import annotations

import numpy as np

from ..camera import Brown, Camera, backward_correction
from ..exceptions import InputError
from ..rotation import exp_so3
from .schur import kept, use_compiled

__all__ = ["CAMERA_PARAMETERS", "EO_NAMES", "RESIDUALS", "MetricModel", "camera_vector", "camera_from_vector",
           "brown_correction", "brown_inverse", "parameter_columns"]

CAMERA_PARAMETERS = ("f", "x0", "y0", "k1", "k2", "k3", "p1", "p2", "b1", "b2")
EO_NAMES = ("Xs", "Ys", "Zs", "theta_X", "theta_Y", "theta_Z")
#: Newton iterations of :func:`brown_inverse` at most
BROWN_ITERATIONS = 20
#: the observation equations (module docstring)
RESIDUALS = ("image", "corrected")
#: the affinity and shear: calibrating either chooses the "image" residuals by default
AFFINITY = [CAMERA_PARAMETERS.index("b1"), CAMERA_PARAMETERS.index("b2")]
_OF_IMAGE = " of image"  # the names of image-variant parameters: "x0 of image[3]"
_OF_POINT = " of point"  # the coordinates of held points: "X of point[12]"



def camera_vector(camera):
    """The 10 interior orientation parameters (:data:`CAMERA_PARAMETERS`) of a :class:`closerange.Camera`.

    Examples
    --------
    >>> camera_vector(Camera(50.0, 0.1, -0.2, Brown(k1=1e-5))).tolist()
    [50.0, 0.1, -0.2, 1e-05, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    """
    if not isinstance(camera, Camera):
        raise InputError(f"cameras must be closerange.Camera objects, got {type(camera).__name__}")
    d = camera.distortion or Brown()
    return np.array([camera.f, camera.x0, camera.y0, d.k1, d.k2, d.k3, d.p1, d.p2, d.b1, d.b2], dtype=float)


def camera_from_vector(values):
    """A :class:`closerange.Camera` from the 10 parameters (inverse of :func:`camera_vector`)."""
    v = [float(x) for x in np.asarray(values, dtype=float)]
    distortion = Brown(*v[3:]) if any(v[3:]) else None
    return Camera(v[0], v[1], v[2], distortion)


def brown_correction(d, camera):
    """Brown's backward correction and its derivatives on the bundle's camera vectors, batched:
    :func:`closerange.camera.backward_correction` with the coefficients ``camera[..., 3:]``.

    Parameters
    ----------
    d : array_like, shape (..., 2)
        Measured coordinates reduced to the principal point, ``x - x0``.
    camera : array_like, shape (..., 10)
        Interior orientation (:data:`CAMERA_PARAMETERS`).

    Returns
    -------
    corrected : ndarray, shape (..., 2)
    d_measured : ndarray, shape (..., 2, 2)
        ``d corrected / d d``.
    d_parameters : ndarray, shape (..., 2, 7)
        ``d corrected / d (k1, k2, k3, p1, p2, b1, b2)``.

    Examples
    --------
    >>> c, _, _ = brown_correction([10.0, 0.0], [50, 0, 0, 1e-4, 0, 0, 0, 0, 0, 0])
    >>> c.round(12).tolist()  # 10 + 10 * 1e-4 * 100
    [10.1, 0.0]
    """
    return backward_correction(d, np.asarray(camera, dtype=float)[..., 3:], derivatives=True)


def brown_inverse(corrected, camera, strict=True):
    """Measured coordinates whose Brown correction is ``corrected``: the inverse of
    :func:`brown_correction`, batched.

    Newton's iteration ``d <- d - J^-1 (correction(d) - corrected)`` from
    ``d = corrected``, with the correction's own 2 x 2 derivative ``J``, for
    all points at once, until every point's misclosure is below ``1e-13``
    of its radius plus 1e-15 (in two or three iterations for a real lens), at
    most :data:`BROWN_ITERATIONS`.

    Parameters
    ----------
    corrected : array_like, shape (..., 2)
        Corrected coordinates reduced to the principal point (mm): the
        collinearity projection ``-f u_xy / u_z``.
    camera : array_like, shape (..., 10)
        Interior orientation (:data:`CAMERA_PARAMETERS`).
    strict : bool
        Raise where the iteration does not converge (else NaN there: a trial
        state of an adjustment that the solver rejects).

    Returns
    -------
    ndarray, shape (..., 2)
        ``x - x0``, ``y - y0`` of the measured point.

    Raises
    ------
    InputError
        Distortion that cannot be inverted at a point (the iteration does
        not converge: the point is beyond the lens model's valid radius).

    Examples
    --------
    >>> cam = [50, 0, 0, 1e-4, 0, 0, 1e-5, 0, 0, 0]
    >>> d = brown_inverse([10.0, -5.0], cam)
    >>> np.allclose(brown_correction(d, cam)[0], [10.0, -5.0], rtol=0, atol=1e-12)
    True
    """
    target = np.asarray(corrected, dtype=float)
    camera = np.asarray(camera, dtype=float)
    tolerance = 1e-13 * np.linalg.norm(target, axis=-1) + 1e-15
    d = target.copy()
    for _ in range(BROWN_ITERATIONS):  # a loop over iterations, each on all points
        value, jacobian, _ = brown_correction(d, camera)
        misclosure = value - target
        done = np.linalg.norm(misclosure, axis=-1) <= tolerance
        if done.all():
            return d
        with np.errstate(all="ignore"):
            d = d - np.linalg.solve(jacobian, misclosure[..., None])[..., 0]
    if not strict:
        return np.where(done[..., None], d, np.nan)
    where = np.unravel_index(int(np.argmax(np.linalg.norm(misclosure, axis=-1) - tolerance)), tolerance.shape)
    raise InputError(f"the lens distortion cannot be inverted at corrected point {tuple(int(i) for i in where)} "
                     f"({', '.join(f'{v:.4g}' for v in target[where])} mm): beyond the model's valid radius")


# --------------------------------------------------------------------------
# the model for the solver
# --------------------------------------------------------------------------
class MetricModel:
    """Images (exterior orientation) and cameras (interior orientation, Brown) for the bundle solver.

    State ``(images (B, m, 12), io (B, m, 10))``: ``(Xs, Ys, Zs, a1 ... c3)``
    and the interior orientation (:data:`CAMERA_PARAMETERS`) of every image:
    the images of a camera share its parameters (one unknown, the same
    increment), except the *image-variant* ones (``variant``), which are one
    unknown per image. Outer unknowns: ``(dXs, dYs, dZs, theta)`` of every
    image, then the shared free camera parameters (camera by camera), then
    the image-variant ones (image by image). Observation equation: module
    docstring.

    Parameters
    ----------
    image_camera : (m,) int
        The camera of each image.
    free : (c, 10) bool
        Free interior orientation parameters shared by the camera's images.
    image : (k,) int
        The image of each observation.
    xy : (B, k, 2)
        Measured image coordinates.
    residuals : {"corrected", "image"}
        The observation equation (module docstring).
    labels : (image ids, camera ids, point ids)
        The user's ids for messages.
    variant : (c, 10) bool, optional
        Parameters calibrated per image (one value per image of the camera).
    point : (k,) int, optional
        The point of each observation; needed with ``held``.
    held : (s,) int, optional
        Points carried among the outer unknowns (after all others, 3 each), with their coordinates as a
        third state array (B, s, 3): the ends of distances (scale bars), whose observations couple them.
    kernel : {"numpy", "auto", "numba"}
        ``Options.kernel``: where :func:`closerange.bundle.schur.use_compiled` says so, a single problem's
        "corrected" residuals by the compiled kernels of :mod:`._metric_kernels` (numba), into arrays the
        model keeps: the arrays a call returns are overwritten by its next call of the same kind (with or
        without Jacobians).
    """

    def __init__(self, image_camera, free, image, xy, residuals="corrected", labels=(None, None, None),
                 variant=None, point=None, held=(), kernel="numpy"):
        if residuals not in RESIDUALS:
            raise InputError(f"residuals must be one of {RESIDUALS}, got {residuals!r}")
        self.residual_model = residuals
        self.image_camera = np.asarray(image_camera, dtype=np.int64)
        self.variant = np.zeros(np.shape(free), dtype=bool) if variant is None else np.asarray(variant, dtype=bool)
        self.free = np.asarray(free, dtype=bool) & ~self.variant
        self.image, self.xy = np.ascontiguousarray(image, dtype=np.int64), xy  # one signature of the kernels
        m, c = len(self.image_camera), len(self.free)
        self.m, self.n_cameras = m, c
        self.camera_column, self.column = parameter_columns(self.image_camera, self.free, self.variant)
        per_image = self.variant[self.image_camera]  # (m, 10)
        self.image_free = self.column >= 0
        self.calibrated = np.flatnonzero(self.image_free.any(axis=0))  # parameters free in some image
        self.held = np.asarray(held, dtype=np.int64)
        self.P_held = 6 * m + int(self.free.sum()) + int(per_image.sum())  # the first held point's column
        P = self.P_held + 3 * len(self.held)
        cols = self.column[self.image][:, self.calibrated]
        self.columns = np.concatenate([6 * self.image[:, None] + np.arange(6), np.where(cols >= 0, cols, P)],
                                      axis=1)
        if len(self.held):
            slot = np.full(int(max(self.held.max(), np.max(point, initial=0))) + 1, -1)
            slot[self.held] = np.arange(len(self.held))
            self.slot = slot[np.asarray(point, dtype=np.int64)]  # (k,) the held point of an observation, -1 none
            self.on_held = self.slot >= 0
            extra = np.where(self.on_held[:, None], self.P_held + 3 * self.slot[:, None] + np.arange(3), P)
            self.columns = np.concatenate([self.columns, extra], axis=1)
        self.image_of = self.image
        self.image_columns = 6 * np.arange(m)[:, None] + np.arange(6)
        self.names = (tuple(f"{name}[{j}]" for j in range(m) for name in EO_NAMES)
                      + tuple(f"{CAMERA_PARAMETERS[p]}[{j}]" for j, p in zip(*np.nonzero(self.free)))
                      + tuple(f"{CAMERA_PARAMETERS[p]}{_OF_IMAGE}[{i}]" for i, p in zip(*np.nonzero(per_image)))
                      + tuple(f"{axis}{_OF_POINT}[{i}]" for i in self.held for axis in "XYZ"))
        self.camera_names = EO_NAMES
        self.labels = labels
        calibration = "fixed interior orientation" if not self.image_free.any() else \
            "self-calibration of " + ", ".join(CAMERA_PARAMETERS[p] + (" (per image)" if self.variant[:, p].any()
                                                                       else "") for p in self.calibrated)
        where = ("residuals in the image: the projection distorted, compared with the measured point" if
                 residuals == "image" else "residuals of the corrected points, weighted as the measured ones")
        self.compiled, self.kept = None, {}
        if residuals == "corrected" and use_compiled(kernel, len(xy)):
            from . import _metric_kernels
            self.compiled = _metric_kernels
        self.title = (f"metric bundle, {m} images, {c} camera(s), {calibration} "
                      f"(collinearity, local rotation increments, Brown backward distortion; {where})")

    def label(self, base, j):
        """The user's id of index ``j`` of parameter ``base`` (``labels``): an image's for the exterior
        orientation, a point's for ``"point"``, a camera's for the interior orientation; else ``j``."""
        images, cameras, points = self.labels
        names = (images if base in EO_NAMES or base.endswith(_OF_IMAGE) else
                 points if base == "point" or base.endswith(_OF_POINT) else cameras)
        return str(names[j]) if names is not None and j < len(names) else str(j)

    def project(self, images, io, points):
        """Projection ``x_proj`` (B, k, 2), ``u_z`` (B, k) and the pieces of the Jacobian."""
        img = images[:, self.image]
        R = img[..., 3:].reshape(img.shape[:-1] + (3, 3))
        D = points - img[..., :3]
        u = (np.swapaxes(R, -1, -2) @ D[..., None])[..., 0]
        f = io[:, self.image, 0]
        proj = -f[..., None] * u[..., :2] / u[..., 2:]
        return proj, u[..., 2], R, D, f

    def residuals(self, state, points, jacobians=True):
        if len(self.held):
            v = self._residuals(state, np.where(self.on_held[None, :, None], state[2][:, self.slot], points),
                                jacobians)
            if not jacobians:
                return v
            v, Jc, Jp = v
            return v, np.concatenate([Jc, Jp * self.on_held[None, :, None, None]], axis=-1), Jp
        return self._residuals(state, points, jacobians)

    def _residuals(self, state, points, jacobians):
        images, io = state[:2]
        if self.compiled is not None and len(images) == 1:
            k, c = len(self.image), np.ascontiguousarray
            args = (c(images[0]), c(io[0]), self.image, c(points[0]), c(self.xy[0]))
            if not jacobians:
                return self.compiled.residuals(*args, kept(self.kept, "v", (k, 2)))[None]
            out = self.compiled.jacobians(*args, self.calibrated, kept(self.kept, "Jv", (k, 2)),
                                          kept(self.kept, "Jc", (k, 2, 6 + len(self.calibrated))),
                                          kept(self.kept, "Jp", (k, 2, 3)))
            return tuple(a[None] for a in out)
        proj, uz, R, D, f = self.project(images, io, points)
        cam = io[:, self.image]
        if self.residual_model == "image":  # the measured point the projection predicts, minus the measured one
            measured = cam[..., 1:3] + brown_inverse(proj, cam, strict=False)
            v = measured - self.xy
            if not jacobians:
                return v
        else:
            measured = self.xy
        corrected, d_measured, d_parameters = brown_correction(measured - cam[..., 1:3], cam)
        if self.residual_model == "corrected":
            v = proj - corrected
            if not jacobians:
                return v
        zero = np.zeros_like(uz)
        G = np.stack([np.stack([-f, zero, -proj[..., 0]], -1), np.stack([zero, -f, -proj[..., 1]], -1)],
                     -2) / uz[..., None, None]  # d proj / d u
        GRt = G @ np.swapaxes(R, -1, -2)  # d proj / d X
        Dx = np.zeros(D.shape + (3,))
        Dx[..., 0, 1], Dx[..., 0, 2], Dx[..., 1, 2] = -D[..., 2], D[..., 1], -D[..., 0]
        Dx = Dx - np.swapaxes(Dx, -1, -2)  # [D]x
        d_camera = np.concatenate([(proj / f[..., None])[..., None], d_measured, -d_parameters], axis=-1)
        Jc = np.concatenate([-GRt, GRt @ Dx, d_camera[..., self.calibrated]], axis=-1)
        if self.residual_model == "image":  # d measured = d_measured^-1 (d proj - d corrected) at the measured point
            with np.errstate(all="ignore"):
                inverse = np.linalg.inv(d_measured)
            return v, inverse @ Jc, inverse @ GRt
        return v, Jc, GRt

    def retract(self, state, delta):
        images, io = state[:2]
        B, m = images.shape[:2]
        d_img = delta[:, :6 * m].reshape(B, m, 6)
        R = exp_so3(d_img[..., 3:]) @ images[..., 3:].reshape(B, m, 3, 3)
        images = np.concatenate([images[..., :3] + d_img[..., :3], R.reshape(B, m, 9)], axis=-1)
        io = io.copy()
        io[:, self.image_free] += delta[:, self.column[self.image_free]]
        if len(self.held):
            return images, io, state[2] + delta[:, self.P_held:].reshape(B, -1, 3)
        return images, io

    def datum_vectors(self, datum, state, points):
        images = state[0]
        G_images, G_points = datum.vectors(images, points)
        B, d = len(points), G_images.shape[-1]
        G = np.zeros((B, len(self.names), d))
        G[:, :6 * self.m] = np.broadcast_to(G_images, (B, self.m, 6, d)).reshape(B, 6 * self.m, d)
        if len(self.held):  # the held points' rows, where they are datum points
            X = points.copy()
            X[:, self.held] = state[2]
            G_points = datum.vectors(images, X)[1]
            rows = G_points[:, self.held]
            if datum.points is not None:
                rows = rows * np.isin(self.held, datum.points)[None, :, None, None]
            G[:, self.P_held:] = rows.reshape(B, -1, d)
        return G, G_points

    def state_norm(self, state):
        images, io = state[:2]
        held = np.sum(state[2] ** 2, axis=(1, 2)) if len(self.held) else 0.0
        return np.sqrt(np.sum(images**2, axis=(1, 2)) + np.sum((io * self.image_free) ** 2, axis=(1, 2)) + held)

    def cameras(self, io, initial):
        """(B, c, 10) the interior orientation of each camera from the images' (B, m, 10): its images' common
        values, for an image-variant parameter the mean of its images' values; ``initial`` where a camera has
        no image."""
        count = np.bincount(self.image_camera, minlength=self.n_cameras)
        total = np.zeros(initial.shape)
        np.add.at(total, (slice(None), self.image_camera), io)
        return np.where(count[None, :, None] > 0, total / np.maximum(count, 1)[None, :, None], initial)


def parameter_columns(image_camera, free, variant):
    """The outer unknowns of the interior orientation (:class:`MetricModel`): ``camera_column`` (c, 10) of
    the shared free parameters (6 m + their index, camera by camera; -1 where fixed or image-variant) and
    ``column`` (m, 10) of every image's parameters (the camera's shared unknown, or the image's own for an
    image-variant parameter, numbered image by image after the shared ones; -1 fixed)."""
    image_camera = np.asarray(image_camera, dtype=np.int64)
    m, shared = len(image_camera), int(np.sum(free))
    camera_column = np.full(np.shape(free), -1, dtype=np.int64)
    camera_column[free] = 6 * m + np.arange(shared)
    per_image = variant[image_camera]
    column = camera_column[image_camera]
    column[per_image] = 6 * m + shared + np.arange(int(per_image.sum()))
    return camera_column, column
