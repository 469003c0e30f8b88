"""Precision and reliability of a bundle adjustment: redundancy numbers, w-tests, data snooping.

From a :class:`closerange.bundle.solver.BundleResult` (computed with
``Options(covariance=True)``, the default):

* the cofactor matrix of the residuals of image point ``o`` is ``Q_vv,o =
  P_o^-1 - A_o Q A_o^T`` (2 x 2; ``A_o Q A_o^T`` is the result's
  ``computed_cofactor``, from the Schur complement, without the full normal
  matrix), of a weighted control coordinate ``sigma^2 - Q_XX``;
* redundancy numbers ``r_i = (Q_vv P)_ii``; they sum to the redundancy
  ``n - u + c`` (without fictitious observations);
* Baarda's w-test statistic ``w_i = v_i / (sigma_0,prior sqrt(q_vv,ii))``
  (standard normal under H0 with ``sigma`` the a priori standard deviations,
  ``sigma_0,prior = 1``) and Pope's tau with ``sigma0`` a posteriori;
* :func:`data_snooping`: Baarda's iterative data snooping: adjust, test every
  coordinate, reject the image point with the largest ``|w| > k`` (``k =
  3.29``, alpha_0 = 0.1 %, two-sided), adjust again without it, until no
  ``|w|`` exceeds ``k``. One observation at a time, because a gross error
  spreads into the neighbouring residuals (their w grow by the correlation
  of the residuals).

The robust alternative to data snooping is the solver's loss function
(``Options(loss="huber" | "cauchy")``, iteratively reweighted least squares).

References: W. Baarda (1968), A testing procedure for use in geodetic
networks; A. J. Pope (1976), The statistics of residuals and the detection of
outliers; K. Kraus, Photogrammetry vol. 2, sec. 4.6 (reliability).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..exceptions import InputError

__all__ = ["ResidualStatistics", "residual_statistics", "correlations", "data_snooping", "Snooping", "CRITICAL_W"]

#: Baarda's critical value of the w-test, alpha_0 = 0.1 % two-sided
CRITICAL_W = 3.29


@dataclass
class ResidualStatistics:
    """Reliability figures of the image points (batch dimensions ``...``).

    Fields
    ------
    residuals : (..., k, 2)
        ``v`` = computed - observed.
    cofactor : (..., k, 2, 2)
        ``Q_vv`` of each image point.
    redundancy_numbers : (..., k, 2)
        ``r_i = q_vv,ii p_i``.
    w : (..., k, 2)
        Baarda's w-test statistic (a priori sigma0 = 1).
    tau : (..., k, 2)
        Pope's tau (sigma0 a posteriori).
    control_redundancy_numbers, control_w : (..., c, 3) or None
        The same for weighted control coordinates (0 / NaN where not weighted).
    total_redundancy : (...)
        The sum of all redundancy numbers (= n - u + c).
    """

    residuals: np.ndarray
    cofactor: np.ndarray
    redundancy_numbers: np.ndarray
    w: np.ndarray
    tau: np.ndarray
    control_redundancy_numbers: np.ndarray | None
    control_w: np.ndarray | None
    total_redundancy: np.ndarray

    def flags(self, critical=CRITICAL_W):
        """(..., k) bool: image points with a coordinate whose |w| exceeds ``critical``."""
        return np.any(np.abs(self.w) > critical, axis=-1)


def residual_statistics(result):
    """Redundancy numbers, w-tests and tau of every observation (module docstring).

    Parameters
    ----------
    result : closerange.bundle.solver.BundleResult
        Solved with ``Options(covariance=True)``.

    Returns
    -------
    ResidualStatistics

    Examples
    --------
    >>> from closerange.bundle import DLTCameras, Observations, Control, solve
    >>> from closerange.orient.dlt import dlt_projection
    >>> rng = np.random.default_rng(1)
    >>> XYZ = np.c_[rng.uniform(-50, 50, (12, 2)), rng.uniform(0, 20, 12)]
    >>> L = np.array([[1.5, 0, 0.3, 2, 0, 1.5, 0, 1, 0, 0, -0.01],
    ...               [1.4, 0.1, 0.2, -3, -0.1, 1.5, 0, 2, 0.001, 0, -0.01],
    ...               [1.5, 0, 0.2, 1, 0, 1.4, 0.1, 3, 0, 0.001, -0.01]])
    >>> xy = dlt_projection(L, XYZ)[0] + rng.normal(scale=0.001, size=(3, 12, 2))
    >>> obs = Observations(np.repeat(np.arange(3), 12), np.tile(np.arange(12), 3), xy.reshape(-1, 2), sigma=0.001)
    >>> result = solve(DLTCameras(), L, XYZ, obs, control=Control(np.arange(6), XYZ[:6]))
    >>> stats = residual_statistics(result)
    >>> round(float(stats.total_redundancy), 9) == int(result.redundancy)
    True
    """
    if result.computed_cofactor is None:
        raise InputError("residual statistics need the cofactor matrices: solve with Options(covariance=True)")
    p = np.asarray(result.weights, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        Qll = np.where(p > 0, 1.0 / p, 0.0)
        Qvv = -np.asarray(result.computed_cofactor, dtype=float)
        Qvv[..., 0, 0] += Qll[..., 0]
        Qvv[..., 1, 1] += Qll[..., 1]
        qvv = np.clip(np.diagonal(Qvv, axis1=-2, axis2=-1), 0.0, None)
        r = np.where(p > 0, qvv * p, 0.0)
        v = np.asarray(result.residuals, dtype=float)
        w = np.where(r > 1e-12, v / np.sqrt(qvv), np.nan)
        tau = w / np.asarray(result.sigma0)[..., None, None]
    total = np.sum(r, axis=(-2, -1))
    control_r = control_w = None
    if result.control_residuals is not None:
        pc = np.asarray(result.control_weights, dtype=float)
        index = np.asarray(result.weighted_control_index)
        Qxx = np.diagonal(np.asarray(result.point_cofactor)[..., index, :, :], axis1=-2, axis2=-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            qc = np.where(pc > 0, 1.0 / pc - Qxx, 0.0)
            control_r = np.where(pc > 0, qc * pc, 0.0)
            control_w = np.where(control_r > 1e-12, result.control_residuals / np.sqrt(np.clip(qc, 0, None)), np.nan)
        total = total + np.sum(control_r, axis=(-2, -1))
    return ResidualStatistics(v, Qvv, r, w, tau, control_r, control_w, total)


def correlations(cov):
    """Correlation matrix (..., u, u) of a covariance matrix (NaN for zero variances).

    Examples
    --------
    >>> correlations(np.array([[4.0, 2.0], [2.0, 4.0]])).tolist()
    [[1.0, 0.5], [0.5, 1.0]]
    """
    cov = np.asarray(cov, dtype=float)
    s = np.sqrt(np.diagonal(cov, axis1=-2, axis2=-1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return cov / (s[..., :, None] * s[..., None, :])


@dataclass
class Snooping:
    """Result of :func:`data_snooping`.

    Fields
    ------
    rejected : list of int
        The observations (indices into the given ones) rejected, in order.
    w_rejected : list of float
        The largest |w| at each rejection.
    result : object
        The final adjustment, without the rejected observations.
    statistics : ResidualStatistics
        Of the final adjustment (its observations: ``kept``).
    kept : ndarray of int
        The observations used in the final adjustment.
    """

    rejected: list
    w_rejected: list
    result: object
    statistics: ResidualStatistics
    kept: np.ndarray

    def summary(self):
        lines = [f"data snooping (Baarda, |w| > {CRITICAL_W:g} rejected one at a time): "
                 f"{len(self.rejected)} observation(s) rejected"]
        lines += [f"  observation {o}: |w| = {w:.2f}" for o, w in zip(self.rejected, self.w_rejected)]
        return "\n".join(lines)


def data_snooping(adjust, n_observations, critical=CRITICAL_W, max_rejections=None):
    """Baarda's iterative data snooping (module docstring).

    Parameters
    ----------
    adjust : callable
        ``adjust(kept)`` solves the network with the observations ``kept``
        (an index array into the ``n_observations`` image points) and
        returns ``(BundleResult, index)`` where ``index`` (k,) maps the
        result's observations to the given ones (``kept`` itself, or a subset
        of it); for example ``lambda kept: metric_bundle(...)`` adapted.
    n_observations : int
    critical : float
        The critical |w| (default 3.29: alpha_0 = 0.1 %).
    max_rejections : int, optional
        Stop after this many (default: a tenth of the observations).

    Returns
    -------
    Snooping
    """
    kept = np.arange(int(n_observations))
    limit = max(1, n_observations // 10) if max_rejections is None else int(max_rejections)
    rejected, w_rejected = [], []
    while True:  # a loop over rejections (few), not over observations
        result, index = adjust(kept)
        stats = residual_statistics(result)
        if np.ndim(stats.total_redundancy):
            raise InputError("data_snooping works on one network at a time, not a batch")
        w = np.nan_to_num(np.abs(stats.w), nan=0.0).max(axis=-1)
        worst = int(np.argmax(w))
        if w[worst] <= critical or len(rejected) >= limit:
            return Snooping(rejected, w_rejected, result, stats, np.asarray(index))
        rejected.append(int(np.asarray(index)[worst]))
        w_rejected.append(float(w[worst]))
        kept = kept[kept != rejected[-1]]
