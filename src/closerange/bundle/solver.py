"""Bundle adjustment through the Schur complement, for any camera model.

Unknowns: the *outer* unknowns (what they mean is the camera model's
business: 11 DLT parameters per image, a centre and a small rotation per
image, a shared interior orientation per camera, Snavely's 9 parameters per
camera ...) and the three coordinates of every free object point.
Observations: the image coordinates ``(x, y)`` of point ``point[o]`` in image
``camera[o]``, with weights ``1 / sigma^2``. Linearised ``v = A dx - l`` as in
the engine :mod:`closerange.lsq`; each step solves the normal equations
``N dx = b`` with, optionally,

* **control points**: fixed (not unknowns), weighted (observations of their
  coordinates with their own sigmas, counted as observations), or *reset*:
  unknowns whose approximations are replaced by the given coordinates before
  every step (Okamoto's iteration for the free network, which carries the
  datum to the control). ``Control.axes`` restricts fixing or weighting to
  some coordinates (minimal constraints: 7 fixed coordinates);
* **fictitious observations** of the corrections, ``dx = 0`` with loose
  variances, for camera parameters and object points (Okamoto's simulation):
  they add ``1 / sigma^2`` to the diagonal of ``N`` at every step and vanish
  at convergence, so they do not bias the solution;
* **inner constraints** ``G^T dx = 0`` (:mod:`closerange.bundle.datum`),
  over all points or a set of datum points, the bordered system
  ``[[N, G], [G^T, 0]] [dx; k] = [b; 0]``. They hold for every correction,
  so a free network keeps the datum of its approximations (in the least
  squares sense over the datum points); the cofactor matrices are those of
  the inner datum at the solution.

The pieces, each in its module: the problem description and its validation
(:mod:`closerange.bundle.problem`: camera models, :class:`Observations`,
:class:`Control`, :class:`Fictitious`, :class:`Options`), the normal
equations of a linearisation and the robust loss
(:mod:`closerange.bundle.normal`), the Schur complement and the solution of
the reduced system (:mod:`closerange.bundle.schur`), the cofactor matrices
(:mod:`closerange.bundle.covariance`), a rank defect in words
(:mod:`closerange.bundle.defects`) and the result
(:mod:`closerange.bundle.result`). This module holds the iteration and the
entry points, and re-exports the public names of the others.

Statistics, the convention:

* observations ``n``: image coordinates with non-zero weight plus the
  coordinates of weighted control points;
* unknowns ``u = P + (free point coordinates)``; conditions ``c``: the datum
  constraints; redundancy ``r = n - u + c`` and ``sigma0 = sqrt(v^T P v /
  r)`` (:func:`closerange.lsq.redundancy_sigma0`);
* fictitious observations are **not** counted: with loose variances their
  redundancy numbers are ~1 each while their residuals vanish, so counting
  them would bias ``sigma0`` low by ``sqrt(r / (r + n_fictitious))``. The
  figures counting them (``redundancy_with_fictitious``,
  ``sigma0_with_fictitious``) are reported too. The cofactor matrices are
  computed without them as well, unless the unknowns are not determined
  without them (then ``covariance_with_fictitious`` is True).

Iteration. Gauss-Newton (``method="gauss-newton"``) or Levenberg-Marquardt
(``"levenberg-marquardt"``): ``N``'s diagonal damped by ``1 + lambda``
(Marquardt), a step accepted if the gain ratio ``rho`` (actual over
predicted decrease of the cost) exceeds 1e-3, ``lambda`` updated as Ceres'
trust region does (``LevenbergMarquardtStrategy``: radius ``1 / lambda``;
Nielsen's ``lambda *= max(1/3, 1 - (2 rho - 1)^3)`` on success, ``lambda *=
nu, nu *= 2`` on failure). The damping also fixes a gauge freedom (BAL
problems), as in Ceres. Two departures from Ceres, both off in
:data:`closerange.bundle.bal.BAL_OPTIONS`:

* the first ``lambda`` is 1e-8 (Ceres: 1e-4), so that the steps are
  Gauss-Newton's from the start and a well-posed problem takes Gauss-Newton's
  iterations;
* a step the trust region would reject is first shortened along its own
  direction (``backtracking``: Armijo, halved up to 10 times, the gain ratio
  taken against the quadratic model of the shortened step), and accepted so
  it halves ``lambda``. In a curved valley (a self-calibration on a planar
  target, where f trades against the distances and tilts of the images) the
  direction of a lightly damped step is right and only its length is not,
  while a larger ``lambda`` turns the step towards steepest descent: Ceres'
  trust region then crawls. Measured on calib1 from the images resected with
  a nominal f of 500, 640, 1500, 3000, 4000 px (the truth 808; the bundle
  alone, ``benchmarks/bench_calib1.py --bare --ceres``): Ceres 2.2 takes
  45, 34, 59, 148 and 200+ (not converged) iterations, the same trust region
  here 47, 36, 65, 154, 200+, with these two changes 19, 17, 16, 35, 53.

Converged when (any of):

* ``max |dx_i| sqrt(N_ii) <= step_tolerance`` (the step in units of the
  observations' precision; the photogrammetric test);
* ``sqrt(dx^T N dx) <= precision_tolerance sigma0`` (off by default;
  closerange adjust: 1e-3; sigma0 at the current linearisation): the step
  in units of its own a posteriori precision, which bounds the change of
  every function ``a^T x`` of the unknowns by that many of its standard
  deviations (Cauchy-Schwarz: ``|a^T dx| <= sqrt(a^T N^-1 a) sqrt(dx^T N
  dx)``). It ends the linear
  convergence of Gauss-Newton on weakly determined self-calibrations
  (planar targets: a contraction of about 1/3 per iteration, the neglected
  second-order term of a nonzero residual) once the corrections are
  negligible against their precision; noise-free data (sigma0 -> 0) leave
  the decision to the step test;
* ``|dF| / F <= function_tolerance`` after a successful step (Ceres);
* ``max |gradient| <= gradient_tolerance`` (Ceres);
* ``|dx| <= parameter_tolerance (|x| + parameter_tolerance)`` (Ceres).

The tolerances of Ceres are off (0) by default; :func:`closerange.bundle.bal.solve_bal`
uses Ceres' values. Costs are reported both ways: ``v^T P v`` and Ceres'
``1/2 sum rho(|sqrt(P) v|^2)``.

Batches: every value array may carry leading dimensions (the same network
structure, other numbers); each problem stops on its own test.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import lsq
from .._util.threads import thread_limit
from ..exceptions import DatumDefectError, InputError
from .covariance import _computed_cofactors, _full_point_cofactor, _point_cofactors, covariance_system
from .defects import _became_singular
from .normal import cost_at, counts, normal_equations, residual_system
from .problem import (BlockModel, CameraModel, Control, Fictitious, Observations, Options, OuterObservations,
                      _finite, _indices, _Problem, checked_options)
from .result import BundleResult
from .schur import (_solver_name, _use_sparse, compiled_kernels, load_libraries, solve_step,
                    sparse_cholesky_available)

__all__ = ["CameraModel", "BlockModel", "Observations", "Control", "Fictitious", "OuterObservations", "Options",
           "BundleResult", "solve",
           "design_matrix", "sparse_cholesky_available"]

_MIN_RELATIVE_DECREASE = 1e-3  # Ceres' min_relative_decrease
_ROUNDING = 1e-12  # relative change of the cost within rounding
_TIMES = ("time", "linear_time")  # history entries shared by the problems of a batch


# --------------------------------------------------------------------------
# a CameraModel as a block model
# --------------------------------------------------------------------------
class _PerCamera:
    """A :class:`CameraModel` (one state per image) in the solver's general form."""

    def __init__(self, model, camera, xy, m):
        self.model, self.xy = model, xy
        self.p = len(model.names)
        self.m = m
        self.title = model.title
        self.names = tuple(f"{name}[{j}]" for j in range(m) for name in model.names)
        self.camera_names = tuple(model.names)
        self.columns = self.p * camera[:, None] + np.arange(self.p)
        self.image_of = camera
        self.image_columns = self.p * np.arange(m)[:, None] + np.arange(self.p)
        self.camera = camera

    def residuals(self, state, points, jacobians=True):
        xy, Jc, Jp = self.model.project(state[0][:, self.camera], points)
        v = xy - self.xy
        return (v, Jc, Jp) if jacobians else v

    def retract(self, state, delta):
        return (self.model.retract(state[0], delta.reshape(len(delta), self.m, self.p)),)

    def datum_vectors(self, datum, state, points):
        G_c, G_p = datum.vectors(state[0], points)
        B, d = len(points), G_c.shape[-1]
        return np.broadcast_to(G_c, (B, self.m, self.p, d)).reshape(B, self.m * self.p, d), G_p

    def state_norm(self, state):
        return np.sqrt(np.sum(state[0] ** 2, axis=(1, 2)))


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
    options : Options or dict, optional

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
    options = checked_options(options)
    cameras = _finite(cameras, "cameras", lambda j: f"camera {j}")
    if cameras.ndim < 2 or cameras.shape[-1] != model.state_size:
        raise InputError(f"cameras must have shape (..., m, {model.state_size}) for {model.title}, "
                         f"got {cameras.shape}")
    m = cameras.shape[-2]
    net = _Network.from_observations(observations, points, m, control, fictitious, datum, options,
                                     state_shapes=[cameras.shape[:-2]], camera_width=len(model.names))
    wrapped = _PerCamera(model, net.cam, net.xy, m)
    state = (net.flat(cameras, (m, model.state_size)).copy(),)
    return net.run(wrapped, state)


def solve_blocks(model, state, points, observations, control=None, fictitious=None, datum=None, options=None,
                 batch_shapes=(), inactive=None, progress=None, outer=None, held=None):
    """:func:`solve` for a :class:`BlockModel` (its state already flat, ``(B, ...)`` arrays).

    ``observations.xy`` is what the model compares with; the model already
    holds it (its ``residuals``), the solver uses the structure and sigmas.
    ``batch_shapes``: the batch shapes the model's arrays came from.
    ``inactive`` (indices): points held out (check points): not unknowns, without observations.
    ``progress``: called after every iteration with a dict (``iteration``, ``cost`` (B,) Ceres' cost
    at the start of the iteration, ``accepted`` (B,), ``time_s`` since the start).
    ``outer``: :class:`OuterObservations` of the outer unknowns alone (priors, distances), or None.
    ``held`` (indices): points that the model carries among its outer unknowns (the ends of distances): not the
    solver's unknowns (their observations' point Jacobians are the model's), their datum rows the model's.
    """
    options = checked_options(options)
    P = len(model.names)
    net = _Network.from_observations(observations, points, None, control, fictitious, datum, options,
                                     state_shapes=list(batch_shapes), camera_width=P, block_model=model)
    rows = net.datum_rows
    for index, what in ((inactive, "inactive"), (held, "held")):
        if index is None or not len(index):
            continue
        index = _indices(index, what, net.n, "point")
        if what == "inactive" and np.isin(net.pt, index).any():
            raise InputError("inactive (check) points must not have observations in the adjustment")
        net.free[index] = False
        net.point_free = net.free.any(axis=1)
        # the inner constraints over the points that take part (held ones: through the model's outer unknowns)
        rows = net._datum_rows(datum) if what == "inactive" else None if rows is None else rows & net.free
    net.datum_rows = rows
    net.progress = progress
    net.set_outer(outer, P)
    return net.run(model, tuple(np.asarray(a) for a in state))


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
    cameras = _finite(cameras, "cameras", lambda j: f"camera {j}")
    if cameras.ndim != 2 or cameras.shape[-1] != model.state_size:
        raise InputError(f"design_matrix takes one network: cameras must have shape (m, {model.state_size})")
    m = cameras.shape[0]
    net = _Network.from_observations(observations, points, m, None, None, None, Options(),
                                     state_shapes=[()], camera_width=len(model.names), check=False)
    if net.batch:
        raise InputError("design_matrix takes one network, without batch dimensions")
    free = np.ones(net.n, dtype=bool) if free is None else np.asarray(free, dtype=bool)
    xy, Jc, Jp = model.project(cameras[net.cam], net.points[0][net.pt])
    k, p = len(net.cam), len(model.names)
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


class _Network(_Problem):
    """The iteration on a validated problem (:class:`closerange.bundle.problem._Problem`)."""

    def run(self, model, state):
        start_time = time.perf_counter()
        options = self.options
        if self.check:
            self._check_structure(model)
        self._build_structure(model)
        self.model = model
        self.robust = options.loss != "none"
        self.sparse = _use_sparse(options, self)
        self.kernels = compiled_kernels(self)
        load_libraries(self)
        with thread_limit(options.threads):
            return self._iterate(model, state, start_time)

    def _iterate(self, model, state, start_time):
        """The iteration (module docstring) from ``state`` and the approximate points, then the result."""
        options = self.options
        X = self.points.copy()
        run = _Run(self.B, options)
        history = run.history
        system = None
        start = (state, X)
        for _ in range(options.max_iterations):
            tic = time.perf_counter()
            X = self.reset(X)
            if system is None:
                system = normal_equations(self, model, state, X)
            history["cost"].append(system.vtpv)
            active = ~(run.converged | run.stopped)
            gradient = np.maximum(np.abs(system.b_c).max(axis=1, initial=0.0),
                                  np.abs(system.b_p * self.free).max(axis=(1, 2), initial=0.0))
            if options.gradient_tolerance > 0:
                small = active & (gradient <= options.gradient_tolerance)
                run.converge(small, _reason("gradient", gradient, options.gradient_tolerance))
                active &= ~small
            if not active.any():
                history["cost"].pop()
                break
            lin = time.perf_counter()
            try:
                d_cam, d_pt = solve_step(self, system, run.lam)
            except DatumDefectError as error:
                if len(history["cost"]) < 2 or not self.regular(model, *start):  # singular at the start
                    raise
                raise _became_singular(error, len(history["cost"])) from None
            linear_time = time.perf_counter() - lin
            finite = np.isfinite(d_cam).all(axis=1) & np.isfinite(d_pt).all(axis=(1, 2))
            run.stopped |= active & ~finite
            active &= finite
            d_cam = np.where(active[:, None], d_cam, 0.0)
            d_pt = np.where(active[:, None, None], d_pt, 0.0)
            trial = self._trial(model, state, X, system, d_cam, d_pt, active, run)
            self._tests(run, model, state, X, system, active, trial)
            history["gradient"].append(gradient)
            if trial.accept.any():
                state = _select(trial.accept, trial.state, state)
                X = np.where(trial.accept[:, None, None], trial.X, X)
                system = None
            history["time"].append(time.perf_counter() - tic)
            history["linear_time"].append(linear_time)
            if self.progress is not None:
                self.progress({"iteration": len(history["time"]), "cost": history["cost"][-1] / 2.0,
                               "accepted": trial.accept, "time_s": time.perf_counter() - start_time})
        return self._finish(model, state, X, system, run, start, start_time)

    def _trial(self, model, state, X, system, d_cam, d_pt, active, run):
        """The trial step of the active problems: its state, points, size figures and, for Levenberg-Marquardt,
        its cost, gain ratio and acceptance by the trust region (backtracking first where it would be
        rejected), the damping updated on ``run``."""
        trial_state, trial_X = model.retract(state, d_cam), X + d_pt
        step = self.scaled_step(system, d_cam, d_pt)
        step_norm = np.sqrt(np.sum(d_cam**2, axis=1) + np.sum(d_pt**2, axis=(1, 2)))
        precision = self.step_precision(system, d_cam, d_pt, run.lam)
        ratio = np.full(self.B, np.nan)
        if not run.lm:
            return _Trial(trial_state, trial_X, active, None, ratio, step, step_norm, precision)
        with np.errstate(all="ignore"):
            trial_cost = cost_at(self, model, trial_state, trial_X)
            predicted = self.predicted_decrease(system, d_cam, d_pt, run.lam)
            ratio = (system.cost - trial_cost) / predicted
        # a change within rounding of the cost (at the optimum) counts as a decrease
        flat = np.abs(trial_cost - system.cost) <= _ROUNDING * np.abs(system.cost)
        accept = active & np.isfinite(trial_cost) & ((ratio > _MIN_RELATIVE_DECREASE) | flat)
        shortened = np.zeros(self.B, dtype=bool)
        if self.options.backtracking and not accept.all():
            alpha, shortened, short_cost, short_ratio = self.backtrack(
                model, state, X, system, d_cam, d_pt, precision, active & ~accept)
            d_cam, d_pt = alpha[:, None] * d_cam, alpha[:, None, None] * d_pt
            trial_state, trial_X = model.retract(state, d_cam), X + d_pt
            trial_cost = np.where(shortened, short_cost, trial_cost)
            ratio = np.where(shortened, short_ratio, ratio)
        lam, nu = run.lam, run.nu
        good = np.clip(1.0 - (2.0 * np.where(np.isfinite(ratio), ratio, 0.0) - 1.0) ** 3, 1.0 / 3.0, None)
        run.lam = np.where(active, np.where(accept, lam * good, np.where(shortened, lam / 2.0, lam * nu)), lam)
        run.nu = np.where(active, np.where(accept | shortened, 2.0, nu * 2.0), nu)
        return _Trial(trial_state, trial_X, accept | shortened, trial_cost, ratio, step, step_norm, precision)

    def _tests(self, run, model, state, X, system, active, trial):
        """The history of an iteration and the convergence tests on its trial step (module docstring)."""
        options, history = self.options, run.history
        step = trial.step
        history["step"].append(np.where(active, step, np.nan))
        history["accepted"].append(trial.accept)
        history["damping"].append(np.where(active, run.lam, np.nan))
        history["ratio"].append(trial.ratio)
        history["step_norm"].append(np.where(active, trial.step_norm, np.nan))
        history["precision"].append(np.where(active, trial.precision, np.nan))
        run.last = np.where(active, step, run.last)
        run.iterations += active
        # a step this small: converged, taken or not
        run.converge(active & (step <= options.step_tolerance), _reason("step", step, options.step_tolerance))
        if options.precision_tolerance > 0:
            limit = options.precision_tolerance * lsq.redundancy_sigma0(system.vtpv, *counts(self, system))[1]
            run.converge(active & ~run.converged & (trial.precision <= limit),
                         _reason("precision", trial.precision, limit))
        if options.parameter_tolerance > 0:
            size = np.sqrt(model.state_norm(state) ** 2 + np.sum(X**2, axis=(1, 2)))
            limit = options.parameter_tolerance * (size + options.parameter_tolerance)
            run.converge(active & ~run.converged & (trial.step_norm <= limit),
                         _reason("parameter", trial.step_norm, limit))
        if run.lm and options.function_tolerance > 0:
            change = np.abs(system.cost - trial.cost) / np.where(system.cost > 0, system.cost, 1.0)
            run.converge(trial.accept & ~run.converged & (change <= options.function_tolerance),
                         _reason("function", change, options.function_tolerance))

    def _finish(self, model, state, X, system, run, start, start_time):
        """The result at the last state (a rank defect that arose during the iteration said so)."""
        X = self.reset(X)
        final = residual_system(self, model, state, X) if system is None else system
        run.history["cost"].append(final.vtpv)
        history = {key: np.array(value, dtype=float if key in _TIMES else None).reshape(
            (-1,) if key in _TIMES else (-1, self.B)) for key, value in run.history.items()}
        try:
            return self.result(model, state, X, final, run.converged, run.stopped, run.iterations, run.last,
                               history, run.reasons, time.perf_counter() - start_time)
        except DatumDefectError as error:
            if not run.iterations.any() or not self.regular(model, *start):  # singular at the start: the network
                raise
            raise _became_singular(error, int(run.iterations.max()) + 1) from None

    def regular(self, model, state, X):
        """Whether the undamped normal equations at ``(state, X)`` can be solved (a rank defect there is the
        network's, not the iterations')."""
        try:
            solve_step(self, normal_equations(self, model, state, self.reset(X)), np.zeros(self.B))
        except DatumDefectError:
            return False
        return True

    def reset(self, X):
        if len(self.reset_index):
            X = X.copy()
            X[:, self.reset_index] = self.control_XYZ
        return X

    def backtrack(self, model, state, X, system, d_cam, d_pt, precision, todo):
        """Armijo backtracking along the steps of the problems ``todo``, which the trust region rejects: the
        step halved (at most ``options.backtracking`` times) until its gain ratio against the quadratic model
        of the shortened step, ``alpha d^T b - alpha^2 d^T N d / 2``, exceeds Ceres' minimum. Returns the
        factors alpha (B,) (1 where not shortened), which problems were shortened, their costs and ratios."""
        B = self.B
        db = np.sum(d_cam * system.b_c, axis=1) + np.sum(d_pt * system.b_p, axis=(1, 2))
        alpha, done = np.ones(B), np.zeros(B, dtype=bool)
        cost, ratio = np.full(B, np.nan), np.full(B, np.nan)
        for _ in range(self.options.backtracking):  # a loop over halvings, each on all problems
            left = todo & ~done
            if not left.any():
                break
            alpha = np.where(left, alpha / 2.0, alpha)
            with np.errstate(all="ignore"):
                trial = cost_at(self, model, model.retract(state, alpha[:, None] * d_cam),
                                X + alpha[:, None, None] * d_pt)
                gain = (system.cost - trial) / (alpha * db - alpha**2 * precision**2 / 2.0)
            ok = left & np.isfinite(trial) & (gain > _MIN_RELATIVE_DECREASE)
            cost, ratio, done = np.where(ok, trial, cost), np.where(ok, gain, ratio), done | ok
        return np.where(done, alpha, 1.0), done, cost, ratio

    def step_precision(self, system, d_cam, d_pt, lam):
        """``sqrt(dx^T N dx)`` (B,): the step in units of its own a priori standard deviation, ``dx^T b -
        lambda dx^T D dx`` from the damped normal equations (the multipliers' term vanishes, ``G^T dx = 0``)."""
        point_diag = np.diagonal(system.N_pp, axis1=-2, axis2=-1)
        value = (np.sum(d_cam * (system.b_c - lam[:, None] * system.U_diag * d_cam), axis=1)
                 + np.sum(d_pt * (system.b_p - lam[:, None, None] * point_diag * d_pt), axis=(1, 2)))
        return np.sqrt(np.maximum(value, 0.0))

    def predicted_decrease(self, system, d_cam, d_pt, lam):
        """Decrease of Ceres' cost predicted by the linear model for the damped step."""
        damping = lam[:, None] * system.U_diag
        point_diag = np.diagonal(system.N_pp, axis1=-2, axis2=-1) * lam[:, None, None]
        return (np.sum(d_cam * (system.b_c + damping * d_cam), axis=1)
                + np.sum(d_pt * (system.b_p + point_diag * d_pt), axis=(1, 2))) / 2.0

    def scaled_step(self, system, d_cam, d_pt):
        """max |dx_i| sqrt(N_ii) over the cameras and the free, non-reset points."""
        cam = np.abs(d_cam) * np.sqrt(system.U_diag)
        pts = np.abs(d_pt) * np.sqrt(np.diagonal(system.N_pp, axis1=-2, axis2=-1))
        pts[:, self.reset_index] = 0.0
        return np.maximum(cam.max(axis=1, initial=0.0), pts.max(axis=(1, 2), initial=0.0))

    def result(self, model, state, X, system, converged, stopped, iterations, last, history, reasons, elapsed):
        B, P = self.B, self.P
        options = self.options
        computed = full = cross_full = outer_computed = None
        if options.covariance:
            Q, D_inv, T, H, with_fictitious, cov_system = covariance_system(self, model, state, X)
            Q_cc = Q[:, :P, :P]
            if self.outer is not None:
                cols, J = self.outer_columns, cov_system.outer[1]
                padded = np.pad(Q_cc, ((0, 0), (0, 1), (0, 1)))  # column P: a constant
                outer_computed = J @ padded[:, cols[:, :, None], cols[:, None, :]] @ np.swapaxes(J, -1, -2)
            point_Q, cross = _point_cofactors(self, Q, D_inv, T, H)
            point_Q = np.where(self.free[None, :, :, None] & self.free[None, :, None, :], point_Q, 0.0)
            computed = _computed_cofactors(self, cov_system, Q, point_Q, cross)
            if options.full_point_covariance:
                full, cross_full = _full_point_cofactor(self, Q, D_inv, T, H)
        else:
            with_fictitious = False
            Q_cc = np.full((B, P, P), np.nan)
            point_Q = np.full((B, self.n, 3, 3), np.nan)
        v = system.v
        n_obs, u, c = counts(self, system)
        prior_free = self.point_prior[0][self.free]
        n_fict = int(np.count_nonzero(self.camera_prior[0] > 0) + np.count_nonzero(prior_free > 0))
        r, sigma0 = lsq.redundancy_sigma0(system.vtpv, n_obs, u, c)
        r_f, sigma0_f = lsq.redundancy_sigma0(system.vtpv, n_obs + n_fict, u, c)
        last_text = _fmt(last)
        termination = np.where(
            converged, np.char.add("converged: ", reasons.astype(str)),
            np.where(stopped, "stopped: the step is not finite",
                     np.char.add(f"not converged after {options.max_iterations} iterations: last max |dx_i| "
                                 "sqrt(N_ii) = ", last_text)))
        T = lsq.Termination
        termination_type = np.where(converged, T.CONVERGED, np.where(stopped, T.NOT_FINITE, T.MAX_ITERATIONS))
        batch = self.batch

        def shape(a, tail=()):
            return np.reshape(a, batch + tail)[()] if not tail else np.reshape(a, batch + tail)

        history = {key: value if key in _TIMES else np.reshape(value, value.shape[:1] + batch)
                   for key, value in history.items()}
        datum = "none" if self.datum is None else self.datum.name
        control = {"none": "none", "fixed": "fixed", "weighted": "weighted (counted as observations)",
                   "reset": "reset to the given coordinates before every step (Okamoto)"}[self.mode]
        if self.mode != "none":
            control = f"{self.n_control} points, {control}"
        control_v = control_w = None
        if len(self.weighted_index):
            control_v = shape(X[:, self.weighted_index] - self.control_XYZ, (len(self.weighted_index), 3))
            control_w = shape(self.control_weight, (len(self.weighted_index), 3))
        k = len(self.cam)
        return BundleResult(
            title=f"Bundle adjustment: {model.title}",
            camera_names=tuple(getattr(model, "camera_names", model.names)),
            cameras=shape(state[0], state[0].shape[1:]), state=tuple(shape(a, a.shape[1:]) for a in state),
            points=shape(X, X.shape[1:]),
            camera_cofactor=shape(Q_cc, (P, P)), point_cofactor=shape(point_Q, (self.n, 3, 3)),
            point_cofactor_full=None if full is None else shape(full, full.shape[1:]),
            camera_point_cofactor=None if cross_full is None else shape(cross_full, cross_full.shape[1:]),
            computed_cofactor=None if computed is None else shape(computed, (k, 2, 2)),
            residuals=shape(v, v.shape[1:]), weights=shape(self.weights, self.weights.shape[1:]),
            robust_weights=shape(system.w, (k, 2)), control_residuals=control_v, control_weights=control_w,
            weighted_control_index=self.weighted_index,
            vtpv=shape(system.vtpv), cost=shape(system.cost), n_observations=shape(n_obs), n_fictitious=n_fict,
            n_unknowns=u, n_conditions=c, redundancy=shape(r), sigma0=shape(sigma0),
            redundancy_with_fictitious=shape(r_f), sigma0_with_fictitious=shape(sigma0_f),
            iterations=shape(iterations), converged=shape(converged), termination=shape(termination),
            termination_type=shape(termination_type),
            last_correction=shape(last), history=history, datum=datum, control=control,
            covariance_with_fictitious=with_fictitious, linear_solver=_solver_name(self), time_s=elapsed,
            options=options,
            outer_residuals=None if system.outer is None else shape(system.outer[0], system.outer[0].shape[1:]),
            outer_weights=None if system.outer is None else shape(self.outer_weights, self.outer_weights.shape[1:]),
            outer_computed_cofactor=None if outer_computed is None else shape(outer_computed,
                                                                              outer_computed.shape[1:]),
        )


class _Run:
    """The iteration's record over a batch of B problems: the tests' outcomes, the damping, the history."""

    def __init__(self, B, options):
        self.converged, self.stopped = np.zeros(B, dtype=bool), np.zeros(B, dtype=bool)
        self.iterations, self.last = np.zeros(B, dtype=int), np.full(B, np.nan)
        self.lm = options.method == "levenberg-marquardt"
        self.lam, self.nu = np.full(B, options.initial_damping if self.lm else 0.0), np.full(B, 2.0)
        self.history = {key: [] for key in ("cost", "step", "accepted", "damping", "ratio", "gradient",
                                            "step_norm", "precision", "time", "linear_time")}
        self.reasons = np.full(B, "", dtype=object)

    def converge(self, which, reasons):
        """The problems ``which`` (B,) converged, for ``reasons`` (B,) where they had not before."""
        self.reasons = np.where(which & ~self.converged, reasons, self.reasons)
        self.converged |= which


@dataclass
class _Trial:
    """A trial step: its state and points, which problems take it, its cost and gain ratio (None and NaN for
    Gauss-Newton), ``max |dx_i| sqrt(N_ii)``, ``|dx|`` and ``sqrt(dx^T N dx)`` (B,)."""

    state: tuple
    X: np.ndarray
    accept: np.ndarray
    cost: np.ndarray | None
    ratio: np.ndarray
    step: np.ndarray
    step_norm: np.ndarray
    precision: np.ndarray


def _reason(kind, value, limit):
    text = {"step": "max |dx_i| sqrt(N_ii) = ", "gradient": "max |gradient| = ", "parameter": "|dx| = ",
            "function": "|dF| / F = ",
            "precision": "sqrt(dx^T N dx) = "}[kind]
    op = {"parameter": " <= parameter_tolerance (|x| + parameter_tolerance) = "}.get(kind, " <= ")
    return np.char.add(np.char.add(text, _fmt(value)), np.char.add(op, _fmt(limit)))


def _select(accept, new, old):
    return tuple(np.where(accept.reshape((-1,) + (1,) * (a.ndim - 1)), a, b) for a, b in zip(new, old))


def _fmt(a):
    return np.vectorize(lambda v: f"{v:.2g}", otypes=[str])(np.asarray(a, dtype=float))
