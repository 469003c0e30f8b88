"""closerange measure and calibrate on real photographs: 8 of DBAT's camcal photographs (tests/data/dbat-camcal-photos,
BSD licence, Börlin & Grussenmeyer) against PhotoModeler's marks of the same photographs (../shared/data/dbat-camcal,
the measurements DBAT adjusted) and the calibration from those marks.

Measured on these 8 (benchmarks/bench_dbat_photos.py; on all 21 the figures are within a few per cent of these):
PhotoModeler's 786 marks all found and identified; closerange - PhotoModeler mean (0.017, -0.031) px, RMS (0.115,
0.149) px per axis, largest 0.38 px; most of it is a scale of PhotoModeler's coordinates about the image centre,
1 - 2.4e-4 in x and 1 - 3.2e-4 in y (half a pixel over the width and the height): after one affine map of all
marks the RMS is (0.035, 0.037) px and the largest 0.17 px. The bounds below are these figures rounded up.
"""
import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from closerange.apps.measure import measure
from closerange.bundle.metric import CAMERA_PARAMETERS
from closerange.cli import EXIT_FLAGGED, EXIT_OK, app
from closerange.io.project import ImagePointTable, load_project
from closerange.pipeline import adjust_project

from .. import dbat
from .conftest import cv2  # noqa: F401 (OpenCV or skip)

PHOTOS = Path(__file__).resolve().parents[1] / "data" / "dbat-camcal-photos"
TARGET = "pmgrid:10x10:1/7"
PARAMETERS = ("f", "x0", "y0", "b1", "k1", "k2", "k3", "p1", "p2")  # DBAT's camcal run
DBAT_ADJUSTMENT = {"snooping": False, "residuals": "corrected"}
MARKS = ("1001", "1002", "1003", "1004")  # PhotoModeler's control marks: DBAT's 1 m square


@pytest.fixture(scope="module")
def measured():
    paths = sorted(PHOTOS.glob("*.JPG"))
    assert len(paths) == 8
    return measure(paths, TARGET, pixel_size=dbat.camcal_format()[2])


def _matched(measurement):
    """(closerange ids, PhotoModeler ids, differences px, PhotoModeler's marks px) over all images, and the
    number of PhotoModeler's marks."""
    marks, rows, total = dbat.camcal_marks(), [], 0
    for d in measurement.found:
        ids, xy = marks[d.image]
        i, j = dbat.match_marks(d.xy, xy)
        rows.append((d.ids[i], ids[j], d.xy[i] - xy[j], xy[j]))
        total += len(ids)
    return [np.concatenate(c) for c in zip(*rows)], total


def test_dots_agree_with_photomodelers_marks(measured):
    assert not measured.failed and len(measured.found) == 8
    (ours, theirs, difference, marks), total = _matched(measured)
    assert len(ours) == total == 786  # every mark found, nothing else near one
    # one closerange id for one PhotoModeler id in every image; the ringed marks are PhotoModeler's 1001-1004
    pairs = set(zip(theirs, ours))
    assert len(pairs) == len(set(theirs)) == len(set(ours)) == 100
    assert {(p, p) for p in ("1001", "1002", "1003", "1004")} <= pairs
    assert (np.abs(difference.mean(axis=0)) < 0.05).all()
    assert (np.sqrt(np.mean(difference ** 2, axis=0)) < 0.17).all()
    assert np.linalg.norm(difference, axis=1).max() < 0.45
    width, height, _ = dbat.camcal_format()
    M = np.c_[np.ones(len(marks)), marks - (width / 2, height / 2)]
    coefficients = np.linalg.lstsq(M, difference, rcond=None)[0]
    residual = difference - M @ coefficients
    assert (np.sqrt(np.mean(residual ** 2, axis=0)) < 0.045).all()
    assert np.linalg.norm(residual, axis=1).max() < 0.2
    scale = np.diag(coefficients[1:])                         # x and y scale, px per px
    assert (0 < scale).all() and (scale * (width, height) < 0.6).all()
    assert np.abs(coefficients[1:][[0, 1], [1, 0]]).max() < 2e-5  # no rotation or shear beyond 0.04 px


def _camera(project):
    b = adjust_project(project).bundle
    return dict(zip(CAMERA_PARAMETERS, b.cameras[0])), dict(zip(CAMERA_PARAMETERS, np.sqrt(np.diag(b.camera_cov[0])))), \
        b.sigma0 * project.cameras[0].sigma / project.cameras[0].pixel_size


def test_calibration_from_the_dots_against_photomodelers_marks(measured, tmp_path):
    """DBAT's adjustment (9 parameters, the corrected points' residuals, four fixed control points, no snooping)
    of the same 8 photographs from closerange's dots and from PhotoModeler's marks: closerange's fit the bundle a
    little better (sigma0 0.1393 px against 0.1422 px; on all 21: 0.1587 against 0.1615, DBAT's published
    0.1615). The calibrations differ (in the marks' standard deviations) by f +1.82, b1 +2.15, p1 +2.12, the
    others within 1.1; the scale of the affine map between the two (test above) is what moves f and b1: with
    closerange's centres carried into PhotoModeler's frame by it, f +0.34, b1 +0.17, p1 +2.10, the others within
    1.05 (measured; asserted: f and b1 beyond 1.5 before and within 0.5 after, all within 2.5 after)."""
    project = measured.project(PARAMETERS)
    project = dataclasses.replace(project, adjustment={**project.adjustment, **DBAT_ADJUSTMENT})
    marks = load_project(dbat.camcal(tmp_path / "pm", adjustment=DBAT_ADJUSTMENT))
    names = {i for i, name in dbat.camcal_photographs().items() if (PHOTOS / name).exists()}
    t = marks.image_points
    rows = np.isin(t.image, list(names))
    marks = dataclasses.replace(marks, images=[i for i in marks.images if i.name in names],
                                image_points=ImagePointTable(t.image[rows], t.point[rows], t.xy[rows], t.sigma[rows]))
    theirs, theirs_sd, theirs_px = _camera(marks)
    ours, _, ours_px = _camera(project)
    assert ours_px < theirs_px < 0.15
    (_, _, difference, mark_xy), _ = _matched(measured)
    width, height, ps = dbat.camcal_format()
    centre = np.array([width / 2, height / 2])
    coefficients = np.linalg.lstsq(np.c_[np.ones(len(mark_xy)), mark_xy - centre], difference, rcond=None)[0]
    t = project.image_points
    col_row = t.xy / (ps, -ps)
    mapped = col_row - coefficients[0] - (col_row - centre) @ coefficients[1:]
    carried = dataclasses.replace(project, image_points=ImagePointTable(t.image, t.point, mapped * (ps, -ps), t.sigma))
    carried, _, _ = _camera(carried)
    before = {name: (ours[name] - theirs[name]) / theirs_sd[name] for name in PARAMETERS}
    after = {name: (carried[name] - theirs[name]) / theirs_sd[name] for name in PARAMETERS}
    assert min(abs(before["f"]), abs(before["b1"])) > 1.5 and max(abs(after["f"]), abs(after["b1"])) < 0.5
    assert max(map(abs, after.values())) < 2.5, after


def test_cli_calibrate_on_real_photographs(tmp_path):
    """``closerange calibrate`` on the 8 photographs, as a user runs it: every image oriented, the nine
    default parameters significant, sigma0 in pixels at PhotoModeler's level."""
    out = tmp_path / "cal"
    result = CliRunner().invoke(app, ["calibrate", *map(str, sorted(PHOTOS.glob("*.JPG"))), "--target", TARGET,
                                      "--pixel-size", repr(dbat.camcal_format()[2]), "--out", str(out)])
    assert result.exit_code in (EXIT_OK, EXIT_FLAGGED), result.output
    camera = json.loads((out / "camera.json").read_text())
    assert len(camera["images"]) == 8 and camera["status"] in ("ok", "flagged")
    assert all(t["significant"] for t in camera["significance"].values()) and not camera["not_significant"]
    assert camera["rms_px"] < 0.15


def test_free_network_of_the_grid_measures_its_square(measured):
    """``measure --free-network`` on the 8 photographs: every dot a tie point without coordinates, the marks'
    diagonals (DBAT's control: a 1 m square, so sqrt(2) m) the scale bars, datum inner-7, the nine parameters
    self-calibrated, adjusted as written, without approximations (the orientation tries no DLT on the nearly
    flat sheet, pipeline.network.DLT_RELIEF: one there, bent by the camera's 130 px of distortion at the corners,
    gave f = 4.35 mm against 7.47 and the bundle diverged). Measured: sigma0 1.137 (the control run's: 1.253), f 7.4709 mm
    (the control run's 7.4692 +- 0.0012), the square's sides 1 m -0.28, -0.58 (X: from 1001 to 1002 and 1003 to
    1004) and +0.37, +0.49 mm (Y), each +- 0.166 mm: the sheet's print scale differs along and across (about
    -4.3e-4 and +4.3e-4), and the sheet is not flat (the dots 1.3 mm RMS off their plane). Asserted: these figures
    rounded up."""
    nine = ("f", "x0", "y0", "b1", "k1", "k2", "k3", "p1", "p2")
    project = measured.project(nine, free_network=True)
    bars = project.distances
    assert sorted(zip(bars.point1, bars.point2)) == [("1001", "1004"), ("1002", "1003")]
    np.testing.assert_allclose(bars.distance, np.sqrt(2.0), rtol=1e-12)
    assert set(project.object_points.role) == {"tie"} and project.datum.kind == "inner-7"
    result = adjust_project(project)
    b = result.bundle
    assert result.status in ("ok", "flagged") and bool(b.converged) and len(result.images) == 8
    assert 1.1 < b.sigma0 < 1.2 and abs(b.cameras[0][0] - 7.471) < 0.002
    names, X = list(b.parameter_names), {p: b.points[result.points.index(p)] for p in MARKS}

    def side(a, c):  # the length and its sd from the covariance of the two marks (bar ends: outer unknowns)
        cols = [names.index(f"{axis} of point[{result.points.index(p)}]") for p in (a, c) for axis in "XYZ"]
        u = (X[a] - X[c]) / np.linalg.norm(X[a] - X[c])
        return np.linalg.norm(X[a] - X[c]), np.sqrt(np.r_[u, -u] @ b.cov[np.ix_(cols, cols)] @ np.r_[u, -u])

    sides = [side(*pair) for pair in (("1001", "1002"), ("1003", "1004"), ("1001", "1003"), ("1002", "1004"))]
    lengths, sd = np.array(sides).T
    assert (np.abs(lengths - 1.0) < 7e-4).all() and (lengths[:2] < 1.0).all() and (lengths[2:] > 1.0).all()
    assert (0.15e-3 < sd).all() and (sd < 0.2e-3).all()
    for bar in result.statistics().distances:
        assert abs(bar.w) < 1
