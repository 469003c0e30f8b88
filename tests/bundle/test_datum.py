"""Inner constraints (Okamoto eqs. 8-12): A G = 0, the rank defects, S-transformations, least trace."""
import numpy as np
import pytest

from closerange.bundle import DLTCameras, MetricCameras, Control, Options, solve
from closerange.bundle import datum
from closerange.bundle.solver import design_matrix
from closerange.exceptions import DatumDefectError, InputError
from tests.bundle import network, observations

NET = network(m=4, n=15, seed=3)


def _columns(G_cameras, G_points):
    return np.concatenate([G_cameras.reshape(-1, G_cameras.shape[-1]), G_points.reshape(-1, G_points.shape[-1])])


def test_projective_vectors_are_eq_10():
    L, XYZ = NET["L"][:2], NET["points"][:3]
    Gc, Gp = datum.projective_vectors(L, XYZ, normalize=False)
    A = L[0]
    e = np.zeros(11)
    # g1: (A9 A1, A9 A2, A9 A3, A9 A4 - A1, A9 A5, ..., A9 A8 - A5, A9 A9, A9 A10, A9 A11 | 1, 0, 0)
    g1 = A[8] * A - np.r_[0, 0, 0, A[0], 0, 0, 0, A[4], 0, 0, 0]
    np.testing.assert_allclose(Gc[0, :, 0], g1, rtol=1e-15)
    # g4: (A1, 0, 0, 0, A5, 0, 0, 0, A9, 0, 0 | -X, 0, 0)
    g4 = e.copy()
    g4[[0, 4, 8]] = A[[0, 4, 8]]
    np.testing.assert_allclose(Gc[0, :, 3], g4, rtol=1e-15)
    np.testing.assert_allclose(Gp[:, :, 3], np.c_[-XYZ[:, 0], np.zeros((3, 2))])
    # g11: (0, 0, A2, 0, 0, 0, A6, 0, 0, 0, A10 | 0, -Z, 0)
    g11 = e.copy()
    g11[[2, 6, 10]] = A[[1, 5, 9]]
    np.testing.assert_allclose(Gc[0, :, 10], g11, rtol=1e-15)
    np.testing.assert_allclose(Gp[:, :, 10], np.c_[np.zeros(3), -XYZ[:, 2], np.zeros(3)])
    # g13: (A4, 0, 0, 0, A8, 0, 0, 0, 1, 0, 0 | X X, X Y, X Z)
    g13 = e.copy()
    g13[[0, 4, 8]] = [A[3], A[7], 1.0]
    np.testing.assert_allclose(Gc[0, :, 12], g13, rtol=1e-15)
    np.testing.assert_allclose(Gp[:, :, 12], XYZ[:, :1] * XYZ, rtol=1e-15)
    np.testing.assert_allclose(Gp[:, :, :3], np.broadcast_to(np.eye(3), (3, 3, 3)))


@pytest.mark.parametrize("kind", ["dlt", "metric"])
def test_design_matrix_annihilates_G_and_the_normal_matrix_has_defect_15_or_7(kind):
    if kind == "dlt":
        model, state, d = DLTCameras(), NET["L"], 15
        G = _columns(*datum.projective_vectors(NET["L"], NET["points"]))
        G_raw = _columns(*datum.projective_vectors(NET["L"], NET["points"], normalize=False))
    else:
        model, state, d = MetricCameras(NET["camera"]), NET["state"], 7
        G = _columns(*datum.similarity_vectors(NET["centers"], NET["points"]))
        G_raw = _columns(*datum.similarity_vectors(NET["centers"], NET["points"], normalize=False))
    A, _, _ = design_matrix(model, state, NET["points"], observations(NET, kind))
    for g in (G, G_raw):
        ratio = np.linalg.norm(A @ g, axis=0) / (np.linalg.norm(A) * np.linalg.norm(g, axis=0))
        assert ratio.max() < 1e-14
    # both sets of vectors span the same space
    Q, _ = np.linalg.qr(G_raw)
    assert np.linalg.norm(G - Q @ (Q.T @ G)) / np.linalg.norm(G) < 1e-10
    N = A.T @ A
    s = 1.0 / np.sqrt(np.diagonal(N))
    sv = np.linalg.svd(N * s[:, None] * s[None, :], compute_uv=False)
    assert sv[-d - 1] > 1e-8 * sv[0] and sv[-d] < 1e-13 * sv[0]  # exactly d: a clear gap
    with pytest.raises(DatumDefectError, match=f"rank defect of {d}"):
        solve(model, state, NET["points"], observations(NET, kind), options=Options(max_iterations=1))


def _full_point_cofactor(control=None, datum_=None):
    result = solve(DLTCameras(), NET["L"], NET["points"], observations(NET, "dlt", sigma=0.01), control=control,
                   datum=datum_, options=Options(max_iterations=1, full_point_covariance=True))
    return result.point_cofactor_full


def test_inner_constraints_give_the_least_trace_and_s_transformations_connect_the_datums():
    G = datum.projective_vectors(NET["L"], NET["points"])[1].reshape(-1, 15)
    inner = _full_point_cofactor(datum_=datum.projective())
    control = np.array([0, 3, 7, 10, 14])  # a minimal datum: 15 coordinates
    fixed = _full_point_cofactor(control=Control(control, NET["points"][control]))
    S = datum.s_transformation(G, np.ones(len(G)))
    np.testing.assert_allclose(S @ fixed @ S.T, inner, atol=1e-9 * np.abs(inner).max())
    assert np.trace(inner) < np.trace(fixed)
    # a datum over a subset of points: the solver's inner constraints equal the S-transformation
    subset = np.array([1, 2, 5, 6, 8, 11, 13])
    W = np.zeros(len(G))
    W[(3 * subset[:, None] + np.arange(3)).ravel()] = 1.0
    partial = _full_point_cofactor(datum_=datum.projective(points=subset))
    S_subset = datum.s_transformation(G, W)
    np.testing.assert_allclose(S_subset @ inner @ S_subset.T, partial, atol=1e-9 * np.abs(partial).max())
    trace_subset = np.trace(partial * W[:, None] * W[None, :])
    # every other datum has a larger trace: over all points, and over the subset
    rng = np.random.default_rng(5)
    for _ in range(20):  # other datums: 8 random points with random weights
        points = rng.choice(15, 8, replace=False)
        weights = np.zeros(len(G))
        weights[(3 * points[:, None] + np.arange(3)).ravel()] = rng.uniform(0.1, 1.0, 24)
        other = datum.s_transformation(G, weights)
        assert np.trace(other @ inner @ other.T) >= np.trace(inner) * (1 - 1e-12)
        assert np.trace((other @ partial @ other.T) * W[:, None] * W[None, :]) >= trace_subset * (1 - 1e-12)


def test_metric_inner_constraints_least_trace():
    G = datum.similarity_vectors(NET["centers"], NET["points"])[1].reshape(-1, 7)
    obs = observations(NET, "metric", sigma=0.01)
    options = Options(max_iterations=1, full_point_covariance=True)
    model = MetricCameras(NET["camera"])
    inner = solve(model, NET["state"], NET["points"], obs, datum=datum.similarity(), options=options)
    three = solve(model, NET["state"], NET["points"], obs, datum=datum.similarity(points=[0, 4, 9]), options=options)
    Q, Q3 = inner.point_cofactor_full, three.point_cofactor_full
    S = datum.s_transformation(G, np.ones(len(G)))
    np.testing.assert_allclose(S @ Q3 @ S.T, Q, atol=1e-9 * np.abs(Q).max())
    assert np.trace(Q) < np.trace(Q3)
    with_cameras = solve(model, NET["state"], NET["points"], obs, datum=datum.similarity(cameras=True),
                         options=options)
    assert np.trace(with_cameras.point_cofactor_full) > np.trace(Q)  # least trace over the points only


@pytest.mark.parametrize("points", [None, [0, 4, 9, 12]])
def test_inner_constraint_cofactors_of_cameras_and_points_equal_the_bordered_dense_inverse(points):
    obs = observations(NET, "metric", noise=0.01, sigma=0.01)
    model = MetricCameras(NET["camera"])
    result = solve(model, NET["state"], NET["points"], obs, datum=datum.similarity(points=points),
                   options=Options(max_iterations=1, full_point_covariance=True))
    # the dense reference at the same state: [[N, C^T], [C, 0]]^-1 with C = G_points^T over the datum points
    A, _, p = design_matrix(model, result.cameras, result.points, obs)
    Gc, Gp = datum.similarity_vectors(result.cameras[:, :3], result.points)
    rows = np.ones(15, bool) if points is None else np.isin(np.arange(15), points)
    C = np.concatenate([np.zeros((4 * 6, 7)), (Gp * rows[:, None, None]).reshape(-1, 7)]).T
    u = A.shape[1]
    bordered = np.block([[A.T @ (A * p[:, None]), C.T], [C, np.zeros((7, 7))]])
    Q = np.linalg.inv(bordered)[:u, :u]
    P = 24
    scale = np.abs(Q).max()
    np.testing.assert_allclose(result.camera_cofactor, Q[:P, :P], atol=1e-9 * scale)
    np.testing.assert_allclose(result.camera_point_cofactor, Q[:P, P:], atol=1e-9 * scale)
    np.testing.assert_allclose(result.point_cofactor_full, Q[P:, P:], atol=1e-9 * scale)
    assert np.abs(Q[:P, P:]).max() > 1e-3 * scale  # the cross cofactor is not small
    # and every datum is the S-transformation of it, cameras included (G with the camera rows)
    G = np.concatenate([Gc.reshape(-1, 7), Gp.reshape(-1, 7)])
    W = np.r_[np.zeros(P), np.repeat(rows, 3)].astype(float)
    S = datum.s_transformation(G, W)
    other = datum.s_transformation(G, np.r_[np.zeros(P), np.ones(45)])
    np.testing.assert_allclose(S @ (other @ Q @ other.T) @ S.T, Q, atol=1e-9 * scale)


def test_s_transformation_properties_and_errors():
    G = datum.projective_vectors(NET["L"], NET["points"])[1].reshape(-1, 15)
    W = np.random.default_rng(1).uniform(size=len(G))
    S = datum.s_transformation(G, W)
    assert np.abs(S @ G).max() < 1e-9 * np.abs(G).max()
    np.testing.assert_allclose(S @ S, S, atol=1e-9)
    np.testing.assert_allclose((G.T * W) @ S, 0.0, atol=1e-8)
    with pytest.raises(InputError, match="do not fix"):
        datum.s_transformation(G, np.r_[np.ones(9), np.zeros(len(G) - 9)])
    with pytest.raises(InputError, match="datum points"):
        datum.projective(points=[])
