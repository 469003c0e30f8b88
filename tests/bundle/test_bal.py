"""Snavely's camera (BAL) in the bundle: Jacobians, Ceres' cost convention, convergence from far starts."""
import json

import numpy as np
import pytest
from helpers import assert_jacobian

from closerange import absolute_orientation, lsq
from closerange.bundle import solve_bal
from closerange.bundle.bal import BAL_OPTIONS, SnavelyModel
from closerange.exceptions import InputError
from closerange.io import bal
from tests.bundle import synthetic_bal

synthetic = synthetic_bal()


def _state(problem):
    R = bal.rotation_from_rotvec(problem.cameras[:, :3])[None]
    return R, problem.cameras[None, :, 3:6], problem.cameras[None, :, 6:9]


def test_snavely_residuals_are_bals_and_the_jacobians_are_exact():
    start, _ = synthetic.synthetic_problem(3, 20, seed=1)
    problem = bal.BALProblem(start.camera_index, start.point_index, start.xy,
                             start.cameras + [0, 0, 0, 0, 0, 0, 0, 0.05, -0.01], start.points)
    model = SnavelyModel(problem.camera_index, problem.xy[None], problem.n_cameras)
    state = _state(problem)
    X = problem.points[problem.point_index][None]
    np.testing.assert_allclose(model.residuals(state, X, jacobians=False)[0], bal.reprojection_residuals(problem),
                               rtol=1e-12, atol=1e-9)
    o = np.flatnonzero(problem.camera_index == 1)[:4]  # four observations of camera 1
    sub = SnavelyModel(np.zeros(4, int), problem.xy[o][None], 1)
    one = tuple(a[:, 1:2] for a in state)
    assert_jacobian(lambda d: sub.residuals(sub.retract(one, d[None]), X[:, o], jacobians=False).ravel(),
                    lambda d: sub.residuals(sub.retract(one, d[None]), X[:, o])[1][0].reshape(8, 9), np.zeros(9))
    assert_jacobian(lambda x: sub.residuals(one, x.reshape(1, 4, 3), jacobians=False).ravel(),
                    lambda x: np.stack([np.kron(np.eye(4)[i], sub.residuals(one, x.reshape(1, 4, 3))[2][0, i])
                                        for i in range(4)]).reshape(8, 12), X[0, o].ravel())


def test_the_compiled_snavely_residuals_and_jacobians_are_the_numpy_ones():
    start, _ = synthetic.synthetic_problem(6, 80, seed=2)
    problem = bal.BALProblem(start.camera_index, start.point_index, start.xy,
                             start.cameras + [0, 0, 0, 0, 0, 0, 0, 0.05, -0.01], start.points)
    state, X = _state(problem), problem.points[problem.point_index][None]
    plain, fast = (SnavelyModel(problem.camera_index, problem.xy[None], problem.n_cameras, kernel=c)
                   for c in ("numpy", "numba"))
    assert fast.compiled is not None and plain.compiled is None
    np.testing.assert_allclose(fast.residuals(state, X, jacobians=False), plain.residuals(state, X, jacobians=False),
                               rtol=1e-13, atol=1e-10)
    for a, b in zip(fast.residuals(state, X), plain.residuals(state, X)):
        assert a.shape == b.shape
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-13 * np.abs(b).max())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noise_free_bal_problems_converge_to_the_truth_from_far_starts(seed):
    perturb = synthetic.Perturbation(rotation_deg=30.0, position=0.1, focal=0.05, distortion=1.0)
    start, truth = synthetic.synthetic_problem(12, 400, seed=seed, noise_px=0.0, perturb=perturb)
    result = solve_bal(start, options={"function_tolerance": 0.0, "parameter_tolerance": 0.0,
                                       "gradient_tolerance": 0.0, "step_tolerance": 1e-10, "max_iterations": 200})
    assert result.converged and result.final_cost < 1e-18 * result.initial_cost
    # the truth up to the gauge (a similarity of the scene); f, k1, k2 are invariant
    similarity = absolute_orientation(result.solution.points, truth.points)
    assert np.abs(similarity.transform(result.solution.points) - truth.points).max() < 1e-9 * 10.0
    np.testing.assert_allclose(result.solution.cameras[:, 6:], truth.cameras[:, 6:], rtol=1e-9,
                               atol=1e-9 * np.abs(truth.cameras[:, 7:]).max())


def test_costs_follow_ceres_convention_and_the_report_is_serialisable():
    start, truth = synthetic.synthetic_problem(8, 300, seed=3, noise_px=0.5)
    seen = []
    result = solve_bal(start, progress=seen.append)
    assert [s["iteration"] for s in seen] == list(range(1, result.iterations + 1))
    np.testing.assert_allclose([float(s["cost"][0]) for s in seen], np.asarray(result.adjustment.history["cost"][:-1])
                               .ravel() / 2.0, rtol=1e-12)
    assert result.initial_cost == pytest.approx(bal.cost(start), rel=1e-12)
    assert result.final_cost == pytest.approx(bal.cost(result.solution), rel=1e-12)
    # noisy: the optimum is below the truth's cost (the noise floor), by about the unknowns' share
    floor = bal.cost(truth)
    unknowns = 9 * 8 + 3 * 300 - 7
    expected = floor * (1 - unknowns / (2 * start.observations))
    assert 0.8 * expected < result.final_cost < floor
    assert result.converged and "|dF| / F" in result.termination
    assert result.termination_type is lsq.Termination.CONVERGED
    assert (result.cameras, result.points, result.observations) == (8, 300, start.observations)
    s = json.loads(json.dumps(result.statistics()))
    assert s["final_cost"] == result.final_cost and len(s["cost_history"]) == s["iterations"] + 1
    text = result.summary()
    for words in ("cost_change", "|gradient|", "tr_ratio", "iter_time", "final cost", "termination"):
        assert words in text
    with pytest.raises(InputError, match="must be a closerange.io.bal.BALProblem"):
        solve_bal(truth.cameras)
    with pytest.raises(InputError, match="unknown bundle option 'tolerance'"):
        solve_bal(start, options={"tolerance": 1e-3})
    with pytest.raises(InputError, match="threads must be a positive integer"):
        solve_bal(start, threads=0)
    assert BAL_OPTIONS.function_tolerance == 1e-6 and not BAL_OPTIONS.covariance
