"""The metric bundle: exterior orientation per image, interior orientation and Brown distortion per camera.

The model (:class:`MetricModel`, a block model of :mod:`closerange.bundle.solver`):

* **exterior orientation** per image: the perspective centre and the rotation
  ``R`` (image -> object, stored as its nine elements, docs/CONVENTIONS.md), updated by
  a local increment ``R <- exp([theta]x) R`` (a small rotation in the object
  frame, Rodrigues): no angles, so no singularity at any rotation;
* **interior orientation** per camera, shared by all its images: ``f, x0,
  y0`` and the photogrammetric ("backward") Brown distortion ``k1, k2, k3,
  p1, p2`` with affinity and shear ``b1, b2`` (:class:`closerange.Brown`),
  each parameter free or fixed per camera (self-calibration);
* **the observation equation**, one of two (``Options.residuals``):

  ``"corrected"``: the *measured* point is corrected, then compared with the
  collinearity projection, as PhotoModeler, Australis and DBAT do::

      v = x_proj(X, centre, R, f) - corrected(x_meas - x0; k, p, b)

  with ``x_proj = -f u_xy / u_z``, ``u = R^T (X - centre)`` (Lu Jue eq. 1)
  and ``corrected`` the Brown formula of docs/CONVENTIONS.md, weighted with the
  measured coordinates' weights (``1 / sigma^2``): exact without
  distortion, the standard approximation with it. It is a biased estimator
  where the correction scales the residuals with a free parameter: with the
  affinity ``b1`` free, ``(1 + b1)`` multiplies the x residuals, so a
  smaller ``b1`` lowers the cost (measured on calib1's geometry, 0.1 px,
  60 sets: ``b1`` biased by -0.95 of its standard deviation, ``y0`` by
  +0.6; ``tests/bundle/test_residual_models.py``).

  ``"image"``: the projection is distorted, i.e. the measured point that
  the model predicts is found by solving the backward model
  (:func:`brown_inverse`, Newton), and compared with the measured one::

      v = (x0 + brown_inverse(x_proj)) - x_meas

  weighted with the measurements' own weights: the maximum-likelihood
  estimator of Gaussian measurement noise, unbiased within its Monte Carlo
  error in the same test. Its Jacobian is exact, ``D^-1`` times the
  corrected model's Jacobian at the predicted point (``D = d corrected / d
  x``, by the implicit function theorem).

  The default (``residuals=None``) is ``"image"`` when ``b1`` or ``b2`` is
  calibrated, where the bias is of the order of the precision, and
  ``"corrected"`` otherwise, which reproduces PhotoModeler's and DBAT's
  adjustments, at a lower cost per iteration; the two differ by a small
  fraction of a standard deviation there (calib1: f, x0, y0 by 0.05-0.3). The summary names the model used.
  Both Jacobians are exact: the projection's (eq. 5, for the rotation
  increment ``du/dtheta = R^T [X - centre]x``) and the correction's with
  respect to ``x0, y0, k1 ... b2`` (``dv/dx0 = + d corrected / d x``).

The network description (:class:`MetricNetwork`, COLMAP's "config": what
takes part, what is free, how the datum is fixed), the solver options
(:class:`closerange.bundle.solver.Options`, frozen, unknown keys rejected)
and the result (:class:`MetricResult`) are kept apart. The datum is one of
:class:`DatumType`:

* ``"control"``: control points, fixed or weighted (``Control``), at least 7
  coordinates; check points (``check``) are held out of the adjustment,
  intersected from the adjusted images and compared afterwards;
* ``"minimal"``: exactly 7 fixed coordinates (``Control`` with ``axes``),
  e.g. X, Y, Z of two points and Z of a third: the datum without constraint
  on the shape;
* ``"inner-7"``: the inner constraints of a 7-parameter similarity
  (:func:`closerange.bundle.datum.similarity`) over all points or
  ``datum_points``;
* ``"inner-15"``: the projective datum of DLT networks, refused here (it is
  :func:`closerange.bundle.general.general_bundle`'s).

A result carries its precision into another datum by
:meth:`MetricResult.change_datum` (Baarda's S-transformation of the images,
points and their whole cofactor matrix; solve with
``Options(full_point_covariance=True)``).

References: Lu Jue, eqs. 1 and 5 (collinearity and its derivatives); D. C.
Brown (1971), Close-range camera calibration; C. S. Fraser (1997), Digital
camera self-calibration; B. Triggs et al. (2000), Bundle adjustment - a
modern synthesis.
"""
from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from ..camera import Camera
from ..exceptions import DegenerateGeometryError, InputError
from ..orient.intersection import intersect
from . import datum as datum_module
from .auxiliary import Distances, ExteriorPriors, distance_observations, exterior_observations
from .metric_model import (AFFINITY, CAMERA_PARAMETERS, RESIDUALS, MetricModel, brown_correction, brown_inverse,
                           camera_from_vector, camera_vector)
from .metric_result import MetricResult, _covariances
from .problem import combined
from .solver import Control, Observations, Options, checked_options, solve_blocks

__all__ = ["CAMERA_PARAMETERS", "DatumType", "MetricNetwork", "MetricModel", "MetricResult", "metric_bundle",
           "camera_vector", "camera_from_vector", "brown_correction", "brown_inverse", "RESIDUALS"]

MIN_DATUM_COORDINATES = 7


class DatumType(str, enum.Enum):
    """How the datum of a network is fixed (module docstring)."""

    CONTROL = "control"
    MINIMAL = "minimal"
    INNER_7 = "inner-7"
    INNER_15 = "inner-15"


# --------------------------------------------------------------------------
# the network description
# --------------------------------------------------------------------------
@dataclass(frozen=True)
class MetricNetwork:
    """What takes part in a metric bundle, what is free and how the datum is fixed.

    Fields
    ------
    observations : closerange.bundle.solver.Observations
        ``camera`` is the *image* of each observation; ``xy`` (..., k, 2) mm,
        ``sigma`` per coordinate (mm).
    image_camera : sequence of int, (m,)
        The camera (interior orientation) of each image; images sharing a
        camera share its parameters.
    cameras : sequence of closerange.Camera, (c,)
        Interior orientations: known values, or approximations of the free ones.
    free : sequence of sequences of str, optional
        Per camera the free parameters (of :data:`CAMERA_PARAMETERS`), or one
        sequence for every camera; default none (fixed interior orientation).
    per_image : sequence of sequences of str, optional
        Per camera (or one sequence for every camera) the parameters calibrated
        per image: one unknown for each of the camera's images instead of one
        for the camera (image-variant interior orientation, e.g. ``("x0",
        "y0")`` of a zoom lens or an unstable sensor); they need not be listed
        in ``free``.
    control : closerange.bundle.solver.Control, optional
        Control points, ``"fixed"`` or ``"weighted"``, with ``axes`` for
        minimal constraints.
    priors : closerange.bundle.auxiliary.ExteriorPriors, optional
        Observed perspective centres and angles (GNSS/INS), weighted observations; observed centres of 3
        images or more, not on one line, fix the datum without control points.
    distances : closerange.bundle.auxiliary.Distances, optional
        Observed distances between points (scale bars); with datum ``"inner-7"`` they give the scale and the
        inner constraints are those of a rigid motion (6).
    check : (index (h,), XYZ (h, 3)), optional
        Check points: their image observations are held out of the
        adjustment; afterwards they are intersected and compared with XYZ.
    datum : DatumType or str
        ``"control"`` (default), ``"minimal"``, ``"inner-7"``, ``"inner-15"``.
    datum_points : sequence of int, optional
        The points of the inner constraints (default all).
    image_labels, camera_labels, point_labels : sequences of str, optional
        The user's ids of the images, cameras and points, for messages (a rank defect names them) and the
        summary; default their indices.
    """

    observations: Observations
    image_camera: tuple
    cameras: tuple
    free: tuple = ()
    per_image: tuple = ()
    control: Control | None = None
    check: tuple | None = None
    datum: DatumType = DatumType.CONTROL
    priors: ExteriorPriors | None = None
    distances: Distances | None = None
    datum_points: tuple | None = None
    image_labels: tuple | None = None
    camera_labels: tuple | None = None
    point_labels: tuple | None = None

    def __post_init__(self):
        if not isinstance(self.observations, Observations):
            raise InputError("network observations must be a closerange.bundle.solver.Observations")
        try:
            kind = DatumType(self.datum)
        except ValueError:
            raise InputError(f"datum must be one of {[d.value for d in DatumType]}, got {self.datum!r}") from None
        object.__setattr__(self, "datum", kind)
        cameras = tuple(self.cameras) if not isinstance(self.cameras, Camera) else (self.cameras,)
        for j, camera in enumerate(cameras):
            if not isinstance(camera, Camera):
                raise InputError(f"network camera {j} must be a closerange.Camera, got {type(camera).__name__}")
        object.__setattr__(self, "cameras", cameras)
        image_camera = np.asarray(self.image_camera)
        if image_camera.ndim != 1 or not np.issubdtype(image_camera.dtype, np.integer):
            raise InputError("image_camera must be a 1-D sequence of camera indices, one per image")
        if image_camera.size and (image_camera.min() < 0 or image_camera.max() >= len(cameras)):
            bad = int(np.flatnonzero((image_camera < 0) | (image_camera >= len(cameras)))[0])
            raise InputError(f"image {bad} refers to camera {int(image_camera[bad])}, but there are "
                             f"{len(cameras)} cameras")
        object.__setattr__(self, "image_camera", tuple(int(j) for j in image_camera))
        object.__setattr__(self, "free", tuple(tuple(names) for names in self._free_names(self.free, len(cameras))))
        object.__setattr__(self, "per_image", tuple(tuple(names) for names in
                                                    self._free_names(self.per_image, len(cameras), "per_image")))
        if self.control is not None and not isinstance(self.control, Control):
            raise InputError("control must be a closerange.bundle.solver.Control or None")
        if self.control is not None and self.control.mode == "reset":
            raise InputError("control mode 'reset' belongs to the DLT free network; use 'fixed' or 'weighted'")
        self._check_datum(kind)

    @staticmethod
    def _free_names(free, c, what="free"):
        if isinstance(free, str):
            free = (free,)
        free = tuple(free)
        if free and all(isinstance(name, str) for name in free):
            free = (free,) * c
        if not free:
            free = ((),) * c
        if len(free) != c:
            raise InputError(f"{what} must list the parameters of each of the {c} cameras (or one list for all), "
                             f"got {len(free)} lists")
        for j, names in enumerate(free):
            for name in names:
                if name not in CAMERA_PARAMETERS:
                    raise InputError(f"{what} parameter {name!r} of camera {j} is not one of {CAMERA_PARAMETERS}")
        return free

    def _check_datum(self, kind):
        control = self.control
        if kind is DatumType.INNER_15:
            raise InputError("datum 'inner-15' (15 projective inner constraints) is the datum of DLT networks: use "
                             "closerange.bundle.general.general_bundle; a metric network takes 'inner-7'")
        coordinates = 0 if control is None else int(np.sum(
            np.ones((len(np.asarray(control.index)), 3)) if control.axes is None else np.asarray(control.axes)))
        if self.priors is not None and not isinstance(self.priors, ExteriorPriors):
            raise InputError("priors must be a closerange.bundle.auxiliary.ExteriorPriors or None")
        if self.distances is not None and not isinstance(self.distances, Distances):
            raise InputError("distances must be a closerange.bundle.auxiliary.Distances or None")
        georeferenced = self.priors is not None and self.priors.fixes_datum()
        if kind is DatumType.CONTROL and coordinates < MIN_DATUM_COORDINATES and not georeferenced:
            raise InputError(f"the network has no datum: its control gives {coordinates} coordinates, a metric "
                             f"network needs at least {MIN_DATUM_COORDINATES} (3 control points), observed "
                             "perspective centres of 3 images not on one line (center_sigma), or datum "
                             "'minimal' (7 fixed coordinates) or 'inner-7' (inner constraints)")
        if kind is DatumType.MINIMAL and (control is None or control.mode != "fixed"
                                          or coordinates != MIN_DATUM_COORDINATES):
            raise InputError("datum 'minimal' needs exactly 7 fixed coordinates: Control(index, XYZ, mode='fixed', "
                             f"axes=...), got {coordinates} {'fixed' if control is None else control.mode} "
                             "coordinates")
        if kind is DatumType.INNER_7 and control is not None and control.mode == "fixed":
            raise InputError("datum 'inner-7' (inner constraints) and fixed control points exclude each other; "
                             "give weighted control or none")
        if kind is not DatumType.INNER_7 and self.datum_points is not None:
            raise InputError("datum_points belong to datum 'inner-7'")

    def free_mask(self):
        """(c, 10) bool: the free interior orientation parameters (shared or per image)."""
        return self._mask(self.free) | self.variant_mask()

    def variant_mask(self):
        """(c, 10) bool: the parameters calibrated per image."""
        return self._mask(self.per_image)

    def _mask(self, names_per_camera):
        mask = np.zeros((len(self.cameras), len(CAMERA_PARAMETERS)), dtype=bool)
        for j, names in enumerate(names_per_camera):
            mask[j, [CAMERA_PARAMETERS.index(name) for name in names]] = True
        return mask


# --------------------------------------------------------------------------
# the public function
# --------------------------------------------------------------------------
def metric_bundle(network, R, centers, points, options=None, progress=None):
    """Metric bundle adjustment with self-calibration (module docstring).

    Parameters
    ----------
    network : MetricNetwork
    R : array_like, shape (..., m, 3, 3)
        Approximate rotations image -> object (any angles).
    centers : array_like, shape (..., m, 3)
        Approximate perspective centres.
    points : array_like, shape (..., n, 3)
        Approximate object points (control and check points included; their
        given coordinates replace them).
    options : closerange.bundle.solver.Options or dict, optional
        Default: Levenberg-Marquardt, ``step_tolerance`` 1e-8.
    progress : callable, optional
        Called after every iteration with the solver's dict (``iteration``, ``cost``, ...).

    Returns
    -------
    MetricResult

    Raises
    ------
    InputError
        Bad shapes or values, an image with fewer than 3 points, a free point
        in fewer than 2 images, no datum (each naming the images or points).
    DegenerateGeometryError
        A point behind an image at the approximations (naming both).
    DatumDefectError
        Normal equations that stay singular: the message gives the rank
        defect and names the parameters of its null space in plain words
        (no datum: a similarity of the whole network; an image's
        orientation; e.g. ``f[0] together with Zs[0..5]``).

    References
    ----------
    Lu Jue, eqs. 1, 5. D. C. Brown (1971). B. Triggs et al. (2000).

    Examples
    --------
    Four images of 12 points, three control points fixed, noise-free, from
    approximations 5 degrees and 0.5 m off:

    >>> from closerange.rotation import from_angles
    >>> rng = np.random.default_rng(0)
    >>> XYZ = rng.uniform(-5, 5, (12, 3))
    >>> angles = [[0, 0, 0], [30, 0, 90], [0, -30, 180], [-30, 0, 270]]
    >>> R = from_angles(*np.array(angles, float).T, degrees=True)
    >>> centers = np.array([[0, 0, 30.0], [15, 0, 26], [0, 15, 26], [-15, 0, 26]])
    >>> cam = Camera(50.0)
    >>> xy = cam.project(R, centers, XYZ)  # (4, 12, 2)
    >>> obs = Observations(np.repeat(np.arange(4), 12), np.tile(np.arange(12), 4), xy.reshape(-1, 2))
    >>> network = MetricNetwork(obs, (0, 0, 0, 0), (cam,), control=Control([0, 1, 2], XYZ[:3]))
    >>> R0 = from_angles(*(np.array(angles, float) + 5).T, degrees=True)
    >>> result = metric_bundle(network, R0, centers + 0.5, XYZ + 0.3)
    >>> bool(result.converged), float(np.abs(result.points - XYZ).max()) < 1e-9
    (True, True)
    """
    if not isinstance(network, MetricNetwork):
        raise InputError("network must be a closerange.bundle.metric.MetricNetwork")
    options = checked_options(options, Options(method="levenberg-marquardt", step_tolerance=1e-8))
    obs = network.observations
    m = len(network.image_camera)
    R = _array(R, "R", (m, 3, 3), "images")
    centers = _array(centers, "centers", (m, 3), "images")
    points = np.asarray(points, dtype=float)
    if points.ndim < 2 or points.shape[-1] != 3:
        raise InputError(f"points must have shape (..., n, 3), got {points.shape}")
    n = points.shape[-2]
    image = np.asarray(obs.camera)
    point = np.asarray(obs.point)
    check_ids, check_XYZ = _check_points(network.check, n)
    keep = ~np.isin(point, check_ids)
    sigma = obs.sigma
    if sigma is not None and np.ndim(sigma) > 0 and np.shape(sigma)[-1:] == (2,) and np.ndim(sigma) >= 2 and \
            np.shape(sigma)[-2] == len(point):
        sigma = np.asarray(sigma)[..., keep, :]
    elif sigma is not None and np.ndim(sigma) > 0 and np.shape(sigma)[-1] == len(point):
        sigma = np.asarray(sigma)[..., keep]
    xy = np.asarray(obs.xy, dtype=float)
    if xy.ndim < 2 or xy.shape[-2:] != (len(point), 2):
        raise InputError(f"observations.xy must have shape (..., {len(point)}, 2), got {xy.shape}")
    used = Observations(image[keep], point[keep], xy[..., keep, :], sigma)
    free = network.free_mask()
    cameras = np.stack([camera_vector(c) for c in network.cameras])
    batch = np.broadcast_shapes(R.shape[:-3], centers.shape[:-2], points.shape[:-2], xy.shape[:-2],
                                *(() if network.priors is None else
                                  (network.priors.center.shape[:-2], network.priors.angles.shape[:-2])))
    B = int(np.prod(batch))

    def flat(a, tail):
        return np.broadcast_to(a, batch + tail).reshape((B,) + tail).astype(float)

    images = np.concatenate([flat(centers, (m, 3)), flat(R, (m, 3, 3)).reshape(B, m, 9)], axis=-1)
    image_camera = np.asarray(network.image_camera, dtype=np.int64)
    state = (images, np.broadcast_to(cameras[image_camera], (B, m, len(CAMERA_PARAMETERS))).copy())
    image_index = np.asarray(used.camera)
    if image_index.size and (image_index.min() < 0 or image_index.max() >= m):
        raise InputError(f"observations.camera refers to image {int(image_index.max())}, but there are {m} images")
    residuals = options.residuals or ("image" if free[:, AFFINITY].any() else "corrected")
    held, fixed_xyz = _distance_ends(network, n, check_ids)
    model = MetricModel(image_camera, free, image_index, flat(used.xy, (len(image_index), 2)), residuals,
                        labels=(network.image_labels, network.camera_labels, network.point_labels),
                        variant=network.variant_mask(), point=used.point, held=held, kernel=options.kernel)
    flat_points = flat(points, (n, 3))
    point_index = np.asarray(used.point)
    if point_index.size and (point_index.min() < 0 or point_index.max() >= n):
        o = int(np.flatnonzero((point_index < 0) | (point_index >= n))[0])
        raise InputError(f"observation {o} refers to point {int(point_index[o])}, but there are {n} points "
                         f"(indices 0 to {n - 1})")
    _check_in_front(model, state, flat_points, used, network.control, batch)
    datum = None if network.datum is not DatumType.INNER_7 else _inner_datum(network.datum_points, n, check_ids,
                                                                            scale=network.distances is None)
    outer = combined(None if network.priors is None else exterior_observations(network.priors, m, flat),
                     None if network.distances is None else
                     distance_observations(network.distances, held, model.P_held, fixed_xyz, flat))
    if len(held):
        state = state + (flat_points[:, held].copy(),)
    adjustment = solve_blocks(model, state, flat_points.reshape(batch + (n, 3)), used,
                              control=network.control, datum=datum, options=options, batch_shapes=[batch],
                              inactive=check_ids, progress=progress, outer=outer, held=held)
    if datum is None:
        adjustment.datum = {DatumType.CONTROL: "control points", DatumType.MINIMAL: "minimal constraints "
                            "(7 fixed coordinates)"}[network.datum]
        if network.datum is DatumType.CONTROL and network.priors is not None and network.priors.fixes_datum():
            observed = int(network.priors.observed_centers.sum())
            adjustment.datum = (f"control points and {observed} observed perspective centres" if network.control
                                is not None else f"{observed} observed perspective centres (direct georeferencing)")
    return _result(network, model, adjustment, check_ids, check_XYZ, np.flatnonzero(keep), obs, batch,
                   np.broadcast_to(cameras, (B,) + cameras.shape))


def _distance_ends(network, n, check_ids):
    """The ends of the distances: the free ones, carried among the outer unknowns (s,), and the fixed control
    points among them (index -> coordinates); check points and weighted or partly fixed control refused."""
    if network.distances is None:
        return np.zeros(0, dtype=np.int64), {}
    ends = np.unique(network.distances.index)
    if ends.min() < 0 or ends.max() >= n:
        raise InputError(f"a distance refers to point {int(ends[(ends < 0) | (ends >= n)][0])}, but there are {n} "
                         "points")
    label = (lambda i: str(network.point_labels[i])) if network.point_labels else str
    if np.isin(ends, check_ids).any():
        raise InputError(f"point {label(int(ends[np.isin(ends, check_ids)][0]))} is a check point and the end of a "
                         "distance: a check point takes no part in the adjustment")
    fixed = {}
    control = network.control
    if control is not None:
        index = np.asarray(control.index)
        axes = np.ones((len(index), 3), bool) if control.axes is None else np.asarray(control.axes, bool)
        for c in np.flatnonzero(np.isin(index, ends)):  # a loop over the few control points that end distances
            if control.mode != "fixed" or not axes[c].all():
                raise InputError(f"control point {label(int(index[c]))} ends a distance: only fully fixed control "
                                 "points or unknown points may end distances")
            fixed[int(index[c])] = np.asarray(control.XYZ, dtype=float).reshape(-1, len(index), 3)[0, c]
    return np.setdiff1d(ends, list(fixed)), fixed


def _inner_datum(datum_points, n, check_ids, scale=True):
    """The inner constraints over the datum points (default: every point that takes part; the solver leaves
    out the check points, which are not unknowns); without the scale where distances give it."""
    if datum_points is None:
        return datum_module.similarity(scale=scale)
    check = np.intersect1d(datum_module.datum_mask(n, datum_points).nonzero()[0], check_ids)
    if len(check):
        raise InputError(f"datum point {int(check[0])} is a check point; datum points must take part in the "
                         "adjustment")
    return datum_module.similarity(points=datum_points, scale=scale)


def _array(value, name, tail, what):
    a = np.asarray(value, dtype=float)
    if a.ndim < len(tail) or a.shape[-len(tail):] != tail:
        raise InputError(f"{name} must have shape (..., {', '.join(map(str, tail))}) for the {tail[0]} {what}, "
                         f"got {a.shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{name} contains NaN or infinite values")
    return a


def _check_points(check, n):
    if check is None:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3))
    try:
        index, XYZ = check
    except (TypeError, ValueError):
        raise InputError("check must be a pair (point indices (h,), coordinates (h, 3))") from None
    index = np.asarray(index)
    XYZ = np.asarray(XYZ, dtype=float)
    if index.ndim != 1 or not np.issubdtype(index.dtype, np.integer) or XYZ.shape != (len(index), 3):
        raise InputError(f"check must be point indices (h,) and coordinates (h, 3), got shapes {index.shape}, "
                         f"{XYZ.shape}")
    if index.size and (index.min() < 0 or index.max() >= n):
        raise InputError(f"check point {int(index[(index < 0) | (index >= n)][0])} is not one of the {n} points")
    return index.astype(np.int64), XYZ


def _check_in_front(model, state, points, obs, control, batch):
    X = points.copy()
    if control is not None:
        X[:, np.asarray(control.index)] = np.broadcast_to(np.asarray(control.XYZ, dtype=float),
                                                          X[:, np.asarray(control.index)].shape)
    _, uz, _, _, _ = model.project(state[0], state[1], X[:, np.asarray(obs.point)])
    behind = ~(uz < 0)
    if behind.any():
        b, o = np.argwhere(behind)[0]
        where = "" if not batch else f" in problem {int(b)}"
        raise DegenerateGeometryError(
            f"point {int(obs.point[o])} lies behind image {int(obs.camera[o])} at the approximations{where}: check "
            "the approximate orientation, the point numbering and the image axes (x right, y up)")


def _result(network, model, adjustment, check_ids, check_XYZ, kept, obs, batch, initial):
    B = int(np.prod(batch))
    m = model.m
    images = np.reshape(adjustment.state[0], (B, m, 12))
    io = np.reshape(adjustment.state[1], (B, m, 10))
    cameras = model.cameras(io, initial)
    R = images[..., 3:].reshape(B, m, 3, 3)
    centers = images[..., :3]
    points = np.reshape(adjustment.points, (B, -1, 3)).copy()
    if len(model.held):
        points[:, model.held] = np.reshape(adjustment.state[2], (B, -1, 3))
    check_points = _intersect_checks(obs, check_ids, R, centers, io, B)
    points[:, check_ids] = check_points
    differences = check_points - check_XYZ
    free = model.free | model.variant
    cov, eo, camera_cov, image_cov, point_cov = _covariances(adjustment.camera_cofactor, adjustment.point_cofactor,
                                                             adjustment.sigma0, model.image_camera, free,
                                                             model.variant, check_ids)
    if len(model.held):  # the held points' covariances: their blocks among the outer unknowns
        cols = model.P_held + 3 * np.arange(len(model.held))[:, None] + np.arange(3)
        point_cov[..., model.held, :, :] = cov[..., cols[:, :, None], cols[:, None, :]]

    def shape(a):
        return np.reshape(a, batch + np.shape(a)[1:])

    return MetricResult(
        R=shape(R), centers=shape(centers), cameras=shape(cameras), points=shape(points),
        parameter_names=model.names, cov=cov, cofactor=adjustment.camera_cofactor, eo_cov=eo,
        camera_cov=camera_cov, point_cov=point_cov, sigma0=adjustment.sigma0,
        redundancy=adjustment.redundancy, residuals=adjustment.residuals, check_ids=check_ids,
        check_points=shape(check_points), check_differences=shape(differences), observation_index=kept,
        free=free, variant=model.variant, image_camera=model.image_camera, image_cameras=shape(io),
        image_camera_cov=image_cov, converged=adjustment.converged, iterations=adjustment.iterations,
        termination=adjustment.termination, adjustment=adjustment, camera_labels=network.camera_labels,
        priors=network.priors, distances=network.distances)


def _intersect_checks(obs, check_ids, R, centers, io, B):
    """Check points (B, h, 3) intersected from the adjusted images (corrected, normalised coordinates)."""
    h, m = len(check_ids), R.shape[1]
    if h == 0:
        return np.zeros((B, 0, 3))
    point = np.asarray(obs.point)
    image = np.asarray(obs.camera)
    which = np.flatnonzero(np.isin(point, check_ids))
    slot = np.searchsorted(np.sort(check_ids), point[which])
    order = np.argsort(check_ids)
    row = order[slot]
    xy = np.broadcast_to(np.asarray(obs.xy, dtype=float), (B,) + np.shape(obs.xy)[-2:])[:, which]
    cam = io[:, image[which]]
    corrected, _, _ = brown_correction(xy - cam[..., 1:3], cam)
    rays = np.full((B, h, m, 2), np.nan)
    rays[:, row, image[which]] = corrected / cam[..., :1]  # direction (c / f, -1) for Camera(1)
    observed = np.zeros((h, m), dtype=bool)
    observed[row, image[which]] = True
    if (observed.sum(axis=1) < 2).any():
        bad = int(check_ids[np.flatnonzero(observed.sum(axis=1) < 2)[0]])
        raise InputError(f"check point {bad} is observed in fewer than 2 images and cannot be intersected")
    point = intersect(rays, R[:, None], centers[:, None], Camera(1.0), observed=observed)
    return np.reshape(point.xyz, (B, h, 3))
