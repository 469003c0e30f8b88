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
  coordinate, reject the image point with the largest ``|w| > k``, adjust
  again without it, until no ``|w|`` exceeds ``k``. One observation at a
  time, because a gross error spreads into the neighbouring residuals
  (their w grow by the correlation of the residuals).

The critical value. Each coordinate's w-test is two-sided, ``|w_i| > k``
with ``k = Phi^-1(1 - alpha_0 / 2)`` (:func:`critical_w`):

* **Baarda's choice** (the B-method of testing, 1968): a fixed significance
  per one-dimensional test, ``alpha_0 = 0.1 %`` (``k = 3.29``,
  :data:`CRITICAL_W`), with the power ``1 - beta_0 = 80 %`` that sets the
  non-centrality ``delta_0 = 4.13`` and so the minimal detectable bias of
  coordinate i, ``delta_0 sigma_i / sqrt(r_i)``. The chance of at least one
  false rejection in a network of ``n`` tested coordinates is then ``1 - (1 -
  alpha_0)^n``: 38 % for 480 coordinates, practically 1 for thousands; in a
  large network data snooping rejects good observations by design.
* **Ours** (the default): a chosen *family-wise* significance ``alpha``
  (default :data:`ALPHA` = 5 %), the chance that a network without gross
  errors loses any observation; the per-test level follows from the number
  ``n`` of tested coordinates (those with a redundancy number above zero):
  Sidak ``alpha_0 = 1 - (1 - alpha)^(1/n)`` (``method="sidak"``, exact for
  independent tests) or Bonferroni ``alpha_0 = alpha / n``
  (``"bonferroni"``). The w's of one network are correlated; for two-sided
  tests of jointly normal statistics Sidak's inequality keeps the
  family-wise rate at or below ``alpha`` (nearly equal when, as in a bundle,
  most correlations are small). E.g. 480 coordinates, ``alpha = 5 %``:
  ``alpha_0 = 1.07e-4``, ``k = 3.87``; 20,000 coordinates: ``k = 4.70``.
  The price is a larger minimal detectable bias (``delta_0`` grows with
  ``k``). ``method="per-observation"`` keeps Baarda's per-test ``alpha_0 =
  alpha`` (``alpha = 0.001``: ``k = 3.29``).

The robust alternative to data snooping is the solver's loss function
(``Options(loss="huber" | "cauchy")``, iteratively reweighted least squares).

References: W. Baarda (1968), A testing procedure for use in geodetic
networks; A. J. Pope (1976), The statistics of residuals and the detection of
outliers; Z. Sidak (1967), Rectangular confidence regions for the means of
multivariate normal distributions, JASA 62; K. Kraus, Photogrammetry vol. 2,
sec. 4.6 (reliability).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..exceptions import InputError

__all__ = ["ResidualStatistics", "residual_statistics", "correlations", "data_snooping", "Snooping", "critical_w",
           "critical_tau", "CRITICAL_W", "ALPHA", "TESTS"]

#: Baarda's critical value of the w-test, alpha_0 = 0.1 % two-sided per test
CRITICAL_W = 3.29
#: the default family-wise significance of data snooping
ALPHA = 0.05
_METHODS = ("sidak", "bonferroni", "per-observation")
#: the tests of data snooping: Baarda's w (a priori sigma0), Pope's tau (sigma0 estimated)
TESTS = ("w", "tau")


def critical_w(n_tests, alpha=ALPHA, method="sidak"):
    """Critical value ``k`` of the two-sided w-test and the per-test significance ``alpha_0`` (module docstring).

    Parameters
    ----------
    n_tests : int or array_like (...)
        The number of tested coordinates.
    alpha : float
        The family-wise significance (``method="per-observation"``: per test).
    method : {"sidak", "bonferroni", "per-observation"}
        ``alpha_0 = 1 - (1 - alpha)^(1/n)``, ``alpha / n`` or ``alpha``.

    Returns
    -------
    k : ndarray (...)
        ``Phi^-1(1 - alpha_0 / 2)``.
    alpha_0 : ndarray (...)

    Examples
    --------
    >>> k, alpha_0 = critical_w(1, alpha=0.001)
    >>> round(float(k), 2)  # Baarda's 3.29
    3.29
    >>> [round(float(critical_w(n)[0]), 2) for n in (480, 20000)]
    [3.87, 4.7]
    >>> round(float(critical_w(480, 0.001, "per-observation")[0]), 2)
    3.29
    """
    if method not in _METHODS:
        raise InputError(f"method must be one of {_METHODS}, got {method!r}")
    if not (isinstance(alpha, (int, float, np.floating)) and 0 < alpha < 1):
        raise InputError(f"alpha must be a significance level between 0 and 1, got {alpha!r}")
    n = np.asarray(n_tests, dtype=float)
    if np.any(n < 1):
        raise InputError(f"n_tests must be at least 1, got {n_tests!r}")
    if method == "sidak":
        alpha_0 = -np.expm1(np.log1p(-alpha) / n)
    elif method == "bonferroni":
        alpha_0 = alpha / n
    else:
        alpha_0 = np.full(n.shape, float(alpha))
    import scipy.stats  # here: importing it costs 0.85 s, which a BAL run does not need
    return scipy.stats.norm.isf(alpha_0 / 2.0), alpha_0


def critical_tau(alpha_0, redundancy):
    """Pope's critical value of the tau test for the per-test significance ``alpha_0`` and redundancy ``r``.

    ``tau = v / (sigma0 sqrt(q_vv))`` with sigma0 estimated follows Pope's tau distribution; with ``t`` the
    two-sided Student critical value for ``r - 1`` degrees of freedom, ``c = t sqrt(r) / sqrt(r - 1 + t^2)``
    (Pope 1976). It tends to the normal critical value as ``r`` grows and never exceeds ``sqrt(r)``.

    Examples
    --------
    >>> round(float(critical_tau(0.001, 10 ** 6)), 3)  # the normal 3.291
    3.291
    >>> round(float(critical_tau(0.05, 2)), 4)  # r = 2: sqrt(2) t / sqrt(1 + t^2), t = 12.706
    1.4099
    """
    r = np.asarray(redundancy, dtype=float)
    import scipy.stats
    t = scipy.stats.t.isf(np.asarray(alpha_0) / 2, np.maximum(r - 1, 1))
    return t * np.sqrt(r) / np.sqrt(r - 1 + t ** 2)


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
    outer_redundancy_numbers, outer_w : (..., e, r) or None
        The same for the observations of the outer unknowns (priors on the exterior orientation,
        :mod:`closerange.bundle.auxiliary`; 0 / NaN where not observed).
    total_redundancy : (...)
        The sum of all redundancy numbers (= n - u + c).
    n_tests : (...)
        The image coordinates tested (a w, i.e. a redundancy number above zero).
    """

    residuals: np.ndarray
    cofactor: np.ndarray
    redundancy_numbers: np.ndarray
    w: np.ndarray
    tau: np.ndarray
    control_redundancy_numbers: np.ndarray | None
    control_w: np.ndarray | None
    total_redundancy: np.ndarray
    n_tests: np.ndarray
    outer_redundancy_numbers: np.ndarray | None = None
    outer_w: np.ndarray | None = None

    def critical(self, alpha=ALPHA, method="sidak"):
        """(...) the critical |w| for the family-wise ``alpha`` over this network's ``n_tests`` (:func:`critical_w`)."""
        return critical_w(np.maximum(self.n_tests, 1), alpha, method)[0]

    def flags(self, alpha=ALPHA, method="sidak", critical=None):
        """(..., k) bool: image points with a coordinate whose |w| exceeds the critical value (``critical``, or
        :meth:`critical` of ``alpha`` and ``method``)."""
        k = self.critical(alpha, method) if critical is None else np.asarray(critical, dtype=float)
        return np.any(np.abs(self.w) > k[..., None, None], axis=-1)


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
    n_tests = np.count_nonzero(np.isfinite(w), axis=(-2, -1))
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
    outer_r = outer_w = None
    if result.outer_residuals is not None:
        po = np.asarray(result.outer_weights, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            qo = np.where(po > 0, 1.0 / po - np.diagonal(result.outer_computed_cofactor, axis1=-2, axis2=-1), 0.0)
            outer_r = np.where(po > 0, qo * po, 0.0)
            outer_w = np.where(outer_r > 1e-12, result.outer_residuals / np.sqrt(np.clip(qo, 0, None)), np.nan)
        total = total + np.sum(outer_r, axis=(-2, -1))
    return ResidualStatistics(v, Qvv, r, w, tau, control_r, control_w, total, n_tests, outer_r, outer_w)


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
    critical : float
        The critical |w| of the final test.
    alpha : float
        Its family-wise significance (for ``method="per-observation"`` or a
        given ``critical``: ``1 - (1 - alpha_0)^n_tests``, what it amounts to).
    alpha_0 : float
        Its significance per tested coordinate.
    n_tests : int
        The coordinates tested in the final adjustment.
    method : str
        ``"sidak"``, ``"bonferroni"``, ``"per-observation"``, ``"given"`` (a ``critical`` value) or
        ``"off"`` (no test: ``reason`` says why).
    test : str
        ``"w"`` (Baarda) or ``"tau"`` (Pope).
    names : callable, optional
        ``names(o)``: observation ``o`` in the user's words (else "observation o").
    reason : str, optional
        Why snooping was off; whether it stopped at its cap.
    """

    rejected: list
    w_rejected: list
    result: object
    statistics: ResidualStatistics
    kept: np.ndarray
    critical: float
    alpha: float
    alpha_0: float
    n_tests: int
    method: str
    test: str = "w"
    names: object = None
    reason: str | None = None

    def summary(self):
        if self.method == "off":
            return f"data snooping: {self.reason}"
        rule = {"sidak": "Sidak", "bonferroni": "Bonferroni", "per-observation": "Baarda's per-test level",
                "given": "the given critical value"}[self.method]
        name = {"w": "Baarda's w-test", "tau": "Pope's tau test"}[self.test]
        lines = [f"data snooping ({name}, the largest |{self.test}| > {self.critical:.3f} rejected one at a time): "
                 f"{len(self.rejected)} observation(s) rejected",
                 f"  family-wise alpha {self.alpha:.3g} over {self.n_tests} tested coordinates, alpha_0 "
                 f"{self.alpha_0:.3g} per coordinate ({rule})"]
        label = self.names or (lambda o: f"observation {o}")
        lines += [f"  {label(o)}: |{self.test}| = {w:.2f}" for o, w in zip(self.rejected, self.w_rejected)]
        if self.reason:
            lines.append(f"  {self.reason}")
        return "\n".join(lines)


def data_snooping(adjust, n_observations, alpha=ALPHA, method="sidak", critical=None, max_rejections=None, test="w",
                  names=None, off=None):
    """Baarda's iterative data snooping, at a family-wise significance (module docstring).

    Parameters
    ----------
    adjust : callable
        ``adjust(kept)`` solves the network with the observations ``kept``
        (an index array into the ``n_observations`` image points) and
        returns ``(BundleResult, index)`` where ``index`` (k,) maps the
        result's observations to the given ones (``kept`` itself, or a subset
        of it); for example ``lambda kept: metric_bundle(...)`` adapted.
    n_observations : int
    alpha : float
        The family-wise significance (default 5 %): the chance that a network
        without gross errors loses an observation; ``method="per-observation"``:
        the significance of each test (Baarda: 0.001).
    method : {"sidak", "bonferroni", "per-observation"}
        How the critical value follows from ``alpha`` and the number of
        tested coordinates of each adjustment (:func:`critical_w`).
    critical : float, optional
        A critical |w| to use instead (e.g. :data:`CRITICAL_W`).
    max_rejections : int, optional
        Stop after this many (default: a tenth of the observations); the
        summary says when it stopped there.
    test : {"w", "tau"}
        Baarda's w (the a priori standard deviations taken as right) or
        Pope's tau (sigma0 estimated; critical value :func:`critical_tau`).
    names : callable, optional
        ``names(o)`` names observation ``o`` in the summary (image and point).
    off : str, optional
        Adjust once and test nothing; the sentence says why (``method`` "off").

    Returns
    -------
    Snooping
    """
    kept = np.arange(int(n_observations))
    limit = max(1, n_observations // 10) if max_rejections is None else int(max_rejections)
    if critical is not None and not (np.isfinite(critical) and critical > 0):
        raise InputError(f"critical must be a positive number, got {critical!r}")
    if test not in TESTS:
        raise InputError(f"test must be one of {', '.join(TESTS)}, got {test!r}")
    rejected, w_rejected = [], []
    while True:  # a loop over rejections (few), not over observations
        result, index = adjust(kept)
        stats = residual_statistics(result)
        if np.ndim(stats.total_redundancy):
            raise InputError("data_snooping works on one network at a time, not a batch")
        n_tests = max(int(stats.n_tests), 1)
        if off is not None:
            return Snooping(rejected, w_rejected, result, stats, np.asarray(index), np.nan, 0.0, 0.0, n_tests, "off",
                            test, names, off)
        if critical is None:
            k, alpha_0 = (float(a) for a in critical_w(n_tests, alpha, method))
        else:
            import scipy.stats
            k, alpha_0 = float(critical), float(2.0 * scipy.stats.norm.sf(critical))
        statistic = stats.w
        if test == "tau":
            k = float(critical_tau(alpha_0, float(stats.total_redundancy)))
            statistic = stats.tau
        family = alpha if critical is None and method != "per-observation" else float(
            -np.expm1(n_tests * np.log1p(-alpha_0)))
        w = np.nan_to_num(np.abs(statistic), nan=0.0).max(axis=-1)
        worst = int(np.argmax(w))
        if w[worst] <= k or len(rejected) >= limit:
            capped = (f"stopped at its cap of {limit} rejections with |{test}| = {w[worst]:.2f} still above "
                      f"{k:.3f}" if w[worst] > k else None)
            return Snooping(rejected, w_rejected, result, stats, np.asarray(index), k, family, alpha_0, n_tests,
                            "given" if critical is not None else method, test, names, capped)
        rejected.append(int(np.asarray(index)[worst]))
        w_rejected.append(float(w[worst]))
        kept = kept[kept != rejected[-1]]
