"""The solver at scale: sparse against dense reduced systems, the compiled kernels against numpy, selection."""
import importlib.util
import sys

import numpy as np
import pytest

from closerange.bundle import Control, MetricNetwork, Observations, Options, metric_bundle, schur, solve_bal, solver
from closerange.bundle.metric import camera_from_vector
from closerange.exceptions import DatumDefectError, InputError
from closerange.io import bal
from tests.bundle import metric_network, synthetic_bal

synthetic = synthetic_bal()

PROBLEM = synthetic.synthetic_problem(10, 300, seed=4, noise_px=0.5)[0]


@pytest.mark.parametrize("cholmod", [True, False])
def test_sparse_solve_equals_dense_solve(cholmod, monkeypatch):
    if not cholmod:
        monkeypatch.setitem(sys.modules, "sksparse", None)  # scikit-sparse absent: the documented SuperLU
    dense = solve_bal(PROBLEM, options={"linear_solver": "dense"})
    sparse = solve_bal(PROBLEM, options={"linear_solver": "sparse"})
    assert "sparse" in sparse.adjustment.linear_solver and "dense" in dense.adjustment.linear_solver
    if not cholmod or not solver.sparse_cholesky_available():
        assert "SuperLU" in sparse.adjustment.linear_solver
    assert sparse.iterations == dense.iterations
    assert sparse.final_cost == pytest.approx(dense.final_cost, rel=1e-12)
    np.testing.assert_allclose(sparse.solution.points, dense.solution.points, rtol=1e-9, atol=1e-9)
    # a bordered system (inner constraints) and self-calibration, sparse against dense
    net = metric_network(m=6, n=25, seed=5, visibility=0.7)
    noise = np.random.default_rng(1).normal(scale=0.002, size=net["xy"].shape)
    obs = Observations(net["image"], net["point"], net["xy"] + noise, sigma=0.002)
    network = MetricNetwork(obs, net["image_camera"], (camera_from_vector(net["cameras"][0]),), free=("f", "k1"),
                            datum="inner-7")
    results = [metric_bundle(network, net["R"], net["centers"], net["points"],
                             Options(method="levenberg-marquardt", step_tolerance=1e-10, linear_solver=kind))
               for kind in ("dense", "sparse")]
    assert results[1].adjustment.linear_solver == "sparse LU (SuperLU)"
    np.testing.assert_allclose(results[1].points, results[0].points, rtol=0, atol=1e-10)
    np.testing.assert_allclose(results[1].cov, results[0].cov, rtol=1e-8, atol=1e-12 * np.abs(results[0].cov).max())


def _strip(m=100, n=600, seed=0):
    """A strip of m cameras looking down along the X axis; each point seen by the cameras within 3 m."""
    from closerange.io import bal

    rng = np.random.default_rng(seed)
    centers = np.c_[2.0 * np.arange(m), np.zeros(m), np.full(m, 10.0)]
    X = np.c_[rng.uniform(0, 2.0 * (m - 1), n), rng.uniform(-3, 3, n), rng.uniform(-4, 4, n)]
    camera, point = np.nonzero(np.abs(X[None, :, 0] - centers[:, None, 0]) < 3.0)
    keep = np.bincount(point, minlength=n)[point] >= 2
    camera, point = camera[keep], point[keep]
    P = X[point] - centers[camera]
    xy = 500.0 * (-P[:, :2] / P[:, 2:]) + rng.normal(scale=0.5, size=(len(point), 2))
    cameras = np.c_[rng.normal(scale=0.001, size=(m, 3)), -centers, np.full(m, 500.0), np.zeros((m, 2))]
    return bal.BALProblem(camera, point, xy, cameras, X + rng.normal(scale=0.01, size=X.shape))


def test_automatic_choice_of_the_linear_solver():
    assert solve_bal(PROBLEM).adjustment.linear_solver == "dense Cholesky"  # small: dense
    strip = _strip()
    # 900 unknowns, a banded reduced system: sparse (five steps: the strip's f and depth are weak)
    auto = solve_bal(strip, options={"dense_limit": 100, "max_iterations": 5})
    dense = solve_bal(strip, options={"linear_solver": "dense", "max_iterations": 5})
    assert auto.adjustment.linear_solver.startswith("sparse") and dense.adjustment.linear_solver == "dense Cholesky"
    assert auto.final_cost == pytest.approx(dense.final_cost, rel=1e-10) and auto.iterations == dense.iterations
    with pytest.raises(InputError, match="linear_solver must be one of"):
        Options(linear_solver="qr")
    with pytest.raises(InputError, match="solves one problem at a time"):
        net = metric_network(m=4, n=12, seed=1)
        obs = Observations(net["image"], net["point"], np.stack([net["xy"]] * 2))
        metric_bundle(MetricNetwork(obs, net["image_camera"], (camera_from_vector(net["cameras"][0]),),
                                    control=Control(np.arange(3), net["points"][:3])), net["R"], net["centers"],
                      net["points"], {"linear_solver": "sparse"})


@pytest.mark.parametrize("linear_solver", ["dense", "sparse"])
def test_numba_kernel_gives_the_numbers_of_the_numpy_path(linear_solver):
    """The compiled kernels (the Jacobians, the normal-equation blocks, the reduction through contiguous blocks,
    the back-substitution's coupling; on the sparse path the pair products) against the numpy path on a BAL
    problem: the same iterations, costs at every iteration, cameras and points."""
    numpy_run = solve_bal(PROBLEM, options={"kernel": "numpy", "linear_solver": linear_solver})
    assert numpy_run.converged
    numba_run = solve_bal(PROBLEM, options={"kernel": "numba", "linear_solver": linear_solver})
    assert numba_run.iterations == numpy_run.iterations
    np.testing.assert_allclose(numba_run.adjustment.history["cost"], numpy_run.adjustment.history["cost"], rtol=1e-12)
    assert numba_run.final_cost == pytest.approx(numpy_run.final_cost, rel=1e-13)
    for a, b in ((numba_run.solution.points, numpy_run.solution.points),
                 (numba_run.solution.cameras, numpy_run.solution.cameras)):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-10)


def test_an_undetermined_point_is_named_by_either_path():
    """Gauss-Newton (undamped) on a BAL problem with a point seen by two cameras at the same pose, along one
    ray: its 3 x 3 block is singular, and both paths name it."""
    start, _ = synthetic.synthetic_problem(6, 60, seed=5, noise_px=0.0)
    cameras = start.cameras.copy()
    cameras[1] = cameras[0]
    p = 17
    keep = start.point_index != p
    camera = np.r_[start.camera_index[keep], 0, 1]
    point = np.r_[start.point_index[keep], p, p]
    zero = bal.BALProblem(camera, point, np.zeros((len(camera), 2)), cameras, start.points)
    predicted = bal.reprojection_residuals(zero)  # the exact projections
    problem = bal.BALProblem(camera, point, predicted, cameras, start.points + 0.01)  # a start off the optimum
    for kernel in ("numpy", "numba"):
        with pytest.raises(DatumDefectError, match=f"coordinates of point {p} are not determined"):
            solve_bal(problem, options={"method": "gauss-newton", "kernel": kernel})


@pytest.mark.parametrize("case", ["weighted control and self-calibration", "inner-7 and scale bars",
                                  "minimal constraints"])
def test_the_compiled_kernels_give_the_metric_bundles_of_the_numpy_path(case):
    """Metric bundles (columns shared by images, held points, partly fixed points, borders, outer observations)
    solved with either path: the same iterations, points, cofactors and sigma0. (A robust loss changes only
    the weights, which both paths take from the same code; its linear convergence near the end would make the
    iteration count a matter of rounding.)"""
    from closerange.bundle.auxiliary import Distances

    net = metric_network(m=6, n=30, seed=7, visibility=0.8)
    xy = net["xy"] + np.random.default_rng(3).normal(scale=0.002, size=net["xy"].shape)
    obs = Observations(net["image"], net["point"], xy, sigma=0.002)
    camera = (camera_from_vector(net["cameras"][0]),)
    if case.startswith("weighted"):
        network = MetricNetwork(obs, net["image_camera"], camera, free=("f", "x0", "y0", "k1"),
                                control=Control(np.arange(5), net["points"][:5], mode="weighted", sigma=0.01))
        options = {"method": "levenberg-marquardt"}
    elif case.startswith("inner"):
        bars = np.array([[0, 1], [2, 3]])
        lengths = np.linalg.norm(net["points"][bars[:, 0]] - net["points"][bars[:, 1]], axis=1)
        network = MetricNetwork(obs, net["image_camera"], camera, free=("f",), datum="inner-7",
                                distances=Distances(bars, lengths, np.full(2, 0.001)))
        options = {}
    else:
        axes = np.array([[1, 1, 1], [1, 1, 1], [0, 0, 1]], dtype=bool)
        network = MetricNetwork(obs, net["image_camera"], camera, datum="minimal",
                                control=Control(np.arange(3), net["points"][:3], axes=axes))
        options = {"method": "levenberg-marquardt"}
    runs = [metric_bundle(network, net["R"], net["centers"], net["points"] + 0.01, {**options, "kernel": kernel})
            for kernel in ("numpy", "numba")]
    slow, fast = (r.adjustment for r in runs)
    assert fast.converged and fast.iterations == slow.iterations
    np.testing.assert_allclose(fast.points, slow.points, rtol=0, atol=1e-10)
    np.testing.assert_allclose(fast.sigma0, slow.sigma0, rtol=1e-10)
    np.testing.assert_allclose(runs[1].cov, runs[0].cov, rtol=0, atol=1e-8 * np.abs(runs[0].cov).max())


@pytest.mark.parametrize("cameras", [20, 48])
def test_the_dense_cholesky_solve_against_the_sparse_lu(cameras):
    """The dense Cholesky solve of the reduced system (numpy's below SCIPY_CHOLESKY_FROM unknowns: 20 cameras,
    180; scipy's in place above: 48 cameras, 432) against SuperLU on the sparse path: the same iterations,
    costs and points."""
    assert (9 * cameras >= schur.SCIPY_CHOLESKY_FROM) == (cameras == 48)
    start = synthetic.synthetic_problem(cameras, 400, seed=6, noise_px=0.5)[0]
    dense, sparse = (solve_bal(start, options={"linear_solver": kind}) for kind in ("dense", "sparse"))
    assert dense.adjustment.linear_solver == "dense Cholesky" and "sparse" in sparse.adjustment.linear_solver
    assert dense.iterations == sparse.iterations
    assert dense.final_cost == pytest.approx(sparse.final_cost, rel=1e-12)
    np.testing.assert_allclose(dense.solution.points, sparse.solution.points, rtol=1e-9, atol=1e-9)


def test_the_automatic_kernel_choice():
    """kernel='auto': the compiled kernels on a single problem where numba is installed; 'numpy' and batches:
    numpy."""
    assert schur.use_compiled("auto", 1)  # numba is in the test extra
    assert not schur.use_compiled("numpy", 1)
    assert not schur.use_compiled("numba", 2) and not schur.use_compiled("auto", 3)


def test_without_numba_the_numpy_path_runs_and_kernel_numba_is_one_sentence(monkeypatch):
    """numba absent (find_spec finds nothing): 'auto' takes the numpy path with its numbers, 'numba' is refused."""
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "numba" else real(name, *a))
    assert not schur.use_compiled("auto", 1)
    with pytest.raises(InputError, match="needs numba installed"):
        solve_bal(PROBLEM, options={"kernel": "numba"})
    auto = solve_bal(PROBLEM, options={"kernel": "auto"})
    monkeypatch.undo()
    numpy_run = solve_bal(PROBLEM, options={"kernel": "numpy"})
    assert auto.iterations == numpy_run.iterations and auto.final_cost == numpy_run.final_cost
