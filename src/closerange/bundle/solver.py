"""Bundle adjustment through the Schur complement, for any camera model.

Unknowns: a block of ``p`` parameters per camera (what they mean is the
camera model's business: 11 DLT parameters, a centre and a small rotation,
...) and the three coordinates of every free object point. Observations: the
image coordinates ``(x, y)`` of point ``point[o]`` in camera ``camera[o]``,
with weights ``1 / sigma^2``. Linearised ``v = A dx - l`` as in the engine
:mod:`closerange.lsq`; each Gauss-Newton step solves the normal equations
``N dx = b`` with, optionally,

* **control points**: fixed (not unknowns), weighted (observations of their
  coordinates with their own sigmas, counted as observations), or *reset*:
  unknowns whose approximations are replaced by the given coordinates before
  every step (Okamoto's iteration for the free network, which carries the
  datum to the control);
* **fictitious observations** of the corrections, ``dx = 0`` with loose
  variances, for camera parameters and object points (Okamoto's simulation):
  they add ``1 / sigma^2`` to the diagonal of ``N`` at every step and vanish
  at convergence, so they do not bias the solution;
* **inner constraints** ``G^T dx = 0`` (:mod:`closerange.bundle.datum`),
  over all points or a set of datum points, the bordered system
  ``[[N, G], [G^T, 0]] [dx; k] = [b; 0]``. They hold for every correction,
  so a free network keeps the datum of its approximations (in the least
  squares sense over the datum points): the shape is unique, the datum
  follows the start and the path (Okamoto: "the solution depends upon the
  given approximation values"); the cofactor matrices are those of the
  inner datum at the solution.

The Schur complement. The point blocks ``N_pp`` are 3 x 3 and block
diagonal. The unknowns are split into the point increments and the *outer*
unknowns ``z = (camera increments, Lagrange multipliers k)``; the multipliers
couple to the points through ``G_points`` exactly as the cameras do through
``N_cp``. Eliminating the points gives the reduced bordered system
``(A_zz - A_zp N_pp^-1 A_pz) z = r_z - A_zp N_pp^-1 b_p`` of size
``m p + d``; the points follow by back-substitution. Blocks are accumulated
per observation and per pair of observations of the same point (sparse
one-hot scatter matrices), never with a Python loop over observations or
points. The reduced system is solved densely (:func:`_solve_reduced`, the
place to swap in a sparse solver).

Covariances come from the same elimination without inverting the full normal
matrix: ``Q_zz`` is the inverse of the reduced bordered matrix (its camera
block is the cofactor matrix of the cameras under the constraints), and each
point's 3 x 3 cofactor is ``N_ii^-1 + N_ii^-1 A_pz,i Q_zz A_zp,i N_ii^-1``.

Statistics, the convention:

* observations ``n``: image coordinates with non-zero weight plus the
  coordinates of weighted control points;
* unknowns ``u = m p + 3 (free points)``; conditions ``c``: the datum
  constraints; redundancy ``r = n - u + c`` and ``sigma0 = sqrt(v^T P v /
  r)`` (:func:`closerange.lsq.redundancy_sigma0`);
* fictitious observations are **not** counted: with loose variances their
  redundancy numbers are ~1 each while their residuals vanish, so counting
  them would bias ``sigma0`` low by ``sqrt(r / (r + n_fictitious))``. The
  figures counting them (``redundancy_with_fictitious``,
  ``sigma0_with_fictitious``) are reported too. The cofactor matrices are
  computed without them as well (they vanish at the solution, so they say
  nothing about it), unless the unknowns are not determined without them
  (then ``covariance_with_fictitious`` is True, and ``r`` is understated by
  the datum defect they remove).

Convergence is measured in the units of the observations: the step is
converged when every correction, times the square root of its diagonal
element of ``N`` (the change it alone makes to the weighted observations),
is at most ``step_tolerance``. Levenberg-Marquardt (``method=
"levenberg-marquardt"``) damps ``N``'s diagonal by ``1 + lambda`` and accepts
a step only if it lowers ``v^T P v``. Batches: every value array may carry
leading dimensions (the same network structure, other numbers); each problem
stops on its own test.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import scipy.sparse

from .. import lsq
from ..exceptions import DatumDefectError, InputError
from .datum import Datum

__all__ = ["CameraModel", "Observations", "Control", "Fictitious", "Options", "BundleResult", "solve",
           "design_matrix"]

_METHODS = ("gauss-newton", "levenberg-marquardt")
_MODES = ("fixed", "weighted", "reset")


class CameraModel(Protocol):
    """What a camera model gives the solver.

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


@dataclass(frozen=True)
class Observations:
    """Image measurements: point ``point[o]`` seen in camera ``camera[o]`` at ``xy[..., o, :]``.

    ``camera``, ``point`` (k,) integers; ``xy`` (..., k, 2) mm; ``sigma``
    None (unit weights), a scalar, (..., k) or (..., k, 2) in mm. A pair
    (camera, point) may occur only once.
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
    step, Okamoto's free-network iteration; needs a datum).
    """

    index: np.ndarray
    XYZ: np.ndarray
    mode: str = "fixed"
    sigma: object = None


@dataclass(frozen=True)
class Fictitious:
    """Fictitious observations ``dx = 0`` of the corrections, with loose standard deviations.

    ``camera_sigma``: scalar, (p,), (m, p) or (..., m, p), in the units of
    the camera increments; ``point_sigma``: scalar, (n,), (n, 3) or (..., n,
    3), object units. None or ``inf`` entries: no fictitious observation.
    """

    camera_sigma: object = None
    point_sigma: object = None


@dataclass(frozen=True)
class Options:
    """How to iterate.

    max_iterations : int
    step_tolerance : float
        Converged when ``max_i |dx_i| sqrt(N_ii) <= step_tolerance``.
    method : {"gauss-newton", "levenberg-marquardt"}
    full_point_covariance : bool
        Also return the full (3 n, 3 n) cofactor matrix of the points.
    """

    max_iterations: int = 50
    step_tolerance: float = 1e-6
    method: str = "gauss-newton"
    full_point_covariance: bool = False

    def __post_init__(self):
        if not (isinstance(self.max_iterations, (int, np.integer)) and self.max_iterations >= 1):
            raise InputError(f"max_iterations must be a positive integer, got {self.max_iterations!r}")
        if not (np.isfinite(self.step_tolerance) and self.step_tolerance > 0):
            raise InputError(f"step_tolerance must be a positive number, got {self.step_tolerance!r}")
        if self.method not in _METHODS:
            raise InputError(f"method must be one of {_METHODS}, got {self.method!r}")


@dataclass
class BundleResult:
    """Result of :func:`solve` (batch dimensions ``...`` of the values).

    Fields
    ------
    cameras : (..., m, s)
        Camera states.
    points : (..., n, 3)
        Object points.
    camera_cofactor : (..., m p, m p)
        Q of the camera increments (zero for nothing: cameras are always unknowns).
    point_cofactor : (..., n, 3, 3)
        Q of each point (zero for fixed points).
    point_cofactor_full : (..., 3 n, 3 n) or None
        With ``Options(full_point_covariance=True)``.
    residuals, weights : (..., k, 2)
        ``v`` = computed - observed image coordinates, and their weights.
    vtpv, sigma0, redundancy : (...)
        See the module docstring for the convention.
    n_observations : (...)
        Image coordinates of non-zero weight + weighted control coordinates.
    n_fictitious, n_unknowns, n_conditions : int
    redundancy_with_fictitious, sigma0_with_fictitious : (...)
        Counting the fictitious observations as observations.
    iterations, converged, termination, last_correction : (...)
    history : dict
        ``"cost"`` (iterations + 1, ...) v^T P v before each step and at the
        end, ``"step"`` (iterations, ...) the scaled step, ``"accepted"``.
    datum, control : str
        What fixed the datum, for reports.
    covariance_with_fictitious : bool
        True if the fictitious observations had to enter the cofactor
        matrices (the unknowns are not determined without them).
    """

    title: str
    camera_names: tuple
    cameras: np.ndarray
    points: np.ndarray
    camera_cofactor: np.ndarray
    point_cofactor: np.ndarray
    point_cofactor_full: np.ndarray | None
    residuals: np.ndarray
    weights: np.ndarray
    vtpv: np.ndarray
    n_observations: np.ndarray
    n_fictitious: int
    n_unknowns: int
    n_conditions: int
    redundancy: np.ndarray
    sigma0: np.ndarray
    redundancy_with_fictitious: np.ndarray
    sigma0_with_fictitious: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    termination: np.ndarray
    last_correction: np.ndarray
    history: dict
    datum: str
    control: str
    covariance_with_fictitious: bool
    options: Options = field(default_factory=Options)

    @property
    def camera_cov(self):
        """A posteriori covariance ``sigma0^2 Q`` of the camera increments."""
        return np.asarray(self.sigma0)[..., None, None] ** 2 * self.camera_cofactor

    @property
    def point_cov(self):
        """A posteriori 3 x 3 covariance ``sigma0^2 Q`` of every point."""
        return np.asarray(self.sigma0)[..., None, None, None] ** 2 * self.point_cofactor

    def statistics(self):
        """The figures of :meth:`summary` as a JSON-serialisable dict."""
        one = np.ndim(self.vtpv) == 0
        pick = (lambda a: np.asarray(a).item()) if one else (lambda a: np.asarray(a).tolist())
        return {
            "title": self.title,
            "problems": int(np.size(self.vtpv)),
            "cameras": int(self.cameras.shape[-2]),
            "points": int(self.points.shape[-2]),
            "datum": self.datum,
            "control": self.control,
            "covariance_with_fictitious": self.covariance_with_fictitious,
            "observations": pick(self.n_observations),
            "fictitious_observations": self.n_fictitious,
            "unknowns": self.n_unknowns,
            "conditions": self.n_conditions,
            "redundancy": pick(self.redundancy),
            "vtpv": pick(self.vtpv),
            "sigma0": pick(self.sigma0),
            "redundancy_with_fictitious": pick(self.redundancy_with_fictitious),
            "sigma0_with_fictitious": pick(self.sigma0_with_fictitious),
            "iterations": pick(self.iterations),
            "converged": pick(self.converged),
            "termination": pick(np.asarray(self.termination, dtype=object)),
            "last_correction": pick(self.last_correction),
            "cost_history": np.asarray(self.history["cost"]).tolist(),
            "step_history": np.asarray(self.history["step"]).tolist(),
            "method": self.options.method,
            "max_iterations": self.options.max_iterations,
            "step_tolerance": self.options.step_tolerance,
        }

    def summary(self, max_lines=12):
        """A Ceres-like report: sizes, cost, iterations and why it stopped."""
        s = self.statistics()
        lines = [s["title"], "", f"  {'cameras / points':<34}{s['cameras']:>6d} / {s['points']}",
                 f"  {'datum':<34}{s['datum']}", f"  {'control':<34}{s['control']}"]
        if s["problems"] == 1:
            lines += [
                f"  {'observations':<34}{s['observations']:>12d}",
                f"  {'fictitious observations':<34}{s['fictitious_observations']:>12d}  (not counted)",
                f"  {'unknowns':<34}{s['unknowns']:>12d}",
                f"  {'conditions (datum)':<34}{s['conditions']:>12d}",
                f"  {'redundancy n - u + c':<34}{s['redundancy']:>12d}",
                f"  {'v^T P v':<34}{s['vtpv']:>12.6g}",
                f"  {'sigma0 = sqrt(v^T P v / r)':<34}{s['sigma0']:>12.6g}",
                f"  {'  counting fictitious obs.':<34}{s['sigma0_with_fictitious']:>12.6g}"
                f"  (r = {s['redundancy_with_fictitious']})",
                f"  {'method':<34}{s['method']:>12}",
                f"  {'cofactors':<34}" + ("with the fictitious observations (needed for the datum)"
                                         if s["covariance_with_fictitious"] else "without the fictitious observations"),
                "",
                f"  {'iter':>4} {'v^T P v':>14} {'step':>10}",
            ]
            cost, step = s["cost_history"], s["step_history"]
            rows = list(range(len(step)))
            if len(rows) > max_lines:
                rows = rows[: max_lines - 3] + [None] + rows[-2:]
            for i in rows:
                lines.append("   ..." if i is None else f"  {i:>4d} {cost[i]:>14.6g} {step[i]:>10.2g}")
            lines += [f"  {'end':>4} {cost[-1]:>14.6g}", "", f"  termination: {s['termination']}"]
        else:
            conv = np.asarray(s["converged"])
            it = np.asarray(s["iterations"])
            s0 = np.asarray(s["sigma0"], dtype=float)
            lines += [
                f"  {'problems':<34}{s['problems']:>12d}",
                f"  {'unknowns / conditions':<34}{s['unknowns']:>6d} / {s['conditions']}",
                f"  {'converged':<34}{int(conv.sum()):>12d}",
                f"  {'iterations (median / max)':<34}{np.median(it):>6g} / {int(it.max())}",
                f"  {'sigma0 (median)':<34}{np.nanmedian(s0) if np.isfinite(s0).any() else np.nan:>12.4g}",
            ]
        return "\n".join(lines)


# --------------------------------------------------------------------------
# the solver
# --------------------------------------------------------------------------
def solve(model, cameras, points, observations, control=None, fictitious=None, datum=None, options=None):
    """Bundle adjustment of cameras and object points (Gauss-Newton or Levenberg-Marquardt, Schur complement).

    Parameters
    ----------
    model : CameraModel
        E.g. :class:`closerange.bundle.general.DLTCameras`.
    cameras : array_like, shape (..., m, s)
        Approximate camera states.
    points : array_like, shape (..., n, 3)
        Approximate object points.
    observations : Observations
    control : Control, optional
    fictitious : Fictitious, optional
    datum : closerange.bundle.datum.Datum, optional
        Inner constraints ``G^T dx = 0``.
    options : Options, optional

    Returns
    -------
    BundleResult

    Raises
    ------
    InputError
        Bad shapes, indices or values (NaN), an image with fewer observations
        than half its parameters, a free point seen by fewer than two images,
        a repeated (camera, point) pair, reset control without a datum.
    DatumDefectError
        Singular normal equations: a datum defect (the message gives its size)
        or an undetermined point.

    References
    ----------
    Okamoto, eqs. 6-12 (general bundle, free network). B. Triggs et al. (2000),
    Bundle adjustment - a modern synthesis (the Schur complement).

    Examples
    --------
    A free network of three DLT images of 12 points: the 15 inner constraints
    fix its datum (Okamoto eq. 12).

    >>> from closerange.bundle import DLTCameras, datum
    >>> from closerange.orient.dlt import dlt_projection
    >>> rng = np.random.default_rng(1)
    >>> XYZ = np.c_[rng.uniform(-50, 50, (12, 2)), rng.uniform(0, 20, 12)]
    >>> L = np.array([[1.5, 0, 0.3, 2, 0, 1.5, 0, 1, 0, 0, -0.01],
    ...               [1.4, 0.1, 0.2, -3, -0.1, 1.5, 0, 2, 0.001, 0, -0.01],
    ...               [1.5, 0, 0.2, 1, 0, 1.4, 0.1, 3, 0, 0.001, -0.01]])
    >>> xy = dlt_projection(L, XYZ)[0] + rng.normal(scale=0.001, size=(3, 12, 2))
    >>> obs = Observations(np.repeat(np.arange(3), 12), np.tile(np.arange(12), 3), xy.reshape(-1, 2), sigma=0.001)
    >>> result = solve(DLTCameras(), L, XYZ, obs, datum=datum.projective())
    >>> bool(result.converged), result.n_unknowns, result.n_conditions, int(result.redundancy)
    (True, 69, 15, 18)
    """
    options = Options() if options is None else options
    if not isinstance(options, Options):
        raise InputError(f"options must be a closerange.bundle.solver.Options, got {type(options).__name__}")
    net = _Network(model, cameras, points, observations, control, fictitious, datum, options)
    state, X = net.cameras.copy(), net.points.copy()
    B = len(state)
    converged = np.zeros(B, dtype=bool)
    stopped = np.zeros(B, dtype=bool)
    iterations = np.zeros(B, dtype=int)
    last = np.full(B, np.nan)
    lam = np.full(B, 1e-3 if options.method == "levenberg-marquardt" else 0.0)
    cost_history, step_history, accepted_history = [], [], []
    for _ in range(options.max_iterations):
        X = net.reset(X)
        system = net.normal_equations(state, X)
        cost_history.append(system.cost)
        active = ~(converged | stopped)
        if not active.any():
            break
        d_cam, d_pt = net.step(system, lam)
        finite = np.isfinite(d_cam).all(axis=(1, 2)) & np.isfinite(d_pt).all(axis=(1, 2))
        stopped |= active & ~finite
        active &= finite
        d_cam = np.where(active[:, None, None], d_cam, 0.0)
        d_pt = np.where(active[:, None, None], d_pt, 0.0)
        trial_state, trial_X = model.retract(state, d_cam), X + d_pt
        if options.method == "levenberg-marquardt":
            accept = active & (net.cost(trial_state, trial_X) <= system.cost)
            lam = np.where(active, np.where(accept, lam / 10.0, lam * 10.0), lam)
        else:
            accept = active
        state = np.where(accept[:, None, None], trial_state, state)
        X = np.where(accept[:, None, None], trial_X, X)
        step = net.scaled_step(system, d_cam, d_pt)
        step_history.append(np.where(active, step, np.nan))
        accepted_history.append(accept)
        last = np.where(accept, step, last)
        iterations += active
        converged |= accept & (step <= options.step_tolerance)
    X = net.reset(X)
    system = net.normal_equations(state, X)
    if len(cost_history) == len(step_history):
        cost_history.append(system.cost)
    return net.result(state, X, system, converged, stopped, iterations, last,
                      {"cost": np.array(cost_history), "step": np.array(step_history).reshape(-1, B),
                       "accepted": np.array(accepted_history).reshape(-1, B)})


def design_matrix(model, cameras, points, observations, free=None):
    """The dense design matrix of one network (small problems and tests).

    Returns ``A`` (2 k, m p + 3 n_free), ``l`` (2 k,) observed - computed and
    ``p`` (2 k,) weights, rows ``x0, y0, x1, ...`` in observation order,
    columns the camera increments then the free points' coordinates
    (``free`` (n,) bool, default all).

    Examples
    --------
    Two DLT images of 8 points: 16 rows of 22 + 24 columns.

    >>> from closerange.bundle import DLTCameras
    >>> L = np.array([[1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0.01], [1.0, 0, 0.2, 1, 0, 1, 0, 0, 0.01, 0, 0.01]])
    >>> XYZ = np.random.default_rng(0).uniform(0, 10, (8, 3))
    >>> obs = Observations(np.repeat([0, 1], 8), np.tile(np.arange(8), 2), np.zeros((16, 2)))
    >>> A, l, p = design_matrix(DLTCameras(), L, XYZ, obs)
    >>> A.shape, l.shape
    ((32, 46), (32,))
    """
    net = _Network(model, cameras, points, observations, None, None, None, Options())
    if net.batch:
        raise InputError("design_matrix takes one network, without batch dimensions")
    free = np.ones(net.n, dtype=bool) if free is None else np.asarray(free, dtype=bool)
    xy, Jc, Jp = model.project(net.cameras[0][net.cam], net.points[0][net.pt])
    k, m, p = len(net.cam), net.m, net.p
    column = np.full(net.n, -1)
    column[free] = m * p + 3 * np.arange(free.sum())
    A = np.zeros((k, 2, m * p + 3 * int(free.sum())))
    rows = np.arange(k)
    for i in range(p):  # p columns per block: the loop is over parameters, not observations
        A[rows, :, net.cam * p + i] = Jc[:, :, i]
    seen = free[net.pt]
    for i in range(3):
        A[rows[seen], :, column[net.pt[seen]] + i] = Jp[seen, :, i]
    return A.reshape(2 * k, -1), (net.xy[0] - xy).ravel(), net.weights[0].ravel()


@dataclass
class _System:
    """The linearised normal equations of a flat batch (B problems)."""

    cost: np.ndarray  # (B,)
    l: np.ndarray  # (B, k, 2)
    N_cc: np.ndarray  # (B, m, p, p)
    b_c: np.ndarray  # (B, m, p)
    N_pp: np.ndarray  # (B, n, 3, 3)
    b_p: np.ndarray  # (B, n, 3)
    E: np.ndarray  # (B, k, p, 3) camera-point blocks J_c^T W J_p per observation
    G_c: np.ndarray | None  # (B, m, p, d)
    G_p: np.ndarray | None  # (B, n, 3, d)


class _Network:
    """Validated, flattened problem and the linear algebra of the Schur complement."""

    def __init__(self, model, cameras, points, observations, control, fictitious, datum, options):
        self.model, self.options, self.datum = model, options, datum
        self.p = len(model.names)
        cameras = _finite(cameras, "cameras", lambda j: f"camera {j}")
        points = _finite(points, "points", lambda i: f"point {i}")
        if cameras.ndim < 2 or cameras.shape[-1] != model.state_size:
            raise InputError(f"cameras must have shape (..., m, {model.state_size}) for {model.title}, "
                             f"got {cameras.shape}")
        if points.ndim < 2 or points.shape[-1] != 3:
            raise InputError(f"points must have shape (..., n, 3), got {points.shape}")
        if not isinstance(observations, Observations):
            raise InputError("observations must be a closerange.bundle.solver.Observations")
        self.m, self.n = cameras.shape[-2], points.shape[-2]
        self.cam = _indices(observations.camera, "observations.camera", self.m, "camera")
        self.pt = _indices(observations.point, "observations.point", self.n, "point")
        k = len(self.cam)
        if len(self.pt) != k:
            raise InputError(f"observations.camera has {k} entries but observations.point {len(self.pt)}")
        pairs = self.cam.astype(np.int64) * self.n + self.pt
        if len(np.unique(pairs)) != k:
            o = int(np.flatnonzero(np.bincount(np.unique(pairs, return_inverse=True)[1]) > 1)[0])
            dup = np.unique(pairs)[o]
            raise InputError(f"observations: point {dup % self.n} is observed more than once in camera {dup // self.n}")
        xy = _finite(observations.xy, "observations.xy",
                     lambda o: f"observation {o} (point {self.pt[o]} in image {self.cam[o]})")
        if xy.ndim < 2 or xy.shape[-2:] != (k, 2):
            raise InputError(f"observations.xy must have shape (..., {k}, 2), got {xy.shape}")
        sigma = _sigma(observations.sigma, "observations.sigma", k, 2)
        shapes = [cameras.shape[:-2], points.shape[:-2], xy.shape[:-2], sigma.shape[:-2]]
        control = self._control(control, shapes)
        if fictitious is not None and not isinstance(fictitious, Fictitious):
            raise InputError("fictitious must be a closerange.bundle.solver.Fictitious or None")
        fict_c = _loose(None if fictitious is None else fictitious.camera_sigma, "fictitious.camera_sigma", self.m,
                        self.p, per_parameter=True)
        fict_p = _loose(None if fictitious is None else fictitious.point_sigma, "fictitious.point_sigma", self.n, 3,
                        per_parameter=False)
        shapes += [fict_c.shape[:-2], fict_p.shape[:-2]]
        try:
            self.batch = np.broadcast_shapes(*shapes)
        except ValueError:
            raise InputError(f"the batch dimensions {shapes} of cameras, points, observations, control and "
                             "fictitious observations do not broadcast") from None
        B = int(np.prod(self.batch))

        def flat(a, tail):
            return np.broadcast_to(a, self.batch + tail).reshape((B,) + tail).astype(float)

        self.cameras = flat(cameras, (self.m, model.state_size)).copy()
        self.points = flat(points, (self.n, 3)).copy()
        self.xy = flat(xy, (k, 2))
        self.weights = 1.0 / flat(sigma, (k, 2)) ** 2
        self.camera_prior = 1.0 / flat(fict_c, (self.m, self.p)) ** 2
        self.point_prior = 1.0 / flat(fict_p, (self.n, 3)) ** 2
        self.free = np.ones(self.n, dtype=bool)
        self.reset_index = np.zeros(0, dtype=int)
        self.weighted_index = np.zeros(0, dtype=int)
        self.mode = "none"
        if control is not None:
            index, XYZ, mode, csigma = control
            self.mode = mode
            XYZ = flat(XYZ, (len(index), 3))
            self.points[:, index] = XYZ
            if mode == "fixed":
                self.free[index] = False
            elif mode == "weighted":
                self.weighted_index, self.control_XYZ = index, XYZ
                self.control_weight = 1.0 / flat(csigma, (len(index), 3)) ** 2
            else:
                self.reset_index, self.control_XYZ = index, XYZ
        if self.mode == "reset" and datum is None:
            raise InputError("control mode 'reset' (Okamoto's iteration) needs a datum (inner constraints)")
        if self.mode == "reset" and options.method != "gauss-newton":
            raise InputError("control mode 'reset' (Okamoto's iteration) is a Gauss-Newton iteration; "
                             "use method='gauss-newton'")
        self.datum_rows = self._datum_rows(datum)
        self._check_structure()
        self._build_scatter()

    # ---------------- validation helpers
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
        sigma = None
        if control.mode == "weighted":
            if control.sigma is None:
                raise InputError("weighted control needs control.sigma (the std of the control coordinates)")
            sigma = _sigma(control.sigma, "control.sigma", len(index), 3)
            shapes.append(sigma.shape[:-2])
        return index, XYZ, control.mode, sigma

    def _datum_rows(self, datum):
        """(n,) bool: the points whose rows of G enter the constraints."""
        if datum is None:
            return None
        if not isinstance(datum, Datum):
            raise InputError("datum must be a closerange.bundle.datum.Datum or None")
        if datum.points is None:
            return self.free.copy()
        index = _indices(datum.points, "datum.points", self.n, "point")
        if not self.free[index].all():
            bad = int(index[~self.free[index]][0])
            raise InputError(f"datum point {bad} is a fixed control point; datum points must be unknowns")
        rows = np.zeros(self.n, dtype=bool)
        rows[index] = True
        return rows

    def _check_structure(self):
        per_camera = np.bincount(self.cam, minlength=self.m)
        need = -(-self.p // 2)
        short = (per_camera < need) & ~(self.camera_prior > 0).all(axis=(0, 2))
        if short.any():
            j = int(np.flatnonzero(short)[0])
            raise InputError(f"image {j} has {per_camera[j]} observed points; a camera of {self.p} parameters "
                             f"({self.model.title}) needs at least {need}")
        seen = np.bincount(self.pt, minlength=self.n)
        prior = (self.point_prior > 0).all(axis=(0, 2))
        if self.mode == "weighted":
            prior[self.weighted_index] = True
        lonely = self.free & (seen < 2) & ~prior
        if lonely.any():
            i = int(np.flatnonzero(lonely)[0])
            raise InputError(f"point {i} is observed in {seen[i]} image(s); a free point needs at least 2")

    def _build_scatter(self):
        k, m, n = len(self.cam), self.m, self.n
        obs = np.arange(k)
        self.by_camera = scipy.sparse.csr_matrix((np.ones(k), (self.cam, obs)), shape=(m, k))
        self.by_point = scipy.sparse.csr_matrix((np.ones(k), (self.pt, obs)), shape=(n, k))
        order = np.argsort(self.pt, kind="stable")
        counts = np.bincount(self.pt, minlength=n)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        reps = counts[self.pt[order]]
        first = np.repeat(order, reps)
        offset = np.arange(reps.sum()) - np.repeat(np.cumsum(reps) - reps, reps)
        second = order[np.repeat(starts[self.pt[order]], reps) + offset]
        keep = self.free[self.pt[first]]
        self.pair_first, self.pair_second = first[keep], second[keep]
        q = len(self.pair_first)
        self.by_camera_pair = scipy.sparse.csr_matrix(
            (np.ones(q), (self.cam[self.pair_first] * m + self.cam[self.pair_second], np.arange(q))), shape=(m * m, q))
        self.by_pair_point = scipy.sparse.csr_matrix((np.ones(q), (self.pt[self.pair_first], np.arange(q))),
                                                     shape=(n, q))

    # ---------------- the iteration
    def reset(self, X):
        if len(self.reset_index):
            X = X.copy()
            X[:, self.reset_index] = self.control_XYZ
        return X

    def cost(self, state, X):
        xy, _, _ = self.model.project(state[:, self.cam], X[:, self.pt])
        l = self.xy - xy
        cost = np.sum(l * self.weights * l, axis=(1, 2))
        if len(self.weighted_index):
            d = self.control_XYZ - X[:, self.weighted_index]
            cost = cost + np.sum(d * self.control_weight * d, axis=(1, 2))
        return cost

    def normal_equations(self, state, X, fictitious=True):
        xy, Jc, Jp = self.model.project(state[:, self.cam], X[:, self.pt])
        l = self.xy - xy
        w = self.weights
        JcwT = np.swapaxes(Jc * w[..., None], -1, -2)  # J_c^T W, (B, k, p, 2)
        JpwT = np.swapaxes(Jp * w[..., None], -1, -2)
        N_cc = _scatter(self.by_camera, JcwT @ Jc)
        b_c = _scatter(self.by_camera, (JcwT @ l[..., None])[..., 0])
        N_pp = _scatter(self.by_point, JpwT @ Jp)
        b_p = _scatter(self.by_point, (JpwT @ l[..., None])[..., 0])
        E = (JcwT @ Jp) * self.free[self.pt][None, :, None, None]
        cost = np.sum(l * w * l, axis=(1, 2))
        if fictitious:
            N_cc = N_cc + _diag(self.camera_prior)
            N_pp = N_pp + _diag(self.point_prior)
        if len(self.weighted_index):
            d = self.control_XYZ - X[:, self.weighted_index]
            N_pp[:, self.weighted_index] += _diag(self.control_weight)
            b_p[:, self.weighted_index] += self.control_weight * d
            cost = cost + np.sum(d * self.control_weight * d, axis=(1, 2))
        N_pp[:, ~self.free] = np.eye(3)
        b_p[:, ~self.free] = 0.0
        G_c = G_p = None
        if self.datum is not None:
            G_c, G_p = self.datum.vectors(state, X)
            G_c = np.broadcast_to(G_c, state.shape[:1] + (self.m, self.p, G_c.shape[-1]))
            G_p = np.where(self.datum_rows[None, :, None, None], G_p, 0.0)
            G_c = G_c if self.datum.cameras else np.zeros_like(G_c)
            norm = np.sqrt(np.sum(G_p**2, axis=(1, 2)) + np.sum(G_c**2, axis=(1, 2)))
            norm = np.where(norm > 0, norm, 1.0)[:, None, None, :]
            G_c, G_p = G_c / norm, G_p / norm
        return _System(cost, l, N_cc, b_c, N_pp, b_p, E, G_c, G_p)

    def _reduce(self, system, lam):
        """Reduced bordered system (B, mp + d, mp + d), rhs, and the pieces for back-substitution."""
        N_cc, N_pp = system.N_cc, system.N_pp
        if np.any(lam > 0):
            N_cc = N_cc + _diag(lam[:, None, None] * np.diagonal(N_cc, axis1=-2, axis2=-1))
            N_pp = N_pp + _diag(lam[:, None, None] * np.diagonal(N_pp, axis1=-2, axis2=-1))
        D_inv = _inverse_points(N_pp)
        B, m, p = N_cc.shape[:3]
        E = system.E
        T = E @ D_inv[:, self.pt]  # E_o N_ii^-1, (B, k, p, 3)
        pair = T[:, self.pair_first] @ np.swapaxes(E[:, self.pair_second], -1, -2)
        S_cc = -_scatter(self.by_camera_pair, pair).reshape(B, m, m, p, p)
        S_cc[:, np.arange(m), np.arange(m)] += N_cc
        S_cc = S_cc.transpose(0, 1, 3, 2, 4).reshape(B, m * p, m * p)
        r_c = system.b_c - _scatter(self.by_camera, (T @ system.b_p[:, self.pt, :, None])[..., 0])
        if system.G_p is None:
            return S_cc, r_c.reshape(B, m * p), D_inv, T, None
        H = D_inv @ system.G_p  # N_ii^-1 G_i, (B, n, 3, d)
        d = H.shape[-1]
        S_ck = system.G_c - _scatter(self.by_camera, E @ H[:, self.pt])
        S_kk = -(np.swapaxes(system.G_p, -1, -2) @ H).sum(axis=1)
        S = np.zeros((B, m * p + d, m * p + d))
        S[:, : m * p, : m * p] = S_cc
        S[:, : m * p, m * p:] = S_ck.reshape(B, m * p, d)
        S[:, m * p:, : m * p] = np.swapaxes(S[:, : m * p, m * p:], -1, -2)
        S[:, m * p:, m * p:] = S_kk
        r_k = -(np.swapaxes(H, -1, -2) @ system.b_p[..., None])[..., 0].sum(axis=1)
        return S, np.concatenate([r_c.reshape(B, m * p), r_k], axis=-1), D_inv, T, H

    def step(self, system, lam):
        S, r, D_inv, T, H = self._reduce(system, lam)
        z = _solve_reduced(S, r, self)
        B, m, p = system.N_cc.shape[:3]
        d_cam = z[:, : m * p].reshape(B, m, p)
        coupling = _scatter(self.by_point, (np.swapaxes(system.E, -1, -2) @ d_cam[:, self.cam, :, None])[..., 0])
        rhs = system.b_p - coupling
        if H is not None:
            rhs = rhs - (system.G_p @ z[:, None, m * p:, None])[..., 0]
        d_pt = (D_inv @ rhs[..., None])[..., 0]
        d_pt[:, ~self.free] = 0.0
        return d_cam, d_pt

    def scaled_step(self, system, d_cam, d_pt):
        """max |dx_i| sqrt(N_ii) over the cameras and the free, non-reset points."""
        cam = np.abs(d_cam) * np.sqrt(np.diagonal(system.N_cc, axis1=-2, axis2=-1))
        pts = np.abs(d_pt) * np.sqrt(np.diagonal(system.N_pp, axis1=-2, axis2=-1))
        pts[:, self.reset_index] = 0.0
        return np.maximum(cam.max(axis=(1, 2)), pts.max(axis=(1, 2)))

    # ---------------- the result
    def covariance_system(self, state, X):
        """The reduced system for the covariance: without the fictitious observations (they vanish
        at the solution), unless they are needed to determine the unknowns."""
        for fictitious in (False, True):
            system = self.normal_equations(state, X, fictitious=fictitious)
            try:
                S, _, D_inv, T, H = self._reduce(system, np.zeros(len(state)))
                return _inverse_reduced(S, self), D_inv, T, H, fictitious
            except DatumDefectError:
                if fictitious or not ((self.camera_prior > 0).any() or (self.point_prior > 0).any()):
                    raise

    def result(self, state, X, system, converged, stopped, iterations, last, history):
        Q, D_inv, T, H, with_fictitious = self.covariance_system(state, X)
        B, m, p = system.N_cc.shape[:3]
        mp = m * p
        Q_cc = Q[:, :mp, :mp]
        Qb = Q_cc.reshape(B, m, p, m, p).transpose(0, 1, 3, 2, 4)  # (B, m, m, p, p)
        pair = np.einsum("bqia,bqij,bqjc->bqac", T[:, self.pair_first],
                         Qb[:, self.cam[self.pair_first], self.cam[self.pair_second]], T[:, self.pair_second])
        inner = _scatter(self.by_pair_point, pair)
        if H is not None:
            Q_ck = Q[:, :mp, mp:].reshape(B, m, p, -1)
            cross = _scatter(self.by_point, np.einsum("bkia,bkid,bkcd->bkac", T, Q_ck[:, self.cam], H[:, self.pt]))
            inner = inner + cross + np.swapaxes(cross, -1, -2) + np.einsum("bnad,bde,bnce->bnac", H, Q[:, mp:, mp:], H)
        point_Q = D_inv + inner  # T and H carry the factors N_ii^-1 already
        point_Q = np.where(self.free[None, :, None, None], point_Q, 0.0)
        full = None
        if self.options.full_point_covariance:
            F = np.zeros((B, m, self.n, p, 3))
            F[:, self.cam, self.pt] = T  # (camera, point) pairs are unique
            F = F.transpose(0, 1, 3, 2, 4).reshape(B, mp, 3 * self.n)
            if H is not None:
                F = np.concatenate([F, np.swapaxes(H.reshape(B, 3 * self.n, -1), -1, -2)], axis=1)
            blocks = np.zeros((B, self.n, 3, self.n, 3))
            blocks[:, np.arange(self.n), :, np.arange(self.n), :] = np.swapaxes(D_inv, 0, 1)
            full = blocks.reshape(B, 3 * self.n, 3 * self.n) + np.swapaxes(F, -1, -2) @ Q @ F
            keep = np.repeat(self.free, 3)
            full = np.where(keep[None, :, None] & keep[None, None, :], full, 0.0)
        v = -system.l
        n_obs = np.count_nonzero(self.weights > 0, axis=(1, 2)) + 3 * len(self.weighted_index)
        u = mp + 3 * int(self.free.sum())
        c = 0 if H is None else H.shape[-1]
        n_fict = int(np.count_nonzero(self.camera_prior[0] > 0) + np.count_nonzero(self.point_prior[0][self.free] > 0))
        r, sigma0 = lsq.redundancy_sigma0(system.cost, n_obs, u, c)
        r_f, sigma0_f = lsq.redundancy_sigma0(system.cost, n_obs + n_fict, u, c)
        tol = self.options.step_tolerance
        measured = "max |dx_i| sqrt(N_ii) = "
        termination = np.where(
            converged, np.char.add(np.char.add(f"converged: {measured}", _fmt(last)), f" <= {tol:g}"),
            np.where(stopped, "stopped: the step is not finite",
                     np.char.add(f"not converged after {self.options.max_iterations} iterations: last {measured}",
                                 _fmt(last))))
        batch = self.batch

        def shape(a, tail=()):
            return np.reshape(a, batch + tail)[()] if not tail else np.reshape(a, batch + tail)

        history = {key: np.reshape(value, value.shape[:1] + batch) for key, value in history.items()}
        datum = "none" if self.datum is None else self.datum.name
        control = {"none": "none", "fixed": "fixed", "weighted": "weighted (counted as observations)",
                   "reset": "reset to the given coordinates before every step (Okamoto)"}[self.mode]
        if self.mode != "none":
            count = len(self.reset_index) or len(self.weighted_index) or int((~self.free).sum())
            control = f"{count} points, {control}"
        return BundleResult(
            title=f"Bundle adjustment: {self.model.title}", camera_names=tuple(self.model.names),
            cameras=shape(state, state.shape[1:]), points=shape(X, X.shape[1:]),
            camera_cofactor=shape(Q_cc, (mp, mp)), point_cofactor=shape(point_Q, (self.n, 3, 3)),
            point_cofactor_full=None if full is None else shape(full, full.shape[1:]),
            residuals=shape(v, v.shape[1:]), weights=shape(self.weights, self.weights.shape[1:]),
            vtpv=shape(system.cost), n_observations=shape(n_obs), n_fictitious=n_fict, n_unknowns=u, n_conditions=c,
            redundancy=shape(r), sigma0=shape(sigma0), redundancy_with_fictitious=shape(r_f),
            sigma0_with_fictitious=shape(sigma0_f), iterations=shape(iterations), converged=shape(converged),
            termination=shape(termination), last_correction=shape(last), history=history, datum=datum,
            control=control, covariance_with_fictitious=with_fictitious, options=self.options,
        )


# --------------------------------------------------------------------------
# linear algebra
# --------------------------------------------------------------------------
def _scatter(onehot, values):
    """Sum values (B, q, ...) into rows (B, size, ...) with a (size, q) sparse one-hot matrix."""
    B, q = values.shape[:2]
    tail = values.shape[2:]
    flat = np.moveaxis(values, 1, 0).reshape(q, -1)
    out = np.asarray(onehot @ flat).reshape((onehot.shape[0], B) + tail)
    return np.moveaxis(out, 0, 1)


def _diag(d):
    """Diagonal matrices (..., p, p) from (..., p)."""
    return d[..., :, None] * np.eye(d.shape[-1])


def _inverse_points(N_pp):
    """Batched inverse of the 3 x 3 point blocks, naming an undetermined point."""
    det = np.linalg.det(N_pp)
    scale = np.prod(np.diagonal(N_pp, axis1=-2, axis2=-1), axis=-1)
    bad = ~(np.abs(det) > 1e-12 * np.abs(scale))
    if bad.any():
        b, i = np.argwhere(bad)[0]
        where = f" in problem {int(b)}" if len(N_pp) > 1 else ""
        raise DatumDefectError(f"bundle: the coordinates of point {int(i)} are not determined (its rays are "
                               f"parallel or it lies on a camera's principal plane){where}")
    return np.linalg.inv(N_pp)


def _equilibrate(S):
    d = np.sqrt(np.abs(np.diagonal(S, axis1=-2, axis2=-1)))
    d = 1.0 / np.where(d > 0, d, 1.0)
    return S * d[:, :, None] * d[:, None, :], d


def _solve_reduced(S, r, net):
    """Solve the reduced (bordered) system densely, batched; swap here for a sparse solver."""
    M, d = _equilibrate(S)
    try:
        z = np.linalg.solve(M, (r * d)[..., None])[..., 0] * d
    except np.linalg.LinAlgError:
        _raise_defect(M, net)
    if not np.isfinite(z).all():
        _raise_defect(M, net)
    return z


def _inverse_reduced(S, net):
    M, d = _equilibrate(S)
    try:
        Minv = np.linalg.inv(M)
    except np.linalg.LinAlgError:
        _raise_defect(M, net)
    rcond = 1.0 / (np.abs(M).sum(axis=-2).max(axis=-1) * np.abs(Minv).sum(axis=-2).max(axis=-1))
    if not np.isfinite(Minv).all() or np.any(rcond < 1e3 * np.finfo(float).eps):
        _raise_defect(M, net)
    return Minv * d[:, :, None] * d[:, None, :]


def _raise_defect(M, net):
    """Say how many datum parameters are missing (numerical rank of the reduced system)."""
    finite = np.isfinite(M).all(axis=(1, 2))
    b = int(np.argmin(finite))
    where = f" in problem {b}" if len(M) > 1 else ""
    what = "singular normal equations"
    if finite[b]:
        sv = np.linalg.svd(M, compute_uv=False)
        b = int(np.argmin(sv[:, -1] / sv[:, 0]))
        defect = int(np.sum(sv[b] <= 1e-9 * sv[b, 0]))
        where = f" in problem {b}" if len(M) > 1 else ""
        what = f"a rank defect of {defect}" if defect > 0 else "nearly singular normal equations"
    raise DatumDefectError(
        f"bundle ({net.model.title}): the reduced normal equations show {what}{where}: datum parameters not "
        "fixed (give control points, inner constraints from closerange.bundle.datum or fictitious observations) "
        "or a geometry that cannot determine the unknowns (e.g. coplanar points for DLT cameras)")


def _fmt(a):
    return np.vectorize(lambda v: f"{v:.2g}", otypes=[str])(np.asarray(a, dtype=float))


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
    a = a.astype(int)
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
