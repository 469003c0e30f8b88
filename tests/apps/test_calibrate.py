"""closerange calibrate on rendered photographs (known camera, distortion, poses) and on OpenCV's calib1 data."""
import dataclasses
import json

import numpy as np
import pytest
from typer.testing import CliRunner

from closerange.apps.calibrate import DEFAULT_PARAMETERS, calibrate, calibrate_project, significance
from closerange.apps.measure import measure
from closerange.bundle.metric import CAMERA_PARAMETERS, camera_vector
from closerange.cli import app
from closerange.io.colmap import read_colmap
from closerange.io.project import ImagePointTable
from closerange.apps.montecarlo import exact_image_points

from .conftest import PIXEL_SIZE, SIZE, TARGET, TRUTH, cv2, render_set
from ..calib1 import read_calib1

CHECKED = ("f", "x0", "y0", "k1", "k2", "p1", "p2")


def test_recovers_the_rendered_camera_within_its_precision_at_opencvs_rms(rendered):
    cal = calibrate(rendered.paths, TARGET, pixel_size=PIXEL_SIZE, focal=4.0)
    c, truth = cal.camera, dict(zip(CAMERA_PARAMETERS, camera_vector(TRUTH)))
    assert cal.status == "ok" and c["units"] == "mm"
    for name in DEFAULT_PARAMETERS:  # the nine, k3 and b1 with the truth 0
        assert abs(c[name] - truth[name]) < 3 * c["std"][name], (name, c[name], truth[name], c["std"][name])
    assert c["std"]["b2"] is None and c["b2"] == 0.0
    # DBAT's significance test: k1 (17 sd), p1 p2 (8 sd together) pass; k3 and b1, 0 in the truth, fail with this
    # seed (over 40 rendered sets, bench_calibrate.py: k3 passed in 5 % of them, b1 in 7.5 %, the test's alpha)
    assert c["significance"]["k1"]["significant"] and c["significance"]["p1"]["significant"]
    assert c["without_not_significant"] == ",".join(CHECKED) and len(c["not_significant"]) == 2
    assert "without them: --parameters f,x0,y0,k1,k2,p1,p2" in cal.summary()
    # OpenCV's default model (fx fy cx cy k1 k2 p1 p2 k3, as many parameters) on the same detections, those data
    # snooping kept: the same RMS (over 40 rendered sets closerange / OpenCV 0.9933-1.0012, bench_calibrate.py);
    # on all detections OpenCV's RMS is higher, by what data snooping removed
    observations = cal.result.statistics().to_dict()["observations"]
    kept = set(zip(observations["image"], observations["point"]))
    default = cv2.calibrateCamera(*cal.measurement.opencv_points(kept), SIZE, None, None)[0]
    assert cal.rms_px <= default * (1 + 1.5e-3)
    assert cal.rms_px <= cv2.calibrateCamera(*cal.measurement.opencv_points(), SIZE, None, None)[0]
    # with the former default's seven parameters against OpenCV's same model (one focal length, k1 k2 p1 p2)
    seven = calibrate_project(cal.result.project, CHECKED)
    observations = seven.result.statistics().to_dict()["observations"]
    obj, img = cal.measurement.opencv_points(set(zip(observations["image"], observations["point"])))
    same = cv2.calibrateCamera(obj, img, SIZE, None, None, flags=cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_FIX_K3)[0]
    assert abs(seven.rms_px / same - 1) < 2e-3
    # the exports: OpenCV's projection with the exported matrix reproduces the detections at closerange's RMS
    K, dist = np.array(cal.opencv["camera_matrix"]), np.array(cal.opencv["dist_coeffs"])
    assert len(dist) == 5 and cal.opencv["fit_rms_px"] < 0.01
    obj, img = cal.measurement.opencv_points(kept)
    errors = []
    for o, i in zip(obj, img):
        ok, rvec, tvec = cv2.solvePnP(o, i, K, dist)
        errors.append(cv2.projectPoints(o, rvec, tvec, K, dist)[0].reshape(-1, 2) - i)
    rms_export = np.sqrt(np.mean(np.sum(np.concatenate(errors) ** 2, axis=1)))
    assert abs(rms_export - cal.rms_px) < 0.1 * cal.rms_px + cal.opencv["fit_rms_px"]


def test_significance_is_dbats_chi_square_test():
    """k1 alone (dof 1), p1 and p2 together (dof 2): p from the chi-square distribution of x^T C^-1 x; the hand
    values: (x / sd)^2 = 3.841 gives p = 0.95 (dof 1), x^T C^-1 x = 5.991 gives 0.95 (dof 2)."""
    values = np.zeros(10)
    values[[3, 6, 7]] = [3.841458820694124 ** 0.5 * 1e-4, 1e-5, 1e-5]
    cov = np.diag(np.r_[1, 1, 1, 1e-8, 1, 1, 2e-10 / 5.991464547107979, 2e-10 / 5.991464547107979, 1, 1])
    free = np.zeros(10, dtype=bool)
    free[[0, 3, 6, 7]] = True
    tests = significance(values, cov, free)
    assert set(tests) == {"k1", "p1", "p2"}
    assert tests["k1"]["p"] == pytest.approx(0.95, abs=1e-9) and tests["k1"]["dof"] == 1
    assert tests["p1"] == tests["p2"] and tests["p1"]["p"] == pytest.approx(0.95, abs=1e-9) and tests["p1"]["dof"] == 2
    values[3] *= 0.99
    assert not significance(values, cov, free)["k1"]["significant"]


def test_exact_measurements_give_the_truth(rendered):
    """The detections replaced by the exact images of the board points: the truth comes back to ~1e-9."""
    m = measure(rendered.paths[:6], TARGET, pixel_size=PIXEL_SIZE, focal=4.0)
    project = m.project(CHECKED)
    ids, XYZ = m.target.object_points()
    position = {p: i for i, p in enumerate(ids)}
    xyz = np.array([XYZ[position[p]] for p in project.object_points.point])
    xy = exact_image_points(project, rendered.R[:6], rendered.centers[:6], xyz,
                            cameras={"camera": camera_vector(TRUTH)})
    t = project.image_points
    project = dataclasses.replace(project, image_points=ImagePointTable(t.image, t.point, xy, t.sigma),
                                  adjustment={"snooping": False})
    cal = calibrate_project(project)
    values = np.array([cal.camera[n] for n in DEFAULT_PARAMETERS])
    np.testing.assert_allclose(values, [camera_vector(TRUTH)[CAMERA_PARAMETERS.index(n)] for n in DEFAULT_PARAMETERS],
                               rtol=1e-7, atol=1e-11)
    assert cal.rms_px < 1e-6


def test_frontal_views_leave_f_and_the_distance_undetermined(tmp_path):
    r = render_set(tmp_path, 4, seed=5, tilt=(0.0, 3.0), distance=(250.0, 260.0))
    cal = calibrate(r.paths, TARGET, pixel_size=PIXEL_SIZE, focal=4.0, parameters=("f", "x0", "y0", "k1"))
    assert any(s.startswith("f is not determined apart from the distance") for s in cal.camera["not_determined"])


def test_cli_calibrate_writes_camera_opencv_and_colmap(rendered, tmp_path):
    out = tmp_path / "cal"
    result = CliRunner().invoke(app, ["calibrate", *map(str, rendered.paths[:6]), "--target", TARGET,
                                      "--pixel-size", str(PIXEL_SIZE), "--focal", "4.0", "--out", str(out)])
    assert result.exit_code == 0, result.output
    camera = json.loads((out / "camera.json").read_text())
    assert set(CAMERA_PARAMETERS) <= set(camera) and set(camera["std"]) == set(CAMERA_PARAMETERS)
    assert camera["correlations"]["names"] == [p for p in CAMERA_PARAMETERS if p in DEFAULT_PARAMETERS]
    colmap = read_colmap(out / "colmap").cameras[0]
    opencv = json.loads((out / "opencv.json").read_text())
    fx, fy, cx, cy = colmap.intrinsics
    assert (colmap.model, colmap.width, colmap.height) == ("OPENCV", 640, 480)
    assert fy == pytest.approx(camera["f"] / PIXEL_SIZE) and cx == pytest.approx(camera["x0"] / PIXEL_SIZE)
    assert fx == pytest.approx(camera["f"] / (1 + camera["b1"]) / PIXEL_SIZE)
    assert opencv["camera_matrix"][0][2] == pytest.approx(cx - 0.5) and opencv["camera_matrix"][1][2] == \
        pytest.approx(cy - 0.5)
    assert "f " in result.output and "not determined" in result.output or "OpenCV camera matrix" in result.output
    # a second run replaces the folder; a folder with other files, or holding a photograph, is refused
    args = ["calibrate", *map(str, rendered.paths[:6]), "--target", TARGET, "--pixel-size", str(PIXEL_SIZE),
            "--focal", "4.0", "--out"]
    assert CliRunner().invoke(app, args + [str(out)]).exit_code == 0
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("keep")
    result = CliRunner().invoke(app, args + [str(tmp_path / "mine")])
    assert result.exit_code == 1 and "not closerange results" in result.output
    result = CliRunner().invoke(app, args + [str(rendered.paths[0].parent)])
    assert result.exit_code == 1 and (tmp_path / "mine" / "notes.txt").read_text() == "keep"
    result = CliRunner().invoke(app, ["calibrate", str(rendered.paths[0]), "--target", TARGET, "--pixel-size",
                                      "0.005", "--focal", "4", "--out", str(tmp_path / "x")])
    assert result.exit_code == 1 and "calibration needs" in result.output


def test_real_opencv_calib1_points_rms_against_opencv():
    """Real detections (no photographs: OpenCV's calib1 test data, 7 views of a chessboard, tests/calib1.py)
    through calibrate_project, against cv2.calibrateCamera on the same points with the same number of parameters
    (one focal length, k1 k2 p1 p2; and the default nine against OpenCV's default): the same reprojection RMS
    (both minimise image residuals, the models differ; measured 0.138981 / 0.138973 px and 0.138614 / 0.138587)."""
    data = read_calib1()
    objects, pixels = list(data.XYZ.astype(np.float32)), list(data.pixels.astype(np.float32))
    cal = calibrate_project(data.project(calibrate=CHECKED, adjustment={"snooping": False}), CHECKED)
    rms_cv = cv2.calibrateCamera(objects, pixels, data.size, None, None,
                                 flags=cv2.CALIB_FIX_ASPECT_RATIO | cv2.CALIB_FIX_K3)[0]
    assert cal.status == "ok" and abs(cal.rms_px / rms_cv - 1) < 1e-3, (cal.rms_px, rms_cv)
    assert cal.camera["rms_all_px"] == cal.rms_px and cal.opencv["image_size"] == list(data.size)
    nine = calibrate_project(data.project(adjustment={"snooping": False}))
    default = cv2.calibrateCamera(objects, pixels, data.size, None, None)[0]
    assert abs(nine.rms_px / default - 1) < 1e-3, (nine.rms_px, default)
    # the exports are fitted where the board was seen (columns 226-529, rows 102-348 of 640 x 480): there the
    # forward model follows the correction to 0.005 px (over the whole image: 21 px, an extrapolation)
    assert nine.camera["calibrated_area"] == pytest.approx([225.9723, 102.0946, 529.232, 348.2602], abs=1e-3)
    assert nine.opencv["fit_rms_px"] < 0.01
