"""closerange measure --free-network: the board's points as tie points scaled by bars, then closerange adjust, on
rendered photographs whose board is known exactly (closerange.simulate.photographs)."""
import dataclasses
import json

import numpy as np
import pytest
from scipy.stats import norm
from typer.testing import CliRunner

from closerange.apps.boards import BAR_RELATIVE_SIGMA, bar_pairs
from closerange.apps.measure import measure, parse_target
from closerange.bundle.problem import Options
from closerange.cli import app
from closerange.exceptions import InputError
from closerange.io.project import load_project
from closerange.pipeline import adjust_project

from .conftest import PIXEL_SIZE, TARGET

CALIBRATED = "f,x0,y0,k1,k2,p1,p2"  # the rendered camera's model (k3, b1, b2 are 0 in the truth)
ALPHA = 0.05


@pytest.fixture(scope="module")
def measured(rendered):
    return measure(rendered.paths, TARGET, pixel_size=PIXEL_SIZE, focal=4.0)


def _free_network_through_the_cli(rendered, folder, *options):
    runner = CliRunner()
    measured = runner.invoke(app, ["measure", *map(str, rendered.paths), str(folder / "P"), "--target", TARGET,
                                   "--pixel-size", repr(PIXEL_SIZE), "--focal", "4", "--calibrate", CALIBRATED,
                                   "--free-network", *options])
    assert measured.exit_code == 0, measured.output
    adjusted = runner.invoke(app, ["adjust", str(folder / "P"), "--out", str(folder / "R")])
    assert adjusted.exit_code == 0, adjusted.output
    return measured.output, json.loads((folder / "R" / "result.json").read_text())


def _distance_errors(ids, XYZ, cov_of_pair, target):
    """(errors, predicted sd) of the distances between every two of ``ids`` (adjusted ``XYZ``), against the board."""
    board_ids, board = target.object_points()
    truth = board[[list(board_ids).index(p) for p in ids]]
    i, j = np.triu_indices(len(ids), 1)
    d = XYZ[i] - XYZ[j]
    length = np.linalg.norm(d, axis=1)
    u = d / length[:, None]
    return length - np.linalg.norm(truth[i] - truth[j], axis=1), cov_of_pair(i, j, u)


def test_free_network_of_a_board_gives_its_distances_within_their_precision(rendered, tmp_path):
    """``measure --free-network`` and ``adjust`` as a user runs them (self-calibration, data snooping): no
    approximate values, the board's two diagonals as bars; every distance between two points that are not bar
    ends agrees with the board within its predicted precision, and the bars hold their given lengths."""
    output, result = _free_network_through_the_cli(rendered, tmp_path)
    project = load_project(tmp_path / "P")
    assert project.datum.kind == "inner-7" and set(project.object_points.role) == {"tie"}
    assert np.isnan(project.object_points.XYZ).all()
    bars = project.distances
    assert "free network, datum inner-7, scale bars (distances.csv): " in output
    target = parse_target(TARGET)
    ids, XYZ = target.object_points()
    seen = np.unique(project.image_points.point, return_counts=True)
    twice = seen[0][seen[1] >= 2]
    ends = [list(ids).index(p) for p in np.r_[bars.point1, bars.point2]]
    # the bars are the board's two diagonals among the points seen twice: the longest pair, and the longest across
    known = XYZ[[list(ids).index(p) for p in twice]]
    longest = np.max(np.linalg.norm(known[:, None] - known[None], axis=-1))
    np.testing.assert_allclose(bars.distance, np.linalg.norm(XYZ[ends[:2]] - XYZ[ends[2:]], axis=1), rtol=1e-15)
    assert bars.distance[0] == pytest.approx(longest, rel=1e-15) and len(set(ends)) == 4
    np.testing.assert_allclose(bars.sigma, BAR_RELATIVE_SIGMA * bars.distance, rtol=1e-12)
    assert result["run"]["status"] == "ok" and len(result["images"]) == len(rendered.paths)
    # the scale: each bar's adjusted length equals the given one within the precision the bars were given
    for bar in result["distances"]:
        assert abs(bar["adjusted"] - bar["distance"]) < 3 * bar["sigma"] and abs(bar["w"]) < 3
    # the distances between points that are not bar ends, each within 3 predicted sd of result.json's points by
    # Cauchy-Schwarz (an upper bound of a distance's sd: |u|.(sd1 + sd2), u the unit vector along it); measured:
    # 861 distances, the largest error 1.6 bounds
    points = {p["point"]: p for p in result["points"] if p["point"] not in set(bars.point1) | set(bars.point2)}
    inner = sorted(points)
    std = np.array([points[p]["std"] for p in inner])
    errors, bound = _distance_errors(inner, np.array([points[p]["XYZ"] for p in inner]),
                                     lambda i, j, u: (np.abs(u) * (std[i] + std[j])).sum(axis=1), target)
    assert len(errors) >= 40 * 39 // 2 and (np.abs(errors) < 3 * bound).all(), np.max(np.abs(errors) / bound)


def test_free_network_distances_agree_with_their_full_covariance(measured, tmp_path):
    """The same project adjusted through the API with the points' full covariance: the distances between points
    that are not bar ends against the board, each distance's sd from the covariance of its two points. Every one
    within the family-wise (Sidak, 5 %) critical value, which holds whatever their correlations; their RMS in sd
    near 1 (measured: 861 distances, RMS 0.99, largest 3.85 sd where the critical value is 4.0)."""
    from closerange.apps.measure import write_measurement

    project = load_project(write_measurement(measured, tmp_path / "P", CALIBRATED.split(","), free_network=True))
    result = adjust_project(project, Options(method="levenberg-marquardt", step_tolerance=1e-8,
                                             precision_tolerance=1e-3, full_point_covariance=True))
    b = result.bundle
    assert result.status == "ok"
    ends = set(project.distances.point1) | set(project.distances.point2)
    inner = np.array([k for k, p in enumerate(result.points) if p not in ends])
    cov = (b.sigma0 ** 2 * b.adjustment.point_cofactor_full).reshape(len(result.points), 3, len(result.points), 3)
    cov = cov[inner][:, :, inner]

    def sd(i, j, u):
        def quad(a, c):
            return np.einsum("ka,kab,kb->k", u, cov[a, :, c, :], u)
        return np.sqrt(quad(i, i) + quad(j, j) - 2 * quad(i, j))

    errors, sd = _distance_errors([result.points[k] for k in inner], b.points[inner], sd, parse_target(TARGET))
    z = errors / sd
    critical = norm.isf((1 - (1 - ALPHA) ** (1 / len(z))) / 2)
    assert len(z) >= 40 * 39 // 2 and np.abs(z).max() < critical, (np.abs(z).max(), critical)
    assert 0.8 < np.sqrt(np.mean(z ** 2)) < 1.25


def test_free_network_redundancy_against_the_control_datum(measured):
    """The same detections (no data snooping, so the same observations) with the board as fixed control and as a
    free network: the free network's n points add 3 n unknowns, its datum 6 conditions (a rigid motion: the bars
    give the scale), its b bars b observations, so r_free = r_control - 3 n + 6 + b. Fixed bars (--bar-sigma 0)
    count as weighted ones and hold their lengths to a hundredth of the weighted bars' precision."""
    runs = {}
    for name, free, sigma in (("control", False, None), ("free", True, None), ("fixed", True, 0.0)):
        project = measured.project(CALIBRATED.split(","), free_network=free, bar_sigma=sigma)
        project = dataclasses.replace(project, adjustment={**project.adjustment, "snooping": False})
        runs[name] = adjust_project(project).statistics()
    control, free, fixed = runs["control"].run, runs["free"].run, runs["fixed"].run
    n, b = len(runs["free"].points), len(runs["free"].distances)
    assert b == 2 and n == len(runs["control"].points) > 40
    assert free.observations == control.observations + b and free.unknowns == control.unknowns + 3 * n
    assert (control.conditions, free.conditions) == (0, 6)
    assert free.redundancy == control.redundancy - 3 * n + 6 + b == fixed.redundancy
    for weighted, held in zip(runs["free"].distances, runs["fixed"].distances):
        assert held.sigma is None and held.distance == weighted.distance
        assert abs(held.adjusted - held.distance) < 0.01 * weighted.sigma


def test_scale_bars_are_the_diagonals_of_the_known_points(rendered):
    """bar_pairs: a rectangle's two diagonals, one bar for points on a line; a pmgrid's bars join its marks (its
    other dots are only nominal); points measured in one image are no bar ends; bad --bar-sigma in one sentence."""
    XYZ = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [0, 1, 0], [1, 1, 0], [2, 1, 0]], float)
    assert bar_pairs(XYZ).tolist() == [[0, 5], [2, 3]]
    assert bar_pairs(XYZ[:3]).tolist() == [[0, 2]]
    target = parse_target("pmgrid:10x10:1/7")
    ids, XYZ = target.object_points()
    known = target.known(ids)
    assert sorted(ids[known]) == ["1001", "1002", "1003", "1004"]
    assert ids[known][bar_pairs(XYZ[known])].tolist() == [["1001", "1004"], ["1002", "1003"]]
    m = measure(rendered.paths[:2], TARGET, pixel_size=PIXEL_SIZE, focal=4.0)
    bars = m.scale_bars(0.05)
    once = set(m.detections[0].ids) ^ set(m.detections[1].ids)
    assert not once & set(np.r_[bars.point1, bars.point2]) and (bars.sigma == 0.05).all()
    with pytest.raises(InputError, match="--bar-sigma must be a length"):
        m.scale_bars(-1.0)
    result = CliRunner().invoke(app, ["measure", str(rendered.paths[0]), "P", "--target", TARGET, "--focal", "4",
                                      "--pixel-size", "0.005", "--bar-sigma", "0.1"])
    assert result.exit_code == 1 and "--bar-sigma is the standard deviation of the scale bars of --free-network" \
        in result.output


def _two_boards(folder, n, seed):
    """n views of two ChArUco boards of 6 x 5 squares of 15 mm (4X4 and 5X5 markers) side by side on one plane,
    rendered through the known camera; returns the paths and the truth of every point, ids as measure gives them."""
    from closerange.simulate.photographs import board_texture, board_views, render_plane

    from .conftest import SIZE, TRUTH, cv2

    textures, truth = [], {}
    for k, name in enumerate(TWO_BOARDS):
        target = parse_target(name)
        texture, origin = board_texture(target.board(), MM_PER_TEXEL, 10.0)
        offset = k * (texture.shape[1] * MM_PER_TEXEL + GAP)  # the board's corner in the scene, mm
        ids, XYZ = target.object_points()
        truth.update({f"{k + 1}:{p}": xyz + (offset, 0.0, 0.0) for p, xyz in zip(ids, XYZ)})
        textures += [texture, np.full((texture.shape[0], round(GAP / MM_PER_TEXEL)), 255, np.uint8)]
    texture = np.hstack(textures[:-1])
    R, C = board_views(n, (texture.shape[1] * MM_PER_TEXEL / 2 - 10.0, -37.5, 0.0), (380.0, 450.0), (15.0, 45.0),
                       seed=seed)
    paths = []
    for k in range(n):
        paths.append(folder / f"view{k:02d}.png")
        cv2.imwrite(str(paths[-1]), render_plane(texture, origin, MM_PER_TEXEL, TRUTH, R[k], C[k], SIZE, PIXEL_SIZE,
                                                 supersample=2, seed=(seed, k)))
    return paths, truth


TWO_BOARDS = ("charuco:6x5:15:11:4X4_50", "charuco:6x5:15:11:5X5_50")
MM_PER_TEXEL, GAP = 0.25, 30.0


def test_two_boards_in_one_scene_each_with_its_own_bars(tmp_path):
    """Two boards told apart by their markers (--target twice), neither's position known: each gets its own two
    diagonals as bars, and the free network ties them together: the distances between points of different boards
    (not bar ends) agree with the scene within 3 Cauchy-Schwarz sd (measured: 256 such distances, the largest error
    1.1 bounds)."""
    paths, truth = _two_boards(tmp_path, 8, seed=5)
    runner = CliRunner()
    measured = runner.invoke(app, ["measure", *map(str, paths), str(tmp_path / "P"), "--target", TWO_BOARDS[0],
                                   "--target", TWO_BOARDS[1], "--pixel-size", repr(PIXEL_SIZE), "--focal", "4",
                                   "--calibrate", CALIBRATED, "--free-network"])
    assert measured.exit_code == 0, measured.output
    bars = load_project(tmp_path / "P").distances
    assert [(a[0], b[0]) for a, b in zip(bars.point1, bars.point2)] == [("1", "1"), ("1", "1"), ("2", "2"), ("2", "2")]
    np.testing.assert_allclose(bars.distance, [np.linalg.norm(truth[a] - truth[b]) for a, b in
                                               zip(bars.point1, bars.point2)], rtol=1e-15)
    adjusted = runner.invoke(app, ["adjust", str(tmp_path / "P"), "--out", str(tmp_path / "R")])
    assert adjusted.exit_code == 0, adjusted.output
    result = json.loads((tmp_path / "R" / "result.json").read_text())
    assert len(result["images"]) == len(paths)
    for bar in result["distances"]:
        assert abs(bar["adjusted"] - bar["distance"]) < 3 * bar["sigma"]
    ends = set(bars.point1) | set(bars.point2)
    points = [p for p in result["points"] if p["point"] not in ends]
    XYZ, std = np.array([p["XYZ"] for p in points]), np.array([p["std"] for p in points])
    given = np.array([truth[p["point"]] for p in points])
    board = np.array([p["point"][0] for p in points])
    i, j = np.nonzero(board[:, None] < board[None, :])  # board 1 with board 2
    u = (XYZ[i] - XYZ[j]) / np.linalg.norm(XYZ[i] - XYZ[j], axis=1)[:, None]
    errors = np.linalg.norm(XYZ[i] - XYZ[j], axis=1) - np.linalg.norm(given[i] - given[j], axis=1)
    bound = (np.abs(u) * (std[i] + std[j])).sum(axis=1)
    assert len(errors) >= 200 and (np.abs(errors) < 3 * bound).all(), np.max(np.abs(errors) / bound)


def test_boards_that_cannot_be_told_apart_are_one_sentence(rendered):
    for targets, words in ((("charuco:6x5:15:11:4X4_50", "charuco:6x5:15:11:4X4_100"), "have ArUco markers alike"),
                           (("charuco:6x5:15:11:4X4_50", "chessboard:9x6:20"), "must be ChArUco or ArUco boards")):
        with pytest.raises(InputError, match=words):
            measure(rendered.paths[:1], targets, pixel_size=PIXEL_SIZE, focal=4.0)
    m = measure(rendered.paths[:2], [TARGET, "aruco:4x4:20:5:5X5_50"], pixel_size=PIXEL_SIZE, focal=4.0)
    assert all(p.startswith("1:") for d in m.found for p in d.ids)  # the ArUco board is not in these photographs
    with pytest.raises(InputError, match="give --free-network"):
        m.project()
    with pytest.raises(InputError, match="a calibration takes one board"):
        m.opencv_points()
