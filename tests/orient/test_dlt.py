"""The DLT (Okamoto eqs. 1, 5, 6): truth from simulated affine cameras, SciPy as the reference optimiser."""
import numpy as np
import pytest
import scipy.optimize
from helpers import assert_jacobian
from scipy.spatial.transform import Rotation

from closerange import Brown, Camera
from closerange.exceptions import DegenerateGeometryError, InputError
from closerange.lsq import Termination
from closerange.orient.dlt import DLTModel, decompose, dlt, dlt_projection, linear_dlt

RNG = np.random.default_rng(2024)


def simulate(count, n=12, rng=RNG):
    """Random affine cameras of any rotation and points in front of them.

    Returns image points (count, n, 2), object points (count, n, 3) and the truth
    (f, x0, y0, b1, b2, R, center); measured = principal point + A^-1 collinearity,
    A = [[1 + b1, b2], [0, 1]] (DESIGN.md's backward affinity)."""
    R = Rotation.random(count, random_state=rng).as_matrix()
    center = rng.uniform(-100, 100, (count, 3))
    f = rng.uniform(20, 200, count)
    x0, y0 = rng.uniform(-5, 5, (2, count))
    b1, b2 = rng.uniform(-0.05, 0.05, (2, count))
    depth = rng.uniform(20, 60, (count, n))
    u = np.stack([rng.uniform(-0.5, 0.5, (count, n)) * depth, rng.uniform(-0.5, 0.5, (count, n)) * depth, -depth], -1)
    XYZ = center[:, None] + np.einsum("cij,cnj->cni", R, u)
    a = -f[:, None, None] * u[..., :2] / u[..., 2:]
    d = np.stack([(a[..., 0] - b2[:, None] * a[..., 1]) / (1 + b1[:, None]), a[..., 1]], -1)
    xy = d + np.stack([x0, y0], -1)[:, None]
    return xy, XYZ, (f, x0, y0, b1, b2, R, center)


def test_projection_jacobians():
    L = RNG.normal(size=11) * [1, 1, 1, 10, 1, 1, 1, 10, 0.01, 0.01, 0.01]
    XYZ = RNG.normal(size=(5, 3)) * 10
    assert_jacobian(lambda L: dlt_projection(L, XYZ)[0], lambda L: dlt_projection(L, XYZ)[1], L)
    assert_jacobian(lambda X: dlt_projection(L, X.reshape(5, 3))[0].ravel(),
                    lambda X: np.stack([np.kron(np.eye(5)[i], dlt_projection(L, XYZ)[2][i])
                                        for i in range(5)]).reshape(10, 15), XYZ.ravel())


def test_noise_free_batch_recovers_the_camera_to_1e10():
    xy, XYZ, (f, x0, y0, b1, b2, R, center) = simulate(300)
    result = dlt(xy, XYZ)
    assert result.L.shape == (300, 11) and result.converged.all()
    d = result.decompose()
    for got, want, scale in ((d.f, f, f), (d.x0, x0, f), (d.y0, y0, f), (d.b1, b1, 1), (d.b2, b2, 1)):
        assert np.abs((got - want) / scale).max() < 1e-10
    assert np.abs(d.R - R).max() < 1e-10
    distance = np.linalg.norm(XYZ - center[:, None], axis=-1).mean(axis=1)
    assert (np.abs(d.center - center).max(axis=1) / distance).max() < 1e-10
    assert np.abs(linear_dlt(xy, XYZ) - result.L).max() / np.abs(result.L).max() < 1e-9
    assert np.abs(result.project(XYZ) - xy).max() < 1e-9


def test_single_problem_and_the_brown_camera_reproduce_the_dlt():
    xy, XYZ, truth = simulate(1, n=8)
    result = dlt(xy[0], XYZ[0])
    assert result.L.shape == (11,) and np.ndim(result.sigma0) == 0 and result.residuals.shape == (8, 2)
    d = result.decompose()
    camera = d.camera()  # Camera(f, x0, y0, Brown(b1, b2)), DESIGN.md's photogrammetric convention
    rays = camera.image_vectors(xy[0])
    u = (XYZ[0] - d.center) @ d.R  # R^T (X - C), row-wise
    np.testing.assert_allclose(rays[:, :2] / -rays[:, 2:], u[:, :2] / -u[:, 2:], atol=1e-12)
    batch = dlt(xy, XYZ)
    np.testing.assert_allclose(batch.L[0], result.L, rtol=1e-12, atol=1e-15)
    assert "L11" in result.summary() and "interior: f" in result.summary()


def test_refinement_equals_scipy_least_squares_and_lowers_the_cost():
    xy, XYZ, _ = simulate(1, n=15)
    noisy = xy[0] + RNG.normal(scale=0.01, size=xy[0].shape)
    sigma = RNG.uniform(0.005, 0.02, size=15)
    refined = dlt(noisy, XYZ[0], sigma=sigma, options=None)
    linear = dlt(noisy, XYZ[0], sigma=sigma, refine=False)
    reference = scipy.optimize.least_squares(
        lambda L: ((dlt_projection(L, XYZ[0])[0] - noisy) / sigma[:, None]).ravel(), linear.L,
        x_scale="jac", xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert np.abs(refined.L - reference.x).max() / np.abs(reference.x).max() < 1e-8
    assert refined.adjustment.vtpv < np.sum((linear.residuals / sigma[:, None]) ** 2)
    assert linear.adjustment is None and int(linear.iterations) == 0
    assert str(linear.termination) == "linear solution (not refined)"
    assert linear.termination_type is Termination.LINEAR and refined.termination_type is Termination.CONVERGED
    assert int(refined.adjustment.redundancy) == 30 - 11


def test_predicted_covariance_matches_the_scatter_of_400_trials():
    xy, XYZ, _ = simulate(1, n=10)
    sigma = 0.01
    trials = xy + np.random.default_rng(7).normal(scale=sigma, size=(400,) + xy.shape[1:])
    exact = dlt(xy[0], XYZ[0])
    result = dlt(trials, XYZ[0], sigma=sigma)  # one batched call
    dL = result.L - exact.L
    chi2 = np.einsum("ti,tij,tj->t", dL, np.linalg.inv(result.cofactor), dL)
    assert 0.9 < chi2.mean() / 11 < 1.1
    assert 0.9 < np.mean(result.sigma0**2) < 1.1
    model = DLTModel(trials, XYZ[0], np.full(trials.shape, 1 / sigma**2))
    l, A, p = model.linearize(result.L)
    gradient = np.einsum("tki,tk,tk->ti", A, p, l) / np.sqrt(np.einsum("tki,tk,tki->ti", A, p, A))
    assert np.abs(gradient).max() < 1e-8  # the normal equations hold at the estimate


@pytest.mark.parametrize("case, error, words", [
    ("coplanar", DegenerateGeometryError, "coplanar"),
    ("collinear", DegenerateGeometryError, "collinear"),
    ("five", InputError, "at least 6 points"),
    ("nan", InputError, "point 3"),
    ("plane_plus_one", DegenerateGeometryError, "do not determine"),
    ("origin", DegenerateGeometryError, "principal plane"),
    ("sides", DegenerateGeometryError, "both sides"),
    ("sigma", InputError, "sigma must be positive"),
    ("shape", InputError, "XYZ has 7"),
])
def test_bad_input_gets_one_clear_sentence(case, error, words):
    camera = Camera(100.0)
    XYZ = np.array([[0, 0, 0], [10, 0, 1], [0, 10, 2], [10, 10, 0], [5, 2, 8], [2, 7, 6], [8, 8, 9.0]])
    center = [5.0, 5.0, 40.0]
    kwargs = {}
    if case == "coplanar":
        XYZ[:, 2] = 0.0
    elif case == "collinear":
        XYZ = np.outer(np.arange(7.0), [1.0, 2.0, 0.5])
    elif case == "five":
        XYZ = XYZ[:5]
    elif case == "plane_plus_one":
        XYZ[:6, 2] = 0.0
    elif case == "origin":
        center = [5.0, 5.0, 0.0]
        XYZ[:, 2] -= 30.0
    elif case == "sides":
        center = [5.0, 5.0, 4.0]
    elif case == "sigma":
        kwargs["sigma"] = -1.0
    xy = camera.project(np.eye(3), center, XYZ)
    if case == "nan":
        xy[3, 1] = np.nan
    if case == "shape":
        xy = xy[:6]
    with pytest.raises(error, match=words) as info:
        dlt(xy, XYZ, **kwargs)
    assert "\n" not in str(info.value)


def test_bad_problem_of_a_batch_is_named():
    xy, XYZ, _ = simulate(3, n=7)
    XYZ[2, :, 2] = XYZ[2, 0, 2]
    XYZ[2, :, :2] = RNG.normal(size=(7, 2))
    with pytest.raises(DegenerateGeometryError, match="in problem 2"):
        dlt(xy, XYZ)
    xy[1, 4, 0] = np.inf
    with pytest.raises(InputError, match="point 4 in problem 1"):
        dlt(xy, XYZ)


def test_decompose_validates():
    with pytest.raises(InputError, match="shape"):
        decompose(np.zeros(10))
    with pytest.raises(DegenerateGeometryError, match="singular"):
        decompose(np.zeros(11))
    with pytest.raises(InputError, match="single decomposition"):
        decompose(np.tile(np.r_[1.0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0.01], (2, 1))).camera()
    assert isinstance(Brown(b1=0.1), Brown)
