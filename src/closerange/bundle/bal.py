"""Snavely's camera (Bundle Adjustment in the Large) for the bundle solver, and :func:`solve_bal`.

The camera of a BAL problem (:mod:`closerange.io.bal`): an object point goes
to the camera frame by ``P = R X + t`` (``R`` object -> camera, the Rodrigues
rotation of the file's rotation vector), ``p = -P_xy / P_z`` and the
predicted image point is ``f (1 + k1 |p|^2 + k2 |p|^4) p`` (pixels). The
residual is predicted - observed, Ceres' cost ``1/2 sum |residual|^2``.

:class:`SnavelyModel` is a block model of :mod:`closerange.bundle.solver`
with the 9 parameters of each camera as outer unknowns: a local rotation
increment ``R <- exp([theta]x) R`` (singularity free; the file's rotation
vector is a view, converted back at the end), ``t``, ``f``, ``k1``, ``k2``.
Jacobians (exact, tested against central differences): with
``G = d predicted / d P``, ``d/dX = G R``, ``d/dt = G``, ``d/dtheta = -G [R
X]x``, ``d/df = d p``, ``d/dk1 = f |p|^2 p``, ``d/dk2 = f |p|^4 p``.

:func:`solve_bal` solves a problem as Ceres' ``bundle_adjuster`` does:
everything free, no loss function, Levenberg-Marquardt with the Schur
complement on the points, Ceres' stopping rules and tolerances (function
1e-6, gradient 1e-10, parameter 1e-8, at most 100 iterations). The 7-degree
gauge freedom of a BAL problem (a similarity of the whole scene) is left to
the damping, as in Ceres: every damped system is regular. Costs follow
Ceres' convention, half the sum of squared residuals in the file's units.
"""
from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field

import numpy as np

from ..exceptions import InputError
from ..io import bal as bal_io
from ..rotation import exp_so3, log_so3
from .schur import kept, use_compiled
from .solver import BundleResult, Observations, Options, checked_options, solve_blocks

__all__ = ["SnavelyModel", "BALResult", "solve_bal", "BAL_OPTIONS"]

NAMES = ("theta_x", "theta_y", "theta_z", "tx", "ty", "tz", "f", "k1", "k2")

#: Ceres' defaults for BAL problems (bundle_adjuster; max_num_iterations 100 as in benchmarks/_ceres.py)
BAL_OPTIONS = Options(method="levenberg-marquardt", max_iterations=100, step_tolerance=1e-12,
                      function_tolerance=1e-6, gradient_tolerance=1e-10, parameter_tolerance=1e-8,
                      covariance=False, initial_damping=1e-4, backtracking=0)


class SnavelyModel:
    """Snavely's camera as a block model: state ``(R (B, m, 3, 3), t (B, m, 3), (f, k1, k2) (B, m, 3))``.

    Parameters
    ----------
    camera : (k,) int
        The camera of each observation.
    xy : (B, k, 2)
        Observed image points (pixels).
    m : int
        The number of cameras.
    kernel : {"numpy", "auto", "numba"}
        ``Options.kernel``: where :func:`closerange.bundle.schur.use_compiled` says so, a single problem's
        residuals by the compiled kernels of :mod:`._bal_kernels` (numba), into arrays the model keeps: the
        arrays a call returns are overwritten by its next call of the same kind (with or without Jacobians).
    """

    title = "Snavely's camera (BAL): rotation, translation, f, k1, k2 per camera"
    camera_names = NAMES

    def __init__(self, camera, xy, m, kernel="numpy"):
        self.camera, self.xy, self.m = np.asarray(camera, dtype=np.int64), xy, m
        self.columns = 9 * self.camera[:, None] + np.arange(9)
        self.image_of = self.camera
        self.image_columns = 9 * np.arange(m)[:, None] + np.arange(9)
        self.names = tuple(f"{name}[{j}]" for j in range(m) for name in NAMES)
        self.compiled, self.kept = None, {}
        if use_compiled(kernel, len(xy)):
            from . import _bal_kernels
            self.compiled = _bal_kernels

    def residuals(self, state, points, jacobians=True):
        R, t, intrinsics = state
        if self.compiled is not None and len(R) == 1:
            cams = np.concatenate([R[0].reshape(self.m, 9), t[0], intrinsics[0]], axis=-1)
            k, c = len(self.camera), np.ascontiguousarray
            args = (cams, self.camera, c(points[0]), c(self.xy[0]))
            if not jacobians:
                return self.compiled.residuals(*args, kept(self.kept, "v", (k, 2)))[None]
            out = self.compiled.jacobians(*args, kept(self.kept, "Jv", (k, 2)), kept(self.kept, "Jc", (k, 2, 9)),
                                          kept(self.kept, "Jp", (k, 2, 3)))
            return tuple(a[None] for a in out)
        return self._residuals(state, points, jacobians)

    def _residuals(self, state, points, jacobians):
        # component first: the cameras' 15 numbers per observation (R, t, f, k1, k2) and the points' 3 as
        # contiguous (B, k) rows, the Jacobians assembled as (2, 12, B, k) and transposed once
        R, t, intrinsics = state
        B = len(R)
        cam = np.concatenate([R.reshape(B, self.m, 9), t, intrinsics], axis=-1)
        c = np.ascontiguousarray(np.moveaxis(cam[:, self.camera], -1, 0))
        X = np.ascontiguousarray(np.moveaxis(points, -1, 0))
        RX = [c[3 * i] * X[0] + c[3 * i + 1] * X[1] + c[3 * i + 2] * X[2] for i in range(3)]
        inv = -1.0 / (RX[2] + c[11])
        px, py = (RX[0] + c[9]) * inv, (RX[1] + c[10]) * inv
        f, k1, k2 = c[12], c[13], c[14]
        r2 = px * px + py * py
        d = 1.0 + r2 * (k1 + k2 * r2)
        fd = f * d
        v = np.stack([fd * px, fd * py], axis=-1) - self.xy
        if not jacobians:
            return v
        # d predicted / d p = f d I + c p p^T, c = 2 f (k1 + 2 k2 r2); d p / d P = (-1 / P_z) [I | p]
        curve = 2.0 * f * (k1 + 2.0 * k2 * r2)
        g00, g01, g11 = fd + curve * px * px, curve * px * py, fd + curve * py * py
        J = np.empty((2, 12) + px.shape)  # rows x, y; columns theta (3), t (3), f, k1, k2, X (3)
        G = J[:, 3:6]  # d / dt = G = d predicted / d P
        G[0, 0], G[0, 1], G[0, 2] = g00 * inv, g01 * inv, (g00 * px + g01 * py) * inv
        G[1, 0], G[1, 1], G[1, 2] = g01 * inv, g11 * inv, (g01 * px + g11 * py) * inv
        J[:, 0] = RX[1] * G[:, 2] - RX[2] * G[:, 1]  # d / dtheta = -G [R X]x, row by row (R X) x G
        J[:, 1] = RX[2] * G[:, 0] - RX[0] * G[:, 2]
        J[:, 2] = RX[0] * G[:, 1] - RX[1] * G[:, 0]
        J[0, 6], J[1, 6] = d * px, d * py
        fr2 = f * r2
        J[0, 7], J[1, 7] = fr2 * px, fr2 * py
        J[0, 8], J[1, 8] = fr2 * r2 * px, fr2 * r2 * py
        for j in range(3):  # d / dX = G R
            J[:, 9 + j] = G[:, 0] * c[j] + G[:, 1] * c[3 + j] + G[:, 2] * c[6 + j]
        J = np.moveaxis(J, (0, 1), (-2, -1))  # (B, k, 2, 12)
        return v, np.ascontiguousarray(J[..., :9]), np.ascontiguousarray(J[..., 9:])

    def retract(self, state, delta):
        R, t, intrinsics = state
        d = delta.reshape(len(delta), self.m, 9)
        return exp_so3(d[..., :3]) @ R, t + d[..., 3:6], intrinsics + d[..., 6:]

    def datum_vectors(self, datum, state, points):
        raise InputError("BAL problems are solved with their gauge freedom left to the damping, not a datum")

    def state_norm(self, state):
        R, t, intrinsics = state
        angle = np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0, -1.0, 1.0))
        return np.sqrt(np.sum(angle**2, axis=1) + np.sum(t**2, axis=(1, 2)) + np.sum(intrinsics**2, axis=(1, 2)))


@dataclass
class BALResult:
    """Result of :func:`solve_bal`.

    Fields
    ------
    initial_cost, final_cost : float
        Ceres' cost ``1/2 sum |residual|^2`` (squared pixels) before and after.
    iterations : int
        Steps tried (accepted and rejected, as Ceres counts them).
    time_s : float
        Wall time of the solve (the problem's conversion included).
    cameras, points, observations : int
    converged : bool
    termination : str
        Why the solve stopped, in words; :attr:`termination_type` is the same as a
        :class:`closerange.lsq.Termination`.
    solution : closerange.io.bal.BALProblem
        The problem at the solution (rotation vectors, t, f, k1, k2; points).
    threads : int
    adjustment : closerange.bundle.solver.BundleResult
    """

    name: str
    initial_cost: float
    final_cost: float
    iterations: int
    time_s: float
    cameras: int
    points: int
    observations: int
    converged: bool
    termination: str
    solution: object
    threads: int
    adjustment: BundleResult = field(repr=False)

    @property
    def termination_type(self):
        """Why the solve stopped: the adjustment's :class:`closerange.lsq.Termination`."""
        return self.adjustment.termination_type

    def statistics(self):
        """JSON-serialisable figures (the CLI's ``--json``)."""
        h = self.adjustment.history
        return {
            "problem": self.name, "initial_cost": self.initial_cost, "final_cost": self.final_cost,
            "iterations": self.iterations, "time_s": self.time_s, "cameras": self.cameras, "points": self.points,
            "observations": self.observations, "converged": self.converged, "termination": self.termination,
            "threads": self.threads, "linear_solver": self.adjustment.linear_solver,
            "cost_history": (np.asarray(h["cost"]) / 2.0).tolist(), "time_history": np.asarray(h["time"]).tolist(),
        }

    def summary(self):
        """Ceres-like: sizes, the iterations (cost, change, |gradient|, |step|, ratio, damping, time), the end."""
        h = self.adjustment.history
        cost = np.asarray(h["cost"]) / 2.0
        lines = [f"BAL problem {self.name}: Snavely's camera, everything free, no loss (closerange)", "",
                 f"  {'cameras / points / observations':<34}{self.cameras} / {self.points} / {self.observations}",
                 f"  {'linear solver':<34}{self.adjustment.linear_solver}, {self.threads} thread(s)", "",
                 f"  {'iter':>4} {'cost':>14} {'cost_change':>12} {'|gradient|':>10} {'|step|':>10} "
                 f"{'tr_ratio':>9} {'damping':>9} {'iter_time':>9} {'total_time':>10}"]
        total = np.cumsum(h["time"])
        for i in range(len(h["time"])):
            change = cost[i] - cost[i + 1] if i + 1 < len(cost) else float("nan")
            lines.append(f"  {i:>4d} {cost[i]:>14.6e} {change:>12.3e} {h['gradient'][i]:>10.2e} "
                         f"{h['step_norm'][i]:>10.2e} {h['ratio'][i]:>9.2e} {h['damping'][i]:>9.2e} "
                         f"{h['time'][i]:>9.3f} {total[i]:>10.3f}")
        lines += ["", f"  {'initial cost':<34}{self.initial_cost:.10e}", f"  {'final cost':<34}{self.final_cost:.10e}",
                  f"  {'iterations':<34}{self.iterations}", f"  {'time':<34}{self.time_s:.3f} s",
                  f"  termination: {self.termination}"]
        return "\n".join(lines)


def solve_bal(problem, threads=1, options=None, progress=None):
    """Solve a BAL problem with its own camera model (module docstring).

    Parameters
    ----------
    problem : closerange.io.bal.BALProblem
    threads : int
        Threads for BLAS (needs threadpoolctl).
    options : closerange.bundle.solver.Options or dict, optional
        Default :data:`BAL_OPTIONS` (Ceres' rules); a dict updates those defaults.
    progress : callable, optional
        Called after every iteration with a dict (``iteration``, ``cost``: Ceres' cost at
        the start of the iteration, ``accepted``, ``time_s`` since the start), e.g. to drive a
        progress bar.

    Returns
    -------
    BALResult

    Raises
    ------
    InputError
        Not a BALProblem, bad options, a camera with fewer than 5 observations.

    Examples
    --------
    Four cameras, 30 points, noise-free, from a perturbed start:

    >>> rng = np.random.default_rng(0)
    >>> points = rng.uniform(-1, 1, (30, 3))
    >>> cameras = np.c_[rng.normal(scale=0.05, size=(4, 3)), rng.normal(scale=0.3, size=(4, 2)),
    ...                 np.full(4, -8.0), np.full(4, 500.0), np.full(4, 0.01), np.zeros(4)]
    >>> camera, point = np.repeat(np.arange(4), 30), np.tile(np.arange(30), 4)
    >>> exact = bal_io.BALProblem(camera, point, np.zeros((120, 2)), cameras, points)
    >>> start = bal_io.BALProblem(camera, point, bal_io.reprojection_residuals(exact), cameras * 1.001,
    ...                           points + 0.01)
    >>> result = solve_bal(start)
    >>> result.initial_cost > 1.0, result.final_cost < 1e-12, result.observations
    (True, True, 120)
    """
    if not isinstance(problem, bal_io.BALProblem):
        raise InputError(f"problem must be a closerange.io.bal.BALProblem, got {type(problem).__name__}")
    if isinstance(options, dict):
        options = _updated(BAL_OPTIONS, options)
    options = checked_options(options, BAL_OPTIONS)
    if not (isinstance(threads, (int, np.integer)) and threads >= 1):
        raise InputError(f"threads must be a positive integer, got {threads!r}")
    options = dataclasses.replace(options, threads=int(threads))
    start = time.perf_counter()
    m = problem.n_cameras
    xy = problem.xy[None]
    model = SnavelyModel(problem.camera_index, xy, m, kernel=options.kernel)
    R = exp_so3(problem.cameras[:, :3])[None]
    state = (R, problem.cameras[None, :, 3:6].copy(), problem.cameras[None, :, 6:9].copy())
    observations = Observations(problem.camera_index, problem.point_index, problem.xy)
    adjustment = solve_blocks(model, state, problem.points, observations, options=options, progress=progress)
    R, t, intrinsics = adjustment.state
    solution = bal_io.BALProblem(problem.camera_index, problem.point_index, problem.xy,
                                 np.concatenate([log_so3(R), t, intrinsics], axis=1),
                                 adjustment.points, name=problem.name)
    elapsed = time.perf_counter() - start
    return BALResult(
        name=problem.name, initial_cost=float(adjustment.history["cost"][0]) / 2.0,
        final_cost=float(adjustment.cost), iterations=int(adjustment.iterations), time_s=elapsed,
        cameras=m, points=problem.n_points, observations=problem.observations,
        converged=bool(adjustment.converged), termination=str(adjustment.termination), solution=solution,
        threads=int(threads), adjustment=adjustment)


def _updated(options, changes):
    """``options`` with the entries of the mapping ``changes`` (validated, unknown keys refused)."""
    checked = Options.from_dict(changes)  # validates the keys
    return dataclasses.replace(options, **{key: getattr(checked, key) for key in changes})
