"""Precision and reliability: Schur covariances against dense inverses, Monte Carlo, data snooping, robust loss."""
import numpy as np
import pytest

from closerange.bundle import (Control, MetricNetwork, Observations, Options, data_snooping, metric_bundle,
                               residual_statistics)
from closerange.bundle.metric import MetricModel, camera_from_vector
from closerange.bundle.stats import CRITICAL_W, correlations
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


def _contaminated(seed=4, gross=20.0, sigma=0.002):
    net = metric_network(m=8, n=30, seed=seed)
    rng = np.random.default_rng(seed + 100)
    xy = net["xy"] + rng.normal(scale=sigma, size=net["xy"].shape)
    bad = 57
    dirty = xy.copy()
    dirty[bad, 1] += gross * sigma
    return net, xy, dirty, bad, sigma


def _snooping(seed, dirty_data=True):
    net, clean, dirty, bad, sigma = _contaminated(seed=seed)
    xy = dirty if dirty_data else clean
    network = _network(net, xy, sigma)

    def adjust(kept):
        sub = Observations(net["image"][kept], net["point"][kept], xy[kept], sigma=sigma)
        result = metric_bundle(MetricNetwork(sub, network.image_camera, network.cameras, free=network.free,
                                             control=network.control), net["R"], net["centers"], net["points"])
        return result.adjustment, kept

    return adjust, len(xy), bad


def test_data_snooping_flags_the_gross_error_and_no_other():
    adjust, n, bad = _snooping(seed=5)
    first = residual_statistics(adjust(np.arange(n))[0])
    assert np.nanargmax(np.abs(first.w).max(axis=1)) == bad and np.abs(first.w[bad, 1]) > 15
    assert first.flags().sum() > 1  # the gross error spreads: a single pass flags neighbours too
    snooping = data_snooping(adjust, n)
    assert snooping.rejected == [bad], snooping.summary()
    assert np.nanmax(np.abs(snooping.statistics.w)) < CRITICAL_W
    assert "1 observation(s) rejected" in snooping.summary()
    assert data_snooping(*_snooping(seed=5, dirty_data=False)[:2]).rejected == []  # clean: nothing
    # other draws: the gross error is always rejected first; anything else rejected is at the level of
    # the test's false alarms (alpha_0 = 0.1 % on each of 480 coordinates: ~0.5 expected per network)
    for seed in (4, 6, 7, 8, 9, 10, 11):
        adjust, n, bad = _snooping(seed)
        snooping = data_snooping(adjust, n)
        assert snooping.rejected[0] == bad and snooping.w_rejected[0] > 10
        assert all(w < 3.6 for w in snooping.w_rejected[1:]) and len(snooping.rejected) <= 2


@pytest.mark.parametrize("loss", ["huber", "cauchy"])
def test_robust_loss_recovers_the_clean_solution_within_its_precision(loss):
    net, clean, dirty, bad, sigma = _contaminated()
    start = net["R"], net["centers"], net["points"]
    reference = metric_bundle(_network(net, clean, sigma), *start)
    plain = metric_bundle(_network(net, dirty, sigma), *start)
    robust = metric_bundle(_network(net, dirty, sigma), *start,
                           options=Options(method="levenberg-marquardt", loss=loss, loss_scale=2.0, step_tolerance=1e-8,
                                           max_iterations=100))
    assert robust.converged
    std = np.sqrt(np.diagonal(reference.point_cov, axis1=-2, axis2=-1))
    off_plain = np.abs(plain.points - reference.points) / std
    off_robust = np.abs(robust.points - reference.points) / std
    assert off_plain.max() > 1.0  # least squares is pulled away by the gross error ...
    assert off_robust.max() < 0.5  # ... the robust loss stays within its predicted precision
    eo_std = np.sqrt(np.diagonal(reference.cov))
    assert (np.abs(robust.adjustment.cameras[:, :3] - reference.adjustment.cameras[:, :3]).ravel()
            / eo_std.reshape(-1)[:48].reshape(8, 6)[:, :3].ravel()).max() < 0.5
    weights = robust.adjustment.robust_weights / robust.adjustment.weights
    assert weights[bad].max() < 0.2
    assert np.median(weights) == 1.0 if loss == "huber" else np.median(weights) > 0.7  # Cauchy weighs all down
