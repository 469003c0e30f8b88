"""The metric bundle: Jacobians, the house against space resection, self-calibration from far starts, datums."""
import numpy as np
import pytest
from helpers import assert_jacobian

import closerange
from closerange.bundle import (Control, DatumType, MetricNetwork, Observations, Options, change_datum, datum,
                               metric_bundle)
from closerange.bundle.metric import MetricModel, brown_correction, camera_from_vector, camera_vector
from closerange.exceptions import DatumDefectError, DegenerateGeometryError, InputError
from closerange.lsq import Termination
from closerange.pipeline import ImagePoints, analytical_chain
from closerange.simulate.house import house
from tests.bundle import look_at, metric_network, perturbed_start

CAMERA = np.array([50.0, 0.1, -0.2, 1e-4, 1e-7, 1e-10, 2e-5, -1e-5, 1e-3, 2e-3])
SELF_CALIBRATION = ("f", "x0", "y0", "k1", "k2", "p1", "p2")


def test_brown_correction_and_its_jacobians():
    d = np.array([12.0, -7.0])
    assert_jacobian(lambda x: brown_correction(x, CAMERA)[0], lambda x: brown_correction(x, CAMERA)[1], d)
    assert_jacobian(lambda c: brown_correction(d, np.r_[CAMERA[:3], c])[0],
                    lambda c: brown_correction(d, np.r_[CAMERA[:3], c])[2], CAMERA[3:])
    # the formula of DESIGN.md, written out once by hand for one point
    k1, k2, k3, p1, p2, b1, b2 = CAMERA[3:]
    ax, ay = (1 + b1) * d[0] + b2 * d[1], d[1]
    r2 = ax**2 + ay**2
    radial = k1 * r2 + k2 * r2**2 + k3 * r2**3
    expected = [ax + ax * radial + p1 * (r2 + 2 * ax**2) + 2 * p2 * ax * ay,
                ay + ay * radial + 2 * p1 * ax * ay + p2 * (r2 + 2 * ay**2)]
    np.testing.assert_allclose(brown_correction(d, CAMERA)[0], expected, rtol=1e-15)
    # closerange.Brown corrects the same way
    camera = camera_from_vector(CAMERA)
    np.testing.assert_allclose(camera.distortion.correct(d), expected, rtol=1e-15)
    np.testing.assert_array_equal(camera_vector(camera), CAMERA)


def test_metric_model_jacobians_for_every_parameter():
    rng = np.random.default_rng(0)
    k = 5
    X = rng.uniform(-3, 3, (k, 3))
    C = np.array([1.0, 2.0, 20.0])
    images = np.concatenate([C, look_at(C, np.zeros(3)).ravel()])[None, None]
    xy = rng.uniform(-10, 10, (1, k, 2))
    model = MetricModel([0], np.ones((1, 10), bool), np.zeros(k, int), xy)
    state = (images, CAMERA[None, None])
    assert model.columns.shape == (k, 16)

    def v_of(delta):
        return model.residuals(model.retract(state, delta[None]), X[None], jacobians=False)[0].ravel()

    assert_jacobian(v_of, lambda d: model.residuals(model.retract(state, d[None]), X[None])[1][0].reshape(-1, 16),
                    np.zeros(16))
    assert_jacobian(lambda x: model.residuals(state, x.reshape(1, k, 3), jacobians=False)[0].ravel(),
                    lambda x: np.stack([np.kron(np.eye(k)[i], model.residuals(state, x.reshape(1, k, 3))[2][0, i])
                                        for i in range(k)]).reshape(2 * k, 3 * k), X.ravel())
    # the projection is the collinearity equation of closerange.camera
    v = model.residuals((images, np.r_[50.0, np.zeros(9)][None, None]), X[None], jacobians=False)[0]
    R = images[0, 0, 3:].reshape(3, 3)
    np.testing.assert_allclose(v + xy[0], closerange.Camera(50.0).project(R, C, X), rtol=1e-13)


def _house_chain(noise=0.1, seed=0):
    h = house()
    xy = h.image_points(noise_mm=noise, seed=seed)
    control = {pid: h.points[h.point_ids.index(pid)] for pid in h.control_ids}
    chain = analytical_chain(ImagePoints(h.image_ids, h.point_ids, xy), h.camera, control, sigma=noise)
    return h, xy, chain


def test_house_each_image_on_known_points_equals_space_resection():
    h, xy, chain = _house_chain()
    # four single-image networks as one batch: all 25 points fixed, fixed interior orientation
    obs = Observations(np.zeros(25, int), np.arange(25), xy, sigma=0.1)
    network = MetricNetwork(obs, (0,), (h.camera,), control=Control(np.arange(25), h.points))
    bundle = metric_bundle(network, chain.R[:, None], chain.centers[:, None], h.points)
    resection = closerange.resection(xy, h.points, h.camera, sigma=0.1)
    assert bundle.converged.all() and resection.converged.all()
    np.testing.assert_allclose(bundle.R[:, 0], resection.R, rtol=0, atol=1e-9)
    np.testing.assert_allclose(bundle.centers[:, 0], resection.center, rtol=0, atol=1e-9)
    np.testing.assert_allclose(bundle.sigma0, resection.sigma0, rtol=1e-9)
    np.testing.assert_array_equal(bundle.redundancy, resection.adjustment.redundancy)
    # the covariance of the nine elements: d R = [dtheta]x R
    dR = np.stack([np.cross(e, bundle.R[:, 0], axisb=-2, axisc=-2).reshape(4, 9) for e in np.eye(3)], axis=-1)
    J = np.zeros((4, 12, 6))
    J[:, :3, :3] = np.eye(3)
    J[:, 3:, 3:] = dR
    cov = J @ bundle.eo_cov[:, 0] @ np.swapaxes(J, -1, -2)
    np.testing.assert_allclose(cov, resection.cov, rtol=1e-6, atol=1e-9 * np.abs(resection.cov).max())


def test_full_house_bundle_from_the_chain_converges_and_checks_the_check_points():
    h, xy, chain = _house_chain(seed=3)
    control = np.array([22, 23, 24])  # points 23, 24, 25
    check = np.array([0, 4, 8, 12, 16, 20])  # held out; the other 16 are tie points
    obs = Observations(np.repeat(np.arange(4), 25), np.tile(np.arange(25), 4), xy.reshape(-1, 2), sigma=0.1)
    results = {}
    for mode, sigma in (("fixed", None), ("weighted", 0.001)):
        network = MetricNetwork(obs, (0, 0, 0, 0), (h.camera,),
                                control=Control(control, h.points[control], mode=mode, sigma=sigma),
                                check=(check, h.points[check]))
        result = metric_bundle(network, chain.R, chain.centers, chain.xyz)
        assert result.converged, result.adjustment.termination
        assert result.termination_type is Termination.CONVERGED and result.termination.startswith("converged: ")
        if mode == "fixed":  # one step from the chain's start: not converged, and said so both ways
            short = metric_bundle(network, chain.R, chain.centers, chain.xyz, {"max_iterations": 1})
            assert short.termination_type is Termination.MAX_ITERATIONS and not short.converged
            assert short.termination.startswith("not converged after 1 iterations")
        assert len(result.observation_index) == 4 * 19  # the check points' observations are held out
        assert int(result.redundancy) == 4 * 19 * 2 + (9 if mode == "weighted" else 0) - (
            24 + 3 * 16 + (9 if mode == "weighted" else 0))
        assert 0.6 < float(result.sigma0) < 1.4
        results[mode] = result
    fixed, weighted = results["fixed"], results["weighted"]
    # the check points, intersected from the adjusted images, agree with the truth (0.1 mm image noise)
    assert 0.005 < np.abs(fixed.check_differences).max() < 0.15
    np.testing.assert_allclose(fixed.check_points, weighted.check_points, atol=0.01)
    np.testing.assert_allclose(fixed.points[check], fixed.check_points, rtol=0, atol=0)
    # all points observed: the check points are adjusted too, and within their precision of the truth
    network = MetricNetwork(obs, (0, 0, 0, 0), (h.camera,), control=Control(control, h.points[control]))
    full = metric_bundle(network, chain.R, chain.centers, chain.xyz)
    assert full.converged and int(full.redundancy) == 200 - 24 - 66
    free = np.setdiff1d(np.arange(25), control)
    err = np.abs(full.points - h.points)[free] / np.sqrt(np.diagonal(full.point_cov, axis1=-2, axis2=-1))[free]
    assert err.max() < 5.0
    text = full.summary()
    assert "interior orientation" in text and "3 points, fixed" in text


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_self_calibration_converges_to_the_truth_from_far_starts(seed):
    net = metric_network(m=8, n=40, seed=seed)
    obs = Observations(net["image"], net["point"], net["xy"])
    start_camera = net["cameras"][0].copy()
    start_camera[0] *= 1.02
    start_camera[1:] = 0.0
    control = np.arange(6)
    network = MetricNetwork(obs, net["image_camera"], (camera_from_vector(start_camera),), free=SELF_CALIBRATION,
                            control=Control(control, net["points"][control]))
    R0, C0, X0 = perturbed_start(net, seed, degrees=30.0, fraction=0.1)
    result = metric_bundle(network, R0, C0, X0,
                           options={"method": "levenberg-marquardt", "max_iterations": 100, "step_tolerance": 1e-10})
    assert result.converged
    assert np.abs(result.points - net["points"]).max() < 1e-9 * 10.0
    assert np.abs(result.centers - net["centers"]).max() < 1e-9 * 25.0
    assert np.abs(result.R - net["R"]).max() < 1e-9
    truth = net["cameras"][0]
    free = [0, 1, 2, 3, 4, 6, 7]
    np.testing.assert_allclose(result.cameras[0, free], truth[free], rtol=1e-9, atol=0)
    assert result.parameter_names[-7:] == tuple(f"{p}[0]" for p in SELF_CALIBRATION)


def test_cameras_shared_by_images_and_batches():
    cameras = np.array([[50.0, 0.05, -0.03, 2e-5, 0, 0, 0, 0, 0, 0], [35.0, -0.1, 0.02, -3e-5, 0, 0, 0, 0, 0, 0]])
    image_camera = np.array([0, 1, 0, 1, 0, 1, 0, 1])
    net = metric_network(m=8, n=40, seed=4, cameras=cameras, image_camera=image_camera, visibility=0.8)
    noise = np.random.default_rng(9).normal(scale=0.002, size=(3,) + net["xy"].shape)
    obs = Observations(net["image"], net["point"], net["xy"] + noise, sigma=0.002)
    start = [camera_from_vector(np.r_[c[0] * 1.01, np.zeros(9)]) for c in cameras]
    control = np.arange(5)
    network = MetricNetwork(obs, image_camera, start, free=("f", "x0", "y0", "k1"),
                            control=Control(control, net["points"][control], mode="weighted", sigma=0.001))
    batch = metric_bundle(network, net["R"], net["centers"], net["points"])
    assert batch.cameras.shape == (3, 2, 10) and batch.converged.all()
    assert batch.cov.shape == (3, 8 * 6 + 8, 8 * 6 + 8)
    for t in (0, 2):
        single = metric_bundle(MetricNetwork(Observations(obs.camera, obs.point, obs.xy[t], sigma=0.002),
                                             image_camera, start, free=("f", "x0", "y0", "k1"),
                                             control=network.control), net["R"], net["centers"], net["points"])
        std = np.sqrt(np.diagonal(single.camera_cov, axis1=-2, axis2=-1))[:, :4]
        assert (np.abs(single.cameras - batch.cameras[t])[:, :4] / std).max() < 1e-6  # both converged to 1e-8 sigma
        np.testing.assert_allclose(single.points, batch.points[t], rtol=0, atol=1e-9)
        np.testing.assert_allclose(single.cov, batch.cov[t], rtol=1e-6, atol=1e-12 * np.abs(single.cov).max())
    # two cameras, estimated separately, within 4 sigma of their truths
    err = np.abs(batch.cameras[..., :4] - cameras[:, :4]) / np.sqrt(
        np.diagonal(batch.camera_cov, axis1=-2, axis2=-1)[..., :4])
    assert err.max() < 4.0
    corr = batch.correlations()
    np.testing.assert_allclose(np.diagonal(corr, axis1=-2, axis2=-1), 1.0, rtol=1e-12)


def _minimal_network(net, obs, datum, **kwargs):
    index = np.array([0, 1, 2])
    axes = np.array([[1, 1, 1], [1, 1, 1], [0, 0, 1]], bool)
    control = Control(index, net["points"][index], axes=axes) if datum == "minimal" else None
    return MetricNetwork(obs, net["image_camera"], (camera_from_vector(net["cameras"][0]),), control=control,
                         datum=datum, **kwargs)


def test_minimal_and_inner_datums_give_the_same_shape_and_s_transformations_connect_them():
    net = metric_network(m=6, n=25, seed=5)
    noise = np.random.default_rng(2).normal(scale=0.002, size=net["xy"].shape)
    obs = Observations(net["image"], net["point"], net["xy"] + noise, sigma=0.002)
    options = Options(method="levenberg-marquardt", step_tolerance=1e-10, full_point_covariance=True)
    minimal = metric_bundle(_minimal_network(net, obs, "minimal"), net["R"], net["centers"], net["points"], options)
    assert minimal.converged and minimal.adjustment.n_conditions == 0
    # the inner datum started at the minimal solution: the same solution, covariance S Q S^T
    inner = metric_bundle(_minimal_network(net, obs, "inner-7"), minimal.R, minimal.centers, minimal.points, options)
    assert inner.converged and inner.adjustment.n_conditions == 7
    np.testing.assert_allclose(inner.points, minimal.points, atol=1e-9)
    assert abs(float(inner.sigma0 / minimal.sigma0) - 1) < 1e-9
    assert int(inner.redundancy) == int(minimal.redundancy)
    Q_min, Q_inner = minimal.adjustment.point_cofactor_full, inner.adjustment.point_cofactor_full
    moved, Q = change_datum(minimal.points, Q_min, minimal.points)
    np.testing.assert_allclose(moved, minimal.points, atol=1e-12)
    np.testing.assert_allclose(Q, Q_inner, atol=1e-8 * np.abs(Q_inner).max())
    assert np.trace(Q_inner) < np.trace(Q_min)  # the inner datum: least trace
    # over a subset of datum points
    subset = (3, 7, 11, 15, 19, 23)
    partial = metric_bundle(_minimal_network(net, obs, "inner-7", datum_points=subset), minimal.R, minimal.centers,
                            minimal.points, options)
    _, Q_subset = change_datum(minimal.points, Q_min, minimal.points, datum_points=subset)
    np.testing.assert_allclose(Q_subset, partial.adjustment.point_cofactor_full,
                               atol=1e-8 * np.abs(Q_subset).max())
    # change_datum onto another reference: exact fit over the datum points, shape unchanged
    rng = np.random.default_rng(3)
    reference = 1.01 * minimal.points @ closerange.rotation.from_angles(0.02, -0.01, 0.03).T + [0.1, -0.2, 0.05]
    reference = reference + rng.normal(scale=1e-3, size=reference.shape)
    moved, _ = change_datum(minimal.points, Q_min, reference)
    shape = lambda X: np.linalg.norm(X[:, None] - X[None], axis=-1) / np.linalg.norm(X[0] - X[1])  # noqa: E731
    np.testing.assert_allclose(shape(moved), shape(minimal.points), rtol=1e-12)
    from closerange.bundle.datum import similarity_vectors
    G = similarity_vectors(np.zeros((1, 3)), moved)[1].reshape(-1, 7)
    assert np.abs(G.T @ (moved - reference).ravel()).max() < 1e-12


def _reprojection(result, network):
    """Residuals (k, 2) and Jacobians of the observations that took part, at the result's orientation and points."""
    obs, kept = network.observations, result.observation_index
    model = MetricModel(network.image_camera, network.free_mask(), np.asarray(obs.camera)[kept],
                        np.asarray(obs.xy)[kept][None])
    images = np.concatenate([result.centers, result.R.reshape(-1, 9)], axis=-1)[None]
    v, Jc, Jp = model.residuals((images, result.image_cameras[None]), result.points[None][:, np.asarray(obs.point)[kept]])
    return v[0], Jc[0], Jp[0], model.columns, np.asarray(obs.point)[kept]


def _observation_cofactors(result, network):
    """A_o Q A_o^T (k, 2, 2) from the whole cofactor matrix (outer unknowns, cross, points) of ``result``."""
    _, Jc, Jp, columns, point = _reprojection(result, network)
    adj = result.adjustment
    P, n = adj.camera_cofactor.shape[-1], len(result.points)
    Q = np.zeros((P + 1 + 3 * n,) * 2)  # with a zero row and column for the held parameters
    Q[:P, :P], Q[:P, P + 1:], Q[P + 1:, P + 1:] = adj.camera_cofactor, adj.camera_point_cofactor, \
        adj.point_cofactor_full
    Q[P + 1:, :P] = adj.camera_point_cofactor.T
    cols = np.concatenate([columns, P + 1 + 3 * point[:, None] + np.arange(3)], axis=1)
    J = np.concatenate([Jc, Jp], axis=-1)
    return J @ Q[cols[:, :, None], cols[:, None, :]] @ np.swapaxes(J, -1, -2)


def test_change_datum_of_a_result_equals_the_inner_constraint_solution():
    net = metric_network(m=6, n=25, seed=5)
    noise = np.random.default_rng(2).normal(scale=0.002, size=(2,) + net["xy"].shape)
    free, check = ("f", "x0", "y0", "k1"), np.array([20, 24])
    options = Options(method="levenberg-marquardt", step_tolerance=1e-10, full_point_covariance=True)

    def network(kind, camera, datum_points=None, trial=0):
        obs = Observations(net["image"], net["point"], net["xy"] + noise[trial], sigma=0.002)
        control = Control([0, 1, 2], net["points"][:3], axes=[[1, 1, 1], [1, 1, 1], [0, 0, 1]]) \
            if kind == "minimal" else None
        return MetricNetwork(obs, net["image_camera"], (camera_from_vector(camera),), free=free, control=control,
                             datum=kind, datum_points=datum_points, check=(check, net["points"][check]))

    minimal_network = network("minimal", net["cameras"][0])
    minimal = metric_bundle(minimal_network, net["R"], net["centers"], net["points"], options)
    assert minimal.converged

    def relative(a, b):
        a, b = np.nan_to_num(a), np.nan_to_num(b)
        return np.abs(a - b).max() / np.abs(b).max()

    def same(changed, inner):
        assert inner.converged
        for name in ("R", "centers", "points", "check_points", "cameras"):
            assert relative(getattr(changed, name), getattr(inner, name)) < 1e-10, name
        for name in ("eo_cov", "point_cov", "cov", "camera_cov"):
            assert relative(getattr(changed, name), getattr(inner, name)) < 1e-8, name
        for name in ("camera_point_cofactor", "point_cofactor_full"):
            assert relative(getattr(changed.adjustment, name), getattr(inner.adjustment, name)) < 1e-8, name

    # the inner datum over all points and over a subset, started at the minimal solution (which it keeps)
    subset = (3, 7, 11, 15, 19, 23)
    for datum_points in (None, subset):
        inner = metric_bundle(network("inner-7", minimal.cameras[0], datum_points), minimal.R, minimal.centers,
                              minimal.points, options)
        changed = minimal.change_datum(datum_points=datum_points)
        same(changed, inner)
        assert changed.adjustment.datum.startswith(inner.adjustment.datum + ", S-transformed from minimal")
        # least trace over the datum points: less than the minimal datum's and than any other datum's
        rows = np.repeat(np.isin(np.arange(25), subset if datum_points else np.setdiff1d(np.arange(25), check)), 3)
        Q = changed.adjustment.point_cofactor_full
        trace = np.trace(Q[rows][:, rows])
        assert trace < np.trace(minimal.adjustment.point_cofactor_full[rows][:, rows])
        G = datum.similarity_vectors(np.zeros((0, 3)), changed.points)[1].reshape(-1, 7)
        rng = np.random.default_rng(1)
        for _ in range(10):
            S = datum.s_transformation(G, rng.uniform(0.1, 1.0, 75) * rows)
            assert np.trace((S @ Q @ S.T)[rows][:, rows]) >= trace * (1 - 1e-12)
    # onto another reference: everything moves (scale 1.5, big rotation), the covariances rotate and scale
    rng = np.random.default_rng(3)
    reference = 1.5 * minimal.points @ closerange.rotation.from_angles(0.3, -0.2, 2.5).T + [10.0, -20.0, 5.0]
    reference = reference + rng.normal(scale=0.01, size=reference.shape)
    moved = minimal.change_datum(reference=reference)
    same(moved, metric_bundle(network("inner-7", minimal.cameras[0]), moved.R, moved.centers, moved.points, options))
    G = datum.similarity_vectors(np.zeros((0, 3)), moved.points)[1]
    G[check] = 0.0
    assert np.abs(G.reshape(-1, 7).T @ (moved.points - reference).ravel()).max() < 1e-10
    # datum-invariant: the residuals reprojected from the moved images and points, the cofactors of the adjusted
    # observations (from the whole cofactor matrix), the variance of a ratio of distances; sigma0 is kept
    v = _reprojection(moved, minimal_network)[0]
    np.testing.assert_allclose(v, minimal.residuals, rtol=0, atol=1e-9 * np.abs(minimal.residuals).max())
    computed = minimal.adjustment.computed_cofactor
    for result in (minimal, changed, moved):
        np.testing.assert_allclose(_observation_cofactors(result, minimal_network), computed, rtol=0,
                                   atol=1e-7 * np.abs(computed).max())
    np.testing.assert_array_equal(moved.sigma0, minimal.sigma0)
    np.testing.assert_array_equal(moved.camera_cov, minimal.camera_cov)  # a similarity leaves the camera alone

    def ratio_variance(result, pairs=((4, 9), (5, 13))):
        X = result.points
        g = np.zeros((25, 3))
        (a, b), (c, d) = pairs
        d1, d2 = np.linalg.norm(X[a] - X[b]), np.linalg.norm(X[c] - X[d])
        g[a], g[b] = (X[a] - X[b]) / d1 / d2, -(X[a] - X[b]) / d1 / d2
        g[c], g[d] = -d1 / d2**2 * (X[c] - X[d]) / d2, d1 / d2**2 * (X[c] - X[d]) / d2
        return g.ravel() @ result.adjustment.point_cofactor_full @ g.ravel()

    for result in (changed, moved):
        assert abs(ratio_variance(result) / ratio_variance(minimal) - 1) < 1e-8
    # a distance is not datum-invariant when the datum includes the scale: fixed in the minimal datum (points 0
    # and 1 are fixed), not in the inner one
    assert ratio_variance(minimal, ((0, 1), (0, 1))) == 0.0
    Q01 = changed.adjustment.point_cofactor_full[:6, :6]
    u = (changed.points[0] - changed.points[1]) / np.linalg.norm(changed.points[0] - changed.points[1])
    assert np.r_[u, -u] @ Q01 @ np.r_[u, -u] > 1e-3 * np.trace(Q01)
    # a batch: each problem as alone
    batch = metric_bundle(network("minimal", net["cameras"][0], trial=slice(None)), net["R"], net["centers"],
                          net["points"], options).change_datum(datum_points=subset)
    single = metric_bundle(network("minimal", net["cameras"][0], trial=1), net["R"], net["centers"], net["points"],
                           options).change_datum(datum_points=subset)
    assert relative(batch.point_cov[1], single.point_cov) < 1e-7 and relative(batch.points[1], single.points) < 1e-9
    # refused: no full covariance; datum points that are check points or on one line
    plain = metric_bundle(minimal_network, net["R"], net["centers"], net["points"])
    for action, words in ((plain.change_datum, r"adjust with Options\(full_point_covariance=True\)"),
                          (lambda: minimal.change_datum(datum_points=[1, 2, 20]), "datum point 20 is not an unknown"),
                          (lambda: minimal.change_datum(datum_points=[1, 2]), "do not fix the 7 parameters"),
                          (lambda: minimal.change_datum(reference=reference[:3]), r"reference must have shape")):
        with pytest.raises(InputError, match=words):
            action()
    with pytest.raises(InputError, match="datum point 24 is a check point"):
        metric_bundle(network("inner-7", minimal.cameras[0], (1, 2, 3, 24)), minimal.R, minimal.centers,
                      minimal.points)


def test_singular_and_weak_networks_are_refused_with_one_clear_sentence():
    net = metric_network(m=5, n=20, seed=6)
    obs = Observations(net["image"], net["point"], net["xy"])
    camera = camera_from_vector(net["cameras"][0])
    control = Control(np.arange(3), net["points"][:3])
    start = net["R"], net["centers"], net["points"]

    def network(select=None, **kwargs):
        keep = np.ones(len(obs.camera), bool) if select is None else select
        kwargs.setdefault("control", control)
        return MetricNetwork(Observations(obs.camera[keep], obs.point[keep], obs.xy[keep]), net["image_camera"],
                             (camera,), **kwargs)

    few = ~((obs.camera == 3) & (obs.point > 1))  # image 3 keeps 2 points
    lonely = ~((obs.point == 9) & (obs.camera > 0))  # point 9 in image 0 only
    behind = net["centers"].copy()
    behind[2] = 2 * net["points"][0] - behind[2] + [0, 0, 30.0]
    cases = [
        (lambda: metric_bundle(network(few), *start), InputError, "image 3 has 2 observed points.*needs at least 3"),
        (lambda: metric_bundle(network(lonely), *start), InputError, "point 9 is observed in 1 image"),
        (lambda: network(control=None), InputError, "no datum: its control gives 0 coordinates"),
        (lambda: network(control=Control([0, 1], net["points"][:2])), InputError, "gives 6 coordinates"),
        (lambda: network(datum="inner-15"), InputError, "inner-15.*DLT networks"),
        (lambda: network(datum="minimal"), InputError, "exactly 7 fixed coordinates"),
        (lambda: network(datum="free"), InputError, "datum must be one of"),
        (lambda: network(free=("f", "k4")), InputError, "free parameter 'k4' of camera 0"),
        (lambda: metric_bundle(network(), start[0], behind, start[2]), DegenerateGeometryError,
         r"point \d+ lies behind image 2"),
        (lambda: metric_bundle(network(), start[0][:4], *start[1:]), InputError, r"R must have shape \(..., 5, 3, 3\)"),
        (lambda: metric_bundle(network(), *start, options={"max_iter": 3}), InputError,
         "unknown bundle option 'max_iter'"),
        # a datum defect the checks cannot see: three collinear control points
        (lambda: metric_bundle(network(control=Control([0, 1, 2], np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0.0]]))),
                               *start, options={"method": "gauss-newton", "max_iterations": 1}),
         DatumDefectError, "rank defect of 1"),
    ]
    for action, error, words in cases:
        with pytest.raises(error, match=words) as info:
            action()
        assert "\n" not in str(info.value)
    assert DatumType("inner-7") is DatumType.INNER_7


def test_an_observation_of_a_point_out_of_range_is_one_sentence():
    """A point index beyond the points given: closerange's InputError naming the observation, not IndexError."""
    import pytest

    from closerange import Camera
    from closerange.bundle.metric import MetricNetwork, metric_bundle
    from closerange.bundle.solver import Control, Observations
    from closerange.exceptions import InputError
    XYZ = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    obs = Observations([0, 0, 0, 1, 1, 1], [0, 1, 5, 0, 1, 2], np.zeros((6, 2)), 0.001)
    network = MetricNetwork(obs, (0, 0), (Camera(50.0),), control=Control(np.arange(3), XYZ))
    with pytest.raises(InputError, match=r"observation 2 refers to point 5, but there are 3 points"):
        metric_bundle(network, np.stack([np.eye(3)] * 2), np.array([[0.0, 0, 10], [1, 0, 10]]), XYZ)
