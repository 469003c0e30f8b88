"""The result of the bundle solver: :class:`BundleResult`, its statistics and a Ceres-like summary."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .problem import Options

__all__ = ["BundleResult"]


@dataclass
class BundleResult:
    """Result of :func:`solve` (batch dimensions ``...`` of the values).

    Fields
    ------
    cameras : (..., m, s)
        Camera states (the first array of ``state``).
    state : tuple
        The model's whole state (for a :class:`CameraModel`, ``(cameras,)``).
    points : (..., n, 3)
        Object points.
    camera_cofactor : (..., P, P)
        Q of the outer unknowns (for a :class:`CameraModel` ``P = m p``);
        NaN with ``Options(covariance=False)``.
    point_cofactor : (..., n, 3, 3)
        Q of each point (zero for fixed coordinates).
    point_cofactor_full : (..., 3 n, 3 n) or None
        With ``Options(full_point_covariance=True)``.
    camera_point_cofactor : (..., P, 3 n) or None
        The cross cofactor of the outer unknowns and the points (zero for
        fixed coordinates), with ``Options(full_point_covariance=True)``:
        with ``camera_cofactor`` and ``point_cofactor_full`` the whole
        cofactor matrix, for S-transformations of cameras and points
        (:meth:`closerange.bundle.metric.MetricResult.change_datum`).
    computed_cofactor : (..., k, 2, 2) or None
        ``A Q A^T`` of every image point (the adjusted observations), for
        redundancy numbers and data snooping.
    residuals, weights : (..., k, 2)
        ``v`` = computed - observed image coordinates, and their weights
        (the robust loss's final weights in ``robust_weights``).
    outer_residuals, outer_weights : (..., e, r) or None
        ``v`` (computed - observed) and weights of the observations of the outer unknowns
        (:class:`closerange.bundle.problem.OuterObservations`), and ``outer_computed_cofactor`` (..., e, r, r)
        ``J Q J^T`` of them, for their redundancy numbers and w-tests.
    control_residuals, control_weights : (..., c, 3) or None
        ``v`` of weighted control coordinates (adjusted - given) and their weights.
    weighted_control_index : (c,)
        The weighted control points.
    vtpv, sigma0, redundancy : (...)
        See the module docstring for the convention.
    cost : (...)
        Ceres' cost ``1/2 sum rho(s)`` (``vtpv / 2`` without loss).
    n_observations : (...)
        Image coordinates of non-zero weight + weighted control coordinates.
    n_fictitious, n_unknowns, n_conditions : int
    redundancy_with_fictitious, sigma0_with_fictitious : (...)
        Counting the fictitious observations as observations.
    iterations, converged, termination, last_correction : (...)
    termination_type : closerange.lsq.Termination, or an object array (...) of them
        Why the iteration stopped (``termination`` says it in words).
    history : dict
        ``"cost"`` (iterations + 1, ...) v^T P v before each step and at the
        end, ``"step"`` (iterations, ...) the scaled step, ``"accepted"``,
        ``"damping"`` (lambda), ``"ratio"`` (gain ratio), ``"gradient"`` (max
        |g|), ``"step_norm"`` (|dx|), ``"precision"`` (``sqrt(dx^T N dx)``), ``"time"`` (s per
        iteration) and ``"linear_time"`` (s in the linear solver per iteration).
    datum, control : str
        What fixed the datum, for reports.
    covariance_with_fictitious : bool
    linear_solver : str
        What solved the reduced systems.
    time_s : float
        Wall time of the solve.
    """

    title: str
    camera_names: tuple
    cameras: np.ndarray
    state: tuple
    points: np.ndarray
    camera_cofactor: np.ndarray
    point_cofactor: np.ndarray
    point_cofactor_full: np.ndarray | None
    camera_point_cofactor: np.ndarray | None
    computed_cofactor: np.ndarray | None
    residuals: np.ndarray
    weights: np.ndarray
    robust_weights: np.ndarray
    control_residuals: np.ndarray | None
    control_weights: np.ndarray | None
    weighted_control_index: np.ndarray
    vtpv: np.ndarray
    cost: np.ndarray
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
    termination_type: object
    last_correction: np.ndarray
    history: dict
    datum: str
    control: str
    covariance_with_fictitious: bool
    linear_solver: str
    time_s: float
    options: Options = field(default_factory=Options)
    outer_residuals: np.ndarray | None = None
    outer_weights: np.ndarray | None = None
    outer_computed_cofactor: np.ndarray | None = None

    @property
    def camera_cov(self):
        """A posteriori covariance ``sigma0^2 Q`` of the outer unknowns."""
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
            "image_points": int(self.residuals.shape[-2]),
            "fictitious_observations": self.n_fictitious,
            "unknowns": self.n_unknowns,
            "conditions": self.n_conditions,
            "redundancy": pick(self.redundancy),
            "vtpv": pick(self.vtpv),
            "cost": pick(self.cost),
            "sigma0": pick(self.sigma0),
            "redundancy_with_fictitious": pick(self.redundancy_with_fictitious),
            "sigma0_with_fictitious": pick(self.sigma0_with_fictitious),
            "iterations": pick(self.iterations),
            "converged": pick(self.converged),
            "termination": pick(np.asarray(self.termination, dtype=object)),
            "last_correction": pick(self.last_correction),
            "cost_history": np.asarray(self.history["cost"]).tolist(),
            "step_history": np.asarray(self.history["step"]).tolist(),
            "damping_history": np.asarray(self.history["damping"]).tolist(),
            "ratio_history": np.asarray(self.history["ratio"]).tolist(),
            "gradient_history": np.asarray(self.history["gradient"]).tolist(),
            "step_norm_history": np.asarray(self.history["step_norm"]).tolist(),
            "time_history": np.asarray(self.history["time"]).tolist(),
            "method": self.options.method,
            "loss": self.options.loss,
            "linear_solver": self.linear_solver,
            "max_iterations": self.options.max_iterations,
            "step_tolerance": self.options.step_tolerance,
            "time_s": self.time_s,
        }

    def summary(self, max_lines=12):
        """A Ceres-like report: sizes, cost, the iterations (cost, change, gradient, step,
        damping, time) and why it stopped."""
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
                f"  {'cost 1/2 sum rho (Ceres)':<34}{s['cost']:>12.6g}",
                f"  {'sigma0 = sqrt(v^T P v / r)':<34}{s['sigma0']:>12.6g}",
                f"  {'  counting fictitious obs.':<34}{s['sigma0_with_fictitious']:>12.6g}"
                f"  (r = {s['redundancy_with_fictitious']})",
                f"  {'method / loss':<34}{s['method'] + ' / ' + s['loss']:>12}",
                f"  {'linear solver':<34}{s['linear_solver']}",
                f"  {'cofactors':<34}" + ("with the fictitious observations (needed for the datum)"
                                         if s["covariance_with_fictitious"] else "without the fictitious observations"),
                "",
                f"  {'iter':>4} {'v^T P v':>14} {'change':>10} {'|gradient|':>10} {'step':>9} {'|dx|':>9} "
                f"{'ratio':>8} {'damping':>8} {'iter_s':>7}",
            ]
            cost, step = s["cost_history"], s["step_history"]
            rows = list(range(len(step)))
            if len(rows) > max_lines:
                rows = rows[: max_lines - 3] + [None] + rows[-2:]
            for i in rows:
                if i is None:
                    lines.append("   ...")
                    continue
                change = cost[i + 1] - cost[i] if i + 1 < len(cost) else float("nan")
                lines.append(f"  {i:>4d} {cost[i]:>14.6g} {change:>10.3g} {s['gradient_history'][i]:>10.3g} "
                             f"{step[i]:>9.2g} {s['step_norm_history'][i]:>9.2g} {s['ratio_history'][i]:>8.3g} "
                             f"{s['damping_history'][i]:>8.2g} {s['time_history'][i]:>7.3f}")
            lines += [f"  {'end':>4} {cost[-1]:>14.6g}", "",
                      f"  {'time':<34}{s['time_s']:>12.3f} s", f"  termination: {s['termination']}"]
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
