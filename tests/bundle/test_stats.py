"""Precision and reliability: Schur covariances against dense inverses, Monte Carlo, data snooping, robust loss."""
import dataclasses
import re

import numpy as np
import pytest
from scipy.stats import binom

from closerange.bundle import (Control, MetricNetwork, Observations, Options, data_snooping, metric_bundle,
                               residual_statistics)
from closerange.bundle.metric import MetricModel, camera_from_vector
from closerange.bundle.stats import CRITICAL_W, correlations, critical_w
from closerange.exceptions import InputError
from tests.bundle import metric_network

FREE = ("f", "x0", "y0", "k1", "k2", "p1", "p2")


def _network(net, xy, sigma, control=None, free=FREE, **kwargs):
    obs = Observations(net["image"], net["point"], xy, sigma=sigma)
    if control is None:
        index = np.arange(4)
        control = Control(index, net["points"][index], mode="weighted", sigma=0.002)
    return MetricNetwork(obs, net["image_camera"], tuple(camera_from_vector(c) for c in net["cameras"]), free=free,
                         control=control, **kwargs)


def _dense(result, net, network):
    """Dense design matrix and weights of the metric model at the result (the reference for the Schur path)."""
    free = network.free_mask()
    model = MetricModel(network.image_camera, free, net["image"], net["xy"][None])
    state = tuple(np.asarray(a)[None] for a in result.adjustment.state)
    obs_xy = np.asarray(network.observations.xy)
    model.xy = obs_xy[None]
    v, Jc, Jp = model.residuals(state, np.asarray(result.points)[None][:, net["point"]])
    k, P, n = len(net["image"]), len(model.names), len(net["points"])
    A = np.zeros((k, 2, P + 1 + 3 * n))
    for j in range(model.columns.shape[1]):  # a loop over the q columns
        A[np.arange(k), :, model.columns[:, j]] += Jc[0, :, :, j]
    for c in range(3):
        A[np.arange(k), :, P + 1 + 3 * net["point"] + c] = Jp[0, :, :, c]
    A = np.delete(A, P, axis=2).reshape(2 * k, -1)
    return A, 1.0 / np.broadcast_to(network.observations.sigma, (k, 2)).reshape(-1) ** 2, P


def test_schur_covariances_equal_the_dense_inverse_with_shared_self_calibrated_cameras():
    cameras = np.array([[50.0, 0.05, -0.03, 2e-5, -1e-8, 0, 1e-5, -2e-5, 0, 0], [35.0, 0, 0, 0, 0, 0, 0, 0, 0, 0]])
    net = metric_network(m=8, n=30, seed=1, cameras=cameras, image_camera=[0, 1] * 4, visibility=0.8)
    noise = np.random.default_rng(3).normal(scale=0.002, size=net["xy"].shape)
    network = _network(net, net["xy"] + noise, 0.002, free=(FREE, ("f", "x0", "y0", "k1")))
    result = metric_bundle(network, net["R"], net["centers"], net["points"],
                           Options(method="levenberg-marquardt", step_tolerance=1e-10, full_point_covariance=True))
    A, p, P = _dense(result, net, network)
    N = A.T @ (A * p[:, None])
    index = np.arange(4)
    rows = P + (3 * index[:, None] + np.arange(3)).ravel()
    N[rows, rows] += 1.0 / 0.002**2  # the weighted control coordinates
    Q = np.linalg.inv(N)
    np.testing.assert_allclose(result.cofactor, Q[:P, :P], rtol=1e-7, atol=1e-9 * np.abs(Q[:P, :P]).max())
    Qp = Q[P:, P:]
    np.testing.assert_allclose(result.adjustment.point_cofactor_full, Qp, rtol=1e-7, atol=1e-9 * np.abs(Qp).max())
    np.testing.assert_allclose(result.adjustment.camera_point_cofactor, Q[:P, P:], rtol=1e-7,
                               atol=1e-9 * np.abs(Q).max())
    blocks = np.stack([Qp[3 * i:3 * i + 3, 3 * i:3 * i + 3] for i in range(len(net["points"]))])
    np.testing.assert_allclose(result.adjustment.point_cofactor, blocks, rtol=1e-7, atol=1e-9 * np.abs(Qp).max())
    AQA = (A @ Q @ A.T).reshape(len(net["image"]), 2, len(net["image"]), 2)
    diag = AQA[np.arange(len(net["image"])), :, np.arange(len(net["image"])), :]
    np.testing.assert_allclose(result.adjustment.computed_cofactor, diag, rtol=1e-6, atol=1e-9 * np.abs(diag).max())
    # redundancy numbers: diag(I - A Q A^T P), summing to n - u + c
    stats = residual_statistics(result.adjustment)
    r = 1.0 - np.diagonal(A @ Q @ A.T) * p
    np.testing.assert_allclose(stats.redundancy_numbers.ravel(), r, rtol=1e-6, atol=1e-9)
    assert stats.total_redundancy == pytest.approx(int(result.redundancy), abs=1e-6)
    assert np.all((stats.redundancy_numbers > 0) & (stats.redundancy_numbers < 1))
    corr = correlations(result.cov)
    assert np.abs(corr).max() <= 1 + 1e-12 and np.allclose(np.diagonal(corr), 1.0)


def test_monte_carlo_predicted_precision_equals_the_empirical_scatter():
    net = metric_network(m=8, n=30, seed=2)
    trials, sigma = 400, 0.002
    rng = np.random.default_rng(7)
    noise = rng.normal(scale=sigma, size=(trials,) + net["xy"].shape)
    index = np.arange(4)  # weighted control, with its own errors in every trial
    control = Control(index, net["points"][index] + rng.normal(scale=0.002, size=(trials, 4, 3)), mode="weighted",
                      sigma=0.002)
    network = _network(net, net["xy"] + noise, sigma, control=control, free=("f", "x0", "y0", "k1"))
    result = metric_bundle(network, net["R"], net["centers"], net["points"],  # one batched call
                           options=Options(method="gauss-newton", step_tolerance=1e-6))
    assert result.converged.all()
    assert 0.98 < np.mean(result.sigma0**2) < 1.02  # sigma given: sigma0^2 has expectation 1
    # a priori precision (sigma0 = 1) against the scatter over the trials
    point_err = (result.points - net["points"]).reshape(trials, -1)
    point_std = np.sqrt(np.diagonal(result.adjustment.point_cofactor, axis1=-2, axis2=-1)).mean(axis=0).ravel()
    camera_err = result.cameras[:, 0, :4] - net["cameras"][0, :4]
    camera_std = np.sqrt(np.mean(np.diagonal(result.cofactor, axis1=-2, axis2=-1), axis=0))[-4:]
    center_err = (result.centers - net["centers"]).reshape(trials, -1)
    center_std = np.sqrt(np.mean(np.diagonal(result.cofactor, axis1=-2, axis2=-1), axis=0))[:48].reshape(8, 6)[:, :3]
    for err, std in ((point_err, point_std), (camera_err, camera_std), (center_err, center_std.ravel())):
        ratio = np.sqrt(np.mean(err**2, axis=0)) / std
        assert 0.85 < ratio.min() and ratio.max() < 1.15, (ratio.min(), ratio.max())
        assert 0.95 < np.sqrt(np.mean(ratio**2)) < 1.05
    # the 3 x 3 covariances as a whole: mean Mahalanobis distance 3 per point
    Qinv = np.linalg.inv(result.adjustment.point_cofactor)
    d = result.points - net["points"]
    chi2 = np.einsum("tni,tnij,tnj->tn", d, Qinv, d)
    assert 2.85 < chi2.mean() < 3.15


SIGMA, BAD, SEEDS = 0.002, 57, 200  # image noise (mm), the observation with the gross error, seeds


def _trials(trials, seed, gross=20.0):
    """A convergent network (truth known) and ``trials`` noisy replays (image points and the 4 weighted control
    points), clean and with a gross error of ``gross`` sigma in y of observation BAD."""
    net = metric_network(m=6, n=25, seed=2)
    rng = np.random.default_rng(seed)
    clean = net["xy"] + rng.normal(scale=SIGMA, size=(trials,) + net["xy"].shape)
    control = net["points"][:4] + rng.normal(scale=SIGMA, size=(trials, 4, 3))
    dirty = clean.copy()
    dirty[:, BAD, 1] += gross * SIGMA
    return net, clean, dirty, control


def _adjust(net, xy, control, kept=None, options=Options(method="gauss-newton", step_tolerance=1e-4)):
    kept = np.arange(len(net["image"])) if kept is None else kept
    obs = Observations(net["image"][kept], net["point"][kept], xy[..., kept, :], sigma=SIGMA)
    network = MetricNetwork(obs, net["image_camera"], tuple(camera_from_vector(c) for c in net["cameras"]),
                            free=("f", "x0", "y0", "k1"),
                            control=Control(np.arange(4), control, mode="weighted", sigma=SIGMA))
    return metric_bundle(network, net["R"], net["centers"], net["points"], options)


def test_data_snooping_at_a_family_wise_significance_flags_the_gross_error_and_no_other():
    alpha = 0.05
    net, clean, dirty, control = _trials(SEEDS, seed=11)
    low, high = binom.ppf(0.0005, SEEDS, alpha), binom.isf(0.0005, SEEDS, alpha)  # 99.9 % two-sided
    # no gross error: the share of the 200 networks with any rejection is the family-wise alpha
    stats = residual_statistics(_adjust(net, clean, control).adjustment)  # one batched call
    n = 2 * len(net["image"])
    assert (stats.n_tests == n).all() and n == 300
    k, alpha_0 = critical_w(n, alpha)
    np.testing.assert_allclose(stats.critical(alpha), k, rtol=1e-15)
    assert abs(alpha_0 - (1 - (1 - alpha) ** (1 / n))) < 1e-15 and 3.75 < k < 3.76
    false_alarms = int(stats.flags(alpha).any(axis=-1).sum())
    assert low <= false_alarms <= high, false_alarms
    # Baarda's alpha_0 = 0.1 % per coordinate: up to 1 - 0.999^300 = 26 % of the networks lose a good observation
    baarda = int(stats.flags(critical=CRITICAL_W).any(axis=-1).sum())
    assert high < baarda <= binom.isf(0.0005, SEEDS, 1 - 0.999**n), baarda
    # one 20-sigma error: the largest |w| in every network, far above k; without it, false alarms at the rate alpha
    stats = residual_statistics(_adjust(net, dirty, control).adjustment)
    w = np.nan_to_num(np.abs(stats.w)).max(axis=-1)
    assert (np.argmax(w, axis=-1) == BAD).all() and w[:, BAD].min() > 3 * k
    assert (stats.flags(alpha).sum(axis=-1) > 1).mean() > 0.5  # a single pass flags its neighbours too
    kept = np.delete(np.arange(len(net["image"])), BAD)
    stats = residual_statistics(_adjust(net, dirty, control, kept).adjustment)
    others = int(stats.flags(alpha).any(axis=-1).sum())
    assert low <= others <= high, others
    # data_snooping itself, network by network: the gross error first, then the others at the rate alpha
    extra = 0
    for t in range(8):
        def adjust(kept, t=t):
            return _adjust(net, dirty[t], control[t], kept).adjustment, kept

        snooping = data_snooping(adjust, len(kept) + 1, alpha=alpha)
        assert snooping.rejected[0] == BAD and snooping.w_rejected[0] > 3 * k
        assert snooping.critical == critical_w(snooping.n_tests, alpha)[0] and snooping.alpha == alpha
        assert np.nanmax(np.abs(snooping.statistics.w)) <= snooping.critical
        extra += len(snooping.rejected) > 1
    assert extra <= 2  # P(3 or more of 8 | 5 %) = 0.6 %
    text = snooping.summary()
    assert "observation(s) rejected" in text and f"observation {BAD}: |w| = " in text
    assert re.search(r"\|w\| > 3\.75\d rejected one at a time\): \d observation\(s\) rejected\n  family-wise alpha "
                     r"0\.05 over 29\d tested coordinates, alpha_0 0\.000172 per coordinate \(Sidak\)", text), text
    given = data_snooping(adjust, len(kept) + 1, critical=CRITICAL_W)
    assert given.method == "given" and abs(given.alpha_0 - 1e-3) < 2e-6 and given.rejected[0] == BAD
    assert data_snooping(lambda kept: (_adjust(net, clean[0], control[0], kept).adjustment, kept),
                         len(kept) + 1).rejected == []
    with pytest.raises(InputError, match="method must be one of"):
        critical_w(480, method="holm")


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_loss_recovers_the_clean_solution_within_its_precision(loss):
    net, clean, dirty, control = _trials(20, seed=21)
    options = Options(method="levenberg-marquardt", step_tolerance=1e-8, max_iterations=100)
    reference = _adjust(net, clean, control, options=options)  # least squares without the gross error
    plain = _adjust(net, dirty, control, options=options)
    robust = _adjust(net, dirty, control, options=dataclasses.replace(options, loss=loss, loss_scale=2.0))
    assert robust.converged.all()
    std = np.concatenate([np.sqrt(np.diagonal(reference.point_cov, axis1=-2, axis2=-1)).reshape(20, -1),
                          np.sqrt(np.diagonal(reference.eo_cov, axis1=-2, axis2=-1))[..., :3].reshape(20, -1)], -1)

    def off(result):  # in units of the predicted std of the clean solution: points and centres
        return np.concatenate([(result.points - reference.points).reshape(20, -1),
                               (result.centers - reference.centers).reshape(20, -1)], -1) / std

    assert np.median(np.abs(off(plain)).max(axis=1)) > 0.8  # least squares is pulled away by the gross error ...
    assert np.abs(off(robust)).max() < 1.0  # ... the robust loss stays within its predicted precision, every seed
    assert np.sqrt(np.mean(off(robust) ** 2)) < 0.15
    weights = robust.adjustment.robust_weights / robust.adjustment.weights
    assert weights[:, BAD].max() < 0.2
    assert np.median(weights) == 1.0 if loss == "huber" else np.median(weights) > 0.7  # Cauchy weighs all down
