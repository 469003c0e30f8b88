"""Absolute orientation (Lu Jue section 3.5): truth from simulation, Umeyama (1991)."""
import numpy as np
import pytest
from helpers import assert_jacobian
from scipy.spatial.transform import Rotation

from closerange.exceptions import DegenerateGeometryError, InputError
from closerange.lsq import Options
from closerange.orient.absolute import (
    AbsoluteOrientationModel,
    absolute_orientation,
    refine_similarity,
    similarity_start,
)
from closerange.rotation import angles_jacobian, from_angles, orthogonality, to_angles


def rotation_error(R, R_true):
    """Angle (rad) of R_true^T R, accurate for small angles too."""
    return 2 * np.arcsin(np.minimum(np.linalg.norm(R - R_true, axis=(-2, -1)) / np.sqrt(8), 1.0))


def simulate(seed, n=8, angles=(150.0, -70.0, 160.0), scale=2.5, translation=(100.0, -40.0, 20.0)):
    rng = np.random.default_rng(seed)
    model = rng.normal(size=(n, 3)) * 3 + [5.0, -2.0, 1.0]
    R = from_angles(*angles, degrees=True)
    obj = np.asarray(translation) + scale * model @ R.T
    return model, obj, R


def umeyama(x, y):
    """Umeyama (1991), IEEE PAMI 13(4), eqs. 34-42: y = c R x + t, least squares."""
    mu_x, mu_y = x.mean(axis=0), y.mean(axis=0)
    var_x = ((x - mu_x) ** 2).sum(axis=1).mean()  # eq. 36
    cov_xy = (y - mu_y).T @ (x - mu_x) / len(x)  # eq. 38
    U, D, Vt = np.linalg.svd(cov_xy)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:  # eq. 43
        S[2, 2] = -1.0
    R = U @ S @ Vt  # eq. 40
    c = np.trace(np.diag(D) @ S) / var_x  # eq. 42
    return c, R, mu_y - c * R @ mu_x  # eq. 41


def test_observation_equations_jacobian():
    rng = np.random.default_rng(0)
    model, obj, _ = simulate(1)
    eq = AbsoluteOrientationModel(model, obj, np.ones_like(obj))
    x = rng.normal(size=13)  # any point, also away from SO(3)
    assert_jacobian(lambda x: eq.computed(x).ravel(), lambda x: eq.linearize(x)[1], x)
    assert np.allclose(obj.ravel() - eq.linearize(x)[0], eq.computed(x).ravel(), rtol=0, atol=1e-12)
    R9 = rng.normal(size=9)
    assert_jacobian(
        lambda r: orthogonality(r.reshape(3, 3))[0], lambda r: orthogonality(r.reshape(3, 3))[1], R9
    )
    W, _ = orthogonality(from_angles(2.0, -1.0, 3.0))
    assert np.abs(W).max() < 1e-15


@pytest.mark.parametrize("n, planar", [(3, False), (5, False), (6, True)])
def test_noise_free_single_problem_big_rotation(n, planar):
    model, obj, R = simulate(2, n=n)
    if planar:  # coplanar model points: the det(R) = +1 fix of the start matters
        model[:, 2] = 0.0
        obj = (100.0, -40.0, 20.0) + 2.5 * model @ R.T
    sim = absolute_orientation(model, obj)
    assert sim.converged and np.ndim(sim.scale) == 0 and sim.R.shape == (3, 3)
    assert rotation_error(sim.R, R) < 1e-13
    assert abs(sim.scale / 2.5 - 1) < 1e-13
    assert np.abs(sim.translation - (100.0, -40.0, 20.0)).max() < 1e-12  # object ~ 30 m across
    assert np.abs(sim.residuals).max() < 1e-12 and sim.residuals.shape == (n, 3)
    assert sim.cov.shape == sim.cofactor.shape == (13, 13)
    assert np.allclose(sim.transform(model), obj, rtol=0, atol=1e-12)
    assert int(sim.adjustment.redundancy) == 3 * n - 13 + 6


def test_thousand_random_problems_one_batched_call():
    rng = np.random.default_rng(1000)
    B, N = 1000, 20
    n = rng.integers(4, 21, size=B)
    R = Rotation.random(B, random_state=rng).as_matrix()  # uniform over SO(3)
    scale = 10 ** rng.uniform(-2, 2, size=B)  # log-uniform 0.01 - 100
    size = 10 ** rng.uniform(-1, 3, size=B)  # model extent 0.1 - 1000
    model = rng.normal(size=(B, N, 3)) * size[:, None, None] + rng.normal(size=(B, 1, 3)) * size[:, None, None]
    translation = rng.normal(size=(B, 3)) * 1000
    obj = translation[:, None, :] + scale[:, None, None] * np.einsum("bij,bnj->bni", R, model)
    used = np.arange(N) < n[:, None]
    weights = np.where(used[..., None], rng.uniform(0.5, 2.0, size=(B, N, 3)), 0.0)
    obj[~used] = rng.normal(size=(int((~used).sum()), 3))  # padding: arbitrary values, zero weight
    sim = absolute_orientation(model, obj, weights)
    object_size = scale * size
    err_R = rotation_error(sim.R, R)
    err_s = np.abs(sim.scale / scale - 1)
    err_t = np.linalg.norm(sim.translation - translation, axis=-1) / object_size
    assert sim.converged.all()
    assert (sim.adjustment.n_observations == 3 * n).all()
    assert err_R.max() < 1e-8 and err_s.max() < 1e-8 and err_t.max() < 1e-8, (
        err_R.max(), err_s.max(), err_t.max())
    # a padded problem equals the same problem without its padding
    k = int(np.argmin(n))
    one = absolute_orientation(model[k, : n[k]], obj[k, : n[k]], weights[k, : n[k]])
    assert abs(one.scale - sim.scale[k]) < 1e-12 * scale[k]
    assert np.abs(one.R - sim.R[k]).max() < 1e-12


def test_monte_carlo_precision_matches_covariance():
    model, obj_true, R = simulate(3, n=10, angles=(-120.0, 35.0, 100.0), scale=0.8)
    sigma, trials = 0.01, 400
    noise = np.stack([np.random.default_rng(seed).normal(size=obj_true.shape) for seed in range(trials)])
    sim = absolute_orientation(model, obj_true + sigma * noise)  # model shared by the 400 trials
    assert sim.converged.all() and sim.scale.shape == (trials,)
    angles = to_angles(sim.R)
    estimates = np.column_stack([sim.scale, sim.translation, angles])
    Q = sim.cofactor.mean(axis=0)  # unit weights: predicted cov = sigma^2 Q
    J = angles_jacobian(R)
    predicted = sigma * np.sqrt(np.concatenate([[Q[3, 3]], np.diagonal(Q)[:3], np.diagonal(J @ Q[4:, 4:] @ J.T)]))
    ratio = estimates.std(axis=0, ddof=1) / predicted
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio
    assert abs(sim.sigma0.mean() / sigma - 1) < 0.05, sim.sigma0.mean()
    assert np.allclose(sim.cov, sim.sigma0[:, None, None] ** 2 * sim.cofactor)


def test_per_coordinate_weights_are_inverse_variances():
    model, obj_true, R = simulate(4, n=12, angles=(60.0, 80.0, -170.0))
    sigma = np.array([0.01, 0.01, 0.03])  # planimetry and height of different precision
    trials = 400
    noise = np.stack([np.random.default_rng(10_000 + s).normal(size=obj_true.shape) for s in range(trials)])
    sim = absolute_orientation(model, obj_true + sigma * noise, np.broadcast_to(1 / sigma**2, obj_true.shape))
    predicted = np.sqrt(np.diagonal(sim.cofactor[0])[:4])  # a priori covariance = Q
    ratio = np.column_stack([sim.translation, sim.scale]).std(axis=0, ddof=1) / predicted
    assert np.all((ratio > 0.85) & (ratio < 1.15)), ratio
    assert abs(sim.sigma0.mean() - 1) < 0.05


def test_agrees_with_umeyama_1991():
    model, obj, R = simulate(5, n=6, angles=(170.0, 10.0, -100.0), scale=0.03)
    c, R_u, t_u = umeyama(model, obj)
    sim = absolute_orientation(model, obj)
    assert rotation_error(sim.R, R_u) < 1e-12 and rotation_error(R_u, R) < 1e-12
    assert abs(sim.scale / c - 1) < 1e-12
    assert np.abs(sim.translation - t_u).max() < 1e-12 * 100
    # with noise and unit weights both minimise the same sum of squares
    noisy = obj + np.random.default_rng(6).normal(scale=0.05, size=obj.shape)
    c, R_u, t_u = umeyama(model, noisy)
    sim = absolute_orientation(model, noisy)
    assert rotation_error(sim.R, R_u) < 1e-12 and abs(sim.scale / c - 1) < 1e-12
    assert np.abs(sim.translation - t_u).max() < 1e-11


def test_closed_form_start_alone():
    model, obj, R = simulate(7, n=4)
    s, R_start, t = similarity_start(model, obj)
    assert rotation_error(R_start, R) < 1e-12 and abs(s / 2.5 - 1) < 1e-12
    assert np.abs(t - (100.0, -40.0, 20.0)).max() < 1e-11


def test_paper_start_fails_for_big_rotations():
    """The paper's start (lambda = 1, R = I, centroid shift) ends in false minima."""
    rng = np.random.default_rng(8)
    B = 200
    axis = rng.normal(size=(B, 3))
    angle = np.radians(rng.uniform(150, 180, size=B))
    R = Rotation.from_rotvec(angle[:, None] * axis / np.linalg.norm(axis, axis=1)[:, None]).as_matrix()
    model = rng.normal(size=(B, 8, 3))
    obj = 5.0 + 2.0 * np.einsum("bij,bnj->bni", R, model)
    paper_start = (np.ones(B), np.broadcast_to(np.eye(3), (B, 3, 3)), obj.mean(axis=1) - model.mean(axis=1))
    paper = refine_similarity(model, obj, paper_start)
    ok = paper.converged & (rotation_error(paper.R, R) < 1e-8)
    assert ok.mean() < 0.5, ok.mean()
    assert (paper.scale[~ok] < 0).mean() > 0.5  # typically a false minimum with negative scale
    ours = absolute_orientation(model, obj)
    assert ours.converged.all() and rotation_error(ours.R, R).max() < 1e-12
    # a half-turn: from the paper's start the iteration ends far from the truth
    half = np.diag([-1.0, -1.0, 1.0])
    wrong = refine_similarity(model[0], 2.0 * model[0] @ half.T, (1.0, np.eye(3), np.zeros(3)))
    assert wrong.scale < 0 and wrong.sigma0 > 0.1
    assert rotation_error(absolute_orientation(model[0], 2.0 * model[0] @ half.T).R, half) < 1e-12


def test_weights_per_point_equal_per_coordinate_and_inputs_kept():
    model, obj, _ = simulate(9, n=7)
    obj = obj + np.random.default_rng(9).normal(scale=0.01, size=obj.shape)
    w = np.linspace(1.0, 3.0, 7)
    kept = (model.copy(), obj.copy(), w.copy())
    a = absolute_orientation(model, obj, w)
    b = absolute_orientation(model, obj, np.repeat(w[:, None], 3, axis=1))
    assert np.allclose(a.R, b.R, rtol=0, atol=1e-14) and np.allclose(a.cofactor, b.cofactor)
    for before, after in zip(kept, (model, obj, w)):
        assert np.array_equal(before, after)


def test_summary_reports_parameters():
    model, obj, _ = simulate(10, n=6)
    obj = obj + np.random.default_rng(10).normal(scale=0.01, size=obj.shape)
    text = absolute_orientation(model, obj).summary()
    for word in ("absolute orientation", "redundancy", "sigma0", "v^T P v", "scale",
                 "translation", "phi omega kappa", "RMS residual X Y Z", "converged"):
        assert word in text
    stopped = refine_similarity(model, obj, (1.0, 3 * np.eye(3), np.zeros(3)), options=Options(max_iterations=1))
    assert not stopped.converged and "not converged after 1 iterations" in stopped.summary()
    many = absolute_orientation(model, np.stack([obj, obj + 0.001])).summary()
    assert "problems" in many and "RMS residual" in many


def test_bad_input():
    model, obj, _ = simulate(11, n=5)
    bad = obj.copy()
    bad[3, 1] = np.nan
    with pytest.raises(InputError, match="object contains NaN or infinite values at point 3"):
        absolute_orientation(model, bad)
    with pytest.raises(InputError, match=r"model must have shape \(\.\.\., n, 3\)"):
        absolute_orientation(model[:, :2], obj)
    with pytest.raises(InputError, match="same number of points"):
        absolute_orientation(model[:4], obj)
    with pytest.raises(InputError, match="weights must not be negative"):
        absolute_orientation(model, obj, [1, 1, -1, 1, 1])
    with pytest.raises(InputError, match=r"weights must have shape \(\.\.\., 5\)"):
        absolute_orientation(model, obj, [1, 1, 1])
    with pytest.raises(InputError, match="at least 3 points .* got 2"):
        absolute_orientation(model[:2], obj[:2])
    with pytest.raises(InputError, match=r"got 2 in problem 1$"):
        absolute_orientation(np.stack([model, model]), np.stack([obj, obj]), [[1, 1, 1, 1, 1], [1, 1, 0, 0, 0]])
    line = np.outer(np.arange(5.0), [1.0, 2.0, 3.0])
    with pytest.raises(DegenerateGeometryError, match="model points are collinear"):
        absolute_orientation(line, obj)
    with pytest.raises(DegenerateGeometryError, match=r"collinear in problem 1:"):
        absolute_orientation(np.stack([model, line]), obj)
    with pytest.raises(InputError, match="start must be"):
        refine_similarity(model, obj, (1.0, np.eye(2), np.zeros(3)))
    with pytest.raises(InputError, match="options must be a closerange.lsq.Options"):
        absolute_orientation(model, obj, options={"max_iterations": 3})
    sim = absolute_orientation(model, obj, options=Options(max_iterations=5))
    with pytest.raises(InputError, match="points must have shape"):
        sim.transform([1.0, 2.0])
