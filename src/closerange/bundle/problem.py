"""The description of a bundle problem: camera models, observations, control, fictitious observations, options.

Two kinds of camera model plug in. A :class:`CameraModel` has one state per
image (``project``, ``retract``); the solver wraps it. A *block model*
(:class:`BlockModel`, e.g. :class:`closerange.bundle.metric.MetricModel`
with interior orientations shared by several images, or
:class:`closerange.bundle.bal.SnavelyModel`) says directly which outer
unknowns each observation depends on: ``columns`` (k, q), the index of the
outer unknown of each of the q Jacobian columns of an observation, or
``P`` (the number of outer unknowns) for a parameter held fixed.

:class:`_Problem` validates the inputs (one sentence naming the camera, point
or observation) and flattens them to a batch ``(B, ...)``; it also builds the
structure the Schur complement sums over (:mod:`closerange.bundle.schur`):
the groups of observations with the same outer columns (an image) and the
unordered pairs of observations of the same free point. The public names are
re-exported by :mod:`closerange.bundle.solver`.
"""
from __future__ import annotations

from dataclasses import dataclass, fields
from typing import Protocol

import numpy as np

from ..exceptions import InputError
from .datum import Datum

__all__ = ["CameraModel", "BlockModel", "Observations", "Control", "Fictitious", "Options", "checked_options"]


_METHODS = ("gauss-newton", "levenberg-marquardt")
_MODES = ("fixed", "weighted", "reset")
_SOLVERS = ("auto", "dense", "sparse")
_LOSSES = ("none", "huber", "cauchy")
_KERNELS = ("auto", "numpy", "numba")
_RESIDUALS = (None, "image", "corrected")


class CameraModel(Protocol):
    """A camera model with one state per image.

    ``title`` names the model; ``names`` the ``p`` parameters of a camera
    increment; ``state_size`` the length of a camera's stored state.
    ``project(state (..., k, s), points (..., k, 3))`` returns the image
    coordinates ``(..., k, 2)`` and their Jacobians with respect to the
    camera increment ``(..., k, 2, p)`` and the point ``(..., k, 2, 3)``;
    ``retract(state (..., m, s), delta (..., m, p))`` applies an increment.
    """

    title: str
    names: tuple
    state_size: int

    def project(self, state, points): ...

    def retract(self, state, delta): ...


class BlockModel(Protocol):
    """The general model of the solver (module docstring).

    ``title``; ``names`` of the ``P`` outer unknowns; ``columns`` (k, q) int,
    the outer unknown of each Jacobian column of each observation (``P``:
    held fixed); ``image_of`` (k,) the image of each observation and
    ``image_columns`` (m, p_image) the outer unknowns of each image's exterior
    orientation (for the structure checks). The state is a tuple of arrays
    with the flat batch ``B`` as first axis.

    * ``residuals(state, points (B, k, 3), jacobians=True)``: ``v`` (B, k, 2)
      = computed - observed, and with ``jacobians`` the derivatives of ``v``
      with respect to the outer unknowns of ``columns`` (B, k, 2, q) and the
      point (B, k, 2, 3);
    * ``retract(state, delta (B, P))``: the state after an increment;
    * ``datum_vectors(datum, state, points (B, n, 3))``: ``G`` rows of the
      outer unknowns (B, P, d) and of the points (B, n, 3, d);
    * ``state_norm(state)``: (B,) the norm of the outer parameters, for
      ``parameter_tolerance``.
    """

    title: str
    names: tuple
    columns: np.ndarray
    image_of: np.ndarray
    image_columns: np.ndarray

    def residuals(self, state, points, jacobians=True): ...

    def retract(self, state, delta): ...

    def datum_vectors(self, datum, state, points): ...

    def state_norm(self, state): ...


@dataclass(frozen=True)
class Observations:
    """Image measurements: point ``point[o]`` seen in image ``camera[o]`` at ``xy[..., o, :]``.

    ``camera``, ``point`` (k,) integers; ``xy`` (..., k, 2) mm; ``sigma``
    None (unit weights), a scalar, (..., k) or (..., k, 2) in mm. A pair
    (image, point) may occur only once.
    """

    camera: np.ndarray
    point: np.ndarray
    xy: np.ndarray
    sigma: object = None


@dataclass(frozen=True)
class Control:
    """Object points of known coordinates.

    ``index`` (c,) point indices; ``XYZ`` (..., c, 3) their coordinates;
    ``mode``: ``"fixed"`` (held at ``XYZ``, not unknowns), ``"weighted"``
    (observations of the coordinates with ``sigma``, a scalar, (c,) or (c, 3)),
    ``"reset"`` (unknowns; approximations replaced by ``XYZ`` before every
    step, Okamoto's free-network iteration; needs a datum). ``axes`` (c, 3)
    bool, optional: only these coordinates are fixed or weighted (the others
    are unknowns), e.g. minimal constraints ``[[1, 1, 1], [1, 1, 1], [0, 0,
    1]]``; default all.
    """

    index: np.ndarray
    XYZ: np.ndarray
    mode: str = "fixed"
    sigma: object = None
    axes: object = None


@dataclass(frozen=True)
class Fictitious:
    """Fictitious observations ``dx = 0`` of the corrections, with loose standard deviations.

    ``camera_sigma``: scalar, (p,), (m, p) or (..., m, p), in the units of
    the camera increments (for a block model: scalar, (P,) or (..., P));
    ``point_sigma``: scalar, (n,), (n, 3) or (..., n, 3), object units. None
    or ``inf`` entries: no fictitious observation.
    """

    camera_sigma: object = None
    point_sigma: object = None


@dataclass(frozen=True)
class OuterObservations:
    """Observations of functions of the outer unknowns alone (priors on the exterior orientation, distances
    between points promoted to outer unknowns), each ``r`` components wide, with their own weights.

    ``columns`` (e, a) int: the outer unknowns each of the e observations depends on (negative: a constant);
    ``sigma`` (..., e, r)
    their standard deviations (``inf``: not observed); ``residuals(state, jacobians=True)``: ``v`` (B, e, r)
    = computed - observed and, with ``jacobians``, ``dv / d(outer unknowns of columns)`` (B, e, r, a).
    They enter the normal equations as blocks of the reduced system (:mod:`.normal`) and count as
    observations.
    """

    columns: np.ndarray
    sigma: np.ndarray
    residuals: object


def combined(*blocks):
    """One :class:`OuterObservations` of several (None entries skipped), their rows one after the other:
    padded to the widest ``a`` and ``r`` with constant columns and unobserved components."""
    blocks = [b for b in blocks if b is not None]
    if len(blocks) <= 1:
        return blocks[0] if blocks else None
    a = max(np.shape(b.columns)[1] for b in blocks)
    r = max(np.shape(b.sigma)[-1] for b in blocks)
    columns = np.concatenate([np.pad(np.asarray(b.columns), ((0, 0), (0, a - np.shape(b.columns)[1])),
                                     constant_values=-1) for b in blocks])
    sigma = np.concatenate([np.pad(np.asarray(b.sigma, dtype=float), ((0, 0), (0, r - np.shape(b.sigma)[-1])),
                                   constant_values=np.inf) for b in blocks])

    def residuals(state, jacobians=True):
        parts = [b.residuals(state, jacobians) for b in blocks]
        v = np.concatenate([np.pad(p[0] if jacobians else p, ((0, 0), (0, 0), (0, r - (p[0] if jacobians else p)
                                                                                  .shape[-1]))) for p in parts], axis=1)
        if not jacobians:
            return v
        J = np.concatenate([np.pad(J, ((0, 0), (0, 0), (0, r - J.shape[2]), (0, a - J.shape[3]))) for _, J in parts],
                           axis=1)
        return v, J

    return OuterObservations(columns, sigma, residuals)


@dataclass(frozen=True)
class Options:
    """How to iterate (frozen; :meth:`from_dict` rejects unknown keys).

    max_iterations : int
        Steps at most (accepted or not).
    step_tolerance : float
        Converged when ``max_i |dx_i| sqrt(N_ii) <= step_tolerance``.
    precision_tolerance : float
        Converged when ``sqrt(dx^T N dx) <= precision_tolerance * sigma0``: no function of the
        unknowns changes by more than that many of its a posteriori standard deviations (0: off).
    method : {"gauss-newton", "levenberg-marquardt"}
    full_point_covariance : bool
        Also return the full (3 n, 3 n) cofactor matrix of the points.
    function_tolerance, gradient_tolerance, parameter_tolerance : float
        Ceres' stopping rules (module docstring); 0 switches one off.
    initial_damping : float
        Levenberg-Marquardt's first ``lambda`` (Ceres: 1 / initial trust region radius 1e4; here 1e-8,
        steps as Gauss-Newton's from the start, see ``backtracking``).
    backtracking : int
        Halvings at most of a Levenberg-Marquardt step that the trust region would reject before it
        is rejected (Armijo backtracking along it; 0: off, Ceres' trust region alone).
    linear_solver : {"auto", "dense", "sparse"}
        How the reduced system is solved; ``"auto"``: dense up to
        ``dense_limit`` outer unknowns or when more than a tenth of it is filled.
    dense_limit : int
    loss : {"none", "huber", "cauchy"}
    loss_scale : float
        Where the robust loss sets in, in units of the standardised residual.
    covariance : bool
        Compute the cofactor matrices (False: only the solution, as BAL solvers do).
    kernel : {"auto", "numpy", "numba"}
        The normal equations and the Schur complement of a single problem by compiled (numba) kernels
        or by numpy (batches: always numpy); the same numbers to rounding. ``"auto"``: the kernels where
        numba is installed. Their start in a new process (import, loading them from the disk cache)
        costs about a second, more than they save on a small problem solved once.
    threads : int or None
        Threads for BLAS (needs threadpoolctl); None: as they are. (The kernels run on one thread.)
    residuals : {None, "image", "corrected"}
        The observation equation of the metric bundle (:mod:`closerange.bundle.metric`, which says
        why); None: ``"image"`` when the affinity ``b1`` or shear ``b2`` is calibrated, else
        ``"corrected"``. Other models ignore it.
    """

    max_iterations: int = 50
    step_tolerance: float = 1e-6
    precision_tolerance: float = 0.0
    method: str = "gauss-newton"
    full_point_covariance: bool = False
    function_tolerance: float = 0.0
    gradient_tolerance: float = 0.0
    parameter_tolerance: float = 0.0
    initial_damping: float = 1e-8
    backtracking: int = 10
    linear_solver: str = "auto"
    dense_limit: int = 6000
    loss: str = "none"
    loss_scale: float = 3.0
    covariance: bool = True
    kernel: str = "auto"
    threads: int | None = None
    residuals: str | None = None

    def __post_init__(self):
        if not (isinstance(self.backtracking, (int, np.integer)) and self.backtracking >= 0):
            raise InputError(f"backtracking must be a non-negative integer, got {self.backtracking!r}")
        if not (isinstance(self.max_iterations, (int, np.integer)) and self.max_iterations >= 1):
            raise InputError(f"max_iterations must be a positive integer, got {self.max_iterations!r}")
        for name in ("step_tolerance", "initial_damping", "loss_scale"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.number)) and np.isfinite(value) and value > 0):
                raise InputError(f"{name} must be a positive number, got {value!r}")
        for name in ("function_tolerance", "gradient_tolerance", "parameter_tolerance", "precision_tolerance"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float, np.number)) and np.isfinite(value) and value >= 0):
                raise InputError(f"{name} must be a non-negative number (0: off), got {value!r}")
        for name, allowed in (("method", _METHODS), ("linear_solver", _SOLVERS), ("loss", _LOSSES),
                              ("kernel", _KERNELS)):
            if getattr(self, name) not in allowed:
                raise InputError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")
        if not (isinstance(self.dense_limit, (int, np.integer)) and self.dense_limit >= 0):
            raise InputError(f"dense_limit must be a non-negative integer, got {self.dense_limit!r}")
        if self.residuals not in _RESIDUALS:
            raise InputError(f"residuals must be one of {_RESIDUALS[1:]} or None (chosen by the calibration), got "
                             f"{self.residuals!r}")
        if self.threads is not None and not (isinstance(self.threads, (int, np.integer)) and self.threads >= 1):
            raise InputError(f"threads must be a positive integer or None, got {self.threads!r}")
        for name in ("full_point_covariance", "covariance"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(f"{name} must be True or False, got {getattr(self, name)!r}")

    @classmethod
    def from_dict(cls, mapping):
        """Options from a mapping (a project file); an unknown key is an :class:`InputError` naming it.

        Examples
        --------
        >>> Options.from_dict({"method": "levenberg-marquardt"}).method
        'levenberg-marquardt'
        >>> Options.from_dict({"max_iter": 5})
        Traceback (most recent call last):
        ...
        closerange.exceptions.InputError: unknown bundle option 'max_iter'; the options are max_iterations, ...
        """
        return _from_dict(cls, mapping, "bundle option")


def _from_dict(cls, mapping, what):
    if not isinstance(mapping, dict):
        raise InputError(f"{what}s must be given as a mapping, got {type(mapping).__name__}")
    names = [f.name for f in fields(cls)]
    for key in mapping:
        if key not in names:
            raise InputError(f"unknown {what} {key!r}; the options are {', '.join(names)}")
    return cls(**mapping)


def checked_options(options, default=None):
    """``options`` itself, the defaults for None, or :meth:`Options.from_dict` of a mapping."""
    if options is None:
        return Options() if default is None else default
    if isinstance(options, dict):
        return Options.from_dict(options)
    if not isinstance(options, Options):
        raise InputError(f"options must be a closerange.bundle.solver.Options, got {type(options).__name__}")
    return options


# --------------------------------------------------------------------------
# validation
# --------------------------------------------------------------------------
def _finite(value, name, row=None):
    """A float array without NaN; ``row(i)`` names row i (the second-to-last axis) in the message."""
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a numeric array") from None
    if not np.isfinite(a).all():
        where = tuple(int(i) for i in np.argwhere(~np.isfinite(a))[0])
        if row is None or a.ndim < 2:
            raise InputError(f"{name} contains NaN or infinite values at index {where}")
        batch = where[:-2]
        problem = "" if not batch else f" in problem {batch[0] if len(batch) == 1 else batch}"
        raise InputError(f"{name} contains NaN or infinite values at {row(where[-2])}{problem}")
    return a


def _indices(value, name, size, what):
    a = np.asarray(value)
    if a.ndim != 1 or (a.size and not np.issubdtype(a.dtype, np.integer)):
        raise InputError(f"{name} must be a 1-D array of {what} indices")
    a = a.astype(np.int64)
    if a.size and (a.min() < 0 or a.max() >= size):
        bad = int(a[(a < 0) | (a >= size)][0])
        raise InputError(f"{name} refers to {what} {bad}, but there are {size} {what}s")
    return a


def _sigma(value, name, count, width):
    """Standard deviations broadcast to (..., count, width); None gives ones."""
    if value is None:
        return np.ones((count, width))
    s = _finite(value, name)
    if s.ndim == 0 or s.shape[-1] != width or s.shape[-2:-1] != (count,):
        s = s[..., None]
    try:
        s = np.broadcast_to(s, s.shape[:-2] + (count, width))
    except ValueError:
        raise InputError(f"{name} must be a scalar or have shape (..., {count}) or (..., {count}, {width}), "
                         f"got {np.shape(value)}") from None
    if not (s > 0).all():
        raise InputError(f"{name} must be positive")
    return s


def _loose(value, name, count, width, per_parameter):
    """Fictitious standard deviations (..., count, width); inf where there is none.

    A 1-D array is per parameter (width,) if ``per_parameter``, else per row (count,)."""
    if value is None:
        return np.full((count, width), np.inf)
    s = np.asarray(value, dtype=float)
    if np.isnan(s).any() or (s <= 0).any():
        raise InputError(f"{name} must be positive (inf: no fictitious observation)")
    if s.ndim == 0 or (s.ndim == 1 and not per_parameter):
        s = s[..., None]
    try:
        return np.broadcast_to(s, s.shape[:-2] + (count, width))
    except ValueError:
        raise InputError(f"{name} must be a scalar or have shape ({width},), ({count},) or (..., {count}, {width}), "
                         f"got {np.shape(value)}") from None


# --------------------------------------------------------------------------
# the network: validated arrays and structure
# --------------------------------------------------------------------------
class _Problem:
    """A validated, flattened problem and its structure (groups of observations, pairs of observations of a
    point); :class:`closerange.bundle.solver._Network` adds the iteration."""

    @classmethod
    def from_observations(cls, observations, points, m, control, fictitious, datum, options, state_shapes,
                          camera_width, block_model=None, check=True):
        net = cls()
        net.options, net.datum = options, datum
        points = _finite(points, "points", lambda i: f"point {i}")
        if points.ndim < 2 or points.shape[-1] != 3:
            raise InputError(f"points must have shape (..., n, 3), got {points.shape}")
        if not isinstance(observations, Observations):
            raise InputError("observations must be a closerange.bundle.solver.Observations")
        net.n = points.shape[-2]
        if m is None:
            m = len(block_model.image_columns)
        net.m = m
        net.cam = _indices(observations.camera, "observations.camera", m, "camera")
        net.pt = _indices(observations.point, "observations.point", net.n, "point")
        k = len(net.cam)
        if len(net.pt) != k:
            raise InputError(f"observations.camera has {k} entries but observations.point {len(net.pt)}")
        pairs = net.cam.astype(np.int64) * net.n + net.pt
        unique, counts = np.unique(pairs, return_counts=True)
        if len(unique) != k:
            dup = unique[np.flatnonzero(counts > 1)[0]]
            raise InputError(f"observations: point {dup % net.n} is observed more than once in camera {dup // net.n}")
        xy = _finite(observations.xy, "observations.xy",
                     lambda o: f"observation {o} (point {net.pt[o]} in image {net.cam[o]})")
        if xy.ndim < 2 or xy.shape[-2:] != (k, 2):
            raise InputError(f"observations.xy must have shape (..., {k}, 2), got {xy.shape}")
        sigma = _sigma(observations.sigma, "observations.sigma", k, 2)
        shapes = list(state_shapes) + [points.shape[:-2], xy.shape[:-2], sigma.shape[:-2]]
        control = net._control(control, shapes)
        if fictitious is not None and not isinstance(fictitious, Fictitious):
            raise InputError("fictitious must be a closerange.bundle.solver.Fictitious or None")
        camera_sigma = None if fictitious is None else fictitious.camera_sigma
        if block_model is None:
            fict_c = _loose(camera_sigma, "fictitious.camera_sigma", m, camera_width, per_parameter=True)
        else:
            fict_c = _loose(camera_sigma, "fictitious.camera_sigma", 1, camera_width, per_parameter=True)
        fict_p = _loose(None if fictitious is None else fictitious.point_sigma, "fictitious.point_sigma", net.n, 3,
                        per_parameter=False)
        shapes += [fict_c.shape[:-2], fict_p.shape[:-2]]
        try:
            net.batch = np.broadcast_shapes(*shapes)
        except ValueError:
            raise InputError(f"the batch dimensions {shapes} of cameras, points, observations, control and "
                             "fictitious observations do not broadcast") from None
        net.B = int(np.prod(net.batch))
        net.points = net.flat(points, (net.n, 3)).copy()
        net.xy = net.flat(xy, (k, 2))
        net.weights = 1.0 / net.flat(sigma, (k, 2)) ** 2
        net.camera_prior = (1.0 / net.flat(fict_c, fict_c.shape[-2:]) ** 2).reshape(net.B, -1)
        net.point_prior = 1.0 / net.flat(fict_p, (net.n, 3)) ** 2
        net.free = np.ones((net.n, 3), dtype=bool)
        net.reset_index = np.zeros(0, dtype=int)
        net.weighted_index = np.zeros(0, dtype=int)
        net.weighted_axes = np.zeros((0, 3), dtype=bool)
        net.mode = "none"
        net.n_control = 0
        if control is not None:
            index, XYZ, mode, csigma, axes = control
            net.mode, net.n_control = mode, len(index)
            XYZ = net.flat(XYZ, (len(index), 3))
            net.points[:, index] = np.where(axes, XYZ, net.points[:, index])
            if mode == "fixed":
                net.free[index] &= ~axes
            elif mode == "weighted":
                net.weighted_index, net.weighted_axes, net.control_XYZ = index, axes, XYZ
                net.control_weight = np.where(axes, 1.0 / net.flat(csigma, (len(index), 3)) ** 2, 0.0)
            else:
                net.reset_index, net.control_XYZ = index, XYZ
        if net.mode == "reset" and datum is None:
            raise InputError("control mode 'reset' (Okamoto's iteration) needs a datum (inner constraints)")
        if net.mode == "reset" and options.method != "gauss-newton":
            raise InputError("control mode 'reset' (Okamoto's iteration) is a Gauss-Newton iteration; "
                             "use method='gauss-newton'")
        net.point_free = net.free.any(axis=1)
        net.datum_rows = net._datum_rows(datum)
        net.check = check
        net.progress = None
        net.outer = None
        net.kernels = None  # the compiled kernels, chosen by the solver (schur.compiled_kernels)
        return net

    def set_outer(self, outer, P):
        """Take the observations of the outer unknowns (:class:`OuterObservations` or None)."""
        if outer is None:
            return
        if not isinstance(outer, OuterObservations):
            raise InputError("outer must be a closerange.bundle.solver.OuterObservations or None")
        columns = np.asarray(outer.columns, dtype=np.int64)
        if columns.ndim != 2 or (columns.size and columns.max() >= P):
            raise InputError(f"outer.columns must be (e, a) indices of the {P} outer unknowns (negative: constant)")
        columns = np.where(columns < 0, P, columns)
        sigma = np.asarray(outer.sigma, dtype=float)
        if sigma.ndim < 2 or sigma.shape[-2] != len(columns) or not (sigma > 0).all() or np.isnan(sigma).any():
            raise InputError(f"outer.sigma must be (..., {len(columns)}, r) positive standard deviations (inf: not "
                             "observed)")
        self.outer, self.outer_columns = outer, columns
        self.outer_weights = 1.0 / self.flat(sigma, sigma.shape[-2:]) ** 2

    def flat(self, a, tail):
        return np.broadcast_to(a, self.batch + tail).reshape((self.B,) + tail).astype(float)

    def _control(self, control, shapes):
        if control is None:
            return None
        if not isinstance(control, Control):
            raise InputError("control must be a closerange.bundle.solver.Control or None")
        if control.mode not in _MODES:
            raise InputError(f"control.mode must be one of {_MODES}, got {control.mode!r}")
        index = _indices(control.index, "control.index", self.n, "point")
        if len(np.unique(index)) != len(index):
            raise InputError("control.index lists a point twice")
        XYZ = _finite(control.XYZ, "control.XYZ", lambda c: f"control point {index[c]}")
        if XYZ.ndim < 2 or XYZ.shape[-2:] != (len(index), 3):
            raise InputError(f"control.XYZ must have shape (..., {len(index)}, 3), got {XYZ.shape}")
        shapes.append(XYZ.shape[:-2])
        axes = np.ones((len(index), 3), dtype=bool)
        if control.axes is not None:
            axes = np.asarray(control.axes)
            if axes.shape != (len(index), 3):
                raise InputError(f"control.axes must have shape ({len(index)}, 3), got {axes.shape}")
            axes = axes.astype(bool)
            if control.mode == "reset":
                raise InputError("control.axes is for fixed or weighted control, not for mode 'reset'")
        sigma = None
        if control.mode == "weighted":
            if control.sigma is None:
                raise InputError("weighted control needs control.sigma (the std of the control coordinates)")
            sigma = _sigma(control.sigma, "control.sigma", len(index), 3)
            shapes.append(sigma.shape[:-2])
        return index, XYZ, control.mode, sigma, axes

    def _datum_rows(self, datum):
        """(n, 3) bool: the point coordinates whose rows of G enter the constraints."""
        if datum is None:
            return None
        if not isinstance(datum, Datum):
            raise InputError("datum must be a closerange.bundle.datum.Datum or None")
        if datum.points is None:
            return self.free.copy()
        index = _indices(datum.points, "datum.points", self.n, "point")
        if not self.free[index].all():
            bad = int(index[~self.free[index].all(axis=1)][0])
            raise InputError(f"datum point {bad} is a fixed control point; datum points must be unknowns")
        rows = np.zeros((self.n, 3), dtype=bool)
        rows[index] = True
        return rows

    def _check_structure(self, model):
        per_image = np.bincount(model.image_of, minlength=self.m)
        p_image = model.image_columns.shape[1]
        need = -(-p_image // 2)
        prior = np.concatenate([self.camera_prior, np.ones((self.B, 1))], axis=1)
        held = (prior[:, model.image_columns] > 0).all(axis=(0, 2))
        short = (per_image < need) & ~held
        if short.any():
            bad = np.flatnonzero(short)
            more = "" if len(bad) == 1 else f" (so do images {bad[1:6].tolist()}{'...' if len(bad) > 6 else ''})"
            raise InputError(f"image {bad[0]} has {per_image[bad[0]]} observed points; a camera of {p_image} "
                             f"parameters ({model.title}) needs at least {need}{more}")
        seen = np.bincount(self.pt, minlength=self.n)
        prior = (self.point_prior > 0).all(axis=(0, 2))
        if self.mode == "weighted":
            prior[self.weighted_index] |= self.weighted_axes.all(axis=1)
        lonely = self.point_free & (seen < 2) & ~prior
        if lonely.any():
            bad = np.flatnonzero(lonely)
            more = f" (and {len(bad) - 1} more: {bad[1:6].tolist()}...)" if len(bad) > 1 else ""
            raise InputError(f"point {bad[0]} is observed in {seen[bad[0]]} image(s); a free point needs at "
                             f"least 2{more}")

    def _build_structure(self, model):
        """Groups of observations with the same outer columns (an image), pairs of observations of the same
        free point (unordered, point by point) and groups of pairs (a pair of images); the observations point
        by point (``point_order``, ``point_starts``) for the kernels that work point by point."""
        cols = np.asarray(model.columns, dtype=np.int64)
        self.cols, self.q, self.P = cols, cols.shape[1], len(model.names)
        k, n = len(self.cam), self.n
        obs = np.arange(k)
        self.group, self.group_cols = _groups(cols, np.asarray(model.image_of, dtype=np.int64))
        g = len(self.group_cols)
        contiguous = np.array_equal(self.group_cols, self.group_cols[:, :1] + np.arange(self.q)) and (
            self.group_cols.max(initial=0) < self.P)
        self.group_base = self.group_cols[:, 0].copy() if contiguous else None  # each group's columns from here
        order = np.lexsort((self.cam, self.pt))
        counts = np.bincount(self.pt, minlength=n)
        starts = np.concatenate([[0], np.cumsum(counts)])
        self.point_order, self.point_starts = order, starts
        # the points in the kernels' pass: by their first two images, so that the points one after another update
        # the same blocks of the reduced system (1.3 times faster on 300 images)
        first_two = np.full((2, n), -1)
        for j in (0, 1):  # the first and the second image of each point seen that often
            seen = counts > j
            first_two[j, seen] = self.cam[order][starts[:-1][seen] + j]
        self.point_sequence = np.lexsort(first_two[::-1])
        runs = counts[self.pt[order]]
        position = np.arange(k) - starts[self.pt[order]]
        later = runs - position - 1  # observations after this one in its point's run
        first = np.repeat(order, later)
        offset = np.arange(later.sum()) - np.repeat(np.cumsum(later) - later, later) + 1
        second = order[np.repeat(obs, later) + offset]
        keep = self.point_free[self.pt[first]]
        self.pair_first, self.pair_second = first[keep], second[keep]
        key = self.group[self.pair_first] * g + self.group[self.pair_second]
        pair_groups, self.pair_group = _dense_unique(key, g * g)
        self.pair_group_first = self.group_cols[pair_groups // g]
        self.pair_group_second = self.group_cols[pair_groups % g]
        self.n_pair_groups = len(pair_groups)
        self.kept = {}  # the flat indices of the numpy path's sums (schur._accumulate)
        self.workspace = {}  # the compiled path's arrays kept from one iteration to the next (schur.kept)


def _groups(cols, image):
    """Group of each observation (k,) and the columns of each group (g, q): observations with the same outer
    columns. For the models here an image's observations share their columns; else rows are compared."""
    first = np.full(int(image.max(initial=-1)) + 1, -1, dtype=np.int64)
    first[image[::-1]] = np.arange(len(image))[::-1]  # first observation of each image
    present = first >= 0
    rank = np.cumsum(present) - 1
    group, group_cols = rank[image], cols[first[present]]
    if np.array_equal(group_cols[group], cols):
        return group, group_cols
    group_cols, group = np.unique(cols, axis=0, return_inverse=True)
    return group.reshape(-1), group_cols


def _dense_unique(key, size):
    """``np.unique(key, return_inverse=True)`` for keys below ``size``, in O(len + size) when size is moderate."""
    if size > 1 << 27:
        unique, inverse = np.unique(key, return_inverse=True)
        return unique, inverse.reshape(-1)
    present = np.zeros(size, dtype=bool)
    present[key] = True
    return np.flatnonzero(present), (np.cumsum(present) - 1)[key]
