"""The bundle solver: Schur complement against a dense solve, the general (DLT) bundle, bad input."""
import numpy as np
import pytest
from helpers import assert_jacobian

from closerange.bundle import (Control, DLTCameras, Fictitious, MetricCameras, Observations, Options,
                               general_bundle, projective_start, solve)
from closerange.bundle import datum
from closerange.bundle.solver import design_matrix
from closerange.exceptions import DatumDefectError, DegenerateGeometryError, InputError
from tests.bundle import network, observations

NET = network(m=4, n=15, seed=11, visibility=0.7)


@pytest.mark.parametrize("kind", ["dlt", "metric"])
def test_camera_model_jacobians(kind):
    rng = np.random.default_rng(0)
    model = DLTCameras() if kind == "dlt" else MetricCameras(NET["camera"])
    state = NET["L"][1] if kind == "dlt" else NET["state"][1]
    X = NET["points"][:4]
    project = lambda s, X: model.project(np.broadcast_to(s, (len(X), len(s))), X)  # noqa: E731
    delta = rng.normal(size=len(model.names)) * 1e-3
    assert_jacobian(lambda d: project(model.retract(state, d), X)[0].ravel(),
                    lambda d: project(model.retract(state, d), X)[1].transpose(0, 1, 2).reshape(-1, len(d)), delta * 0)
    assert_jacobian(lambda x: project(state, x.reshape(4, 3))[0].ravel(),
                    lambda x: np.stack([np.kron(np.eye(4)[i], project(state, X)[2][i]) for i in range(4)]
                                       ).reshape(8, 12), X.ravel())


def _dense_step(model, state, X, obs, free, prior_c, prior_p, control_w=None, control_XYZ=None, control_index=None,
                G=None):
    """One bordered Gauss-Newton step, dense: the reference for the Schur solve."""
    A, l, p = design_matrix(model, state, X, obs, free=free)
    N = A.T @ (A * p[:, None])
    b = A.T @ (p * l)
    m_p = state.shape[0] * len(model.names)
    N[np.arange(m_p), np.arange(m_p)] += prior_c.ravel()
    columns = np.full(len(X), -1)
    columns[free] = m_p + 3 * np.arange(free.sum())
    rows = (columns[free][:, None] + np.arange(3)).ravel()
    N[rows, rows] += prior_p[free].ravel()
    if control_w is not None:
        r = (columns[control_index][:, None] + np.arange(3)).ravel()
        N[r, r] += control_w.ravel()
        b[r] += (control_w * (control_XYZ - X[control_index])).ravel()
    if G is None:
        return np.linalg.solve(N, b), N
    M = np.block([[N, G], [G.T, np.zeros((G.shape[1], G.shape[1]))]])
    return np.linalg.solve(M, np.r_[b, np.zeros(G.shape[1])])[: len(b)], M


def _G(Gc, Gp, rows_points, cameras):
    Gc = Gc if cameras else np.zeros_like(Gc)
    Gp = np.where(rows_points[:, None, None], Gp, 0.0)
    return np.concatenate([Gc.reshape(-1, Gc.shape[-1]), Gp.reshape(-1, Gp.shape[-1])])


@pytest.mark.parametrize("setup", ["fixed", "subset", "weighted", "metric"])
def test_schur_step_and_covariances_equal_a_dense_solve(setup):
    rng = np.random.default_rng(4)
    kind = "metric" if setup == "metric" else "dlt"
    model = MetricCameras(NET["camera"]) if kind == "metric" else DLTCameras()
    obs = observations(NET, kind, noise=0.01, seed=2, sigma=rng.uniform(0.005, 0.02, (len(NET["point_index"]), 2)))
    m, n, p = 4, 15, len(model.names)
    truth = NET["state"] if kind == "metric" else NET["L"]
    start = truth.copy()
    if kind == "dlt":
        start = truth * (1 + 1e-4 * rng.normal(size=truth.shape))
    else:
        start[:, :3] += rng.normal(scale=0.05, size=(m, 3))
    X0 = NET["points"] + rng.normal(scale=0.05, size=(n, 3))
    prior_c = 1.0 / (rng.uniform(1, 10, (m, p)) * np.abs(np.r_[truth[0, :p]] + 0.1)) ** 2
    prior_p = np.full((n, 3), 1.0 / 100.0)
    fict = Fictitious(camera_sigma=1.0 / np.sqrt(prior_c), point_sigma=10.0)
    free = np.ones(n, dtype=bool)
    control = datum_ = None
    dense_kwargs = {}
    index = np.array([0, 3, 7, 10, 14])
    if setup == "fixed":
        control = Control(index, NET["points"][index])
        free[index] = False
        X0[index] = NET["points"][index]
    elif setup == "subset":
        datum_ = datum.projective(points=[1, 2, 5, 8, 9, 12])
    elif setup == "weighted":
        sigma = rng.uniform(0.01, 0.05, (5, 3))
        control = Control(index, NET["points"][index] + 0.01, mode="weighted", sigma=sigma)
        X0[index] = NET["points"][index] + 0.01
        dense_kwargs = dict(control_w=1 / sigma**2, control_XYZ=NET["points"][index] + 0.01, control_index=index)
    else:
        datum_ = datum.similarity(cameras=True)
    result = solve(model, start, X0, obs, control=control, fictitious=fict, datum=datum_,
                   options=Options(max_iterations=1, full_point_covariance=True))

    def G_at(state, X):
        if datum_ is None:
            return None
        rows = np.zeros(n, dtype=bool)
        rows[list(datum_.points) if datum_.points is not None else slice(None)] = True
        return _G(*datum_.vectors(state, X), rows, datum_.cameras)

    dx, _ = _dense_step(model, start, X0, obs, free, prior_c, prior_p, G=G_at(start, X0), **dense_kwargs)
    d_cam = dx[: m * p].reshape(m, p)
    np.testing.assert_allclose(result.cameras, model.retract(start, d_cam), rtol=1e-10, atol=1e-12)
    d_points = np.zeros((n, 3))
    d_points[free] = dx[m * p:].reshape(-1, 3)
    np.testing.assert_allclose(result.points - X0, d_points, rtol=1e-8, atol=1e-12 * np.abs(d_points).max())
    # covariances at the result, without the fictitious observations (they vanish at the solution)
    zero_c, zero_p = np.zeros((m, p)), np.zeros((n, 3))
    _, M = _dense_step(model, result.cameras, result.points, obs, free, zero_c, zero_p,
                       G=G_at(result.cameras, result.points), **dense_kwargs)
    Q = np.linalg.inv(M)
    u = m * p + 3 * int(free.sum())
    Q_cameras = Q[: m * p, : m * p]
    np.testing.assert_allclose(result.camera_cofactor, Q_cameras, atol=1e-9 * np.abs(Q_cameras).max())
    Q_points = np.zeros((3 * n, 3 * n))
    keep = np.repeat(free, 3)
    Q_points[np.ix_(keep, keep)] = Q[m * p: u, m * p: u]
    scale = np.abs(Q_points).max()
    np.testing.assert_allclose(result.point_cofactor_full, Q_points, atol=1e-9 * scale)
    blocks = np.stack([Q_points[3 * i: 3 * i + 3, 3 * i: 3 * i + 3] for i in range(n)])
    np.testing.assert_allclose(result.point_cofactor, blocks, atol=1e-9 * scale)
    assert not result.covariance_with_fictitious


def test_batch_of_networks_equals_each_network_alone():
    obs = observations(NET, "dlt", noise=0.01, seed=3, trials=3, sigma=0.01)
    index = np.array([0, 3, 7, 10, 14])
    control = Control(index, NET["points"][index])
    batch = general_bundle(obs, control)
    assert batch.cameras.shape == (3, 4, 11) and batch.point_cofactor.shape == (3, 15, 3, 3)
    for t in range(3):
        single = general_bundle(Observations(obs.camera, obs.point, obs.xy[t], sigma=0.01), control)
        np.testing.assert_allclose(single.points, batch.points[t], rtol=0, atol=1e-9)
        np.testing.assert_allclose(single.point_cofactor, batch.point_cofactor[t], rtol=1e-7, atol=1e-14)
        assert int(single.iterations) == batch.iterations[t]


def test_noise_free_general_bundle_from_the_closed_form_start():
    obs = observations(NET, "dlt")
    index = np.array([0, 3, 7, 10, 14])
    L0, X0 = projective_start(obs, index, NET["points"][index], 15)
    scale = np.abs(NET["points"]).max()
    assert np.abs(X0 - NET["points"]).max() < 1e-9 * scale
    result = general_bundle(obs, Control(index, NET["points"][index]))
    assert result.converged
    assert np.abs(result.points - NET["points"]).max() < 1e-10 * scale
    _, J, _ = DLTCameras().project(NET["L"][obs.camera], NET["points"][obs.point])
    effect = np.abs(result.cameras - NET["L"])[obs.camera] * np.abs(J).max(axis=1)  # image mm per parameter
    assert effect.max() < 1e-9 * np.abs(obs.xy).max()
    s = result.statistics()
    assert s["unknowns"] == 4 * 11 + 3 * 10 and s["conditions"] == 0
    assert s["redundancy"] == 2 * len(obs.camera) - 74


def test_levenberg_marquardt_reaches_the_gauss_newton_optimum():
    obs = observations(NET, "metric", noise=0.01, seed=5, sigma=0.01)
    model = MetricCameras(NET["camera"])
    rng = np.random.default_rng(6)
    start = NET["state"].copy()
    start[:, :3] += rng.normal(scale=0.5, size=(4, 3))
    X0 = NET["points"] + rng.normal(scale=0.3, size=(15, 3))
    lm_options = Options(method="levenberg-marquardt", max_iterations=100)
    control = Control(np.array([0, 5, 9]), NET["points"][[0, 5, 9]])
    gn = solve(model, start, X0, obs, control=control)
    lm = solve(model, start, X0, obs, control=control, options=lm_options)
    assert gn.converged and lm.converged
    np.testing.assert_allclose(lm.points, gn.points, atol=1e-9)
    accepted = np.asarray(lm.history["accepted"], bool)
    assert np.all(np.diff(lm.history["cost"][:-1][accepted]) <= 0)
    # a free network's datum follows the path (G^T dx = 0 at each step); its shape does not
    gn = solve(model, start, X0, obs, datum=datum.similarity())
    lm = solve(model, start, X0, obs, datum=datum.similarity(), options=lm_options)
    assert gn.converged and lm.converged
    shape = lambda X: np.linalg.norm(X[:, None] - X[None], axis=-1) / np.linalg.norm(X[0] - X[1])  # noqa: E731
    np.testing.assert_allclose(shape(lm.points), shape(gn.points), atol=1e-9)
    assert abs(float(lm.sigma0) / float(gn.sigma0) - 1) < 1e-9
    assert int(gn.redundancy) == 2 * len(obs.camera) - (4 * 6 + 45) + 7
    text = gn.summary()
    for words in ("observations", "redundancy n - u + c", "sigma0 = sqrt(v^T P v / r)", "v^T P v", "termination"):
        assert words in text


def test_statistics_count_weighted_control_not_fictitious_observations():
    obs = observations(NET, "dlt", noise=0.01, seed=7, sigma=0.01)
    index = np.array([0, 3, 7, 10, 14, 6])
    result = general_bundle(obs, Control(index, NET["points"][index], mode="weighted", sigma=0.02),
                            fictitious=Fictitious(camera_sigma=100.0, point_sigma=100.0))
    k = len(obs.camera)
    assert int(result.n_observations) == 2 * k + 18
    assert result.n_unknowns == 44 + 45 and result.n_fictitious == 44 + 45
    assert int(result.redundancy) == 2 * k + 18 - 89
    assert int(result.redundancy_with_fictitious) == int(result.redundancy) + 89
    ratio = float(result.sigma0_with_fictitious / result.sigma0)
    assert ratio == pytest.approx(np.sqrt(result.redundancy / result.redundancy_with_fictitious), rel=1e-12)


def test_bad_input_gets_one_clear_sentence():
    obs = observations(NET, "dlt")
    index = np.array([0, 3, 7, 10, 14])
    control = Control(index, NET["points"][index])
    L, X = NET["L"], NET["points"]

    def run(select=slice(None), xy=None, point=None, **kwargs):
        kwargs.setdefault("control", control)
        kept = Observations(obs.camera[select], (obs.point if point is None else point)[select],
                            (obs.xy if xy is None else xy)[select])
        return solve(DLTCameras(), kwargs.pop("cameras", L), X, kept, **kwargs)

    nan = obs.xy.copy()
    nan[4, 0] = np.nan
    few = np.isin(obs.point, [0, 1, 2, 3, 4]) | (obs.camera != 1)  # image 1 keeps at most 5 points
    lonely = ~((obs.point == 9) & (obs.camera != obs.camera[obs.point == 9][0]))
    twice = np.r_[np.arange(len(obs.camera)), 0]
    cases = [
        (lambda: run(xy=nan), InputError, r"NaN or infinite values at observation 4 \(point \d+ in image 0\)"),
        (lambda: run(obs.camera != 2), InputError, "image 2 has 0 observed points"),
        (lambda: run(few), InputError, "image 1 has [0-5] observed points; .* needs at least 6"),
        (lambda: run(lonely), InputError, "point 9 is observed in 1 image"),
        (lambda: run(twice), InputError, "observed more than once"),
        (lambda: run(control=Control(index, X[index], mode="reset")), InputError, "needs a datum"),
        (lambda: run(cameras=L[:, :10]), InputError, r"cameras must have shape \(..., m, 11\)"),
        (lambda: run(point=obs.point + 20), InputError, "there are 15 points"),
        (lambda: run(control=None, options=Options(max_iterations=1)), DatumDefectError, "rank defect of 15"),
        (lambda: projective_start(obs, index[:4], X[index[:4]], 15), InputError, "at least 5 control points"),
        (lambda: general_bundle(obs, Control(index, np.c_[X[index, :2], np.zeros(5)])), DegenerateGeometryError,
         "coplanar"),
        (lambda: Options(method="newton"), InputError, "method must be one of"),
    ]
    for action, error, words in cases:
        with pytest.raises(error, match=words) as info:
            action()
        assert "\n" not in str(info.value)


def test_fictitious_observations_enter_the_covariance_only_when_they_fix_the_datum():
    obs = observations(NET, "dlt", noise=0.01, seed=8, sigma=0.01)
    fict = Fictitious(camera_sigma=10.0, point_sigma=100.0)  # loose: far above the posterior std
    loose = solve(DLTCameras(), NET["L"], NET["points"], obs, fictitious=fict)  # no control, no datum
    assert loose.converged and loose.covariance_with_fictitious
    assert "with the fictitious observations" in loose.summary()
    index = np.array([0, 3, 7, 10, 14])
    fixed = general_bundle(obs, Control(index, NET["points"][index]), fictitious=fict)
    plain = general_bundle(obs, Control(index, NET["points"][index]))
    assert not fixed.covariance_with_fictitious
    np.testing.assert_allclose(fixed.points, plain.points, atol=1e-9)  # they vanish at the solution
    np.testing.assert_allclose(fixed.point_cofactor, plain.point_cofactor, rtol=1e-6, atol=1e-15)
