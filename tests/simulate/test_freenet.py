"""Okamoto's simulation (issue 3): truth, rank defects, statistics against the scatter over seeds, Table 2's JSON."""
import json

import numpy as np
import pytest
import scipy.linalg

from closerange.bundle import Control, DLTCameras, MetricCameras, Options, general_bundle, solve
from closerange.bundle import datum
from closerange.exceptions import InputError
from closerange.orient.dlt import decompose
from closerange.simulate.freenet import CONTROL, PAPER, freenet, rank_defect, study

NET = freenet()
WELL = np.array([0, 4, 20, 24, 12, 2])  # six points spread over the block: a datum that converges in ~300 steps


def _parameter_error(L, L_true, obs):
    """Largest image displacement (relative to the image size) caused by the error of one DLT parameter."""
    _, J, _ = DLTCameras().project(L_true[obs.camera], NET.points[obs.point])
    effect = np.abs(L - L_true)[..., obs.camera, :] * np.abs(J).max(axis=1)
    return effect.max() / np.abs(obs.xy).max()


def test_noise_free_every_converged_solution_is_the_truth():
    obs = NET.observations(NET.image_points(True, 0.0), 0.005)
    L_true = NET.dlt(True)
    scale = np.abs(NET.points).max()
    for case in ("A", "B", "well"):
        index = WELL if case == "well" else np.array(CONTROL[case])
        truth = NET.points[index]
        particular = general_bundle(obs, Control(index, truth))
        contaminated = general_bundle(obs, Control(index, truth + NET.contamination(3)[index]))
        start = contaminated.points.copy()
        start[index] = truth
        limit = solve(DLTCameras(), contaminated.cameras, start, obs, datum=datum.projective(points=tuple(index)))
        solutions = [particular, limit]
        if case == "well":  # the paper's iteration, where it converges in reasonable time
            solutions.append(general_bundle(obs, Control(index, truth, mode="reset"),
                                            start=(contaminated.cameras, contaminated.points),
                                            datum=datum.projective(), options=Options(max_iterations=500)))
        for result in solutions:
            assert np.abs(result.points - NET.points).max() < 1e-8 * scale
            assert _parameter_error(result.cameras, L_true, obs) < 1e-8
    metric_obs = NET.observations(NET.image_points(False, 0.0) - NET.shift()[:, None, :], 0.005)
    L = general_bundle(NET.observations(NET.image_points(False, 0.0), 0.005), Control(WELL, NET.points[WELL])).cameras
    d = decompose(L)
    start = NET.points + NET.contamination(4)
    start[WELL] = NET.points[WELL]
    metric = solve(MetricCameras(NET.camera), MetricCameras.state(d.R, d.center), start, metric_obs,
                   datum=datum.similarity(points=tuple(WELL)))
    assert np.abs(metric.points - NET.points).max() < 1e-8 * scale
    assert np.abs(metric.cameras[:, 3:].reshape(3, 3, 3) - NET.R).max() < 1e-10
    assert np.abs(metric.cameras[:, :3] - NET.centers).max() < 1e-8 * scale


def test_rank_defects_are_15_and_7():
    obs = NET.observations(NET.image_points(True, 0.0), 1.0)
    assert rank_defect(DLTCameras(), NET.dlt(True), NET.points, obs) == 15
    state = MetricCameras.state(NET.R, NET.centers)
    metric_obs = NET.observations(NET.image_points(False, 0.0) - NET.shift()[:, None, :], 1.0)
    assert rank_defect(MetricCameras(NET.camera), state, NET.points, metric_obs) == 7


@pytest.mark.parametrize("case", ["A", "B"])
def test_sigma0_and_internal_errors_agree_with_the_scatter_over_400_seeds(case):
    noise_mm, seeds = 0.005, 400
    obs = NET.observations(NET.image_points(True, 5.0, seed=11, trials=seeds), noise_mm)
    index = np.array(CONTROL[case])
    check = np.setdiff1d(np.arange(25), index)
    particular = general_bundle(obs, Control(index, NET.points[index]))  # one batched call
    inner = solve(DLTCameras(), particular.cameras, particular.points, obs, datum=datum.projective())
    for result in (particular, inner):
        assert 0.9 < np.mean(result.sigma0) < 1.1  # sigma given: sigma0 / noise
    errors = particular.points - NET.points
    predicted = np.sqrt(np.mean(np.diagonal(particular.point_cofactor, axis1=-2, axis2=-1)[:, check]))
    empirical = np.sqrt(np.mean(errors[:, check] ** 2))
    assert 0.85 < empirical / predicted < 1.15
    # the inner datum: errors S-transformed into it, against the inner-constraint covariance
    G = datum.projective_vectors(NET.dlt(True), NET.points)[1].reshape(75, 15)
    S = datum.s_transformation(G, np.ones(75))
    inner_errors = (errors.reshape(seeds, 75) @ S.T).reshape(seeds, 25, 3)
    predicted_inner = np.sqrt(np.mean(np.diagonal(inner.point_cofactor, axis1=-2, axis2=-1)[:, check]))
    assert 0.85 < np.sqrt(np.mean(inner_errors[:, check] ** 2)) / predicted_inner < 1.15
    assert predicted_inner < predicted  # the free network's internal error is the smaller
    if case == "A":  # five control points are a minimal datum: the free network is the particular solution
        assert np.abs(inner.points - particular.points).max() < 1e-6


def test_five_control_points_leave_one_weak_datum_motion_six_do_not():
    """The summary's explanation: near-planar control, 10 planimetric equations for 11 parameters."""
    G = datum.projective_vectors(NET.dlt(True), NET.points)[1].reshape(75, 15)
    whiten = np.linalg.inv(np.linalg.cholesky(G.T @ G))
    rng = np.random.default_rng(0)

    def ratio(index):  # smallest over second smallest share of a datum motion carried by the control points
        rows = (3 * np.asarray(index)[:, None] + np.arange(3)).ravel()
        share = np.linalg.eigvalsh(whiten @ G[rows].T @ G[rows] @ whiten.T)
        return share[0] / share[1] if share[1] > 1e-9 else 0.0  # 0: two or more motions not fixed at all

    five = [ratio(rng.choice(25, 5, replace=False)) for _ in range(500)] + [ratio(CONTROL["A"])]
    six = [ratio(rng.choice(25, 6, replace=False)) for _ in range(500)]
    assert np.percentile(five, 99) < 0.05 and ratio(CONTROL["A"]) < 0.05
    assert np.median(six) > 0.1 and ratio(WELL) > 0.1


def test_the_paper_iteration_converges_to_its_limit_at_the_predicted_rate():
    obs = NET.observations(NET.image_points(True, 5.0, seed=2, trials=3), 0.005)
    truth = NET.points[WELL]
    contaminated = general_bundle(obs, Control(WELL, truth + NET.contamination(2, 3)[:, WELL]))
    paper = general_bundle(obs, Control(WELL, truth, mode="reset"), start=(contaminated.cameras, contaminated.points),
                           datum=datum.projective(), options=Options(max_iterations=400, step_tolerance=1e-7))
    start = contaminated.points.copy()
    start[:, WELL] = truth
    limit = solve(DLTCameras(), contaminated.cameras, start, obs, datum=datum.projective(points=tuple(WELL)))
    check = np.setdiff1d(np.arange(25), WELL)
    # the same solution up to second order in the control misfit (~0.1 m), magnified by the weak datum
    assert np.abs(paper.points[:, check] - limit.points[:, check]).max() < 1e-3
    assert np.abs(limit.points[:, WELL] - truth).max() > 0.02  # a least-squares fit, not through the control
    G = datum.projective_vectors(NET.dlt(True), NET.points)[1].reshape(75, 15)
    rows = (3 * WELL[:, None] + np.arange(3)).ravel()
    rate = 1 - scipy.linalg.eigh(G[rows].T @ G[rows], G.T @ G, eigvals_only=True).min()
    steps = paper.history["step"][150:250]
    measured = np.exp(np.mean(np.log(steps[1:] / steps[:-1]), axis=0))
    np.testing.assert_allclose(measured, rate, atol=2e-3)


def test_study_gives_the_issue_json_and_the_paper_findings():
    result = study(seeds=40, iterations=30)
    s = json.loads(json.dumps(result.statistics()))
    assert set(s) >= {"cases", "rank_defect_general", "rank_defect_metric", "seeds"}
    assert (s["rank_defect_general"], s["rank_defect_metric"], s["seeds"]) == (15, 7, 40)
    for case in ("A", "B"):
        entry = s["cases"][case]
        for solution in ("particular", "free_network"):
            assert set(entry[solution]) >= {"sigma0_um", "internal_cm", "external_cm", "iterations"}
            assert 0.9 < entry[solution]["sigma0_um"] / PAPER["noise_um"] < 1.1
            paper = PAPER[case][solution]["sigma0_um"]  # explained by counting the fictitious observations
            assert 0.9 < entry[solution]["sigma0_fictitious_um"] / paper < 1.1
        assert entry["free_network"]["internal_cm"] < entry["particular"]["internal_cm"]
        d = entry["free_network"]["paper_iteration"]
        assert d["rate_predicted"] > 0.99 and d["converged"] == 0.0  # Okamoto: "converged very slowly"
        cmp = entry["metric_comparison"]
        assert cmp["deformed"]["general_15"]["external_cm"] < cmp["deformed"]["metric_7"]["external_cm"]
        assert cmp["undeformed"]["metric_7"]["external_cm"] < cmp["undeformed"]["general_15"]["external_cm"]
    A = s["cases"]["A"]
    assert A["free_network"]["external_cm"] == pytest.approx(A["particular"]["external_cm"], rel=1e-6)
    assert s["five_point_search"]["best"] == list(CONTROL["A"])
    text = result.summary()
    for words in ("2.9", "4.6", "8.2", "converged very slowly", "15 against 7", "53130"):
        assert words in text


def test_bad_arguments():
    with pytest.raises(InputError, match="seeds must be a positive integer"):
        study(seeds=0)
    with pytest.raises(InputError, match="iterations must be a positive integer"):
        study(seeds=1, iterations=0)
    with pytest.raises(InputError, match="noise must be a non-negative"):
        NET.image_points(noise_um=-1.0)
