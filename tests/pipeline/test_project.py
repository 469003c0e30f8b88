"""closerange adjust: a whole project from files to results, with no approximate values."""
import dataclasses
import json
import subprocess
import sys

import numpy as np
import pytest

from closerange.io.project import DatumSpec, load_project, write_project
from closerange.report.results import RESULT_FILES
from closerange.pipeline import adjust_project
from closerange.simulate.freenet import freenet
from closerange.apps.house import study
from closerange.simulate.house import house
from closerange.simulate.network import ring_network


def _run(*args, cwd):
    return subprocess.run([sys.executable, "-m", "closerange", *args], cwd=cwd, capture_output=True, text=True)


def _truth(result, ids, points):
    index = [list(map(str, ids)).index(p) for p in result.points]
    return points[index]


def _with_xy(project, xy):
    return dataclasses.replace(project, image_points=dataclasses.replace(project.image_points, xy=xy))


@pytest.mark.parametrize("name", ["house", "freenet", "ring"])
def test_noise_free_simulations_come_back_to_the_truth(name):
    truth = {"house": house, "freenet": freenet, "ring": lambda: ring_network(images=16, points=100, seed=2)}[name]()
    project = truth.project(**({"noise_um": 0.0} if name == "freenet" else {"noise_mm": 0.0}))
    result = adjust_project(project)
    f = result.statistics().to_dict()
    ids = getattr(truth, "point_ids", range(25))
    np.testing.assert_allclose(result.bundle.points, _truth(result, ids, truth.points), rtol=0, atol=1e-9)
    np.testing.assert_allclose(result.bundle.centers, truth.centers, rtol=0, atol=1e-9)
    assert f["run"]["converged"] and f["failed_images"] == [] and max(f["check_rmse"]) < 1e-9
    expected = {"house": "strip chain", "freenet": "dlt", "ring": "resection"}[name]
    assert f["run"]["orientation"][0]["method"] == expected


def test_the_freenet_project_predicts_its_own_check_point_scatter():
    """Monte Carlo: 60 noise draws of Okamoto's case B as a self-calibrating metric project."""
    net = freenet()
    errors, variances = [], []
    for seed in range(60):  # a loop over trials, each a whole project
        result = adjust_project(net.project(seed=seed))
        check = [p for p in result.statistics().to_dict()["points"] if p["role"] == "check"]
        ids = [int(p["point"]) for p in check]
        errors.append(np.array([p["XYZ"] for p in check]) - net.points[ids])
        b = result.bundle
        index = [result.points.index(str(i)) for i in ids]
        variances.append(np.diagonal(b.point_cov[index], axis1=-2, axis2=-1) / float(b.sigma0) ** 2)  # a priori
    # the covariance is evaluated at each estimate: it varies by ~1 % between draws (self-calibration)
    assert np.ptp(np.sqrt(variances), axis=0).max() < 0.05 * np.sqrt(np.mean(variances, axis=0)).min() * 10
    empirical = np.sqrt(np.mean(np.square(errors), axis=0))  # (19, 3)
    ratio = empirical / np.sqrt(np.mean(variances, axis=0))
    pooled = np.sqrt(np.mean(ratio**2, axis=0))
    assert np.all((pooled > 0.9) & (pooled < 1.1)), pooled  # 60 x 19 draws per axis (correlated)
    assert np.all((ratio > 0.6) & (ratio < 1.45)), ratio.min()  # single coordinates: 60 draws each


def test_a_gross_error_is_flagged_alone_and_removed():
    net = ring_network(images=20, points=150, seed=8)
    clean = net.project(seed=3)
    xy = clean.image_points.xy.copy()
    xy[57, 0] += 20 * net.sigma_mm
    result = adjust_project(_with_xy(clean, xy))
    flagged = result.statistics().to_dict()["residuals"]["flagged"]
    table = clean.image_points
    assert [(f["image"], f["point"]) for f in flagged] == [(str(table.image[57]), str(table.point[57]))]
    assert abs(flagged[0]["v"][0] + 20 * net.sigma_mm) < 5 * net.sigma_mm  # the misclosure shows the error
    reference = adjust_project(clean)
    assert reference.statistics().to_dict()["residuals"]["flagged"] == []
    std = np.sqrt(np.diagonal(reference.bundle.point_cov, axis1=-2, axis2=-1))
    free = std > 0  # fixed control points have none
    # the clean solution within its predicted precision (one ray less moves its point by a fraction of its std)
    assert (np.abs(result.bundle.points - reference.bundle.points)[free] / std[free]).max() < 1.0


def test_a_corrupted_image_is_named_and_every_other_image_is_adjusted():
    net = ring_network(images=20, points=150, seed=9)
    project = net.project(seed=1)
    xy = project.image_points.xy.copy()
    bad = project.image_points.image == net.image_ids[4]
    xy[bad] = np.random.default_rng(2).uniform(-12, 12, (int(bad.sum()), 2))
    f = adjust_project(_with_xy(project, xy)).statistics().to_dict()
    assert [x["image"] for x in f["failed_images"]] == [net.image_ids[4]]
    assert len(f["images"]) == 19 and f["run"]["converged"]
    for image in f["images"]:
        j = net.image_ids.index(image["image"])
        assert np.all(np.abs(np.array(image["center"]) - net.centers[j]) < 5 * np.array(image["center_std"]))


@pytest.mark.parametrize("kind", ["minimal", "inner-7"])
def test_minimal_and_inner_datums_give_the_truth_without_noise_and_the_same_shape_with_it(kind):
    net = ring_network(images=16, points=100, seed=10)
    reference = adjust_project(net.project(seed=4))
    for noise in (0.0, None):
        project = dataclasses.replace(net.project(noise_mm=noise, seed=4), datum=DatumSpec(kind=kind))
        result = adjust_project(project)
        assert result.statistics().to_dict()["run"]["conditions"] == (7 if kind == "inner-7" else 0)
        if noise == 0.0:
            np.testing.assert_allclose(result.bundle.points, _truth(result, net.point_ids, net.points), atol=1e-9)
        else:  # the same images and points: the shape agrees with the control datum's to its precision
            X, Y = result.bundle.points, reference.bundle.points
            d = np.linalg.norm(X[:, None] - X[None], axis=-1) - np.linalg.norm(Y[:, None] - Y[None], axis=-1)
            std = np.sqrt(np.diagonal(reference.bundle.point_cov, axis1=-2, axis2=-1)).max()
            assert np.abs(d).max() < 6 * std


def test_inner_15_runs_the_general_bundle_in_the_dlt_parameters():
    net = freenet()
    exact = adjust_project(dataclasses.replace(net.project(noise_um=0.0), datum=DatumSpec(kind="inner-15")))
    f = exact.statistics().to_dict()
    assert f["run"]["conditions"] == 15 and f["run"]["redundancy"] == 2 * 75 - (3 * 11 + 3 * 25 - 15)
    assert [m["method"] for m in f["run"]["orientation"]] == ["dlt"] * 3
    np.testing.assert_allclose(exact.bundle.points, _truth(exact, range(25), net.points), rtol=0, atol=1e-8)
    np.testing.assert_allclose(exact.bundle.L, net.dlt(), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(exact.bundle.centers, net.centers, rtol=0, atol=1e-8)
    # with noise: the same sigma0 as the particular solution of the same measurements (datum-invariant)
    noisy = net.project(seed=2)
    free = adjust_project(dataclasses.replace(noisy, datum=DatumSpec(kind="inner-15"))).statistics().to_dict()["run"]
    fixed = adjust_project(noisy).statistics().to_dict()["run"]  # 6 fixed control points: 15 + 3 redundant coordinates
    assert free["redundancy"] == fixed["redundancy"] - 3
    v2 = [run["sigma0"] ** 2 * run["redundancy"] for run in (free, fixed)]
    assert v2[0] <= v2[1] * (1 + 1e-9)  # fixing 3 more coordinates can only add to v^T P v


def test_simulate_then_adjust_writes_every_result_and_matches_the_demo(tmp_path):
    out = _run("simulate", "house", "H", "--seed", "4", cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    before = {p.name: p.read_bytes() for p in (tmp_path / "H").iterdir()}
    out = _run("adjust", "H", "--out", "R", cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    assert sorted(p.name for p in (tmp_path / "R").iterdir()) == sorted(RESULT_FILES)
    assert before == {p.name: p.read_bytes() for p in (tmp_path / "H").iterdir()}  # inputs untouched
    f = json.loads((tmp_path / "R" / "result.json").read_text())
    demo = study(noise_mm=0.1, seed=4)
    np.testing.assert_allclose(1e3 * np.array(f["check_rmse"]), demo.bundle_check_rmse_mm, rtol=1e-9)
    assert len(f["images"]) == 4 and len(f["points"]) == 25 and len(f["check_points"]) == 22
    points = (tmp_path / "R" / "points.csv").read_text().splitlines()
    assert points[0] == "point,role,X,Y,Z,sX,sY,sZ,rays,dX,dY,dZ" and len(points) == 26
    assert "report.html" in out.stdout


def test_an_omega_phi_kappa_project_writes_omega_phi_kappa(tmp_path):
    """result.json, images.csv and report.html name the angles omega, phi, kappa in that order, with the values of
    DESIGN.md's R = Romega Rphi' Rkappa read off the house's true matrices by hand."""
    from closerange.report.results import write_results

    h = house()
    project = dataclasses.replace(h.project(noise_mm=0.0), angle_convention="omega-phi-kappa")
    write_results(adjust_project(project).statistics().to_dict(), tmp_path)
    R = h.R  # first row (cos phi cos kappa, -cos phi sin kappa, sin phi); last column (., -sin omega cos phi, .)
    truth = np.degrees(np.stack([np.arctan2(-R[:, 1, 2], R[:, 2, 2]), np.arcsin(R[:, 0, 2]),
                                 np.arctan2(-R[:, 0, 1], R[:, 0, 0])], axis=-1))
    np.testing.assert_allclose(truth[0], [0.0, 30.0, 0.0], atol=1e-12)  # Lu Jue's image 1: phi = -30 in his convention
    f = json.loads((tmp_path / "result.json").read_text())
    assert f["angles"] == {"convention": "omega-phi-kappa", "unit": "deg", "names": ["omega", "phi", "kappa"]}
    np.testing.assert_allclose([i["angles"] for i in f["images"]], truth, rtol=0, atol=1e-9)
    rows = (tmp_path / "images.csv").read_text().splitlines()
    header = rows[0].split(",")
    assert header[8:14] == ["omega", "phi", "kappa", "somega", "sphi", "skappa"]
    np.testing.assert_allclose([[float(v) for v in r.split(",")[8:11]] for r in rows[1:]], truth, rtol=0, atol=1e-9)
    report = (tmp_path / "report.html").read_text()
    assert report.index("omega (deg)") < report.index("phi (deg)") < report.index("kappa (deg)")


def test_a_project_round_trip_through_files_gives_the_same_adjustment(tmp_path):
    project = ring_network(images=12, points=80, seed=11).project(seed=5)
    loaded = load_project(write_project(project, tmp_path / "P"))
    a, b = adjust_project(project), adjust_project(loaded)
    np.testing.assert_array_equal(a.bundle.points, b.bundle.points)
    assert a.statistics().to_dict()["run"]["sigma0"] == b.statistics().to_dict()["run"]["sigma0"]


def test_bad_projects_exit_with_one_sentence_and_write_nothing(tmp_path):
    out = _run("adjust", "missing", "--out", "R", cwd=tmp_path)
    assert out.returncode == 1 and "missing" in out.stdout and "Traceback" not in out.stdout + out.stderr
    assert not (tmp_path / "R").exists()


def test_an_interrupted_run_leaves_no_result_file(tmp_path, monkeypatch):
    import closerange.report.html as html
    from closerange.report.results import write_results

    f = adjust_project(ring_network(images=12, points=80, seed=12).project()).statistics().to_dict()

    def broken(figures):
        raise KeyboardInterrupt

    monkeypatch.setattr(html, "render_html", broken)
    with pytest.raises(KeyboardInterrupt):
        write_results(f, tmp_path / "R")
    assert not (tmp_path / "R").exists() or not any((tmp_path / "R").iterdir())


def test_the_50_image_ring_is_adjusted_in_seconds_and_its_report_shows_every_image_and_point(tmp_path):
    assert _run("simulate", "ring", "G", cwd=tmp_path).returncode == 0
    out = _run("adjust", "G", "--out", "R", cwd=tmp_path)
    assert out.returncode == 0, out.stdout + out.stderr
    f = json.loads((tmp_path / "R" / "result.json").read_text())
    assert len(f["images"]) == 50 and f["failed_images"] == [] and f["run"]["converged"]
    assert f["run"]["time_s"] < 30  # the bundle (typically 1-2 s here; the whole command ~5 s)
    html = (tmp_path / "R" / "report.html").read_text()
    assert all(f">{image['image']}<" in html for image in f["images"])
    assert all(f">{p['point']}<" in html for p in f["points"])


def _without_times(statistics):
    figures = statistics.to_dict()
    run = {k: v for k, v in figures["run"].items() if k != "time_s"}
    return json.dumps({**figures, "run": run}, sort_keys=True)


def test_many_projects_on_two_dask_workers_equal_the_serial_run():
    from closerange.pipeline import adjust_projects

    epochs = [ring_network(images=12, points=80, seed=13).project(seed=k) for k in range(3)]
    serial = adjust_projects(epochs)
    parallel = adjust_projects(epochs, workers=2)
    assert all(reason is None for _, reason in serial + parallel)
    assert [_without_times(f) for f, _ in serial] == [_without_times(f) for f, _ in parallel]


def test_adjust_of_several_projects_names_the_one_that_fails_and_writes_the_others(tmp_path):
    for name, seed in (("E1", 1), ("E2", 2)):
        assert _run("simulate", "ring", name, "--images", "12", "--seed", str(seed), cwd=tmp_path).returncode == 0
    # E2: every image sees too few points for an orientation
    rows = (tmp_path / "E2" / "image_points.csv").read_text().splitlines()
    keep = [rows[0]] + [r for r in rows[1:] if int(r.split(",")[1]) <= 3]
    (tmp_path / "E2" / "image_points.csv").write_text("\n".join(keep) + "\n")
    out = _run("adjust", "E1", "E2", "--out", "R", cwd=tmp_path)
    assert out.returncode == 1 and "E2:" in out.stdout and "Traceback" not in out.stdout + out.stderr
    assert (tmp_path / "R" / "E1" / "result.json").exists() and not (tmp_path / "R" / "E2").exists()
